//! The ActionMap controller on a Cortex-M7 (mps2-an500 under QEMU).
//!
//! Runs the shared scenario ([`actionmap_firmware_scenario::run`]: the embedded head's forward
//! pass and decode spread over the control ticks, 400 ticks of setpoints, a corrupted chunk
//! refused; then again with the coherent chain decoder) and prints its lines over semihosting,
//! then times the decoder, the mode search and the chain's choice on synthetic heatmaps of
//! several grid sizes, and every unit of work the controller runs (`bench unit` lines: the
//! worst unit of each kind per grid, decoder and logits, at the default unit sizes), in lines
//! starting with `bench`, not compared with the host.
//! Exits 0 when the scenario ran, 1 otherwise.

#![no_std]
#![no_main]

use core::fmt::Write;

use actionmap_controller::job::{confidence_decoder, Ctx, Job, Progress, UnitKind};
use actionmap_controller::{work_len, Config, Frame, Payload};
use actionmap_core::coherence::choose;
use actionmap_core::kernels::Portable;
use actionmap_core::{
    synth, ActionLayout, Axis, ChunkModes, Decoder, Grid3, Head, HeadKind, HeadSpec, TopK,
};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::{DWT, SYST};
use cortex_m_rt::entry;
use semihosting::println;

/// Semihosting stdout as a `fmt::Write`.
struct Out;

impl Write for Out {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        semihosting::print!("{s}");
        Ok(())
    }
}

/// The largest grid benchmarked, 48x48x24 (the LIBERO grid), in RAM.
const BENCH_BINS: usize = 48 * 48 * 24;
/// One slot's logits: the largest grid plus the gripper's.
static mut BENCH_LOGITS: [f32; BENCH_BINS + 8] = [0.0; BENCH_BINS + 8];

/// The cycle counter: DWT's CYCCNT where it counts; else SysTick (24 bits, counting down at
/// the core clock, 25 MHz on mps2 under QEMU, which implements no DWT counter) extended to 32
/// bits (it must be read at least once per wrap, 0.67 s, which every tick does).
struct Counter {
    dwt: bool,
    high: u32,
    last: u32,
}

impl Counter {
    fn new(dwt: bool) -> Counter {
        Counter {
            dwt,
            high: 0,
            last: 0,
        }
    }

    fn name(&self) -> &'static str {
        if self.dwt {
            "dwt_cycles"
        } else {
            "systick_ticks"
        }
    }

    fn read(&mut self) -> u32 {
        if self.dwt {
            return DWT::cycle_count();
        }
        let now = 0x00FF_FFFF - SYST::get_current();
        if now < self.last {
            self.high = self.high.wrapping_add(1 << 24);
        }
        self.last = now;
        self.high.wrapping_add(now)
    }
}

/// Decode, mode search, chain choice and confidence cycles on a synthetic heatmap per grid size.
fn bench(logits: &mut [f32], topk: &mut TopK<16, 256>, counter: &mut Counter) {
    let decoder = Decoder::default();
    let confidence = actionmap_controller::job::confidence_decoder(&decoder);
    let chain = actionmap_firmware_scenario::CHAIN;
    let (Some(modes), Decoder::Chain(params)) = (chain.mode_params(), chain) else {
        return;
    };
    for shape in [[8, 8, 4], [16, 16, 8], [24, 24, 12], [48, 48, 24]] {
        let bins: usize = shape.iter().product();
        let (Ok(axis), Some(z)) = (Axis::padded(0.2, 1), logits.get_mut(..bins)) else {
            continue;
        };
        let Ok(grid) = Grid3::cube(axis, shape) else {
            continue;
        };
        let mut rng = synth::Rng::new(9);
        if synth::blob_logits(&grid, [0.3, -0.2, 0.1], 0.1, 0.3, &mut rng, z).is_err() {
            continue;
        }
        let t0 = counter.read();
        let u = decoder.decode(&grid, z, topk);
        let t1 = counter.read();
        let c = confidence.confidence(&grid, z, topk);
        let t2 = counter.read();
        let m = modes.modes(&grid, z, topk);
        let t3 = counter.read();
        // The chain's choice over an 8-slot chunk of these modes (its last unit).
        let slots = [m.unwrap_or_default(); 8];
        let mut picked = [0u8; 8];
        let chosen = choose(&grid, &slots, params.smooth, None, &mut picked);
        let t4 = counter.read();
        match (u, c, m, chosen) {
            (Ok(u), Ok(c), Ok(m), Ok(())) => println!(
                "bench grid={}x{}x{} bins={bins} unit={} decode={} confidence={} modes={} chain8={} n_modes={} u=[{:.3},{:.3},{:.3}] peak_mass={:.3}",
                shape[0], shape[1], shape[2], counter.name(), t1.wrapping_sub(t0), t2.wrapping_sub(t1),
                t3.wrapping_sub(t2), t4.wrapping_sub(t3), m.as_slice().len(), u[0], u[1], u[2], c.peak_mass
            ),
            (Err(e), ..) | (_, Err(e), ..) | (.., Err(e), _) | (.., Err(e)) => {
                println!("bench grid={shape:?} failed: {e}")
            }
        }
    }
}

