//! Bodies of the ActionMap fuzz targets: the core's parsers and decoders, and the loaders that
//! read untrusted bytes (features files, the server's observations, training checkpoints).
//!
//! The libFuzzer binaries in `fuzz/fuzz_targets/` are one-line wrappers around the functions
//! here, so the seed writer (`write_seeds`) and the replayer (`replay`) run exactly the same
//! checks with a plain `cargo run`, without libFuzzer or a nightly toolchain.
//!
//! Every function panics (which libFuzzer reports as a crash) when the library panics, returns
//! NaN or an out-of-grid point, rejects an input it must accept, or accepts one it must reject.

use actionmap_core::coherence::{choose, product_of_experts, MAX_SLOTS};
use actionmap_core::error::{Error, What};
use actionmap_core::format::{self, File, MAGIC, PREAMBLE, VERSION, VERSION_1};
use actionmap_core::layout::MAX_DIM;
use actionmap_core::math::Exp;
use actionmap_core::spec::{Action, HeadKind};
use actionmap_core::topk::{argmax, MAX_CHUNKS, MAX_TOPK};
use actionmap_core::{
    ActionLayout, Axis, Carry, ChainParams, ChunkLogits, Decoder, Grid3, Head, HeadSpec, LogitsMut,
    ModeParams, SlotLogits, TopK, ABLATION,
};
use actionmap_host::AlignedBytes;

pub mod checkpoint;
pub mod features_file;
pub mod observation;

pub use checkpoint::checkpoint;
pub use features_file::features_file;
pub use observation::observation;

/// The fuzz targets, by name.
pub const TARGETS: [&str; 6] = [
    "parse_weights",
    "decode_logits",
    "decoder_text",
    "features_file",
    "observation",
    "checkpoint",
];

/// Runs target `name` on `data`; `false` if there is no such target.
pub fn run(name: &str, data: &[u8]) -> bool {
    match name {
        "parse_weights" => parse_weights(data),
        "decode_logits" => decode_logits(data),
        "decoder_text" => decoder_text(data),
        "features_file" => features_file(data),
        "observation" => observation(data),
        "checkpoint" => checkpoint(data),
        _ => return false,
    }
    true
}

/// The default top-k scratch, as a controller would size it.
type BigTopK = TopK<MAX_TOPK, MAX_CHUNKS>;
/// A tiny top-k scratch: four chunk slots force chunks longer than 64 on small grids.
type SmallTopK = TopK<16, 4>;

// ---------------------------------------------------------------------------------------------
// parse_weights
// ---------------------------------------------------------------------------------------------

/// `parse_weights`: arbitrary bytes to [`format::parse`]; whatever parses must build a [`Head`],
/// run a forward pass on zero features and decode every slot without panicking or NaN.
///
/// An input that starts with `AMAP` is a weights file: it is parsed as given, then from an
/// aligned copy, then again with its checksum replaced by the computed one, so that mutations
/// reach the header and shape checks behind the CRC. Any other input is
/// `[header_len: u16 LE][postcard header][payload]` and is framed into a file with a correct
/// preamble, sizes and checksum, once as each format version (a version-1 header is a
/// version-2 one without its last field), so the fuzzer works on the header and payload directly.
pub fn parse_weights(data: &[u8]) {
    // As given: the fuzzer's buffer may or may not be 4-byte aligned.
    let _ = format::parse(data);
    if data.starts_with(&MAGIC[..4]) {
        return parse_resealed(AlignedBytes::copy_from(data));
    }
    let n = data.len().min(2);
    let mut len = [0u8; 2];
    len[..n].copy_from_slice(&data[..n]);
    let rest = &data[n..];
    let header_len = usize::from(u16::from_le_bytes(len)).min(rest.len());
    let (header, payload) = rest.split_at(header_len);
    for version in [VERSION, VERSION_1] {
        parse_resealed(frame(header, &payload[..payload.len() / 4 * 4], version));
    }
}

/// Parses `buf`, and again with its checksum replaced by the computed one; what parses is
/// exercised.
fn parse_resealed(mut buf: AlignedBytes) {
    match format::parse(buf.as_bytes()) {
        Ok(file) => return exercise(buf.as_bytes(), &file),
        Err(Error::Checksum { computed, .. }) => {
            buf.as_mut_bytes()[24..28].copy_from_slice(&computed.to_le_bytes());
        }
        Err(_) => return,
    }
    match format::parse(buf.as_bytes()) {
        Ok(file) => exercise(buf.as_bytes(), &file),
        Err(e @ Error::Checksum { .. }) => panic!("checksum still wrong once fixed: {e}"),
        Err(_) => {}
    }
}

