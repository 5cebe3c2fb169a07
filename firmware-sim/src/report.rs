//! The run's JSON report: latency percentiles, histograms, misses, allocations, tracking
//! error and every safety event.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::realtime::Scheduling;
use crate::sim::{Record, Sample};

/// Bucket edges of the latency histograms, microseconds (the last bucket is open).
pub const EDGES_US: [f64; 14] = [
    0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0,
];

/// Percentiles of a latency, microseconds.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

/// `[lo, hi)` microseconds and the count.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Bucket {
    /// Lower edge.
    pub lo_us: f64,
    /// Upper edge (`null`: open).
    pub hi_us: Option<f64>,
    /// Samples in it.
    pub count: u64,
}

/// The `q` quantile of sorted samples by nearest rank (`None` without samples).
fn nearest_rank<T: Copy>(sorted: &[T], q: f64) -> Option<T> {
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len().max(1)) - 1;
    sorted.get(i).copied()
}

/// Percentiles of nanosecond samples, in microseconds (nearest rank).
pub fn percentiles(ns: &[u32]) -> Percentiles {
    let mut v: Vec<u32> = ns.to_vec();
    v.sort_unstable();
    let at = |q: f64| nearest_rank(&v, q).map_or(0.0, |x| f64::from(x) / 1e3);
    let mean = if v.is_empty() {
        0.0
    } else {
        v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len() as f64 / 1e3
    };
    Percentiles {
        p50: at(0.5),
        p90: at(0.9),
        p99: at(0.99),
        p999: at(0.999),
        max: at(1.0),
        mean,
    }
}

/// The fixed-bucket histogram of nanosecond samples.
pub fn histogram(ns: &[u32]) -> Vec<Bucket> {
    let mut counts = vec![0u64; EDGES_US.len()];
    for &x in ns {
        let us = f64::from(x) / 1e3;
        let i = EDGES_US.iter().rposition(|&e| us >= e).unwrap_or(0);
        counts[i] += 1;
    }
    EDGES_US
        .iter()
        .enumerate()
        .map(|(i, &lo)| Bucket {
            lo_us: lo,
            hi_us: EDGES_US.get(i + 1).copied(),
            count: counts[i],
        })
        .collect()
}

/// Decode units per tick: their percentiles (nearest rank) and how many ticks ran each count.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Units {
    /// Median.
    pub p50: u32,
    /// 90th percentile.
    pub p90: u32,
    /// 99th percentile.
    pub p99: u32,
    /// Largest.
    pub max: u32,
    /// Mean.
    pub mean: f64,
    /// Ticks per unit count (counts that occurred).
    pub ticks_with: BTreeMap<u32, u64>,
}

/// The [`Units`] of per-tick unit counts.
pub fn units(per_tick: &[u8]) -> Units {
    let mut v: Vec<u32> = per_tick.iter().map(|&u| u32::from(u)).collect();
    v.sort_unstable();
    let at = |q: f64| nearest_rank(&v, q).unwrap_or(0);
    let mut ticks_with = BTreeMap::new();
    for &u in &v {
        *ticks_with.entry(u).or_insert(0) += 1;
    }
    Units {
        p50: at(0.5),
        p90: at(0.9),
        p99: at(0.99),
        max: at(1.0),
        mean: v.iter().map(|&u| f64::from(u)).sum::<f64>() / v.len().max(1) as f64,
        ticks_with,
    }
}

/// One safety event.
#[derive(Debug, Clone, Serialize)]
pub struct EventEntry {
    /// Tick.
    pub tick: u64,
    /// [`actionmap_controller::Event::kind`].
    pub kind: &'static str,
    /// Its message.
    pub message: String,
}

/// Distance between plant and setpoint (translation), robot units.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Tracking {
    /// Mean.
    pub mean: f64,
    /// Root mean square.
    pub rms: f64,
    /// Largest.
    pub max: f64,
}

