"""Writes RESULTS.md and the PNG charts from an experiment's `results.json`.

Usage: python report.py target/metaworld/full/results.json [--out bench/metaworld]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

HEADS = ("heatmap", "l1")
LABEL = {"heatmap": "heatmap head", "l1": "L1 head"}
COLOR = {"heatmap": "tab:blue", "l1": "tab:orange"}


def _evals(res: dict[str, Any]) -> dict[tuple[str, str | None], dict[str, Any]]:
    return {(e["name"], e["decoder"]): e for e in res["evals"]}


def _cells(res: dict[str, Any]) -> dict[tuple[str, float], list[dict[str, Any]]]:
    """Per (head, fraction): the default-decoder evaluations of its training seeds."""
    ev = _evals(res)
    out: dict[tuple[str, float], list[dict[str, Any]]] = {}
    for h in res["heads"]:
        out.setdefault((h["head"], h["fraction"]), []).append(ev[(h["name"], None)])
    return out


def _spread(xs: list[float]) -> str:
    """`mean ± std (min-max)` over seeds; the sample std (ddof 1)."""
    a = np.array(xs)
    if len(a) == 1:
        return f"{a[0]:.3f}"
    return f"{a.mean():.3f} ± {a.std(ddof=1):.3f} ({a.min():.2f}-{a.max():.2f})"


def _se(p: float, n: int) -> float:
    """Binomial standard error of a success rate over n episodes."""
    return float(np.sqrt(max(p * (1 - p), 0.0) / n))


def charts(res: dict[str, Any], out: Path) -> list[str]:
    """Writes the PNG charts into `out`; returns their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg, cells, ev = res["config"], _cells(res), _evals(res)
    fr = sorted(cfg["fractions"])
    names = []

    fig, ax = plt.subplots(figsize=(6, 4))
    for h in HEADS:
        m = [np.mean([e["mean"] for e in cells[(h, f)]]) for f in fr]
        lo = [np.min([e["mean"] for e in cells[(h, f)]]) for f in fr]
        hi = [np.max([e["mean"] for e in cells[(h, f)]]) for f in fr]
        ax.plot([100 * f for f in fr], m, "o-", color=COLOR[h], label=LABEL[h])
        ax.fill_between([100 * f for f in fr], lo, hi, color=COLOR[h], alpha=0.2)
    for name, style in (("expert-labels", "k--"), ("zero", "k:")):
        ax.axhline(ev[(name, None)]["mean"], ls=style[1:], color="k", lw=1, label=name)
    ax.set_xscale("log")
    ax.minorticks_off()
    ax.set_xticks([100 * f for f in fr], [f"{100 * f:g}%" for f in fr])
    ax.set_xlabel("fraction of the demonstrations (per task)")
    ax.set_ylabel("mean success over tasks")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"MetaWorld closed loop, mean and min-max over {len(cfg['seeds'])} seeds")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "success_vs_fraction.png", dpi=110)
    plt.close(fig)
    names.append("success_vs_fraction.png")

    tasks = cfg["tasks"]
    full = max(fr)
    fig, ax = plt.subplots(figsize=(9, 4))
    x = np.arange(len(tasks))
    for i, h in enumerate(HEADS):
        rates = [[e["tasks"][t]["rate"] for e in cells[(h, full)]] for t in tasks]
        ax.bar(x + (i - 0.5) * 0.38, [np.mean(r) for r in rates], 0.38, color=COLOR[h],
               yerr=[np.std(r) for r in rates], capsize=2, label=LABEL[h])
    ax.plot(x, [ev[("expert-labels", None)]["tasks"][t]["rate"] for t in tasks], "k_", ms=14,
            label="expert-labels")
    ax.set_xticks(x, [t.removesuffix("-v3") for t in tasks], rotation=30, ha="right",
                  fontsize=8)
    ax.set_ylabel("success")
    ax.set_ylim(0, 1.25)
    ax.set_yticks(np.linspace(0, 1, 6))
    ax.set_title(f"per task at {100 * full:g}% of the demonstrations (mean, std over seeds)")
    ax.legend(fontsize=8, ncol=3, loc="upper center")
    fig.tight_layout()
    fig.savefig(out / "per_task.png", dpi=110)
    plt.close(fig)
    names.append("per_task.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    decs = res["decoders"]
    rates = [_decoder_eval(res, d)["mean"] for d in decs]
    n = len(tasks) * cfg["eval_episodes"]
    ax.bar(range(len(decs)), rates, yerr=[_se(r, n) for r in rates], capsize=2,
           color=COLOR["heatmap"])
    ax.set_xticks(range(len(decs)), decs, rotation=40, ha="right", fontsize=8)
    ax.set_ylabel("mean success over tasks")
    ax.set_ylim(0, 1.05)
    ax.set_title(f"decoders, closed loop, one head ({res['decoder_head']}); bars: binomial s.e.")
    fig.tight_layout()
    fig.savefig(out / "decoders.png", dpi=110)
    plt.close(fig)
    names.append("decoders.png")
    return names


def _decoder_eval(res: dict[str, Any], decoder: str) -> dict[str, Any]:
    ev = _evals(res)
    key = None if decoder == res["default_decoder"] else decoder
    return ev[(res["decoder_head"], key)]


def markdown(res: dict[str, Any], pngs: list[str]) -> str:
    """RESULTS.md."""
    cfg, cells, ev = res["config"], _cells(res), _evals(res)
    col = res["collect"]
    heads = {(h["head"], h["fraction"], h["seed"]): h for h in res["heads"]}
    fr = sorted(cfg["fractions"], reverse=True)
    n_eval = len(cfg["tasks"]) * cfg["eval_episodes"]
    evals_s = [e["seconds"] for e in res["evals"] if e["name"] not in ("expert", "expert-labels",
                                                                        "zero")]
    train_s = {h: [x["seconds"] for x in res["heads"] if x["head"] == h] for h in HEADS}
    train_eps = {f: heads[("heatmap", f, cfg["seeds"][0])]["train_samples"] for f in fr}
    v = res["versions"]
    L = [
        "# MetaWorld MT10: heatmap head vs L1 head, closed loop",
        "",
        "Generated by `bash bench/metaworld/run.sh` (`experiment.py` then `report.py`); "
        f"total {res['total_seconds'] / 60:.1f} min on {res['machine']['cores']} cores "
        f"({res['machine']['cpu']}), 2 jobs at a time. MetaWorld {v['metaworld']}, "
        f"mujoco {v['mujoco']}, gymnasium {v['gymnasium']}, numpy {v['numpy']}, "
        f"openpi-client {v['openpi-client']}. Reading of the numbers, the ablations tried "
        "and the conventions: [README.md](README.md).",
        "",
        "## Setup",
        "",
        f"- Demonstrations: MetaWorld's scripted experts on {len(cfg['tasks'])} tasks, "
        f"{cfg['demos']} successful episodes per task from consecutive layout seeds from 0 "
        f"({col['samples']} samples, collected in {col['wall_seconds']:.0f} s), DART noise: "
        f"N(0, {cfg['noise']}^2) on the executed xyz; labels are the clean expert actions.",
        f"- Feature: the 39-D observation and the MT10 one-hot task id (49-D); label: the next "
        f"T = {cfg['chunk']} clean expert actions at the visited states, xyz clipped to "
        "[-1, 1], gripper -1 open / 0.6 close.",
        f"- Both heads: `--hidden {cfg['hidden']} --blocks {cfg['blocks']} --steps "
        f"{cfg['steps']} --batch {cfg['batch']} --lr {cfg['lr']} --schedule constant "
        f"--val-fraction {cfg['val_fraction']}`, one thread each; heatmap: `--trans-grid "
        f"{cfg['trans_grid']} --trans-hidden {cfg['trans_hidden']} --sigma {cfg['sigma']}`, "
        f"decoder `{res['default_decoder']}`. Validation holds out "
        f"{round(cfg['demos'] * cfg['val_fraction'])} episodes per task (seeded per training "
        "seed); the fraction is of the remaining episodes, per task (`--fraction`).",
        f"- Closed loop: {cfg['eval_episodes']} evaluation seeds per task (from 1,000,000, "
        f"disjoint from the demonstrations), the first {cfg['execute']} actions of each "
        "chunk executed open loop, then the policy is re-queried through `trainer serve` "
        "(openpi websocket protocol, `openpi-client`); success = the env's `success` within "
        "500 steps.",
        f"- Spread: mean ± sample std (min-max) over the training seeds {cfg['seeds']}; one "
        f"evaluation's binomial s.e. is at most {_se(0.5, n_eval):.3f} ({n_eval} episodes).",
        "",
        "## Sanity rows",
        "",
        "| policy | MT10 mean success |",
        "|---|---:|",
        f"| expert (raw MetaWorld policy) | {ev[('expert', None)]['mean']:.3f} |",
        f"| expert as labels (clipped, binary gripper) | "
        f"{ev[('expert-labels', None)]['mean']:.3f} |",
        f"| trivial (zero action) | {ev[('zero', None)]['mean']:.3f} |",
        "",
        "## Success vs demonstrations",
        "",
        "| fraction | train samples | heatmap head | L1 head | heatmap - L1 | val MAE heatmap "
        "| val MAE L1 |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for f in fr:
        hm = [e["mean"] for e in cells[("heatmap", f)]]
        l1 = [e["mean"] for e in cells[("l1", f)]]
        mae = {h: np.mean([next(iter(heads[(h, f, s)]["val_mae"].values()))
                           for s in cfg["seeds"]]) for h in HEADS}
        L.append(f"| {100 * f:g}% | {train_eps[f]} | {_spread(hm)} | {_spread(l1)} | "
                 f"{np.mean(hm) - np.mean(l1):+.3f} | {mae['heatmap']:.4f} | {mae['l1']:.4f} |")
    L += ["", "Val MAE: mean absolute error of the default decoder over x, y, z in robot units "
          "(= normalized units here: q01/q99 are -1/1) on the held-out episodes, mean over "
          "seeds.", ""]
    L += [f"![{p}]({p})" for p in pngs[:1]]
    L += ["", "## Per task (mean over seeds)", "",
          "| task | expert | " + " | ".join(f"{LABEL[h]} {100 * f:g}%" for f in fr
                                             for h in HEADS) + " |",
          "|---|---:|" + "---:|" * (2 * len(fr))]
    for t in cfg["tasks"]:
        row = [f"{np.mean([e['tasks'][t]['rate'] for e in cells[(h, f)]]):.2f}"
               for f in fr for h in HEADS]
        L.append(f"| {t} | {ev[('expert-labels', None)]['tasks'][t]['rate']:.2f} | "
                 + " | ".join(row) + " |")
    L += ["", f"![{pngs[1]}]({pngs[1]})", "",
          f"## Decoders, closed loop (head `{res['decoder_head']}`)", "",
          "| decoder | MT10 mean success | ± s.e. | val MAE (xyz) |", "|---|---:|---:|---:|"]
    main = next(h for h in res["heads"] if h["name"] == res["decoder_head"])
    for d in res["decoders"]:
        r = _decoder_eval(res, d)["mean"]
        L.append(f"| `{d}` | {r:.3f} | {_se(r, n_eval):.3f} | {main['val_mae'][d]:.4f} |")
    L += ["", f"![{pngs[2]}]({pngs[2]})", "", "## Timings", "",
          f"- collection: {col['wall_seconds']:.0f} s; training (one thread, wall, mean): "
          + ", ".join(f"{LABEL[h]} {np.mean(train_s[h]):.0f} s" for h in HEADS)
          + f"; all trainings {res['train_seconds'] / 60:.1f} min with 2 at a time",
          f"- one closed-loop evaluation of a head: {np.mean(evals_s):.0f} s mean "
          f"({np.min(evals_s):.0f}-{np.max(evals_s):.0f} s); server query median "
          f"{np.median([e['query_ms_median'] for e in res['evals'] if e['name'] not in ('expert', 'expert-labels', 'zero')]):.2f} ms",
          f"- whole run: {res['total_seconds'] / 60:.1f} min", ""]
    return "\n".join(L)


def write(res: dict[str, Any], out: Path) -> None:
    """Writes RESULTS.md and the charts into `out`."""
    out.mkdir(parents=True, exist_ok=True)
    pngs = charts(res, out)
    (out / "RESULTS.md").write_text(markdown(res, pngs))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", type=Path, help="results.json of experiment.py")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    a = p.parse_args()
    write(json.loads(a.results.read_text()), a.out)


if __name__ == "__main__":
    main()