/// A `version` weights file around `header` and `payload` with the checksum field left at 0.
fn frame(header: &[u8], payload: &[u8], version: u16) -> AlignedBytes {
    let offset = (PREAMBLE + header.len()).div_ceil(format::PAYLOAD_ALIGN) * format::PAYLOAD_ALIGN;
    let mut buf = AlignedBytes::zeroed(offset + payload.len());
    let b = buf.as_mut_bytes();
    b[..8].copy_from_slice(&MAGIC);
    b[8..10].copy_from_slice(&version.to_le_bytes());
    b[12..16].copy_from_slice(&(header.len() as u32).to_le_bytes());
    b[16..24].copy_from_slice(&((payload.len() / 4) as u64).to_le_bytes());
    b[PREAMBLE..PREAMBLE + header.len()].copy_from_slice(header);
    b[offset..].copy_from_slice(payload);
    buf
}

/// Everything a caller does with a file that parsed.
fn exercise(bytes: &[u8], file: &File<'_>) {
    // The same bytes one byte off alignment are never borrowed as f32.
    let mut shifted = AlignedBytes::zeroed(bytes.len() + 1);
    shifted.as_mut_bytes()[1..].copy_from_slice(bytes);
    match format::parse(&shifted.as_bytes()[1..]) {
        Err(Error::Misaligned) => {}
        other => panic!("a misaligned payload gave {other:?}"),
    }

    let head = Head::from_bytes(bytes)
        .unwrap_or_else(|e| panic!("parse accepted the file but Head::from_bytes rejects it: {e}"));
    let spec = head.spec();
    assert_eq!(spec, &file.spec);

    // parse(encode(parse(x))) == parse(x).
    let len = format::encoded_len(spec).unwrap_or_else(|e| panic!("encoded_len: {e}"));
    let mut out = AlignedBytes::zeroed(len);
    let written = format::encode_into(spec, file.params, out.as_mut_bytes())
        .unwrap_or_else(|e| panic!("encode_into of a parsed file: {e}"));
    assert_eq!(written, len);
    let again = format::parse(out.as_bytes()).unwrap_or_else(|e| panic!("re-encoded file: {e}"));
    assert_eq!(again.spec, file.spec);
    assert!(
        again
            .params
            .iter()
            .zip(file.params)
            .all(|(a, b)| a.to_bits() == b.to_bits())
            && again.params.len() == file.params.len(),
        "re-encoded parameters differ"
    );

    let tensors = spec.tensors().unwrap_or_else(|e| panic!("tensors: {e}"));
    for t in &tensors {
        assert!(!t.to_string().is_empty());
        assert!(
            t.offset + t.len() <= file.params.len(),
            "tensor {t} past the payload"
        );
    }

    match spec.kind {
        HeadKind::Regression => regress_and_decode(&head),
        _ => forward_and_decode(&head),
    }
}

/// A regression head's forward pass on zero features, every slot decoded; it has no heatmaps.
fn regress_and_decode(head: &Head<'_>) {
    let s = head.spec();
    let dim = s.layout.dim();
    let features = vec![0.0f32; s.feature_len()];
    let mut scratch = vec![0.0f32; s.scratch_len()];
    let mut out = vec![0.0f32; s.chunk() * dim];
    head.forward_regression(&features, &mut scratch, &mut out)
        .unwrap_or_else(|e| panic!("regression forward pass on zero features: {e}"));
    let no_heatmaps = head.forward_slot(
        0,
        &features,
        &mut scratch,
        LogitsMut {
            trans: &mut [],
            rot: &mut [],
            grip: &mut [],
        },
    );
    assert!(no_heatmaps.is_err(), "a regression head ran a heatmap slot");
    for row in out.chunks_exact(dim) {
        match s.decode_regression(row) {
            // An output that overflows in robot units is refused, so what decodes is finite.
            Ok(a) => {
                check_decoded(s, "decode_regression", &a, true);
                assert!(
                    all_finite(a.as_slice()),
                    "decode_regression gave {a:?} for {row:?}"
                );
            }
            Err(Error::NonFinite {
                what: What::Output,
                index,
            }) => {
                assert!(!row[index].is_finite(), "decode_regression: finite {row:?}");
            }
            // A finite output beyond f32 in robot units, never the gripper (it is not scaled).
            Err(Error::NonFinite {
                what: What::Action,
                index,
            }) => assert!(
                Some(index) != s.layout.grip()
                    && row[index].is_finite()
                    && !s.norm[index].denormalize(row[index]).is_finite(),
                "decode_regression: dimension {index} of {row:?} does not overflow"
            ),
            Err(e) => panic!("decode_regression of a forward pass: {e}"),
        }
    }
}

