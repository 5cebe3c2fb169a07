//! Writes the decode benchmark's logits for `bench/decode_numpy.py`.
//!
//! `cargo run --release -p actionmap-infer --example bench_logits [-- OUT_DIR]` (default
//! `target/bench-logits`) writes, per case (`random`, `ascending`, `descending`, `equal`,
//! `noise`):
//! `CASE.trans.f32` (8 x 55,296), `CASE.rot.f32` (8 x 13,824), `CASE.grip.f32` (8) as raw
//! little-endian f32, and `CASE.rust.f32` (8 x 7), the actions the core decodes from them with
//! `topk:10:1.0`, for the scripts to check their own results against. `meta.json` holds the grids
//! and the decoder; `fast_exp.json` the decoding error of `:fast` (`math::exp_fast`) against the
//! exact decoders over 300 random translation heatmaps, in normalized units. The numbers come
//! from `benches/common/logits.rs`, the generator the Criterion benchmark uses.

use std::error::Error;
use std::fs;
use std::path::{Path, PathBuf};

use actionmap_core::{Decoder, SlotLogits, TopK};

#[path = "../benches/common/logits.rs"]
mod logits;

use logits::{Case, Ordering, Rng, CHUNK, K, ROT, T, TRANS, TRANS_BINS};

fn write_f32(path: &Path, data: &[f32]) -> std::io::Result<()> {
    let bytes: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
    fs::write(path, bytes)
}

/// Max and mean absolute difference between `fast` and its exact counterpart on random
/// translation heatmaps.
fn fast_error(exact: &str, fast: &str) -> Result<(f32, f32), Box<dyn Error>> {
    let spec = logits::libero_spec()?;
    let (exact, fast): (Decoder, Decoder) = (exact.parse()?, fast.parse()?);
    let mut scratch = TopK::<1024, 4096>::new();
    let mut z = vec![0.0; TRANS_BINS];
    let (mut max, mut sum) = (0.0f32, 0.0f64);
    for h in 0..logits::FAST_EXP_HEATMAPS {
        logits::random_heatmap(&mut Rng::new(0xFA57 + h as u64), TRANS, &mut z);
        let a = exact.decode(&spec.trans_grid, &z, &mut scratch)?;
        let b = fast.decode(&spec.trans_grid, &z, &mut scratch)?;
        for (x, y) in a.iter().zip(b) {
            let d = (x - y).abs();
            max = max.max(d);
            sum += f64::from(d);
        }
    }
    Ok((max, (sum / (3 * logits::FAST_EXP_HEATMAPS) as f64) as f32))
}

fn main() -> Result<(), Box<dyn Error>> {
    let out = std::env::args_os().nth(1).map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/bench-logits"),
        PathBuf::from,
    );
    fs::create_dir_all(&out)?;
    let spec = logits::libero_spec()?;
    let mut scratch = TopK::<1024, 4096>::new();
    for ordering in Ordering::ALL {
        let case = Case::new(ordering);
        let name = ordering.name();
        write_f32(&out.join(format!("{name}.trans.f32")), &case.trans)?;
        write_f32(&out.join(format!("{name}.rot.f32")), &case.rot)?;
        write_f32(&out.join(format!("{name}.grip.f32")), &case.grip)?;
        let mut decoded = Vec::with_capacity(CHUNK * 7);
        for s in 0..CHUNK {
            let (t, r, g) = case.slot(s);
            let a = spec.decode_action(
                &spec.decoder,
                SlotLogits {
                    trans: t,
                    rot: r,
                    grip: g,
                },
                &mut scratch,
            )?;
            decoded.extend_from_slice(a.as_slice());
        }
        write_f32(&out.join(format!("{name}.rust.f32")), &decoded)?;
    }
    let cases: Vec<String> = Ordering::ALL
        .iter()
        .map(|o| format!("\"{}\"", o.name()))
        .collect();
    let meta = format!(
        "{{\"trans_shape\": {TRANS:?}, \"rot_shape\": {ROT:?}, \"trans_lo_hi\": [{:?}, {:?}], \
         \"rot_lo_hi\": [{:?}, {:?}], \"chunk\": {CHUNK}, \"k\": {K}, \"temperature\": {T:?}, \
         \"decoder\": \"{}\", \"cases\": [{}]}}\n",
        logits::TRANS_LO_HI.0,
        logits::TRANS_LO_HI.1,
        logits::ROT_LO_HI.0,
        logits::ROT_LO_HI.1,
        spec.decoder,
        cases.join(", ")
    );
    fs::write(out.join("meta.json"), meta)?;
    let (sa_max, sa_mean) = fast_error("softargmax:1.0", "softargmax:1.0:fast")?;
    let (tk_max, tk_mean) = fast_error("topk:10:1.0", "topk:10:1.0:fast")?;
    let fast = format!(
        "{{\"heatmaps\": {}, \"grid\": {TRANS:?}, \
         \"softargmax\": {{\"max_abs\": {sa_max:e}, \"mean_abs\": {sa_mean:e}}}, \
         \"topk\": {{\"max_abs\": {tk_max:e}, \"mean_abs\": {tk_mean:e}}}}}\n",
        logits::FAST_EXP_HEATMAPS
    );
    fs::write(out.join("fast_exp.json"), &fast)?;
    print!("wrote {}\nfast exp error: {fast}", out.display());
    Ok(())
}
