#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of the weights file, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

mod common;

use actionmap_core::error::What;
use actionmap_core::format::{self, MAGIC, PAYLOAD_ALIGN, PREAMBLE, VERSION, VERSION_1};
use actionmap_core::{Error, Head, HeadSpec, InputMode};
use common::*;

fn example_file() -> (HeadSpec, Vec<f32>, Vec<u8>) {
    let spec = tiny_spec7(InputMode::PerObservation);
    let params = tiny_params(spec.param_count().unwrap());
    let bytes = encoded(&spec, &params);
    (spec, params, bytes)
}

#[test]
fn format_round_trip_and_layout() {
    let (spec, params, bytes) = example_file();
    let placed = Placed::new(&bytes, 0);
    let file = format::parse(placed.bytes()).unwrap();
    assert_eq!(file.spec, spec);
    assert_eq!(file.params, &params[..]);
    // Preamble fields, little-endian.
    assert_eq!(&bytes[..8], &MAGIC);
    assert_eq!(&bytes[..8], b"AMAPHEAD");
    // A head without input standardization is written as version 1, as before version 2.
    assert_eq!(u16::from_le_bytes([bytes[8], bytes[9]]), VERSION_1);
    assert_eq!((VERSION_1, VERSION), (1, 2));
    assert_eq!(&bytes[10..12], &[0, 0]);
    let header_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let count = u64::from_le_bytes(bytes[16..24].try_into().unwrap());
    assert_eq!(count as usize, params.len());
    assert_eq!(&bytes[28..32], &[0, 0, 0, 0]);
    let offset = (PREAMBLE + header_len).div_ceil(PAYLOAD_ALIGN) * PAYLOAD_ALIGN;
    assert_eq!(bytes.len(), offset + 4 * params.len());
    assert!(bytes[PREAMBLE + header_len..offset].iter().all(|&b| b == 0));
    // The payload is the parameters' little-endian bytes.
    for (i, p) in params.iter().enumerate() {
        assert_eq!(&bytes[offset + 4 * i..offset + 4 * i + 4], &p.to_le_bytes());
    }
    // The stored CRC covers bytes 0..24 and 32..end.
    let stored = u32::from_le_bytes(bytes[24..28].try_into().unwrap());
    assert_eq!(stored, crc32(&[&bytes[..24], &bytes[PREAMBLE..]]));
    // prelude + payload_bytes is the same file.
    let pre = format::prelude(&spec, &params).unwrap();
    assert_eq!(pre.as_bytes().len(), offset);
    let mut streamed = pre.as_bytes().to_vec();
    streamed.extend_from_slice(format::payload_bytes(&params));
    assert_eq!(streamed, bytes);
    // Head::from_bytes gives the same forward pass as Head::new.
    let a = Head::from_bytes(placed.bytes()).unwrap();
    let b = Head::new(spec.clone(), &params).unwrap();
    let f = tiny_features(spec.feature_len());
    assert_eq!(run_forward(&a, &f), run_forward(&b, &f));
    // encode_into into a larger buffer writes only the file.
    let mut big = vec![0xAAu8; bytes.len() + 10];
    assert_eq!(
        format::encode_into(&spec, &params, &mut big),
        Ok(bytes.len())
    );
    assert_eq!(&big[..bytes.len()], &bytes[..]);
    assert!(big[bytes.len()..].iter().all(|&b| b == 0xAA));
    // Other specs round trip too.
    for spec in [
        HeadSpec::example().unwrap(),
        spec7(),
        tiny_spec(InputMode::PerSlot),
    ] {
        let params: Vec<f32> = (0..spec.param_count().unwrap())
            .map(|i| i as f32 * 0.5)
            .collect();
        let bytes = encoded(&spec, &params);
        let placed = Placed::new(&bytes, 0);
        let file = format::parse(placed.bytes()).unwrap();
        assert_eq!((file.spec, file.params), (spec, &params[..]));
    }
}

#[test]
fn format_version_2_carries_input_standardization() {
    let (plain, _, v1) = example_file();
    let spec = plain.into_builder().input_norm(true).build().unwrap();
    let params = tiny_params(spec.param_count().unwrap());
    let bytes = encoded(&spec, &params);
    assert_eq!(u16::from_le_bytes([bytes[8], bytes[9]]), VERSION);
    let placed = Placed::new(&bytes, 0);
    let file = format::parse(placed.bytes()).unwrap();
    assert!(file.spec.input_norm);
    assert_eq!((file.spec, file.params), (spec, &params[..]));
    // The version-2 header is the version-1 one plus the trailing `input_norm` byte.
    let len = |b: &[u8]| u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
    let (l1, l2) = (len(&v1), len(&bytes));
    assert_eq!(l2, l1 + 1);
    assert_eq!(
        &bytes[PREAMBLE..PREAMBLE + l1],
        &v1[PREAMBLE..PREAMBLE + l1]
    );
    assert_eq!(bytes[PREAMBLE + l1], 1);
}