/// A forward pass on zero features, then every slot decoded with the spec's decoder (and slot 0
/// with every decoder of the ablation too).
fn forward_and_decode(head: &Head<'_>) {
    let s = head.spec();
    let (nt, nr, ng) = (s.trans_bins(), s.rot_bins(), s.grip_bins());
    let features = vec![0.0f32; s.feature_len()];
    let mut scratch = vec![0.0f32; s.scratch_len()];
    let mut trans = vec![0.0f32; s.chunk() * nt];
    let mut rot = vec![0.0f32; s.chunk() * nr];
    let mut grip = vec![0.0f32; s.chunk() * ng];
    head.forward(
        &features,
        &mut scratch,
        LogitsMut {
            trans: &mut trans,
            rot: &mut rot,
            grip: &mut grip,
        },
    )
    .unwrap_or_else(|e| panic!("forward pass on zero features: {e}"));
    let mut none = vec![0.0f32; s.chunk() * s.layout.dim()];
    assert!(
        head.forward_regression(&features, &mut scratch, &mut none)
            .is_err(),
        "a heatmap head ran a regression pass"
    );

    let mut slot0 = (vec![0.0f32; nt], vec![0.0f32; nr], vec![0.0f32; ng]);
    let past_end = head.forward_slot(
        s.chunk(),
        &features,
        &mut scratch,
        LogitsMut {
            trans: &mut slot0.0,
            rot: &mut slot0.1,
            grip: &mut slot0.2,
        },
    );
    assert!(past_end.is_err(), "forward_slot past the chunk succeeded");
    head.forward_slot(
        0,
        &features,
        &mut scratch,
        LogitsMut {
            trans: &mut slot0.0,
            rot: &mut slot0.1,
            grip: &mut slot0.2,
        },
    )
    .unwrap_or_else(|e| panic!("forward_slot 0: {e}"));
    assert!(
        bitwise_eq(&slot0.0, &trans[..nt])
            && bitwise_eq(&slot0.1, &rot[..nr])
            && bitwise_eq(&slot0.2, &grip[..ng]),
        "forward_slot(0) differs from slot 0 of forward"
    );

    let mut topk = Box::new(BigTopK::new());
    // The whole chunk at once (a chain decoder chooses over it), as the server decodes it.
    let chunk = ChunkLogits::new(s, &trans, &rot, &grip)
        .unwrap_or_else(|e| panic!("a forward pass's outputs as a chunk: {e}"));
    let mut actions = vec![Action::default(); s.chunk()];
    match s.decode_chunk(&s.decoder, &chunk, None, &mut topk, &mut actions) {
        Ok(all) => {
            for a in all {
                check_decoded(s, &format!("decode_chunk({})", s.decoder), a, true);
            }
        }
        Err(e @ Error::TopKTooLarge { .. }) => assert!(
            needs_more_than::<MAX_TOPK>(&s.decoder, nt)
                || needs_more_than::<MAX_TOPK>(&s.decoder, nr),
            "decode_chunk({}): {e}",
            s.decoder
        ),
        Err(e @ Error::TooLarge { .. }) => assert!(
            matches!(s.decoder, Decoder::Chain(_)) && s.chunk() > MAX_SLOTS,
            "decode_chunk({}): {e}",
            s.decoder
        ),
        // NaN or infinite parameters in the file give non-finite logits.
        Err(e @ Error::NonFinite { .. }) => assert!(
            !all_finite(&trans) || !all_finite(&rot) || !all_finite(&grip),
            "decode_chunk({}) of finite logits: {e}",
            s.decoder
        ),
        Err(e) => panic!("decode_chunk({}) of a forward pass: {e}", s.decoder),
    }
    for t in 0..s.chunk() {
        let (zt, zr, zg) = (
            &trans[t * nt..(t + 1) * nt],
            &rot[t * nr..(t + 1) * nr],
            &grip[t * ng..(t + 1) * ng],
        );
        let all = [s.decoder].into_iter().chain(ABLATION);
        for d in all.take(if t == 0 { 1 + ABLATION.len() } else { 1 }) {
            check_action(s, &d, zt, zr, zg, &mut topk);
            if t == 0 {
                check_decode(&s.trans_grid, &d, zt, &mut topk);
                if let Some(g) = &s.rot_grid {
                    check_decode(g, &d, zr, &mut topk);
                }
            }
        }
    }
}