/// The JSON report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Settings of the run.
    pub run: serde_json::Value,
    /// Ticks executed.
    pub ticks: u64,
    /// Periods covered.
    pub periods: u64,
    /// Ticks that finished after their period ended.
    pub deadline_misses: u64,
    /// Periods skipped after overruns.
    pub skipped_periods: u64,
    /// Controller compute time per tick.
    pub tick_us: Percentiles,
    /// Decode units run per tick.
    pub tick_units: Units,
    /// Its histogram.
    pub tick_histogram: Vec<Bucket>,
    /// How the real-time loop's threads were scheduled (real time only).
    pub scheduling: Option<Scheduling>,
    /// Wake-up lateness after each deadline (real time only).
    pub wake_late_us: Option<Percentiles>,
    /// Jitter: `|d_i - d_{i-1}|` of consecutive tick periods (real time only).
    pub jitter_us: Option<Percentiles>,
    /// Histogram of the wake-up lateness.
    pub jitter_histogram: Option<Vec<Bucket>>,
    /// Allocations by the loop's threads (control and policy) between loop start and end.
    pub allocations_in_loop: u64,
    /// Allocations by the whole process in that time (the same here: no other threads).
    pub allocations_process_in_loop: u64,
    /// Allocations before the loop.
    pub allocations_startup: u64,
    /// Plant-to-setpoint distance.
    pub tracking_error: Tracking,
    /// Every safety event (up to the log's capacity).
    pub safety_events: Vec<EventEntry>,
    /// Safety events per kind.
    pub safety_event_counts: BTreeMap<&'static str, u64>,
    /// Events not logged (log full or more than 8 in one tick).
    pub safety_events_dropped: u64,
    /// The controller's counters.
    pub controller: serde_json::Value,
    /// Messages the policy sent.
    pub policy_sent: u64,
    /// Messages it could not send.
    pub policy_dropped: u64,
    /// FNV-1a of every tick's setpoint and gripper bits (equal for bit-identical runs).
    pub trajectory_hash: String,
    /// Every accepted chunk's tick, sequence number and age then (ticks since its
    /// observation; `null` when the gate dropped it at once).
    pub accepted: Vec<(u64, u32, Option<u64>)>,
    /// The accepted chunks' age at acceptance, ticks: mean and largest.
    pub accepted_age: (f64, u64),
    /// Trajectory every 10 ticks.
    pub trajectory: Vec<Sample>,
    /// Figures written.
    pub figures: Vec<String>,
}

impl Report {
    /// The report of `rec`.
    pub fn new(rec: &Record, run: serde_json::Value) -> Report {
        let n = rec.ticks.max(1) as f64;
        let mut counts = BTreeMap::new();
        for (_, e) in &rec.events {
            *counts.entry(e.kind()).or_insert(0) += 1;
        }
        let realtime = !rec.wake_late_ns.is_empty();
        let jitter: Vec<u32> = rec
            .wake_late_ns
            .windows(2)
            .map(|w| w[1].abs_diff(w[0]))
            .collect();
        let s = &rec.stats;
        Report {
            run,
            ticks: rec.ticks,
            periods: rec.periods,
            deadline_misses: rec.deadline_misses,
            skipped_periods: rec.skipped_periods,
            tick_us: percentiles(&rec.tick_ns),
            tick_units: units(&rec.tick_units),
            tick_histogram: histogram(&rec.tick_ns),
            scheduling: rec.scheduling.clone(),
            wake_late_us: realtime.then(|| percentiles(&rec.wake_late_ns)),
            jitter_us: realtime.then(|| percentiles(&jitter)),
            jitter_histogram: realtime.then(|| histogram(&rec.wake_late_ns)),
            allocations_in_loop: rec.allocations_in_loop,
            allocations_process_in_loop: rec.allocations_process,
            allocations_startup: rec.allocations_startup,
            tracking_error: Tracking {
                mean: rec.track.0 / n,
                rms: (rec.track.1 / n).sqrt(),
                max: rec.track.2,
            },
            safety_events: rec
                .events
                .iter()
                .map(|(tick, e)| EventEntry {
                    tick: *tick,
                    kind: e.kind(),
                    message: e.to_string(),
                })
                .collect(),
            safety_event_counts: counts,
            safety_events_dropped: rec.events_dropped + s.dropped_events,
            controller: serde_json::json!({
                "accepted": s.accepted,
                "rejected": s.rejected,
                "superseded": s.superseded,
                "decode_units": s.decode_units,
                "topk_units": s.topk_units,
                "late_decodes": s.late_decodes,
                "time_cuts": s.time_cuts,
                "holds": s.holds,
                "slowed_steps": s.slowed_steps,
                "velocity_clip_ticks": s.velocity_clips,
                "acceleration_clip_ticks": s.acceleration_clips,
                "bounds_clip_ticks": s.bounds_clips,
                "gripper_toggles": s.gripper_toggles,
                "gripper_bounces": s.gripper_bounces,
            }),
            policy_sent: rec.policy_sent,
            policy_dropped: rec.policy_dropped,
            trajectory_hash: format!("{:016x}", rec.hash),
            accepted: rec.accepted.clone(),
            accepted_age: {
                let ages: Vec<u64> = rec.accepted.iter().filter_map(|a| a.2).collect();
                let n = ages.len().max(1) as f64;
                let mean = ages.iter().sum::<u64>() as f64 / n;
                (mean, ages.iter().copied().max().unwrap_or(0))
            },
            trajectory: rec.samples.clone(),
            figures: Vec::new(),
        }
    }
}
