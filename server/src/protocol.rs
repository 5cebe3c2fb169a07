//! msgpack-numpy: numpy arrays inside msgpack, as `openpi_client.msgpack_numpy` packs them.
//!
//! An array is the map `{b"__ndarray__": True, b"data": <bin>, b"dtype": "<f4", b"shape": [..]}`
//! (C order, `dtype` is numpy's `dtype.str`). The client packs those field names as msgpack bin
//! and its own dict keys as str, and its unpacker looks fields up by bytes, so lookups here accept
//! either and [`f32_array`] writes bin field names. Decoding walks the message in place
//! ([`crate::scan`]) and borrows from it: a 16 MiB observation is not copied before its floats
//! are converted, and nothing but the features' own array is built.

use rmpv::Value;

use crate::error::RequestError;
use crate::scan::{Head, Reader};

/// The dtypes the server reads, as numpy writes them (`dtype.str`).
pub const DTYPES: [&str; 6] = ["<f4", "<f8", "<f2", ">f4", ">f8", ">f2"];

/// Most dimensions an ndarray's `shape` may list (numpy's own limit is 64).
pub const MAX_DIMS: usize = 64;

/// Serializes `value`.
pub fn encode(value: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    // A Vec's io::Write never fails, so neither does writing into it.
    let _ = rmpv::encode::write_value(&mut out, value);
    out
}

/// A float element type and its byte order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Dtype {
    F16 { big: bool },
    F32 { big: bool },
    F64 { big: bool },
}

impl Dtype {
    fn parse(s: &[u8]) -> Option<Dtype> {
        let big = match s.first()? {
            b'<' => false,
            b'>' => true,
            _ => return None,
        };
        match s.get(1..)? {
            b"f2" => Some(Dtype::F16 { big }),
            b"f4" => Some(Dtype::F32 { big }),
            b"f8" => Some(Dtype::F64 { big }),
            _ => None,
        }
    }

    fn size(self) -> usize {
        match self {
            Dtype::F16 { .. } => 2,
            Dtype::F32 { .. } => 4,
            Dtype::F64 { .. } => 8,
        }
    }

    /// One element as f64 (exact for every dtype read here).
    fn read(self, b: &[u8]) -> f64 {
        // `b` is one element, `size()` bytes, so the conversion always succeeds.
        fn array<const N: usize>(b: &[u8]) -> [u8; N] {
            b.try_into().unwrap_or([0; N])
        }
        match self {
            Dtype::F16 { big: false } => half::f16::from_le_bytes(array(b)).to_f64(),
            Dtype::F16 { big: true } => half::f16::from_be_bytes(array(b)).to_f64(),
            Dtype::F32 { big: false } => f64::from(f32::from_le_bytes(array(b))),
            Dtype::F32 { big: true } => f64::from(f32::from_be_bytes(array(b))),
            Dtype::F64 { big: false } => f64::from_le_bytes(array(b)),
            Dtype::F64 { big: true } => f64::from_be_bytes(array(b)),
        }
    }
}

/// What an ndarray map's fields held (of a field given twice, the first).
#[derive(Debug, Default)]
struct Fields<'a> {
    ndarray: bool,
    npgeneric: bool,
    dtype: Option<Result<&'a [u8], &'static str>>,
    shape: Option<Result<Vec<usize>, &'static str>>,
    data: Option<Result<&'a [u8], &'static str>>,
}

impl<'a> Fields<'a> {
    /// Records field `name`, whose value's header is `value`, and consumes the value.
    fn take(
        &mut self,
        name: Option<&[u8]>,
        value: Head<'a>,
        r: &mut Reader<'a>,
        depth: usize,
    ) -> Result<(), RequestError> {
        match name {
            Some(b"__ndarray__") => self.ndarray = true,
            Some(b"__npgeneric__") => self.npgeneric = true,
            Some(b"dtype") if self.dtype.is_none() => {
                self.dtype = Some(value.text().ok_or("is not a string"));
            }
            Some(b"data") if self.data.is_none() => {
                self.data = Some(match value {
                    Head::Bin(b) => Ok(b),
                    _ => Err("is not bytes"),
                });
            }
            Some(b"shape") if self.shape.is_none() => {
                if let Head::Array(n) = value {
                    self.shape = Some(shape(r, n, depth)?);
                    return Ok(());
                }
                self.shape = Some(Err("is not an array"));
            }
            _ => {}
        }
        r.skip_contents(value, depth)
    }