/// No NaN or infinity in `z`.
fn all_finite(z: &[f32]) -> bool {
    z.iter().all(|x| x.is_finite())
}

/// The same floats bit for bit, except that any NaN equals any NaN: which operand's payload a
/// NaN result carries depends on the instruction order the compiler picked (a weights file may
/// hold NaN parameters).
fn bitwise_eq(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()))
}

fn check_action(
    s: &HeadSpec,
    d: &Decoder,
    trans: &[f32],
    rot: &[f32],
    grip: &[f32],
    topk: &mut BigTopK,
) {
    match s.decode_action(d, SlotLogits { trans, rot, grip }, topk) {
        Ok(a) => check_decoded(s, &format!("decode_action({d})"), &a, true),
        Err(Error::NonFinite { .. }) => {
            assert!(
                !(all_finite(trans) && all_finite(rot) && all_finite(grip)),
                "decode_action({d}) reported a non-finite logit among finite ones"
            );
        }
        Err(e @ Error::TopKTooLarge { .. }) => assert!(
            needs_more_than::<MAX_TOPK>(d, trans.len())
                || needs_more_than::<MAX_TOPK>(d, rot.len()),
            "decode_action({d}): {e}"
        ),
        Err(e) => panic!("decode_action({d}) on well-formed logits: {e}"),
    }
}

/// A decoded action: never NaN, and finite unless its true value is beyond f32 (grid bounds,
/// norm ranges or regressed values near f32::MAX; `bounded` says the normalized values are
/// moderate); a gripper readout with a probability and one of the two command values.
fn check_decoded(s: &HeadSpec, what: &str, a: &Action, bounded: bool) {
    let v = a.as_slice();
    assert_eq!(v.len(), s.layout.dim());
    assert!(
        v.iter().all(|x| !x.is_nan()) && (all_finite(v) || !(bounded && sane(s))),
        "{what} gave a non-finite action {v:?}"
    );
    assert_eq!(a.gripper.is_some(), s.layout.grip().is_some());
    if let Some(g) = a.gripper {
        assert!(
            (0.0..=1.0).contains(&g.p_close),
            "{what}: p_close {}",
            g.p_close
        );
        let want = if g.closed {
            s.gripper.close
        } else {
            s.gripper.open
        };
        assert_eq!(g.value.to_bits(), want.to_bits(), "{what}: gripper value");
    }
}

/// Grid bounds and normalization ranges small enough that no decoded action can overflow.
fn sane(s: &HeadSpec) -> bool {
    let grid_ok = |g: &Grid3| {
        g.axes()
            .iter()
            .all(|a| a.lo().abs().max(a.hi().abs()) <= 1e6)
    };
    grid_ok(&s.trans_grid)
        && s.rot_grid.as_ref().is_none_or(grid_ok)
        && s.norm.iter().all(|n| n.q01.abs().max(n.q99.abs()) <= 1e30)
}

/// Whether decoder `d` asks a `TopK<K, _>` for more than `K` entries of `n` logits.
fn needs_more_than<const K: usize>(d: &Decoder, n: usize) -> bool {
    d.top_k().min(n) > K
}

// ---------------------------------------------------------------------------------------------
// decode_logits
// ---------------------------------------------------------------------------------------------

/// Length of the header of a `decode_logits` input; f32 LE logits follow.
pub const LOGITS_HEADER: usize = 19;

/// A `decode_logits` input.
///
/// | bytes | content |
/// |---|---|
/// | 0 | decoder: bits 0-1 `topk`/`softargmax`/`mean`/`argmax`, bit 2 fast `exp`, bit 3 tiny scratch, bits 4-5 the family: 0 those four, 1 `mode`, 2 `chain`, 3 `chain:...:carry` |
/// | 1..3 | k, u16 LE |
/// | 3..7 | temperature, f32 LE |
/// | 7..10 | bins per axis, `(b & 15) + 1`; bit 7 makes the axis periodic; bits 4-6 of byte 7 pick the chain's S ([`SMOOTHS`]), bits 4-6 of bytes 8 and 9 (low, high) the decoder of the ablation checked beside the input's ([`LogitsInput::ablation`]) |
/// | 10 | bounds: below 0x80 `[-(1 + pad), 1 + pad]` with `pad = (b & 15) / 10`, else raw; bits 4-6 pick the mode radius ([`RADII`]) |
/// | 11..19 | raw `lo`, `hi`, f32 LE |
/// | 19.. | logits, f32 LE (zero-padded or cut to the grid's size) |
#[derive(Debug, Clone, PartialEq)]
pub struct LogitsInput {
    /// 0 top-k, 1 soft-argmax, 2 mean, 3 argmax (family 0).
    pub kind: u8,
    /// 0 the decoders above, 1 mode-seeking, 2 chain, 3 chain with a carry.
    pub family: u8,
    /// Index into [`RADII`].
    pub radius: u8,
    /// Index into [`SMOOTHS`].
    pub smooth: u8,
    /// Which decoder of [`ABLATION`] (index mod its length) also decodes the logits.
    pub ablation: u8,
    /// micromath's `exp`.
    pub fast: bool,
    /// Decode with a `TopK<16, 4>` instead of the default scratch.
    pub small_scratch: bool,
    /// k of top-k and mean.
    pub k: u16,
    /// Temperature of the soft decoders.
    pub temperature: f32,
    /// Bins per axis, 1..=16.
    pub bins: [u8; 3],
    /// Periodic axes.
    pub periodic: [bool; 3],
    /// Padding of the symmetric range in tenths (0..=15), used when `bounds` is `None`.
    pub pad_tenths: u8,
    /// Raw axis bounds `(lo, hi)`.
    pub bounds: Option<(f32, f32)>,
    /// The logits.
    pub logits: Vec<f32>,
}

