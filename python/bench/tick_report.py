"""The table of `bash firmware-sim/tick.sh`: each side's runs and medians, the paired ratios,
and the targets checked on the default side (exit 1 when one is missed).

Usage: python3 python/bench/tick_report.py DIR ROUNDS (DIR holds SIDE.ROUND.json reports).
"""

import json
import statistics
import sys
from pathlib import Path

P99_BUDGET_US = 20.0
SIDES = ("budget", "units")


def load(folder: Path, side: str, rounds: int) -> list[dict]:
    return [json.loads((folder / f"{side}.{r}.json").read_text()) for r in range(1, rounds + 1)]


def name(runs: list[dict]) -> str:
    """The side's label, from the budget its reports say it ran with (none: the count alone)."""
    us = runs[0]["run"]["tick_budget_us"]
    if us is None:
        return "the unit-count pace alone (`--tick-budget-us 0`)"
    return f"default: no unit started after {us} us (`--tick-budget-us {us}`)"


def row(name: str, runs: list[dict]) -> str:
    p99 = [r["tick_us"]["p99"] for r in runs]
    p50 = [r["tick_us"]["p50"] for r in runs]
    c = [r["controller"] for r in runs]
    cells = [
        name,
        ", ".join(f"{v:.1f}" for v in p99),
        f"**{statistics.median(p99):.1f}**",
        f"{statistics.median(p50):.1f}",
        f"{statistics.median(r['tick_us']['max'] for r in runs):.0f}",
        ", ".join(str(r["deadline_misses"]) for r in runs),
        str(sum(x["superseded"] for x in c)),
        str(sum(x["late_decodes"] for x in c)),
        f"{statistics.median(x['time_cuts'] for x in c):.0f}",
        f"{statistics.median(r['accepted_age'][0] for r in runs):.1f}",
        str(max(r["allocations_in_loop"] for r in runs)),
    ]
    return "| " + " | ".join(cells) + " |"


def main() -> int:
    folder, rounds = Path(sys.argv[1]), int(sys.argv[2])
    runs = {side: load(folder, side, rounds) for side in SIDES}
    print(
        "| pace | tick p99 by round (us) | median p99 | median p50 | median max | deadline "
        "misses | frames superseded | decoded late | ticks cut (median) | chunk age (ticks) "
        "| allocations |"
    )
    print("|---|---|---:|---:|---:|---|---:|---:|---:|---:|---:|")
    for side in SIDES:
        print(row(name(runs[side]), runs[side]))
    ratios = [
        b["tick_us"]["p99"] / u["tick_us"]["p99"] for b, u in zip(runs["budget"], runs["units"])
    ]
    lower = sum(r < 1.0 for r in ratios)
    print(
        f"\np99 default / unit-count pace, by round: {', '.join(f'{r:.2f}' for r in ratios)}; "
        f"median {statistics.median(ratios):.2f}, lower in {lower} of {rounds}"
    )
    mine = runs["budget"]
    p99 = statistics.median(r["tick_us"]["p99"] for r in mine)
    missed = []
    if p99 > P99_BUDGET_US:
        missed.append(f"tick p99 {p99:.1f} us, the median of {rounds} runs (> {P99_BUDGET_US} us)")
    lost = sum(r["controller"]["superseded"] for r in mine)
    if lost:
        missed.append(f"{lost} frames superseded before they were decoded")
    allocs = max(r["allocations_in_loop"] for r in mine)
    if allocs:
        missed.append(f"{allocs} allocations in the loop")
    for m in missed:
        print(f"TARGET MISSED: {m}")
    if not missed:
        print(
            f"All targets met: tick p99 {p99:.1f} us <= {P99_BUDGET_US} us on the median of "
            f"{rounds} runs, no frame superseded, no allocation in the loop."
        )
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
