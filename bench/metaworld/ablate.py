"""One variant of the experiment's training recipe at one fraction: train and evaluate closed loop.

For the questions the main table raises (e.g. does the heatmap head close the gap with a wider
sigma or more steps?): the full experiment's configuration with `--set` overrides, only the
heads and seeds asked for, no decoder study and no sanity rows. Same caching and 2-job limit as
`experiment.py`. Prints one markdown row per head and writes `summary.json` in `--work`.

  python ablate.py --work target/metaworld/ablate-sigma0.2 --set sigma=0.2 --heads heatmap
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from experiment import FULL, ROOT, Experiment, override


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--work", type=Path, required=True, help="work folder of this variant")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a Config field of the full experiment")
    p.add_argument("--heads", nargs="+", default=["heatmap", "l1"], choices=["heatmap", "l1"])
    p.add_argument("--fraction", type=float, default=1.0)
    p.add_argument("--trainer", type=Path, default=ROOT / "target" / "release" / "trainer")
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args()
    cfg = override(FULL, a.set)
    exp = Experiment(cfg, a.work, a.trainer, a.workers)
    exp.collect()
    jobs = [(h, a.fraction, s) for s in cfg.seeds for h in a.heads]
    with ThreadPoolExecutor(a.workers) as pool:
        heads = list(pool.map(lambda j: exp.train(*j), jobs))
        evals = list(pool.map(lambda h: exp.evaluate(h["name"], f"head:{h['path']}"), heads))
    rows = []
    for h in a.heads:
        rates = [e["mean"] for hd, e in zip(heads, evals) if hd["head"] == h]
        mae = [next(iter(hd["val_mae"].values())) for hd in heads if hd["head"] == h]
        secs = [hd["seconds"] for hd in heads if hd["head"] == h]
        rows.append({"head": h, "success": rates, "val_mae": mae, "train_seconds": secs})
        print(f"| {' '.join(a.set) or 'baseline'} | {h} | {100 * a.fraction:g}% | "
              f"{np.mean(rates):.3f} ± {np.std(rates, ddof=1) if len(rates) > 1 else 0:.3f} "
              f"({', '.join(f'{r:.3f}' for r in rates)}) | {np.mean(mae):.4f} | "
              f"{np.mean(secs):.0f} s |", flush=True)
    (a.work / "summary.json").write_text(json.dumps({"set": a.set, "fraction": a.fraction,
                                                     "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