/// Mode radii a `decode_logits` input picks from: ordinary ones and extremes (a radius whose
/// square underflows, one beyond any grid).
pub const RADII: [f32; 8] = [0.05, 0.1, 0.2, 0.3, 0.5, 1.0, 1e-30, 1e30];
/// Chain smoothness values an input picks from, with the same extremes.
pub const SMOOTHS: [f32; 8] = [0.05, 0.1, 0.2, 0.5, 1.0, 3.0, 1e-30, 1e30];

fn f32_at(b: &[u8], at: usize) -> f32 {
    let mut w = [0u8; 4];
    if let Some(s) = b.get(at..at + 4) {
        w.copy_from_slice(s);
    }
    f32::from_le_bytes(w)
}

impl LogitsInput {
    /// Reads an input; missing header bytes count as zero.
    pub fn from_bytes(data: &[u8]) -> Self {
        let mut h = [0u8; LOGITS_HEADER];
        let n = data.len().min(LOGITS_HEADER);
        h[..n].copy_from_slice(&data[..n]);
        let logits = data[n..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        LogitsInput {
            kind: h[0] & 3,
            family: (h[0] >> 4) & 3,
            radius: (h[10] >> 4) & 7,
            smooth: (h[7] >> 4) & 7,
            ablation: ((h[8] >> 4) & 7) | ((h[9] >> 4) & 7) << 3,
            fast: h[0] & 4 != 0,
            small_scratch: h[0] & 8 != 0,
            k: u16::from_le_bytes([h[1], h[2]]),
            temperature: f32_at(&h, 3),
            bins: [7, 8, 9].map(|i| (h[i] & 15) + 1),
            periodic: [7, 8, 9].map(|i| h[i] & 0x80 != 0),
            pad_tenths: h[10] & 15,
            bounds: (h[10] >= 0x80).then(|| (f32_at(&h, 11), f32_at(&h, 15))),
            logits,
        }
    }

    /// The bytes [`LogitsInput::from_bytes`] reads back as `self`.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = vec![
            (self.kind & 3)
                | u8::from(self.fast) << 2
                | u8::from(self.small_scratch) << 3
                | (self.family & 3) << 4,
        ];
        b.extend_from_slice(&self.k.to_le_bytes());
        b.extend_from_slice(&self.temperature.to_le_bytes());
        let high = [self.smooth, self.ablation, self.ablation >> 3];
        for ((&n, &p), &x) in self.bins.iter().zip(&self.periodic).zip(&high) {
            b.push((n.clamp(1, 16) - 1) | u8::from(p) << 7 | (x & 7) << 4);
        }
        let (lo, hi) = self.bounds.unwrap_or((0.0, 0.0));
        let radius = (self.radius & 7) << 4;
        b.push(if self.bounds.is_some() {
            0x80 | radius
        } else {
            (self.pad_tenths & 15) | radius
        });
        b.extend_from_slice(&lo.to_le_bytes());
        b.extend_from_slice(&hi.to_le_bytes());
        for z in &self.logits {
            b.extend_from_slice(&z.to_le_bytes());
        }
        b
    }

    /// The decoder of the paper's ablation the input picks.
    pub fn ablation(&self) -> Decoder {
        ABLATION[usize::from(self.ablation) % ABLATION.len()]
    }

    /// The decoder the input names (not validated).
    pub fn decoder(&self) -> Decoder {
        let exp = if self.fast { Exp::Fast } else { Exp::Exact };
        let modes = ModeParams {
            k: self.k,
            radius: RADII[usize::from(self.radius & 7)],
            temperature: self.temperature,
            exp,
        };
        let chain = |carry| {
            Decoder::Chain(ChainParams {
                modes,
                smooth: SMOOTHS[usize::from(self.smooth & 7)],
                carry,
            })
        };
        match self.family & 3 {
            1 => return Decoder::Mode(modes),
            2 => return chain(Carry::Off),
            3 => return chain(Carry::Mode),
            _ => {}
        }
        match self.kind & 3 {
            0 => Decoder::TopK {
                k: self.k,
                temperature: self.temperature,
                exp,
            },
            1 => Decoder::SoftArgmax {
                temperature: self.temperature,
                exp,
            },
            2 => Decoder::Mean { k: self.k },
            _ => Decoder::Argmax,
        }
    }

    /// The grid the input names, or the typed error building it gives.
    pub fn grid(&self) -> actionmap_core::Result<Grid3> {
        let (lo, hi) = match self.bounds {
            Some(b) => b,
            None => {
                let pad = f32::from(self.pad_tenths) / 10.0;
                (-1.0 - pad, 1.0 + pad)
            }
        };
        let axis = |a: usize| {
            Axis::new(lo, hi, usize::from(self.bins[a])).map(|x| x.periodic(self.periodic[a]))
        };
        Ok(Grid3::new([axis(0)?, axis(1)?, axis(2)?]))
    }
}

