//! A bare-metal image that uses `actionmap-core` the way a controller would (a weights file read
//! in place, a forward pass, every decoder) with no `std`, no `alloc` and no global allocator.
//! It is only linked, never run: the link is the check.

#![no_std]
#![no_main]

use core::hint::black_box;
use core::panic::PanicInfo;

use actionmap_core::{format, Decoder, Head, HeadSpec, LogitsMut, TopK, ABLATION};

#[panic_handler]
fn panic(_: &PanicInfo<'_>) -> ! {
    loop {
        core::hint::spin_loop();
    }
}

/// A weights file would be a `&'static` aligned array in flash; an empty one stands in here.
#[repr(C, align(4))]
struct Flash([u8; 0]);
static WEIGHTS: Flash = Flash([]);

fn run() -> actionmap_core::Result<f32> {
    let mut acc = 0.0;
    if let Ok(head) = Head::from_bytes(black_box(&WEIGHTS.0)) {
        let mut scratch = [0.0f32; 64];
        let mut trans = [0.0f32; 256];
        let mut grip = [0.0f32; 1];
        let features = [0.0f32; 8];
        head.forward_slot(
            0,
            &features,
            &mut scratch,
            LogitsMut {
                trans: &mut trans,
                rot: &mut [],
                grip: &mut grip,
            },
        )?;
    }
    let spec = HeadSpec::example()?;
    let mut logits = [0.0f32; 256];
    if let Some(z) = logits.get_mut(black_box(17)) {
        *z = 4.0;
    }
    let mut top = TopK::<16, 8>::new();
    let custom: Decoder = black_box("topk:10:1.0").parse()?;
    for d in ABLATION.iter().chain([&custom]) {
        if let Ok(p) = d.decode(&spec.trans_grid, &logits, &mut top) {
            acc += p[0];
        }
    }
    let _ = black_box(format::parse(black_box(&[])));
    Ok(acc)
}

/// The entry point lld looks for by default.
#[no_mangle]
pub extern "C" fn _start() -> ! {
    let r = run();
    loop {
        black_box(&r);
    }
}