    /// The array, or what is wrong with it, checked in the order a reader would: is it an
    /// ndarray at all, then dtype, shape, data and their sizes.
    fn into_array(self, key: &str) -> Result<NdArray<'a>, RequestError> {
        if !self.ndarray {
            return Err(RequestError::NotNdarray {
                key: key.to_owned(),
                got: if self.npgeneric {
                    "a numpy scalar"
                } else {
                    "a map"
                },
            });
        }
        let field = |name: &'static str, problem: &'static str| RequestError::BadNdarray {
            key: key.to_owned(),
            field: name,
            problem,
        };
        let dtype = self
            .dtype
            .ok_or("is missing")
            .and_then(|d| d)
            .map_err(|p| field("dtype", p))?;
        let dtype = Dtype::parse(dtype).ok_or_else(|| RequestError::Dtype {
            key: key.to_owned(),
            dtype: String::from_utf8_lossy(dtype.get(..64).unwrap_or(dtype)).into_owned(),
        })?;
        let shape = self
            .shape
            .ok_or("is missing")
            .and_then(|s| s)
            .map_err(|p| field("shape", p))?;
        let data = self
            .data
            .ok_or("is missing")
            .and_then(|d| d)
            .map_err(|p| field("data", p))?;
        let expected = shape
            .iter()
            .try_fold(dtype.size(), |n, &d| n.checked_mul(d))
            .filter(|&n| n == data.len());
        if expected.is_none() {
            return Err(RequestError::DataLength {
                key: key.to_owned(),
                shape,
                itemsize: dtype.size(),
                actual: data.len(),
            });
        }
        Ok(NdArray { dtype, shape, data })
    }
}

/// The `n` sizes of a `shape` array (at most [`MAX_DIMS`] kept; more is an error), consumed.
fn shape(
    r: &mut Reader<'_>,
    n: usize,
    depth: usize,
) -> Result<Result<Vec<usize>, &'static str>, RequestError> {
    let inner = r.enter(depth)?;
    let mut dims = Ok(Vec::with_capacity(n.min(MAX_DIMS)));
    for _ in 0..n {
        let head = r.head()?;
        r.skip_contents(head, inner)?;
        if let Ok(d) = &mut dims {
            match head {
                Head::Int(Some(v)) if d.len() < MAX_DIMS => match usize::try_from(v) {
                    Ok(v) => d.push(v),
                    Err(_) => dims = Err("holds something other than sizes"),
                },
                Head::Int(Some(_)) => dims = Err("has more than 64 dimensions"),
                _ => dims = Err("holds something other than sizes"),
            }
        }
    }
    Ok(dims)
}

/// A float ndarray borrowed from a message, its size checked against its shape.
#[derive(Debug, Clone)]
pub struct NdArray<'a> {
    dtype: Dtype,
    /// Dimensions, C order.
    pub shape: Vec<usize>,
    data: &'a [u8],
}

impl<'a> NdArray<'a> {
    /// Reads the value whose header `head` was just read from `r` at nesting `depth`, found
    /// under `key` (named in errors). The whole value is consumed even when it is not a valid
    /// ndarray: a malformed message is an `Err` of the outer result, a well-formed value that is
    /// not an ndarray the inner one.
    #[allow(clippy::type_complexity)]
    pub fn read(
        r: &mut Reader<'a>,
        head: Head<'a>,
        depth: usize,
        key: &str,
    ) -> Result<Result<NdArray<'a>, RequestError>, RequestError> {
        let Head::Map(entries) = head else {
            r.skip_contents(head, depth)?;
            return Ok(Err(RequestError::NotNdarray {
                key: key.to_owned(),
                got: head.kind(),
            }));
        };
        let inner = r.enter(depth)?;
        let mut fields = Fields::default();
        for _ in 0..entries {
            let name = r.head()?;
            r.skip_contents(name, inner)?;
            let value = r.head()?;
            fields.take(name.text(), value, r, inner)?;
        }
        Ok(fields.into_array(key))
    }

    /// The elements as f32, C order; a NaN, an infinity or a value beyond f32's range is an
    /// error naming its index.
    pub fn to_f32(&self, key: &str) -> Result<Vec<f32>, RequestError> {
        let mut out = Vec::with_capacity(self.data.len() / self.dtype.size());
        for (i, b) in self.data.chunks_exact(self.dtype.size()).enumerate() {
            let v = self.dtype.read(b);
            let x = v as f32;
            if !x.is_finite() {
                return Err(RequestError::NonFinite {
                    key: key.to_owned(),
                    index: unravel(i, &self.shape),
                    value: v,
                });
            }
            out.push(x);
        }
        Ok(out)
    }
}

/// The multi-dimensional index of flat C-order index `i`.
fn unravel(mut i: usize, shape: &[usize]) -> Vec<usize> {
    let mut index = vec![0; shape.len()];
    for (slot, &d) in index.iter_mut().zip(shape).rev() {
        if d > 0 {
            *slot = i % d;
            i /= d;
        }
    }
    index
}

/// The msgpack-numpy map of the C-order f32 array `data` of `shape`.
pub fn f32_array(shape: &[usize], data: &[f32]) -> Value {
    let bytes: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
    let field = |name: &str| Value::Binary(name.as_bytes().to_vec());
    Value::Map(vec![
        (field("__ndarray__"), Value::Boolean(true)),
        (field("data"), Value::Binary(bytes)),
        (field("dtype"), Value::from("<f4")),
        (
            field("shape"),
            Value::Array(shape.iter().map(|&d| Value::from(d as u64)).collect()),
        ),
    ])
}

/// A map with str keys, as the client's Python dicts have.
pub fn map<'k>(entries: impl IntoIterator<Item = (&'k str, Value)>) -> Value {
    Value::Map(
        entries
            .into_iter()
            .map(|(k, v)| (Value::from(k), v))
            .collect(),
    )
}