#[test]
fn format_encode_errors() {
    let (spec, params, bytes) = example_file();
    let mut small = vec![0u8; bytes.len() - 1];
    assert_eq!(
        format::encode_into(&spec, &params, &mut small),
        Err(Error::BufferTooSmall {
            needed: bytes.len()
        })
    );
    assert_eq!(
        format::encode_into(&spec, &params[1..], &mut vec![0u8; bytes.len()]),
        Err(Error::Length {
            what: What::Payload,
            expected: params.len(),
            actual: params.len() - 1
        })
    );
    assert!(format::prelude(&spec, &params[1..]).is_err());
    let mut bad = spec.clone();
    bad.sigma_trans = -1.0;
    assert!(format::encoded_len(&bad).is_err());
    assert!(format::encode_into(&bad, &params, &mut vec![0u8; bytes.len()]).is_err());
}

#[test]
fn format_truncated_at_every_length() {
    let (_, _, bytes) = example_file();
    let placed = Placed::new(&bytes, 0);
    let full = placed.bytes();
    for len in 0..full.len() {
        match format::parse(&full[..len]) {
            Err(Error::Truncated { needed, available }) => {
                assert_eq!(available, len);
                assert_eq!(needed, if len < PREAMBLE { PREAMBLE } else { full.len() });
            }
            other => panic!("length {len}: {other:?}"),
        }
    }
    assert_eq!(
        format::parse(&full[..5]).unwrap_err().to_string(),
        "weights file truncated: need 32 bytes, have 5"
    );
}

#[test]
fn format_rejects_bad_magic_version_and_reserved() {
    let (_, _, bytes) = example_file();
    let mut b = bytes.clone();
    b[0] = b'X';
    let p = Placed::new(&b, 0);
    assert_eq!(format::parse(p.bytes()), Err(Error::BadMagic));
    assert_eq!(
        Error::BadMagic.to_string(),
        "not an ActionMap weights file (bad magic)"
    );
    let mut b = bytes.clone();
    b[8..10].copy_from_slice(&3u16.to_le_bytes());
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(
        format::parse(p.bytes()),
        Err(Error::UnsupportedVersion { found: 3 })
    );
    assert_eq!(
        format::parse(p.bytes()).unwrap_err().to_string(),
        "unsupported weights format version 3"
    );
    // A version-1 header labelled version 2 lacks its last field.
    let mut b = bytes.clone();
    b[8..10].copy_from_slice(&VERSION.to_le_bytes());
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(format::parse(p.bytes()), Err(Error::Header));
    // Reserved bytes must be zero (checked after the checksum).
    for at in [10usize, 11, 28, 31] {
        let mut b = bytes.clone();
        b[at] = 1;
        reseal(&mut b);
        let p = Placed::new(&b, 0);
        assert_eq!(format::parse(p.bytes()), Err(Error::Header), "byte {at}");
    }
    // 32 bytes of garbage.
    assert_eq!(format::parse(&[0u8; 32]), Err(Error::BadMagic));
}