/// The kinds of unit, as printed.
const KINDS: [(UnitKind, &str); 4] = [
    (UnitKind::Forward, "forward"),
    (UnitKind::Decode, "decode"),
    (UnitKind::Confidence, "confidence"),
    (UnitKind::Chain, "chain"),
];

/// Runs `frame` through a controller job unit by unit, as the controller does, and prints the
/// worst unit of each kind (clock ticks) and the units of each kind it took.
fn time_units(
    (label, spec, head, decoder): (&str, &HeadSpec, Option<&Head<'_>>, &Decoder),
    frame: Frame<'_>,
    work: &mut [f32],
    topk: &mut TopK<16, 256>,
    counter: &mut Counter,
) {
    let confidence = confidence_decoder(decoder);
    let mut modes = ChunkModes::new();
    let mut job = match Job::new(frame, spec, head.is_some()) {
        Ok(j) => j,
        Err((r, _)) => {
            println!("bench unit {label} failed: {r}");
            return;
        }
    };
    let (mut worst, mut count) = ([0u32; 4], [0u32; 4]);
    let unit = Config::default().unit;
    loop {
        let kind = job.next_kind() as usize;
        let mut ctx = Ctx {
            spec,
            head,
            decoder,
            confidence: &confidence,
            topk,
            unit,
            work,
            modes: &mut modes,
            anchor: None,
            kernels: &Portable,
        };
        let t0 = counter.read();
        let p = job.unit(&mut ctx);
        let dt = counter.read().wrapping_sub(t0);
        if let (Some(w), Some(c)) = (worst.get_mut(kind), count.get_mut(kind)) {
            *w = (*w).max(dt);
            *c += 1;
        }
        match p {
            Progress::Pending => {}
            Progress::Done(_) => break,
            Progress::Failed(r) => {
                println!("bench unit {label} failed: {r}");
                return;
            }
        }
    }
    for ((kind, name), (w, c)) in KINDS.iter().zip(worst.iter().zip(&count)) {
        if *c > 0 {
            println!(
                "bench unit kind={name} {label} decoder={decoder} worst={w} units={c} clock={} ({kind:?})",
                counter.name()
            );
        }
    }
}

/// Every unit of the controller timed: the embedded head's forward pass and decode, and the
/// decode of synthetic one-slot logits frames of every benchmarked grid.
fn bench_units(logits: &mut [f32], counter: &mut Counter) {
    let mut topk = TopK::<16, 256>::new();
    let decoders = [Decoder::default(), actionmap_firmware_scenario::CHAIN];
    if let Ok(head) = Head::from_bytes(&actionmap_firmware_scenario::HEAD.0) {
        let spec = head.spec().clone();
        let mut work = [0.0f32; actionmap_firmware_scenario::WORK_CAP];
        let mut features = [0.0f32; actionmap_firmware_scenario::FEATURE_WIDTH];
        let need = work_len(&spec, true);
        if let (Ok(()), Some(work)) = (
            actionmap_firmware_scenario::features(0, &mut features),
            work.get_mut(..need),
        ) {
            let [x, y, z] = spec.trans_grid.shape();
            let label = &mut heapless::String::<64>::new();
            let _ = write!(label, "grid={x}x{y}x{z} logits=head");
            for d in &decoders {
                let frame = Frame {
                    seq: 1,
                    obs_tick: 0,
                    payload: Payload::Features,
                    data: &mut features,
                };
                time_units(
                    (label, &spec, Some(&head), d),
                    frame,
                    work,
                    &mut topk,
                    counter,
                );
            }
        }
    }
    for shape in [[8, 8, 4], [16, 16, 8], [24, 24, 12], [48, 48, 24]] {
        let Ok(spec) = HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_G)
            .trans_shape(shape)
            .chunk(1)
            .build()
        else {
            continue;
        };
        let n = spec.trans_bins();
        let Some(frame) = logits.get_mut(..n + spec.grip_bins()) else {
            continue;
        };
        for (case, order) in [
            ("blob", None),
            ("noise", None),
            ("ascending", Some(synth::Order::Ascending)),
        ] {
            let mut rng = synth::Rng::new(5);
            let (z, grip) = frame.split_at_mut(n);
            let made = match order {
                Some(o) => synth::ordered_logits(&spec.trans_grid, o, &mut rng, z),
                None if case == "noise" => {
                    for v in z.iter_mut() {
                        *v = rng.normal();
                    }
                    Ok(())
                }
                None => {
                    synth::blob_logits(&spec.trans_grid, [0.3, -0.2, 0.1], 0.1, 0.3, &mut rng, z)
                }
            };
            grip.fill(0.0);
            if made.is_err() {
                continue;
            }
            let label = &mut heapless::String::<64>::new();
            let _ = write!(
                label,
                "grid={}x{}x{} logits={case}",
                shape[0], shape[1], shape[2]
            );
            for d in &decoders {
                let f = Frame {
                    seq: 1,
                    obs_tick: 0,
                    payload: Payload::Logits,
                    data: &mut *frame,
                };
                time_units((label, &spec, None, d), f, &mut [], &mut topk, counter);
            }
        }
    }
}