/// `decode_logits`: every decoder, [`Decoder::confidence`], [`TopK::select`] and [`argmax`] on
/// arbitrary logits over a small grid must return a finite in-grid result or a typed error that
/// the input explains; selections are checked against a stable sort.
pub fn decode_logits(data: &[u8]) {
    let input = LogitsInput::from_bytes(data);
    let grid = match input.grid() {
        Ok(g) => g,
        Err(Error::InvalidAxis { .. }) => return,
        Err(e) => panic!("grid: unexpected error {e}"),
    };
    let d = input.decoder();
    let bins = grid.bins();
    let mut z = input.logits.clone();
    z.resize(bins, 0.0);
    let k = usize::from(input.k);
    let finite = all_finite(&z);
    // The reference order; only consulted when the library accepted the logits (all finite).
    let order = if finite { naive_order(&z) } else { Vec::new() };
    if input.small_scratch {
        let mut topk = SmallTopK::new();
        if input.logits.len() != bins {
            check_wrong_length(&grid, &d, &input.logits, &mut topk);
        }
        check_decode(&grid, &d, &z, &mut topk);
        check_select(&z, &order, k, &mut topk);
        check_chain(&grid, &d, &z, &mut topk);
    } else {
        let mut topk = Box::new(BigTopK::new());
        if input.logits.len() != bins {
            check_wrong_length(&grid, &d, &input.logits, &mut topk);
        }
        check_decode(&grid, &d, &z, &mut topk);
        check_select(&z, &order, k, &mut topk);
        // One decoder of the ablation on the same logits, the one the input picks: all eleven
        // on every input made a 16^3 grid cost 24 decodes and confidences.
        check_decode(&grid, &input.ablation(), &z, &mut topk);
        check_chain(&grid, &d, &z, &mut topk);
    }
    match argmax(&z) {
        Ok(i) => {
            assert!(finite, "argmax accepted a non-finite logit");
            assert_eq!(i, order[0] as usize, "argmax");
        }
        Err(Error::NonFinite { index, .. }) => {
            assert!(!finite, "argmax rejected finite logits");
            assert!(!z[index].is_finite(), "NonFinite names a finite logit");
        }
        Err(e) => panic!("argmax: {e}"),
    }
}

