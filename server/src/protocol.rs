//! msgpack-numpy: numpy arrays inside msgpack, as `openpi_client.msgpack_numpy` packs them.
//!
//! An array is the map `{b"__ndarray__": True, b"data": <bin>, b"dtype": "<f4", b"shape": [..]}`
//! (C order, `dtype` is numpy's `dtype.str`). The client packs those field names as msgpack bin
//! and its own dict keys as str, and its unpacker looks fields up by bytes, so lookups here accept
//! either and [`f32_array`] writes bin field names. Decoding borrows from the message: a 16 MiB
//! observation is not copied before its floats are converted.

use rmpv::{Value, ValueRef};

use crate::error::RequestError;

/// Deepest nesting accepted in a message; observations are a few levels deep, and the bound
/// keeps the decoder's recursion far from the stack's end.
pub const MAX_DEPTH: usize = 32;

/// The dtypes the server reads, as numpy writes them (`dtype.str`).
pub const DTYPES: [&str; 6] = ["<f4", "<f8", "<f2", ">f4", ">f8", ">f2"];

/// Decodes one msgpack value that fills `bytes` exactly.
pub fn decode(bytes: &[u8]) -> Result<ValueRef<'_>, RequestError> {
    let mut rest = bytes;
    let value = rmpv::decode::read_value_ref_with_max_depth(&mut rest, MAX_DEPTH)
        .map_err(RequestError::NotMsgpack)?;
    if !rest.is_empty() {
        return Err(RequestError::TrailingBytes(rest.len()));
    }
    Ok(value)
}

/// Serializes `value`.
pub fn encode(value: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    // A Vec's io::Write never fails, so neither does writing into it.
    let _ = rmpv::encode::write_value(&mut out, value);
    out
}

/// The bytes of a str or bin value (map keys and the `dtype` field may be either).
pub fn text<'v>(value: &'v ValueRef<'_>) -> Option<&'v [u8]> {
    match value {
        ValueRef::String(s) => Some(s.as_bytes()),
        ValueRef::Binary(b) => Some(b),
        _ => None,
    }
}

/// The value under `key` in a map whose keys may be str or bin.
pub fn get<'v, 'a>(map: &'v [(ValueRef<'a>, ValueRef<'a>)], key: &str) -> Option<&'v ValueRef<'a>> {
    map.iter()
        .find(|(k, _)| text(k) == Some(key.as_bytes()))
        .map(|(_, v)| v)
}

/// The msgpack type of `value`, for error messages.
pub fn kind(value: &ValueRef<'_>) -> &'static str {
    match value {
        ValueRef::Nil => "nil",
        ValueRef::Boolean(_) => "a boolean",
        ValueRef::Integer(_) => "an integer",
        ValueRef::F32(_) | ValueRef::F64(_) => "a float",
        ValueRef::String(_) => "a string",
        ValueRef::Binary(_) => "bytes",
        ValueRef::Array(_) => "an array",
        ValueRef::Map(m) if get(m, "__npgeneric__").is_some() => "a numpy scalar",
        ValueRef::Map(_) => "a map",
        ValueRef::Ext(..) => "an extension value",
    }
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

/// A float ndarray borrowed from a message, its size checked against its shape.
#[derive(Debug, Clone)]
pub struct NdArray<'a> {
    dtype: Dtype,
    /// Dimensions, C order.
    pub shape: Vec<usize>,
    data: &'a [u8],
}

impl<'a> NdArray<'a> {
    /// Reads the msgpack-numpy map `value`, found under `key` (named in errors).
    pub fn from_value(value: &ValueRef<'a>, key: &str) -> Result<NdArray<'a>, RequestError> {
        let not_array = || RequestError::NotNdarray {
            key: key.to_owned(),
            got: kind(value),
        };
        let ValueRef::Map(map) = value else {
            return Err(not_array());
        };
        if get(map, "__ndarray__").is_none() {
            return Err(not_array());
        }
        let field = |name: &'static str, problem: &'static str| RequestError::BadNdarray {
            key: key.to_owned(),
            field: name,
            problem,
        };
        let dtype = match get(map, "dtype") {
            Some(v) => text(v).ok_or_else(|| field("dtype", "is not a string"))?,
            None => return Err(field("dtype", "is missing")),
        };
        let dtype = Dtype::parse(dtype).ok_or_else(|| RequestError::Dtype {
            key: key.to_owned(),
            dtype: String::from_utf8_lossy(dtype).into_owned(),
        })?;
        let shape = match get(map, "shape") {
            Some(ValueRef::Array(dims)) => dims
                .iter()
                .map(|d| match d {
                    ValueRef::Integer(n) => n.as_u64().and_then(|n| usize::try_from(n).ok()),
                    _ => None,
                })
                .collect::<Option<Vec<usize>>>()
                .ok_or_else(|| field("shape", "holds something other than sizes"))?,
            Some(_) => return Err(field("shape", "is not an array")),
            None => return Err(field("shape", "is missing")),
        };
        let data = match get(map, "data") {
            Some(ValueRef::Binary(b)) => *b,
            Some(_) => return Err(field("data", "is not bytes")),
            None => return Err(field("data", "is missing")),
        };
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
