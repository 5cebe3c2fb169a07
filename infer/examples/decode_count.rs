//! Decodes one slot of a benchmark case N times, for instruction counts on a loaded machine
//! (where timings mean little): run it under callgrind with two N and take the difference,
//!
//! ```sh
//! valgrind --tool=callgrind target/release/examples/decode_count noise dispatched 21
//! ```
//!
//! CASE is an ordering of `benches/common/logits.rs` (`random`, `noise`, ...); KERNELS is
//! `portable`, `dispatched` (what this CPU, or valgrind's emulated one, runs) or `slot`
//! (dispatched decode and confidence, `HeadSpec::decode_slot`).

use std::error::Error;

use actionmap_core::kernels::Portable;
use actionmap_core::math::Exp;
use actionmap_core::{SlotLogits, TopK};
use actionmap_infer::Dispatch;

#[path = "../benches/common/logits.rs"]
#[allow(dead_code)]
mod logits;

fn main() -> Result<(), Box<dyn Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [case, kernels, n] = args.as_slice() else {
        return Err("usage: decode_count CASE portable|dispatched|slot N".into());
    };
    let ordering = logits::Ordering::ALL
        .into_iter()
        .find(|o| o.name() == case)
        .ok_or_else(|| format!("unknown case {case}"))?;
    let n: usize = n.parse()?;
    let spec = logits::libero_spec()?;
    let logits = logits::Case::new(ordering);
    let (trans, rot, grip) = logits.slot(0);
    let slot = SlotLogits { trans, rot, grip };
    let mut top: Box<TopK> = Box::default();
    let d = spec.decoder;
    let mut acc = 0.0f32;
    for _ in 0..n {
        let action = match kernels.as_str() {
            "portable" => spec.decode_action_with(&d, slot, &mut top, &Portable)?,
            "dispatched" => spec.decode_action_with(&d, slot, &mut top, &Dispatch::detect())?,
            "slot" => {
                spec.decode_slot(&d, Exp::Fast, slot, &mut top, &Dispatch::detect())?
                    .0
            }
            other => return Err(format!("unknown kernels {other}").into()),
        };
        acc += action.as_slice().iter().sum::<f32>();
    }
    println!("{acc}");
    Ok(())
}
