//! Writes the firmware's embedded data: a small heatmap head trained by the trainer on its
//! bundled synthetic reaching set, and a few of that set's held-out observations.
//!
//! ```sh
//! cargo run --release -p actionmap-cli --bin make-mcu-data   # -> firmware-sim/scenario/data/
//! ```
//!
//! The outputs are committed (the firmware embeds them with `include_bytes!`); this command
//! documents and reproduces them: the trainer is deterministic for a seed.

use std::path::PathBuf;
use std::process::ExitCode;

use actionmap_firmware_scenario::OBSERVATIONS;
use actionmap_host::synthetic::Synthetic;
use actionmap_host::Dataset;
use actionmap_trainer::{fit, FitConfig, TrainError};
use clap::Parser;

/// Trains the firmware's head and extracts its stored observations.
#[derive(Parser)]
struct Args {
    /// Output folder.
    #[arg(short, long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/../firmware-sim/scenario/data"))]
    out: PathBuf,
    /// Optimizer steps.
    #[arg(long, default_value_t = 400)]
    steps: usize,
}

fn run(a: &Args) -> Result<(), TrainError> {
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../target/data/firmware-sim/synthetic-reach.safetensors");
    let io = |path: &PathBuf| {
        let path = path.clone();
        move |source| TrainError::Io { path, source }
    };
    if let Some(dir) = data.parent() {
        std::fs::create_dir_all(dir).map_err(io(&data))?;
    }
    Synthetic::default().write(&data)?;
    let ds = Dataset::open(&data)?;
    let cfg = FitConfig {
        steps: a.steps,
        trans_grid: [16, 16, 8],
        hidden: 32,
        blocks: 1,
        trans_hidden: 32,
        rot_hidden: 8,
        eval_every: 0,
        quiet: true,
        seed: 5,
        ..FitConfig::default()
    };
    let fitted = fit(&ds, &cfg)?;
    std::fs::create_dir_all(&a.out).map_err(io(&a.out))?;
    let head = a.out.join("head.amap");
    fitted.model.write(&head)?;
    // Consecutive held-out observations of one episode: what the robot would see.
    let val = &fitted.split.val;
    let first = *val
        .first()
        .ok_or_else(|| TrainError::Config("no validation samples".into()))?;
    let episode = ds.episode[first];
    let picks: Vec<usize> = val
        .iter()
        .copied()
        .filter(|&i| ds.episode[i] == episode)
        .step_by(4)
        .take(OBSERVATIONS)
        .collect();
    if picks.len() < OBSERVATIONS {
        return Err(TrainError::Config(format!(
            "episode {episode} has fewer than {OBSERVATIONS} usable observations"
        )));
    }
    let mut bytes = Vec::new();
    let mut row = vec![0.0f32; ds.feature_row_len()];
    for &i in &picks {
        ds.features_of(i, &mut row);
        bytes.extend(row.iter().flat_map(|v| v.to_le_bytes()));
    }
    let features = a.out.join("features.f32");
    std::fs::write(&features, &bytes).map_err(io(&features))?;
    println!(
        "wrote {} ({} parameters) and {} (samples {picks:?} of episode {episode})",
        head.display(),
        fitted.model.params.len(),
        features.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    actionmap_host::pipe::default_sigpipe();
    let a = Args::parse();
    match run(&a) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