#[entry]
fn main() -> ! {
    let status = match cortex_m::Peripherals::take() {
        Some(mut p) => {
            // The DWT cycle counter, where the core implements it (QEMU's reads 0).
            p.DCB.enable_trace();
            p.DWT.enable_cycle_counter();
            p.SYST.set_clock_source(SystClkSource::Core);
            p.SYST.set_reload(0x00FF_FFFF);
            p.SYST.clear_current();
            p.SYST.enable_counter();
            let before = DWT::cycle_count();
            cortex_m::asm::delay(1000);
            let mut counter = Counter::new(DWT::cycle_count() != before);
            let mut work = [0.0f32; actionmap_firmware_scenario::WORK_CAP];
            let result =
                actionmap_firmware_scenario::run(&mut Out, &mut work, &mut || counter.read());
            match result {
                Ok(s) => {
                    println!(
                        "bench scenario unit={} max_tick={} at tick {} units_per_tick={}",
                        counter.name(),
                        s.max_tick_cycles,
                        s.max_tick_at,
                        actionmap_firmware_scenario::UNITS_PER_TICK
                    );
                    println!(
                        "bench unit kind=interpolate/limit grid=- logits=scenario decoder=- worst={} units=- clock={} (a tick without decode units)",
                        s.max_plain_tick_cycles,
                        counter.name()
                    );
                    // SAFETY: the only access to BENCH_LOGITS, in this single-threaded main.
                    #[allow(static_mut_refs)]
                    let logits: &mut [f32] = unsafe { &mut BENCH_LOGITS };
                    bench(logits, &mut TopK::new(), &mut counter);
                    bench_units(logits, &mut counter);
                    println!("bench done");
                    0
                }
                Err(e) => {
                    println!("error: {e}");
                    1
                }
            }
        }
        None => {
            println!("error: peripherals already taken");
            1
        }
    };
    semihosting::process::exit(status)
}
