//! The statistics of a features file larger than the heap they may use: opening it and its
//! q01 / q99 take a bounded amount of heap (anonymous memory; the file's mapped pages are not
//! counted), and the quantiles are the exact ones a full sort gives.
//!
//! One test in its own binary, so that the counting allocator sees this test's work only.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Write;
use std::sync::atomic::{AtomicUsize, Ordering};

use actionmap_core::norm::quantile_sorted;
use actionmap_host::Dataset;
use actionmap_trainer::spec::quantile_stats;

/// The system allocator, counting live and peak bytes.
struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded unchanged to the system allocator.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let live = LIVE.fetch_add(layout.size(), Ordering::SeqCst) + layout.size();
            PEAK.fetch_max(live, Ordering::SeqCst);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::SeqCst);
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

const N: usize = 400_000;
const T: usize = 8;
const D: usize = 7;
/// Heap allowed above what was live before opening the file.
const BOUND: usize = 32 << 20;

/// A deterministic action value: ties, both zeros and a wide range.
fn action(flat: usize) -> f32 {
    let x = (flat as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40;
    match x % 50 {
        0 => 0.0,
        1 => -0.0,
        _ => (x % 20_001) as f32 / 10_000.0 - 1.0 + (flat % D) as f32,
    }
}

/// Writes a safetensors file with `actions` [N, T, D] f32 and `features` [N, 1] f32, streamed.
fn write_file(path: &std::path::Path) {
    let actions = N * T * D * 4;
    let features = N * 4;
    let mut header = format!(
        "{{\"actions\":{{\"dtype\":\"F32\",\"shape\":[{N},{T},{D}],\"data_offsets\":[0,{actions}]}},\
         \"features\":{{\"dtype\":\"F32\",\"shape\":[{N},1],\"data_offsets\":[{actions},{}]}}}}",
        actions + features
    );
    while header.len() % 8 != 0 {
        header.push(' ');
    }
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    w.write_all(&(header.len() as u64).to_le_bytes()).unwrap();
    w.write_all(header.as_bytes()).unwrap();
    for flat in 0..N * T * D {
        w.write_all(&action(flat).to_le_bytes()).unwrap();
    }
    for i in 0..N {
        w.write_all(&((i % 97) as f32).to_le_bytes()).unwrap();
    }
    w.flush().unwrap();
}

#[test]
fn quantiles_of_a_file_larger_than_the_heap_bound_are_exact_and_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("large.safetensors");
    write_file(&path);
    let size = std::fs::metadata(&path).unwrap().len() as usize;
    assert!(
        size > 2 * BOUND,
        "the file ({size} bytes) must exceed the bound"
    );

    let before = LIVE.load(Ordering::SeqCst);
    PEAK.store(before, Ordering::SeqCst);
    let ds = Dataset::open(&path).unwrap();
    let samples: Vec<usize> = (0..N).collect();
    let stats = quantile_stats(&ds, &samples).unwrap();
    let used = PEAK.load(Ordering::SeqCst) - before;
    assert!(
        used < BOUND,
        "opening and the statistics took {used} bytes of heap for a {size}-byte file"
    );

    // The same numbers as a full sort of each column (done after the measurement).
    for (d, norm) in stats.iter().enumerate() {
        let mut col: Vec<f32> = (0..N * T).map(|r| action(r * D + d)).collect();
        col.sort_by(f32::total_cmp);
        let q01 = quantile_sorted(&col, 0.01).unwrap();
        let q99 = quantile_sorted(&col, 0.99).unwrap();
        assert_eq!(norm.q01.to_bits(), q01.to_bits(), "dimension {d} q01");
        assert_eq!(norm.q99.to_bits(), q99.to_bits(), "dimension {d} q99");
    }
    eprintln!(
        "heap used: {:.1} MB for a {:.1} MB file",
        used as f64 / 1e6,
        size as f64 / 1e6
    );
}
