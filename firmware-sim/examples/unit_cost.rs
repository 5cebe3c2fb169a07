//! What one decode unit of each kind costs on this CPU: a synthetic 8-slot logits frame of the
//! host simulator's grid (default 48x48x24) decoded unit by unit, as the controller does, each
//! unit timed; prints the units per frame and per kind the median, p99 and total time.
//!
//! ```sh
//! cargo run --release -p firmware-sim --example unit_cost -- [GRID [CONFIDENCE_BINS [DECODE_BINS]]] [--portable]
//! ```

use std::time::Instant;

use actionmap_controller::job::{confidence_decoder, Ctx, Job, Progress, UnitKind};
use actionmap_controller::{Frame, UnitSize};
use actionmap_core::{synth, ChunkModes, TopK};
use actionmap_host::kernels::Dispatch;
use firmware_sim::sim_policy::{synthetic_spec, Input, SimPolicy, Source};

const FRAMES: usize = 20;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let grid: Vec<usize> = args
        .first()
        .map_or("48x48x24", String::as_str)
        .split('x')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    let grid: [usize; 3] = grid.try_into().map_err(|_| "grid: NXxNYxNZ")?;
    let mut unit = UnitSize::default();
    if let Some(b) = args.get(1).filter(|a| !a.starts_with('-')) {
        unit.confidence_bins = b.parse()?;
    }
    if let Some(b) = args.get(2).filter(|a| !a.starts_with('-')) {
        unit.decode_bins = b.parse()?;
    }
    let kernels = if args.iter().any(|a| a == "--portable") {
        Dispatch::Portable
    } else {
        Dispatch::detect()
    };
    let spec = synthetic_spec(grid, 8)?;
    let source = Source::Synthetic {
        rng: synth::Rng::new(1),
        goal_ticks: 3000,
    };
    let mut policy = SimPolicy::new(source, spec.clone());
    let mut data = vec![0.0f32; policy.frame_len(Input::Logits)];
    let decoder = spec.decoder;
    let confidence = confidence_decoder(&decoder);
    let mut topk = Box::new(TopK::<16, 256>::new());
    let mut modes = Box::new(ChunkModes::new());
    let mut work: [f32; 0] = [];
    let mut ns: [Vec<u64>; 4] = Default::default();
    let mut units_per_frame = Vec::new();
    // Decode units by their place in their branch's run of decode units (maxima, ranking,
    // visits, the point).
    let mut by_place: Vec<Vec<u64>> = Vec::new();
    for f in 0..FRAMES {
        let pose = [0.01 * f as f32, 0.0, 0.0, 0.0, 0.0, 0.0];
        let payload = policy.fill(100 * f as u64, &pose, Input::Logits, &mut data)?;
        let frame = Frame {
            seq: f as u32 + 1,
            obs_tick: 0,
            payload,
            data: &mut data,
        };
        let mut job = Job::new(frame, &spec, false).map_err(|(r, _)| format!("{r:?}"))?;
        let mut n = 0;
        let mut place = 0;
        loop {
            let kind = job.next_kind();
            let mut ctx = Ctx {
                spec: &spec,
                head: None,
                decoder: &decoder,
                confidence: &confidence,
                topk: &mut topk,
                unit,
                work: &mut work,
                modes: &mut modes,
                anchor: None,
                kernels: &kernels,
            };
            let t = Instant::now();
            let p = job.unit(&mut ctx);
            let dt = t.elapsed().as_nanos() as u64;
            ns[kind as usize].push(dt);
            if kind == UnitKind::Decode {
                if by_place.len() <= place {
                    by_place.push(Vec::new());
                }
                by_place[place].push(dt);
                place += 1;
            } else {
                place = 0;
            }
            n += 1;
            match p {
                Progress::Pending => {}
                Progress::Done(_) => break,
                Progress::Failed(r) => return Err(format!("{r:?}").into()),
            }
        }
        units_per_frame.push(n);
    }
    println!(
        "{}x{}x{} {} kernels, {unit:?}: units per frame {:?}",
        grid[0],
        grid[1],
        grid[2],
        kernels.name(),
        &units_per_frame[..4]
    );
    let kinds = [
        UnitKind::Forward,
        UnitKind::Decode,
        UnitKind::Confidence,
        UnitKind::Chain,
    ];
    for (k, v) in kinds.iter().zip(ns.iter_mut()) {
        if v.is_empty() {
            continue;
        }
        v.sort_unstable();
        let total: u64 = v.iter().sum();
        println!(
            "{k:?}: {} units/frame, median {:.2} us, p99 {:.2} us, max {:.2} us, {:.1} us/frame",
            v.len() / FRAMES,
            v[v.len() / 2] as f64 / 1e3,
            v[v.len() * 99 / 100] as f64 / 1e3,
            v[v.len() - 1] as f64 / 1e3,
            total as f64 / 1e3 / FRAMES as f64
        );
    }
    let medians: Vec<String> = by_place
        .iter_mut()
        .map(|v| {
            v.sort_unstable();
            format!("{:.2}", v[v.len() / 2] as f64 / 1e3)
        })
        .collect();
    println!("decode units by place, median us: {}", medians.join(" "));
    Ok(())
}
