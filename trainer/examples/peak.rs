//! The machine's arithmetic ceiling at this moment: the f32 FMA and bf16 `vdpbf16ps` rates of
//! every core at once, from registers only (no memory traffic), in GFLOP/s.
//!
//! `cargo run --release -p actionmap-trainer --example peak` prints `peak f32` (AVX-512's FMA,
//! or AVX2's where the CPU has no AVX-512) and, where the CPU has `avx512_bf16`, `peak bf16`,
//! tab-separated as `throughput` prints its rows
//! (`bash bench/train.sh` runs it in every round, so each side's step can be read as a share of
//! what the cores could do in that hour: a shared VM's pace moves it by a third).

use std::hint::black_box;
use std::time::Instant;

/// Independent accumulators per thread (zmm0-15): enough to cover the instruction's latency
/// at two issues a cycle.
const ACC: usize = 16;
/// The same with AVX2 (ymm0-11: its 16 registers hold 12 accumulators and the operand).
const ACC_AVX2: usize = 12;
/// Loop iterations per measurement (about 0.1-0.2 s of either instruction on one core).
const ITERS: u64 = 60_000_000;

/// FLOPs one thread's measurement does with `acc` accumulators of an instruction of `flops`
/// per vector.
fn work(acc: usize, flops: u64) -> f64 {
    (ITERS * acc as u64 * flops) as f64
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::ITERS;
    use std::arch::asm;

    /// `ITERS` rounds of `ACC` (16) independent `op`s on zmm0-15 with zmm16 as both operands:
    /// written out in assembly, because the compiler's register rotation of an accumulator
    /// array halves the rate it measures.
    macro_rules! rounds {
        ($op:literal, $seed:expr) => {{
            let mut n = ITERS;
            // SAFETY: registers only (zmm0-16 declared clobbered, the counter in and out); the
            // caller checked the CPU features the instruction needs.
            unsafe {
                asm!(
                    "vpbroadcastd zmm16, {seed:e}",
                    "vpxord zmm0, zmm0, zmm0", "vmovaps zmm1, zmm0", "vmovaps zmm2, zmm0",
                    "vmovaps zmm3, zmm0", "vmovaps zmm4, zmm0", "vmovaps zmm5, zmm0",
                    "vmovaps zmm6, zmm0", "vmovaps zmm7, zmm0", "vmovaps zmm8, zmm0",
                    "vmovaps zmm9, zmm0", "vmovaps zmm10, zmm0", "vmovaps zmm11, zmm0",
                    "vmovaps zmm12, zmm0", "vmovaps zmm13, zmm0", "vmovaps zmm14, zmm0",
                    "vmovaps zmm15, zmm0",
                    "2:",
                    concat!($op, " zmm0, zmm16, zmm16"), concat!($op, " zmm1, zmm16, zmm16"),
                    concat!($op, " zmm2, zmm16, zmm16"), concat!($op, " zmm3, zmm16, zmm16"),
                    concat!($op, " zmm4, zmm16, zmm16"), concat!($op, " zmm5, zmm16, zmm16"),
                    concat!($op, " zmm6, zmm16, zmm16"), concat!($op, " zmm7, zmm16, zmm16"),
                    concat!($op, " zmm8, zmm16, zmm16"), concat!($op, " zmm9, zmm16, zmm16"),
                    concat!($op, " zmm10, zmm16, zmm16"), concat!($op, " zmm11, zmm16, zmm16"),
                    concat!($op, " zmm12, zmm16, zmm16"), concat!($op, " zmm13, zmm16, zmm16"),
                    concat!($op, " zmm14, zmm16, zmm16"), concat!($op, " zmm15, zmm16, zmm16"),
                    "dec {n}",
                    "jnz 2b",
                    seed = in(reg) $seed,
                    n = inout(reg) n,
                    out("zmm0") _, out("zmm1") _, out("zmm2") _, out("zmm3") _,
                    out("zmm4") _, out("zmm5") _, out("zmm6") _, out("zmm7") _,
                    out("zmm8") _, out("zmm9") _, out("zmm10") _, out("zmm11") _,
                    out("zmm12") _, out("zmm13") _, out("zmm14") _, out("zmm15") _,
                    out("zmm16") _,
                    options(nomem, nostack),
                );
            }
            n
        }};
    }

    /// `ITERS x 16` 16-lane f32 FMAs (`vfmadd231ps`); returns the spent counter.
    ///
    /// # Safety
    /// The CPU has `avx512f`.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn fma(seed: u32) -> u64 {
        rounds!("vfmadd231ps", seed)
    }

    /// `ITERS x 12` 8-lane f32 FMAs (`vfmadd231ps` on ymm0-11, ymm15 both operands); returns
    /// the spent counter.
    ///
    /// # Safety
    /// The CPU has `avx2` and `fma`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn fma256(seed: u32) -> u64 {
        let mut n = ITERS;
        // SAFETY: registers only (ymm0-11 and ymm15 declared clobbered, the counter in and
        // out); the caller checked the CPU features.
        unsafe {
            asm!(
                "vmovd xmm15, {seed:e}",
                "vbroadcastss ymm15, xmm15",
                "vxorps ymm0, ymm0, ymm0", "vmovaps ymm1, ymm0", "vmovaps ymm2, ymm0",
                "vmovaps ymm3, ymm0", "vmovaps ymm4, ymm0", "vmovaps ymm5, ymm0",
                "vmovaps ymm6, ymm0", "vmovaps ymm7, ymm0", "vmovaps ymm8, ymm0",
                "vmovaps ymm9, ymm0", "vmovaps ymm10, ymm0", "vmovaps ymm11, ymm0",
                "2:",
                "vfmadd231ps ymm0, ymm15, ymm15", "vfmadd231ps ymm1, ymm15, ymm15",
                "vfmadd231ps ymm2, ymm15, ymm15", "vfmadd231ps ymm3, ymm15, ymm15",
                "vfmadd231ps ymm4, ymm15, ymm15", "vfmadd231ps ymm5, ymm15, ymm15",
                "vfmadd231ps ymm6, ymm15, ymm15", "vfmadd231ps ymm7, ymm15, ymm15",
                "vfmadd231ps ymm8, ymm15, ymm15", "vfmadd231ps ymm9, ymm15, ymm15",
                "vfmadd231ps ymm10, ymm15, ymm15", "vfmadd231ps ymm11, ymm15, ymm15",
                "dec {n}",
                "jnz 2b",
                seed = in(reg) seed,
                n = inout(reg) n,
                out("ymm0") _, out("ymm1") _, out("ymm2") _, out("ymm3") _,
                out("ymm4") _, out("ymm5") _, out("ymm6") _, out("ymm7") _,
                out("ymm8") _, out("ymm9") _, out("ymm10") _, out("ymm11") _,
                out("ymm15") _,
                options(nomem, nostack),
            );
        }
        n
    }

    /// `ITERS x 16` `vdpbf16ps` (32 bf16 pairs each); returns the spent counter.
    ///
    /// # Safety
    /// The CPU has `avx512f` and `avx512bf16`.
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub unsafe fn dpbf16(seed: u32) -> u64 {
        rounds!("vdpbf16ps", seed)
    }
}