#[test]
fn format_checksum_catches_any_single_byte_flip() {
    let (_, _, bytes) = example_file();
    for at in 0..bytes.len() {
        let mut b = bytes.clone();
        b[at] ^= 0x10;
        let p = Placed::new(&b, 0);
        let r = format::parse(p.bytes());
        match at {
            0..=7 => assert_eq!(r, Err(Error::BadMagic), "byte {at}"),
            8..=9 => assert!(
                matches!(r, Err(Error::UnsupportedVersion { .. })),
                "byte {at}: {r:?}"
            ),
            // Header length / parameter count: the sizes no longer add up (or the rounded
            // payload offset is unchanged and the checksum fails).
            12..=23 => assert!(r.is_err(), "byte {at}: {r:?}"),
            // The reserved word at 28..32 is outside the CRC and checked on its own.
            28..=31 => assert_eq!(r, Err(Error::Header), "byte {at}"),
            // Everything else is covered by the CRC: 10..12, the CRC itself, header, padding
            // and payload.
            _ => assert!(matches!(r, Err(Error::Checksum { .. })), "byte {at}: {r:?}"),
        }
    }
    let mut b = bytes.clone();
    let last = b.len() - 1;
    b[last] ^= 1;
    let p = Placed::new(&b, 0);
    match format::parse(p.bytes()) {
        Err(e @ Error::Checksum { stored, computed }) => {
            assert_ne!(stored, computed);
            assert_eq!(
                e.to_string(),
                format!(
                    "weights file checksum mismatch: stored {stored:#010x}, computed {computed:#010x}"
                )
            );
            assert!(e
                .to_string()
                .starts_with("weights file checksum mismatch: stored 0x"));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn format_rejects_bad_sizes() {
    let (spec, params, bytes) = example_file();
    // Trailing bytes.
    let mut b = bytes.clone();
    b.extend_from_slice(&[0, 0, 0, 0]);
    let p = Placed::new(&b, 0);
    assert_eq!(
        format::parse(p.bytes()),
        Err(Error::Shape {
            what: "trailing bytes after the payload"
        })
    );
    assert_eq!(
        format::parse(p.bytes()).unwrap_err().to_string(),
        "weights file shapes do not add up: trailing bytes after the payload"
    );
    // Header length too large.
    let mut b = bytes.clone();
    b[12..16].copy_from_slice(&4097u32.to_le_bytes());
    let p = Placed::new(&b, 0);
    assert_eq!(
        format::parse(p.bytes()),
        Err(Error::TooLarge {
            what: "header length",
            value: 4097,
            limit: 4096
        })
    );
    assert_eq!(
        format::parse(p.bytes()).unwrap_err().to_string(),
        "header length = 4097 exceeds the limit 4096"
    );
    b[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    let p = Placed::new(&b, 0);
    assert!(matches!(
        format::parse(p.bytes()),
        Err(Error::TooLarge {
            what: "header length",
            ..
        })
    ));
    // Absurd parameter counts.
    for count in [u64::MAX, 1 << 40, (1 << 30) + 1] {
        let mut b = bytes.clone();
        b[16..24].copy_from_slice(&count.to_le_bytes());
        let p = Placed::new(&b, 0);
        assert!(
            matches!(
                format::parse(p.bytes()),
                Err(Error::TooLarge {
                    what: "parameter count",
                    limit: 1_073_741_824,
                    ..
                })
            ),
            "{count}"
        );
    }
    // A parameter count within limits but beyond the file: truncated.
    let mut b = bytes.clone();
    b[16..24].copy_from_slice(&(1u64 << 30).to_le_bytes());
    let p = Placed::new(&b, 0);
    assert!(matches!(
        format::parse(p.bytes()),
        Err(Error::Truncated { .. })
    ));
    // Shapes that do not add up: one parameter more than the layers hold, sealed.
    let mut b = bytes.clone();
    b[16..24].copy_from_slice(&(params.len() as u64 + 1).to_le_bytes());
    b.extend_from_slice(&1.0f32.to_le_bytes());
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(
        format::parse(p.bytes()),
        Err(Error::Shape {
            what: "parameter count vs layer shapes"
        })
    );
    // One fewer.
    let mut b = bytes.clone();
    b[16..24].copy_from_slice(&(params.len() as u64 - 1).to_le_bytes());
    b.truncate(b.len() - 4);
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(
        format::parse(p.bytes()),
        Err(Error::Shape {
            what: "parameter count vs layer shapes"
        })
    );
    let _ = spec;
}

#[test]
fn format_rejects_headers_that_do_not_decode() {
    let (spec, _, bytes) = example_file();
    let header_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    // Garbage header bytes, sealed with a valid checksum.
    let mut b = bytes.clone();
    for x in &mut b[PREAMBLE..PREAMBLE + header_len] {
        *x = 0xFF;
    }
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(format::parse(p.bytes()), Err(Error::Header));
    assert_eq!(
        Error::Header.to_string(),
        "weights file header does not decode"
    );
    // A header cut short (length field one less): postcard runs out.
    let mut b = bytes.clone();
    b[12..16].copy_from_slice(&(header_len as u32 - 1).to_le_bytes());
    // Keep the payload offset: it only changes if the header crosses a 64-byte boundary.
    let same_offset =
        (PREAMBLE + header_len - 1).div_ceil(64) == (PREAMBLE + header_len).div_ceil(64);
    if same_offset {
        reseal(&mut b);
        let p = Placed::new(&b, 0);
        assert_eq!(format::parse(p.bytes()), Err(Error::Header));
    }
    // A header with one extra byte after the encoded spec (inside the padding).
    let mut b = bytes.clone();
    b[12..16].copy_from_slice(&(header_len as u32 + 1).to_le_bytes());
    let same_offset =
        (PREAMBLE + header_len + 1).div_ceil(64) == (PREAMBLE + header_len).div_ceil(64);
    assert!(same_offset, "the example header leaves padding");
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(format::parse(p.bytes()), Err(Error::Header));
    // A header that decodes to an invalid spec: patch sigma_trans (a distinctive f32) to -1.
    let mut s = spec.clone();
    s.sigma_trans = 0.123_456_7;
    let params = tiny_params(s.param_count().unwrap());
    let mut b = encoded(&s, &params);
    let needle = 0.123_456_7f32.to_le_bytes();
    let at = (PREAMBLE..PREAMBLE + header_len)
        .find(|&i| b[i..i + 4] == needle)
        .expect("sigma_trans in the header");
    b[at..at + 4].copy_from_slice(&(-1.0f32).to_le_bytes());
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(
        format::parse(p.bytes()),
        Err(Error::InvalidParameter {
            name: "sigma_trans",
            value: -1.0
        })
    );
}

#[test]
fn format_misaligned_payload() {
    let (_, _, bytes) = example_file();
    for mis in 1..4 {
        let p = Placed::new(&bytes, mis);
        assert_eq!(
            format::parse(p.bytes()),
            Err(Error::Misaligned),
            "offset {mis}"
        );
        assert!(matches!(
            Head::from_bytes(p.bytes()),
            Err(Error::Misaligned)
        ));
    }
    assert!(Error::Misaligned
        .to_string()
        .starts_with("weights payload is not 4-byte aligned"));
}
