//! Runs inputs through a fuzz target's checks without libFuzzer, to debug a crash artifact on
//! any toolchain: `replay TARGET FILE_OR_DIR...`.

use std::path::Path;
use std::process::ExitCode;

use actionmap_fuzz_harness::{run, TARGETS};

fn replay(target: &str, path: &Path, count: &mut usize) -> std::io::Result<()> {
    if path.is_dir() {
        let mut entries: Vec<_> = std::fs::read_dir(path)?.collect::<Result<_, _>>()?;
        entries.sort_by_key(|e| e.path());
        for e in entries {
            replay(target, &e.path(), count)?;
        }
    } else {
        run(target, &std::fs::read(path)?);
        *count += 1;
    }
    Ok(())
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some((target, paths)) = args
        .split_first()
        .filter(|(t, _)| TARGETS.contains(&t.as_str()))
    else {
        eprintln!("usage: replay {{{}}} FILE_OR_DIR...", TARGETS.join("|"));
        return ExitCode::FAILURE;
    };
    let mut count = 0;
    for p in paths {
        if let Err(e) = replay(target, Path::new(p), &mut count) {
            eprintln!("replay: {p}: {e}");
            return ExitCode::FAILURE;
        }
    }
    println!("{target}: {count} inputs ran clean");
    ExitCode::SUCCESS
}