/// The rate of `kernel` on `threads` threads at once, GFLOP/s, the median of three runs.
fn rate(threads: usize, acc: usize, flops: u64, kernel: fn(u32) -> u64) -> f64 {
    let mut runs: Vec<f64> = (0..3)
        .map(|_| {
            let t = Instant::now();
            std::thread::scope(|s| {
                for i in 0..threads {
                    s.spawn(move || black_box(kernel(black_box(0x3f80_3f80 + i as u32))));
                }
            });
            threads as f64 * work(acc, flops) / t.elapsed().as_secs_f64() / 1e9
        })
        .collect();
    runs.sort_by(f64::total_cmp);
    runs[1]
}

fn main() {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has avx512f (checked just above).
            let f32_rate = rate(threads, ACC, 32, |s| unsafe { x86::fma(s) });
            println!("peak f32\t-\t{f32_rate:.1}");
            if std::arch::is_x86_feature_detected!("avx512bf16") {
                // SAFETY: the CPU has avx512f and avx512bf16 (checked just above).
                let bf16_rate = rate(threads, ACC, 64, |s| unsafe { x86::dpbf16(s) });
                println!("peak bf16\t-\t{bf16_rate:.1}");
            }
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has avx2 and fma (checked just above).
            let f32_rate = rate(threads, ACC_AVX2, 16, |s| unsafe { x86::fma256(s) });
            println!("peak f32\t-\t{f32_rate:.1}");
            return;
        }
    }
    eprintln!("peak: no AVX-512 or AVX2 on this CPU, nothing to measure");
}
