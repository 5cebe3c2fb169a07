//! The weights file: one self-describing, checksummed file, read in place.
//!
//! Layout (all integers little-endian):
//!
//! | bytes | content |
//! |---|---|
//! | 0..8 | magic `AMAPHEAD` |
//! | 8..10 | format version: 2, or 1 for a head without input standardization |
//! | 10..12 | reserved, 0 |
//! | 12..16 | header length `L` (at most [`MAX_HEADER`]) |
//! | 16..24 | parameter count `P` |
//! | 24..28 | CRC-32 (ISO-HDLC) of bytes 0..24, the header, the padding and the payload |
//! | 28..32 | reserved, 0 |
//! | 32..32+L | postcard-encoded [`HeadSpec`] |
//! | ..O | zero padding up to a multiple of 64 |
//! | O..O+4P | the parameters, f32 little-endian, in [`HeadSpec::tensors`] order |
//!
//! A version-1 header is the version-2 one without its last field, [`HeadSpec::input_norm`]
//! (false): heads that do not standardize their input are written as version 1, byte for byte
//! as before, and every version-1 file still reads.
//!
//! [`parse`] checks every size before it reads, then the checksum, then the header and its
//! shapes against `P`; the payload is borrowed as `&[f32]`, so the buffer (a `&'static` array in
//! flash or an mmap) must be 4-byte aligned.
//!
//! ```
//! use actionmap_core::{format, HeadSpec};
//! let spec = HeadSpec::example()?;
//! let params: Vec<f32> = (0..spec.param_count()?).map(|i| i as f32).collect();
//! let mut bytes = vec![0u8; format::encoded_len(&spec)?];
//! format::encode_into(&spec, &params, &mut bytes)?;
//! let file = format::parse(&bytes)?;
//! assert_eq!((file.spec, file.params), (spec, &params[..]));
//! bytes[40] ^= 1;
//! assert!(matches!(format::parse(&bytes), Err(actionmap_core::Error::Checksum { .. })));
//! # Ok::<(), actionmap_core::Error>(())
//! ```

#[cfg(target_endian = "big")]
compile_error!("the weights payload is read in place as little-endian f32");

use crate::error::{Error, Result};
use crate::spec::{HeadSpec, MAX_PARAMS};

/// File magic.
pub const MAGIC: [u8; 8] = *b"AMAPHEAD";
/// The newest format version this crate writes and reads (it reads version 1 too).
pub const VERSION: u16 = 2;
/// The version without [`HeadSpec::input_norm`] in the header.
pub const VERSION_1: u16 = 1;
/// Fixed preamble length.
pub const PREAMBLE: usize = 32;
/// Largest header accepted.
pub const MAX_HEADER: usize = 4096;
/// Payload alignment within the file.
pub const PAYLOAD_ALIGN: usize = 64;

type Crc = crc::Crc<u32, crc::Table<16>>;
const CRC: Crc = Crc::new(&crc::CRC_32_ISO_HDLC);

/// A parsed weights file: the spec and the parameters, borrowed from the bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct File<'a> {
    /// The header.
    pub spec: HeadSpec,
    /// The parameters, in [`HeadSpec::tensors`] order.
    pub params: &'a [f32],
}

fn payload_offset(header_len: usize) -> usize {
    (PREAMBLE + header_len).div_ceil(PAYLOAD_ALIGN) * PAYLOAD_ALIGN
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    let mut w = [0u8; 4];
    if let Some(s) = b.get(at..at + 4) {
        w.copy_from_slice(s);
    }
    u32::from_le_bytes(w)
}

/// Reads a weights file in place.
pub fn parse(bytes: &[u8]) -> Result<File<'_>> {
    let pre = bytes.get(..PREAMBLE).ok_or(Error::Truncated {
        needed: PREAMBLE,
        available: bytes.len(),
    })?;
    if pre.get(..8) != Some(&MAGIC[..]) {
        return Err(Error::BadMagic);
    }
    let version = u16::from_le_bytes([
        pre.get(8).copied().unwrap_or(0),
        pre.get(9).copied().unwrap_or(0),
    ]);
    if version != VERSION && version != VERSION_1 {
        return Err(Error::UnsupportedVersion { found: version });
    }
    let header_len = u32_at(pre, 12) as usize;
    if header_len > MAX_HEADER {
        return Err(Error::TooLarge {
            what: "header length",
            value: header_len,
            limit: MAX_HEADER,
        });
    }
    let mut count = [0u8; 8];
    count.copy_from_slice(pre.get(16..24).unwrap_or(&[0; 8]));
    let count = u64::from_le_bytes(count);
    let params = usize::try_from(count)
        .ok()
        .filter(|&p| p <= MAX_PARAMS)
        .ok_or(Error::TooLarge {
            what: "parameter count",
            value: usize::try_from(count).unwrap_or(usize::MAX),
            limit: MAX_PARAMS,
        })?;
    let offset = payload_offset(header_len);
    let total = params
        .checked_mul(4)
        .and_then(|p| p.checked_add(offset))
        .ok_or(Error::TooLarge {
            what: "file size",
            value: usize::MAX,
            limit: usize::MAX,
        })?;
    if bytes.len() < total {
        return Err(Error::Truncated {
            needed: total,
            available: bytes.len(),
        });
    }
    if bytes.len() > total {
        return Err(Error::Shape {
            what: "trailing bytes after the payload",
        });
    }
    let stored = u32_at(pre, 24);
    let computed = checksum(
        bytes.get(..24).unwrap_or(&[]),
        bytes.get(PREAMBLE..).unwrap_or(&[]),
    );
    if stored != computed {
        return Err(Error::Checksum { stored, computed });
    }
    if u32_at(pre, 28) != 0 || pre.get(10..12) != Some(&[0, 0][..]) {
        return Err(Error::Header);
    }
    let header = bytes.get(PREAMBLE..PREAMBLE + header_len).unwrap_or(&[]);
    let spec = decode_header(header, version)?;
    spec.validate()?;
    if spec.param_count()? != params {
        return Err(Error::Shape {
            what: "parameter count vs layer shapes",
        });
    }
    let payload = bytes.get(offset..total).unwrap_or(&[]);
    let params = bytemuck::try_cast_slice::<u8, f32>(payload).map_err(|_| Error::Misaligned)?;
    Ok(File { spec, params })
}

