//! A streaming msgpack reader over one message: it walks values in place and builds nothing, so
//! a request costs the same memory whatever its message holds (an array of 15 million nils is
//! skipped like an empty one), and every length a header announces is checked against the bytes
//! left before anything relies on it.

use rmp::Marker;

use crate::error::RequestError;

/// Deepest nesting accepted in a message; observations are a few levels deep, and the bound
/// keeps the reader's recursion far from the stack's end.
pub const MAX_DEPTH: usize = 32;

/// One value's header: scalars complete, strings and bytes borrowed, containers by their count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Head<'a> {
    /// nil.
    Nil,
    /// true or false.
    Bool(bool),
    /// An integer: its value if it is not negative, `None` if it is.
    Int(Option<u64>),
    /// A float32 or float64.
    Float,
    /// A str's bytes (not checked to be UTF-8, as msgpack-python does not on unpacking keys).
    Str(&'a [u8]),
    /// A bin's bytes.
    Bin(&'a [u8]),
    /// An array of this many values, which follow.
    Array(usize),
    /// A map of this many key-value pairs, which follow.
    Map(usize),
    /// An extension value.
    Ext,
}

impl<'a> Head<'a> {
    /// The msgpack type, for error messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Head::Nil => "nil",
            Head::Bool(_) => "a boolean",
            Head::Int(_) => "an integer",
            Head::Float => "a float",
            Head::Str(_) => "a string",
            Head::Bin(_) => "bytes",
            Head::Array(_) => "an array",
            Head::Map(_) => "a map",
            Head::Ext => "an extension value",
        }
    }

    /// The bytes of a str or bin (map keys and the `dtype` field may be either).
    pub fn text(&self) -> Option<&'a [u8]> {
        match self {
            Head::Str(b) | Head::Bin(b) => Some(b),
            _ => None,
        }
    }
}

