//! A file's bytes in memory at 4-byte alignment, so the core can borrow its `f32` payload in
//! place ([`actionmap_core::format::parse`]). A plain `Vec<u8>` has alignment 1; this buffer is
//! backed by `u32` words. (A firmware image embeds its file with the core's no-alloc
//! [`actionmap_core::Aligned`] instead.)
//!
//! ```
//! use actionmap_host::AlignedBytes;
//! let buf = AlignedBytes::copy_from(&[1, 2, 3, 4, 5]);
//! assert_eq!(&buf[..], &[1, 2, 3, 4, 5]);
//! assert_eq!(buf.as_ptr() as usize % 4, 0);
//! ```

use std::io::Read;
use std::ops::Deref;
use std::path::Path;

/// Owned bytes whose first byte sits at a 4-byte boundary.
#[derive(Clone, PartialEq, Eq)]
pub struct AlignedBytes {
    words: Vec<u32>,
    len: usize,
}

impl std::fmt::Debug for AlignedBytes {
    // A weights file is megabytes: show its size, not its bytes.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "AlignedBytes({} bytes)", self.len)
    }
}

impl AlignedBytes {
    /// `len` zero bytes.
    pub fn zeroed(len: usize) -> AlignedBytes {
        AlignedBytes {
            words: vec![0; len.div_ceil(4)],
            len,
        }
    }

    /// A copy of `bytes`.
    pub fn copy_from(bytes: &[u8]) -> AlignedBytes {
        let mut out = AlignedBytes::zeroed(bytes.len());
        out.as_mut_bytes().copy_from_slice(bytes);
        out
    }

    /// The whole file at `path`, read straight into aligned memory.
    pub fn read(path: &Path) -> std::io::Result<AlignedBytes> {
        let mut file = std::fs::File::open(path)?;
        let len = usize::try_from(file.metadata()?.len())
            .map_err(|_| std::io::Error::other("file larger than the address space"))?;
        let mut out = AlignedBytes::zeroed(len);
        file.read_exact(out.as_mut_bytes())?;
        // A file that grew since `metadata` would be read short: say so rather than parse half.
        if file.read(&mut [0u8; 1])? != 0 {
            return Err(std::io::Error::other("file changed while being read"));
        }
        Ok(out)
    }

    /// The bytes.
    pub fn as_bytes(&self) -> &[u8] {
        let all: &[u8] = bytemuck::cast_slice(&self.words);
        all.get(..self.len).unwrap_or(all)
    }

    /// The bytes, writable.
    pub fn as_mut_bytes(&mut self) -> &mut [u8] {
        let len = self.len;
        let all: &mut [u8] = bytemuck::cast_slice_mut(&mut self.words);
        &mut all[..len]
    }
}

impl Deref for AlignedBytes {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        self.as_bytes()
    }
}
