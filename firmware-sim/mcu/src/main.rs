//! The ActionMap controller on a Cortex-M7 (mps2-an500 under QEMU).
//!
//! Runs the shared scenario ([`actionmap_firmware_scenario::run`]: the embedded head's forward
//! pass and decode spread over the control ticks, 400 ticks of setpoints, a corrupted chunk
//! refused; then again with the coherent chain decoder) and prints its lines over semihosting,
//! then times the decoder, the mode search and the chain's choice on synthetic heatmaps of
//! several grid sizes (lines starting with `bench`, not compared with the host).
//! Exits 0 when the scenario ran, 1 otherwise.

#![no_std]
#![no_main]

use core::fmt::Write;

use actionmap_core::coherence::choose;
use actionmap_core::{synth, Axis, Decoder, Grid3, TopK};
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
static mut BENCH_LOGITS: [f32; BENCH_BINS] = [0.0; BENCH_BINS];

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
                        "bench scenario unit={} max_tick={} at tick {}",
                        counter.name(),
                        s.max_tick_cycles,
                        s.max_tick_at
                    );
                    // SAFETY: the only access to BENCH_LOGITS, in this single-threaded main.
                    #[allow(static_mut_refs)]
                    let logits: &mut [f32] = unsafe { &mut BENCH_LOGITS };
                    bench(logits, &mut TopK::new(), &mut counter);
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