/// A mode-seeking or chain decoder's modes, and a chain over three slots made of the logits,
/// their reverse and their product with the reverse (anchored at the grid's first bin for a
/// carrying chain): never a panic, every choice one of its slot's modes, every point in the
/// grid; invalid parameters and bad logits give the errors [`check_decode`] expects.
fn check_chain<const K: usize, const M: usize>(
    grid: &Grid3,
    d: &Decoder,
    z: &[f32],
    topk: &mut TopK<K, M>,
) {
    let Some(params) = d.mode_params() else {
        return;
    };
    if !must_accept::<K>(grid, d, z) {
        if let Ok(m) = params.modes(grid, z, topk) {
            panic!("{d}: modes of logits it must reject: {m:?}");
        }
        return;
    }
    let rev: Vec<f32> = z.iter().rev().copied().collect();
    let mut prod = z.to_vec();
    product_of_experts(&rev, &mut prod, d.exp())
        .unwrap_or_else(|e| panic!("product of two finite heatmaps: {e}"));
    let mut slots = Vec::new();
    for (what, logits) in [
        ("logits", z),
        ("reversed", &rev[..]),
        ("product", &prod[..]),
    ] {
        let m = params
            .modes(grid, logits, topk)
            .unwrap_or_else(|e| panic!("{d}: modes of the {what}: {e}"));
        assert!(!m.as_slice().is_empty(), "{d}: no mode in the {what}");
        for mode in m.as_slice() {
            check_point(grid, d, mode.point);
            assert!(
                mode.log_share <= 1e-6 && !mode.log_share.is_nan(),
                "{d}: {mode:?}"
            );
        }
        slots.push(m);
    }
    let smooth = match d {
        Decoder::Chain(c) => c.smooth,
        _ => 1.0,
    };
    let anchor = matches!(d, Decoder::Chain(c) if c.carry != Carry::Off)
        .then(|| grid.center(0))
        .flatten();
    let mut picked = [0u8; 3];
    choose(grid, &slots, smooth, anchor, &mut picked)
        .unwrap_or_else(|e| panic!("{d}: chain over three slots: {e}"));
    for (m, &i) in slots.iter().zip(&picked) {
        assert!(
            usize::from(i) < m.as_slice().len(),
            "{d}: chose mode {i} of {m:?}"
        );
    }
}

fn check_wrong_length<const K: usize, const M: usize>(
    grid: &Grid3,
    d: &Decoder,
    z: &[f32],
    topk: &mut TopK<K, M>,
) {
    let err = |r: Result<(), Error>| match r {
        Err(Error::Length { .. }) => {}
        Err(Error::InvalidParameter { .. }) if d.validate().is_err() => {}
        other => panic!(
            "{d} on {} logits for {} bins: {other:?}",
            z.len(),
            grid.bins()
        ),
    };
    err(d.decode(grid, z, topk).map(|_| ()));
    err(d.confidence(grid, z, topk).map(|_| ()));
}

/// Whether `d` must accept `z` over `grid` with a `TopK<K, _>`.
fn must_accept<const K: usize>(grid: &Grid3, d: &Decoder, z: &[f32]) -> bool {
    d.validate().is_ok()
        && z.len() == grid.bins()
        && all_finite(z)
        && !needs_more_than::<K>(d, z.len())
}

/// `d.decode` and `d.confidence` accept exactly the inputs they must, with finite in-grid output.
fn check_decode<const K: usize, const M: usize>(
    grid: &Grid3,
    d: &Decoder,
    z: &[f32],
    topk: &mut TopK<K, M>,
) {
    let accept = must_accept::<K>(grid, d, z);
    match d.decode(grid, z, topk) {
        Ok(p) => {
            assert!(accept, "{d} accepted logits it must reject");
            check_point(grid, d, p);
        }
        Err(e) => {
            assert!(
                !accept,
                "{d} rejected valid logits over {:?}: {e}",
                grid.shape()
            );
            check_rejection(d, z, e);
        }
    }
    match d.confidence(grid, z, topk) {
        Ok(c) => {
            assert!(accept, "confidence of {d} accepted logits it must reject");
            assert!(
                (0.0..=1.0).contains(&c.peak_mass) && (0.0..=1.0).contains(&c.entropy),
                "confidence of {d} out of [0, 1] or NaN: {c:?}"
            );
        }
        Err(e) => {
            assert!(!accept, "confidence of {d} rejected valid logits: {e}");
            check_rejection(d, z, e);
        }
    }
}

/// The error names the actual problem.
fn check_rejection(d: &Decoder, z: &[f32], e: Error) {
    match e {
        Error::InvalidParameter { .. } => assert!(d.validate().is_err(), "{d}: {e}"),
        Error::NonFinite { index, .. } => {
            assert!(z.get(index).is_some_and(|x| !x.is_finite()), "{d}: {e}");
        }
        Error::TopKTooLarge { .. } | Error::Length { .. } => {}
        e => panic!("{d}: unexpected error {e}"),
    }
}