/// A position in one message.
#[derive(Debug)]
pub struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    /// A reader at the start of `bytes`.
    pub fn new(bytes: &'a [u8]) -> Reader<'a> {
        Reader { bytes, pos: 0 }
    }

    /// A reader inside the map that `bytes` holds, with its entry count and the nesting of its
    /// values; a message that is not a map is refused as such once it is checked well-formed.
    pub fn map(bytes: &'a [u8]) -> Result<(Reader<'a>, usize, usize), RequestError> {
        let mut r = Reader::new(bytes);
        let head = r.head()?;
        let Head::Map(entries) = head else {
            r.skip_contents(head, 0)?;
            r.finish()?;
            return Err(RequestError::NotMap(head.kind()));
        };
        let depth = r.enter(0)?;
        Ok((r, entries, depth))
    }

    fn malformed(&self, problem: &'static str) -> RequestError {
        RequestError::Malformed {
            offset: self.pos,
            problem,
        }
    }

    fn left(&self) -> usize {
        self.bytes.len().saturating_sub(self.pos)
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], RequestError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.bytes.len());
        match end.and_then(|e| self.bytes.get(self.pos..e)) {
            Some(b) => {
                self.pos += n;
                Ok(b)
            }
            None => Err(self.malformed("the message ends inside a value")),
        }
    }

    /// A big-endian unsigned integer of `n` <= 8 bytes.
    fn uint(&mut self, n: usize) -> Result<u64, RequestError> {
        Ok(self
            .take(n)?
            .iter()
            .fold(0u64, |acc, &b| acc << 8 | u64::from(b)))
    }

    /// A length field of `n` bytes.
    fn len(&mut self, n: usize) -> Result<usize, RequestError> {
        let v = self.uint(n)?;
        usize::try_from(v)
            .map_err(|_| self.malformed("a length beyond this machine's address space"))
    }

    /// A signed integer of `n` bytes: its value if it is not negative.
    fn int(&mut self, n: usize) -> Result<Option<u64>, RequestError> {
        let v = self.uint(n)?;
        let sign = 1u64 << (8 * n - 1);
        Ok((v & sign == 0).then_some(v))
    }

    /// `count` values of at least `each` bytes follow: refused unless the message has room.
    fn container(&self, count: usize, each: usize) -> Result<usize, RequestError> {
        match count.checked_mul(each) {
            Some(need) if need <= self.left() => Ok(count),
            _ => Err(self.malformed("a container announces more values than the message holds")),
        }
    }

    /// Reads one value's header (and the payload of a str, bin or extension).
    pub fn head(&mut self) -> Result<Head<'a>, RequestError> {
        let byte = self.take(1)?.first().copied().unwrap_or(0);
        Ok(match Marker::from_u8(byte) {
            Marker::FixPos(v) => Head::Int(Some(u64::from(v))),
            Marker::FixNeg(_) => Head::Int(None),
            Marker::Null => Head::Nil,
            Marker::True => Head::Bool(true),
            Marker::False => Head::Bool(false),
            Marker::U8 => Head::Int(Some(self.uint(1)?)),
            Marker::U16 => Head::Int(Some(self.uint(2)?)),
            Marker::U32 => Head::Int(Some(self.uint(4)?)),
            Marker::U64 => Head::Int(Some(self.uint(8)?)),
            Marker::I8 => Head::Int(self.int(1)?),
            Marker::I16 => Head::Int(self.int(2)?),
            Marker::I32 => Head::Int(self.int(4)?),
            Marker::I64 => Head::Int(self.int(8)?),
            Marker::F32 => {
                self.take(4)?;
                Head::Float
            }
            Marker::F64 => {
                self.take(8)?;
                Head::Float
            }
            Marker::FixStr(n) => Head::Str(self.take(usize::from(n))?),
            Marker::Str8 => Head::Str(self.sized(1)?),
            Marker::Str16 => Head::Str(self.sized(2)?),
            Marker::Str32 => Head::Str(self.sized(4)?),
            Marker::Bin8 => Head::Bin(self.sized(1)?),
            Marker::Bin16 => Head::Bin(self.sized(2)?),
            Marker::Bin32 => Head::Bin(self.sized(4)?),
            Marker::FixArray(n) => Head::Array(self.container(usize::from(n), 1)?),
            Marker::Array16 => Head::Array(self.counted(2, 1)?),
            Marker::Array32 => Head::Array(self.counted(4, 1)?),
            Marker::FixMap(n) => Head::Map(self.container(usize::from(n), 2)?),
            Marker::Map16 => Head::Map(self.counted(2, 2)?),
            Marker::Map32 => Head::Map(self.counted(4, 2)?),
            Marker::FixExt1 => self.ext(1)?,
            Marker::FixExt2 => self.ext(2)?,
            Marker::FixExt4 => self.ext(4)?,
            Marker::FixExt8 => self.ext(8)?,
            Marker::FixExt16 => self.ext(16)?,
            Marker::Ext8 => self.sized_ext(1)?,
            Marker::Ext16 => self.sized_ext(2)?,
            Marker::Ext32 => self.sized_ext(4)?,
            Marker::Reserved => {
                self.pos -= 1;
                return Err(self.malformed("the reserved byte 0xc1"));
            }
        })
    }

    /// A payload after an `n`-byte length.
    fn sized(&mut self, n: usize) -> Result<&'a [u8], RequestError> {
        let len = self.len(n)?;
        self.take(len)
    }

    /// A container count of `n` bytes, of values at least `each` bytes long.
    fn counted(&mut self, n: usize, each: usize) -> Result<usize, RequestError> {
        let count = self.len(n)?;
        self.container(count, each)
    }

    /// An extension of `len` data bytes after its type byte.
    fn ext(&mut self, len: usize) -> Result<Head<'a>, RequestError> {
        self.take(1 + len)?;
        Ok(Head::Ext)
    }

    fn sized_ext(&mut self, n: usize) -> Result<Head<'a>, RequestError> {
        let len = self.len(n)?;
        self.ext(len)
    }

    /// Skips one whole value at nesting `depth`.
    pub fn skip(&mut self, depth: usize) -> Result<(), RequestError> {
        let head = self.head()?;
        self.skip_contents(head, depth)
    }

    /// Skips what follows `head` (the values of an array, the pairs of a map), which was read at
    /// nesting `depth`.
    pub fn skip_contents(&mut self, head: Head<'a>, depth: usize) -> Result<(), RequestError> {
        let values = match head {
            Head::Array(n) => n,
            // `container` checked 2n bytes, so 2n does not overflow.
            Head::Map(n) => 2 * n,
            _ => return Ok(()),
        };
        let inner = self.enter(depth)?;
        for _ in 0..values {
            self.skip(inner)?;
        }
        Ok(())
    }

    /// The nesting inside a container at `depth`, refused past [`MAX_DEPTH`].
    pub fn enter(&self, depth: usize) -> Result<usize, RequestError> {
        if depth >= MAX_DEPTH {
            return Err(self.malformed("values nested more than 32 levels deep"));
        }
        Ok(depth + 1)
    }

    /// Succeeds if the message has nothing after the values read.
    pub fn finish(self) -> Result<(), RequestError> {
        match self.left() {
            0 => Ok(()),
            n => Err(RequestError::TrailingBytes(n)),
        }
    }
}
