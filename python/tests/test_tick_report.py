"""`python/bench/tick_report.py`, the verdict of `bash firmware-sim/tick.sh`: the targets are
checked on the default side's median over the rounds, and a lost frame or an allocation in any
of its runs fails it."""

import json
import subprocess
import sys
from pathlib import Path

REPORT = Path(__file__).resolve().parents[1] / "bench" / "tick_report.py"


def report(p99: float, superseded: int = 0, allocations: int = 0, budget_us=12) -> dict:
    return {
        "run": {"tick_budget_us": budget_us},
        "tick_us": {"p50": 5.0, "p99": p99, "max": 40.0},
        "deadline_misses": 0,
        "controller": {"superseded": superseded, "late_decodes": 2, "time_cuts": 900},
        "accepted_age": [90.5, 93],
        "allocations_in_loop": allocations,
    }


def verdict(tmp_path: Path, budget: list[dict]) -> subprocess.CompletedProcess:
    for r, run in enumerate(budget, 1):
        (tmp_path / f"budget.{r}.json").write_text(json.dumps(run))
        (tmp_path / f"units.{r}.json").write_text(json.dumps(report(30.0, budget_us=None)))
    return subprocess.run([sys.executable, str(REPORT), str(tmp_path), str(len(budget))],
                          capture_output=True, text=True)


def test_the_median_meets_the_budget_whatever_one_round_did(tmp_path):
    out = verdict(tmp_path, [report(p) for p in (15.0, 90.0, 18.0)])
    assert out.returncode == 0, out.stdout
    assert "| **18.0** |" in out.stdout
    assert "median 0.60, lower in 2 of 3" in out.stdout


def test_a_median_over_budget_a_lost_frame_or_an_allocation_misses(tmp_path):
    out = verdict(tmp_path, [report(p) for p in (21.0, 19.0, 25.0)])
    assert out.returncode == 1
    assert "TARGET MISSED: tick p99 21.0 us" in out.stdout
    out = verdict(tmp_path, [report(15.0), report(15.0, superseded=1), report(15.0)])
    assert out.returncode == 1 and "1 frames superseded" in out.stdout
    out = verdict(tmp_path, [report(15.0, allocations=3)])
    assert out.returncode == 1 and "3 allocations in the loop" in out.stdout