/// The header of a `version` file; version 1's gets its missing last field, `input_norm`
/// false, appended.
fn decode_header(header: &[u8], version: u16) -> Result<HeadSpec> {
    let mut buf = [0u8; MAX_HEADER + 1];
    let bytes = if version == VERSION_1 {
        let dst = buf.get_mut(..header.len()).ok_or(Error::Header)?;
        dst.copy_from_slice(header);
        buf.get(..header.len() + 1).ok_or(Error::Header)?
    } else {
        header
    };
    let (spec, rest) = postcard::take_from_bytes::<HeadSpec>(bytes).map_err(|_| Error::Header)?;
    if !rest.is_empty() {
        return Err(Error::Header);
    }
    Ok(spec)
}

fn checksum(preamble: &[u8], rest: &[u8]) -> u32 {
    let mut d = CRC.digest();
    d.update(preamble);
    d.update(rest);
    d.finalize()
}

/// Total file length for `spec`.
pub fn encoded_len(spec: &HeadSpec) -> Result<usize> {
    let (_, header_len, _) = encode_header(spec)?;
    Ok(payload_offset(header_len) + 4 * spec.param_count()?)
}

/// The header's bytes, their length and the file's version (1 without input standardization:
/// the same bytes without the trailing `input_norm`).
fn encode_header(spec: &HeadSpec) -> Result<([u8; MAX_HEADER], usize, u16)> {
    spec.validate()?;
    let mut buf = [0u8; MAX_HEADER];
    let len = postcard::to_slice(spec, &mut buf)
        .map_err(|_| Error::Header)?
        .len();
    if spec.input_norm {
        Ok((buf, len, VERSION))
    } else {
        Ok((buf, len.saturating_sub(1), VERSION_1))
    }
}

/// The bytes that precede the payload (preamble, header, padding), checksum included.
#[derive(Debug, Clone)]
pub struct Prelude {
    buf: [u8; PREAMBLE + MAX_HEADER + PAYLOAD_ALIGN],
    len: usize,
}

impl Prelude {
    /// The prelude bytes; the file is these followed by the payload's little-endian bytes.
    pub fn as_bytes(&self) -> &[u8] {
        self.buf.get(..self.len).unwrap_or(&[])
    }
}

/// Builds the prelude for `params`; write it, then [`payload_bytes`] of `params`, to stream a
/// file of any size without holding it in memory twice.
pub fn prelude(spec: &HeadSpec, params: &[f32]) -> Result<Prelude> {
    let count = spec.param_count()?;
    if params.len() != count {
        return Err(Error::Length {
            what: crate::error::What::Payload,
            expected: count,
            actual: params.len(),
        });
    }
    let (header, header_len, version) = encode_header(spec)?;
    let mut buf = [0u8; PREAMBLE + MAX_HEADER + PAYLOAD_ALIGN];
    let len = payload_offset(header_len);
    let fields: [(usize, &[u8]); 4] = [
        (0, &MAGIC),
        (8, &version.to_le_bytes()),
        (12, &(header_len as u32).to_le_bytes()),
        (16, &(count as u64).to_le_bytes()),
    ];
    for (at, src) in fields {
        if let Some(dst) = buf.get_mut(at..at + src.len()) {
            dst.copy_from_slice(src);
        }
    }
    if let (Some(dst), Some(src)) = (
        buf.get_mut(PREAMBLE..PREAMBLE + header_len),
        header.get(..header_len),
    ) {
        dst.copy_from_slice(src);
    }
    let mut d = CRC.digest();
    d.update(buf.get(..24).unwrap_or(&[]));
    d.update(buf.get(PREAMBLE..len).unwrap_or(&[]));
    d.update(payload_bytes(params));
    if let Some(dst) = buf.get_mut(24..28) {
        dst.copy_from_slice(&d.finalize().to_le_bytes());
    }
    Ok(Prelude { buf, len })
}

/// The little-endian bytes of a payload.
pub fn payload_bytes(params: &[f32]) -> &[u8] {
    bytemuck::cast_slice(params)
}

/// Writes the whole file into `out`, returning its length.
pub fn encode_into(spec: &HeadSpec, params: &[f32], out: &mut [u8]) -> Result<usize> {
    let pre = prelude(spec, params)?;
    let head = pre.as_bytes();
    let total = head.len() + 4 * params.len();
    let dst = out
        .get_mut(..total)
        .ok_or(Error::BufferTooSmall { needed: total })?;
    let (a, b) = dst.split_at_mut(head.len());
    a.copy_from_slice(head);
    b.copy_from_slice(payload_bytes(params));
    Ok(total)
}
