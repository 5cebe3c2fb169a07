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
from dataclasses import replace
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
    p.add_argument("--execute", type=int, nargs="+", help="evaluate at each of these "
                   "(actions executed per query; default the configuration's)")
    p.add_argument("--nearest", action="store_true", help="also the 1-NN policy over all demos")
    a = p.parse_args()
    # The ablations choose the recipe: they run on the development layouts, never the
    # evaluation seeds of the tables.
    cfg = override(replace(FULL, layouts="dev", curve_fractions=[]), a.set)
    exp = Experiment(cfg, a.work, a.trainer, a.workers)
    exp.collect()
    jobs = [(h, a.fraction, s) for s in cfg.seeds for h in a.heads]
    executes = a.execute or [cfg.execute]
    with ThreadPoolExecutor(a.workers) as pool:
        heads = list(pool.map(lambda j: exp.train(*j), jobs))
        evals = list(pool.map(lambda hx: exp.evaluate(hx[0]["name"], f"head:{hx[0]['path']}",
                                                      execute=hx[1]),
                              [(h, x) for x in executes for h in heads]))
        near = list(pool.map(lambda x: exp.evaluate("nearest", "nearest:all", execute=x),
                             executes if a.nearest else []))
    rows = []
    label = " ".join(a.set) or "baseline"
    for x in executes:
        for h in a.heads:
            got = [(hd, e) for hd, e in zip(heads * len(executes), evals)
                   if hd["head"] == h and e["execute"] == x]
            rates = [e["mean"] for _, e in got]
            mae = [next(iter(hd["val_mae"].values())) for hd, _ in got]
            secs = [hd["seconds"] for hd, _ in got]
            tasks = {t: float(np.mean([e["tasks"][t]["rate"] for _, e in got]))
                     for t in cfg.tasks}
            rows.append({"head": h, "execute": x, "success": rates, "val_mae": mae,
                         "train_seconds": secs, "tasks": tasks})
            print(f"| {label} | execute {x} | {h} | {100 * a.fraction:g}% | "
                  f"{np.mean(rates):.3f} ± {np.std(rates, ddof=1) if len(rates) > 1 else 0:.3f} "
                  f"({', '.join(f'{r:.3f}' for r in rates)}) | {np.mean(mae):.4f} | "
                  f"{np.mean(secs):.0f} s | "
                  + " ".join(f"{v:.2f}" for v in tasks.values()) + " |", flush=True)
        for e in near:
            if e["execute"] == x:
                rows.append({"head": "nearest", "execute": x, "success": [e["mean"]],
                             "tasks": {t: e["tasks"][t]["rate"] for t in cfg.tasks}})
                print(f"| {label} | execute {x} | 1-NN (all demos) | - | {e['mean']:.3f} | - | - | "
                      + " ".join(f"{e['tasks'][t]['rate']:.2f}" for t in cfg.tasks) + " |",
                      flush=True)
    (a.work / "summary.json").write_text(json.dumps({"set": a.set, "fraction": a.fraction,
                                                     "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