/// A decoded point is finite and inside the grid (up to a few ulps of rounding).
fn check_point(grid: &Grid3, d: &Decoder, p: [f32; 3]) {
    for (a, (axis, &x)) in grid.axes().iter().zip(&p).enumerate() {
        let (lo, hi) = (axis.lo(), axis.hi());
        // Rounding of `lo + step * i`: relative for normal numbers, up to one subnormal ulp per
        // bin on axes spanning only subnormals.
        let tol = 8.0 * f32::EPSILON * (lo.abs() + hi.abs()) + 256.0 * f32::from_bits(1);
        assert!(
            x.is_finite() && x >= lo - tol && x <= hi + tol,
            "{d} decoded {p:?}: axis {a} = {x} outside [{lo}, {hi}] of grid {:?}",
            grid.shape()
        );
    }
}

/// Indices of finite `z` best first: larger value, then lower index (a stable descending sort;
/// `-0.0` and `0.0` tie, as in the library).
fn naive_order(z: &[f32]) -> Vec<u32> {
    let mut idx: Vec<u32> = (0..z.len() as u32).collect();
    idx.sort_by(|&a, &b| {
        let (x, y) = (z[a as usize], z[b as usize]);
        y.partial_cmp(&x)
            .unwrap_or_else(|| panic!("naive_order of a non-finite logit"))
            .then(a.cmp(&b))
    });
    idx
}

/// [`TopK::select`] and [`TopK::select_sorted`] against `order`, the stable sort of `z`.
fn check_select<const K: usize, const M: usize>(
    z: &[f32],
    order: &[u32],
    k: usize,
    topk: &mut TopK<K, M>,
) {
    let finite = all_finite(z);
    // Also the largest k the scratch holds, so the heap and tie paths run on every input.
    for k in [k, K.min(z.len())] {
        let valid = finite && (1..=K.min(z.len())).contains(&k);
        let got = match topk.select(z, k) {
            Ok(sel) => {
                assert!(valid, "select(k = {k}) accepted what it must reject");
                sel.to_vec()
            }
            Err(e) => {
                assert!(!valid, "select(k = {k}) of {} logits failed: {e}", z.len());
                match e {
                    Error::InvalidParameter { .. } => assert_eq!(k, 0),
                    Error::TopKTooLarge { .. } => assert!(k > K.min(z.len())),
                    Error::NonFinite { index, .. } => assert!(!z[index].is_finite()),
                    e => panic!("select: unexpected error {e}"),
                }
                continue;
            }
        };
        let want = &order[..k];
        for c in &got {
            assert_eq!(c.value.to_bits(), z[c.index as usize].to_bits());
        }
        let mut got_idx: Vec<u32> = got.iter().map(|c| c.index).collect();
        got_idx.sort_unstable();
        let mut want_sorted = want.to_vec();
        want_sorted.sort_unstable();
        assert_eq!(got_idx, want_sorted, "select(k = {k}) picked the wrong set");
        let sorted: Vec<u32> = topk
            .select_sorted(z, k)
            .unwrap_or_else(|e| panic!("select_sorted after select: {e}"))
            .iter()
            .map(|c| c.index)
            .collect();
        assert_eq!(sorted, want, "select_sorted(k = {k}) order");
    }
}

// ---------------------------------------------------------------------------------------------
// decoder_text
// ---------------------------------------------------------------------------------------------

/// `decoder_text`: arbitrary text to [`Decoder`] and [`ActionLayout`]'s `FromStr`; what parses
/// validates and survives a `Display` round trip, what does not gives the typed error.
pub fn decoder_text(data: &[u8]) {
    let Ok(s) = core::str::from_utf8(data) else {
        return;
    };
    match s.parse::<Decoder>() {
        Ok(d) => {
            d.validate()
                .unwrap_or_else(|e| panic!("{s:?} parsed to an invalid decoder: {e}"));
            let text = d.to_string();
            let back: Decoder = text
                .parse()
                .unwrap_or_else(|e| panic!("{s:?} prints as {text:?}, which does not parse: {e}"));
            assert_eq!(back, d, "{s:?} -> {text:?}");
            assert_eq!(back.to_string(), text);
        }
        Err(Error::DecoderText | Error::InvalidParameter { .. }) => {}
        Err(e) => panic!("Decoder::from_str({s:?}): unexpected error {e}"),
    }
    match s.parse::<ActionLayout>() {
        Ok(l) => {
            l.validate()
                .unwrap_or_else(|e| panic!("{s:?} parsed to an invalid layout: {e}"));
            assert!(l.dim() <= MAX_DIM);
            let text = l.to_string();
            assert_eq!(text, s.split_whitespace().collect::<Vec<_>>().join(" "));
            assert_eq!(text.parse::<ActionLayout>(), Ok(l), "{s:?} -> {text:?}");
        }
        Err(Error::LayoutText) => {}
        Err(e) => panic!("ActionLayout::from_str({s:?}): unexpected error {e}"),
    }
}
