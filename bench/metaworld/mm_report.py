"""Writes MULTIMODAL.md and trajectories.png from a multimodal work folder (`results.json`, and
`mt10.json` when the MT10 rows were run).

Usage: python mm_report.py target/metaworld/multimodal [--out bench/metaworld]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

# A one-sided 95 % t quantile is not what a two-sided interval needs: these are two-sided 0.975.
T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306}


def label(decoder: str | None, chosen: dict[str, Any] | None = None) -> str:
    """The row name of a decoder."""
    if decoder is None:
        return "L1 head"
    kind = decoder.split(":")[0]
    if kind == "topk":
        return f"heatmap, `{decoder}`"
    if kind == "mode":
        return f"heatmap, mode-seeking `{decoder}`"
    if decoder.endswith(":carry"):
        return f"heatmap, chain + carry across chunks `{decoder}`"
    if decoder.endswith(":ensemble"):
        return f"heatmap, chain + carry + ensemble `{decoder}`"
    return f"heatmap, chain over the chunk `{decoder}`"


def _spread(xs: list[float]) -> str:
    a = np.array(xs)
    if len(a) == 1:
        return f"{a[0]:.3f}"
    return f"{a.mean():.3f} ± {a.std(ddof=1):.3f} ({a.min():.2f}-{a.max():.2f})"


def _interval(diffs: list[float]) -> str:
    """Mean paired difference with a two-sided 95 % t interval over the seeds."""
    d = np.array(diffs)
    if len(d) < 2:
        return f"{d.mean():+.3f}"
    half = T975.get(len(d) - 1, 2.0) * d.std(ddof=1) / np.sqrt(len(d))
    return f"{d.mean():+.3f} [{d.mean() - half:+.3f}, {d.mean() + half:+.3f}]"


def _collisions(e: dict[str, Any]) -> float:
    c = [x for t in e["tasks"].values() for x in t["collided"]]
    return float(np.mean(c)) if c else 0.0


def _rows(res: dict[str, Any]) -> list[tuple[str, str | None]]:
    """(head kind, decoder) of every learned row, in the table's order."""
    return [("l1", None)] + [("heatmap", d) for d in res["decoders"]]


def _cells(res: dict[str, Any], layouts: str = "eval"
           ) -> dict[tuple[str, str | None, float], list[dict[str, Any]]]:
    """Per (head kind, decoder, fraction): the evaluations of its seeds, in seed order."""
    heads = {h["name"]: h for h in res["heads"]}
    out: dict[tuple[str, str | None, float], list[dict[str, Any]]] = {}
    for e in res["evals"]:
        h = heads.get(e["name"])
        if h is None or e["layouts"] != layouts:
            continue
        out.setdefault((h["head"], e["decoder"], h["fraction"]), []).append((h["seed"], e))
    return {k: [e for _, e in sorted(v, key=lambda p: p[0])] for k, v in out.items()}


def figure(res: dict[str, Any], out: Path) -> str:
    """Top views of the first evaluation episodes of seed 0, one row per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    suite = res["suite"]
    cells = _cells(res)
    expert = next(e for e in res["evals"] if e["name"] == "expert")
    rows: list[tuple[str, dict[float, dict[str, Any]]]] = [
        ("expert", {f: expert for f in suite["fractions"]})]
    for kind, dec in _rows(res):
        rows.append((label(dec), {f: cells[(kind, dec, f)][0] for f in suite["fractions"]}))
    cols = [(t, f) for f in suite["fractions"] for t in suite["tasks"]]
    fig, axes = plt.subplots(len(rows), len(cols), figsize=(3.0 * len(cols), 2.4 * len(rows)),
                             squeeze=False)
    r_mm = 1000 * res["obstacle"]["radius"]
    for i, (name, by_fraction) in enumerate(rows):
        for j, (task, frac) in enumerate(cols):
            ax = axes[i][j]
            e = by_fraction[frac]["tasks"][task]
            ax.add_patch(plt.Circle((0, 0), r_mm, color="0.6"))
            for k, tr in enumerate(e["trajectories"]):
                p = np.array(tr)
                ok, hit = e["success"][k], e["collided"][k]
                color = "tab:red" if hit else ("tab:green" if ok else "tab:orange")
                ax.plot(p[:, 0], p[:, 1], color=color, lw=1.2)
                ax.plot(p[-1, 0], p[-1, 1], "o", color=color, ms=3)
            ax.set_aspect("equal")
            ax.set_xlim(-200, 200)
            ax.set_ylim(-150, 150)
            ax.tick_params(labelsize=6)
            if i == 0:
                ax.set_title(f"{task}, {100 * frac:g}% demos", fontsize=8)
            if j == 0:
                ax.set_ylabel(name.replace(", ", "\n").replace("`", ""), fontsize=6)
    fig.suptitle("hand paths in the obstacle's frame (mm; toward the goal to the right), "
                 "seed-0 heads, first evaluation layouts: green success, red collision, "
                 "orange timeout", fontsize=8)
    fig.tight_layout()
    name = "trajectories.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def multimodal_section(res: dict[str, Any], fig: str) -> list[str]:
    suite, cells = res["suite"], _cells(res)
    expert = next(e for e in res["evals"] if e["name"] == "expert")
    fr = suite["fractions"]
    rec = res["recipe"]
    lines = [
        "## Setup",
        "",
        f"- Tasks: {', '.join(suite['tasks'])} (`detour.py`): a virtual column of radius "
        f"{1000 * res['obstacle']['radius']:.0f} mm halfway between the hand's start (reach) or "
        f"the puck's (pick-place) and the goal; the expert (MetaWorld's scripted policy) detours "
        f"through a waypoint {1000 * res['obstacle']['offset']:.0f} mm left or right of it, the "
        "side drawn at random per episode; a step into the column ends the episode as a "
        "collision. The observation (39-D, the column's center, the task one-hot: 51-D) does "
        "not say which side.",
        f"- Demonstrations: {suite['demos']} successful DART-noised episodes per task "
        f"(noise {rec['noise']}, {res['collect']['samples']} samples, "
        f"{res['collect']['left']} of {res['collect']['episodes']} episodes detour left); "
        f"fractions {', '.join(f'{100 * f:g}%' for f in fr)} of the training episodes.",
        f"- Heads: `experiment.py`'s recipe as it stands (the budget rule: at most "
        f"{rec['steps']} steps, stop after {rec.get('patience', '-')} validations every "
        f"{rec.get('eval_every', '-')} steps without a better validation MAE, best weights kept; "
        f"`--batch {rec['batch']} --lr {rec['lr']} --hidden {rec['hidden']} --blocks "
        f"{rec['blocks']}`, heatmap `--trans-grid {rec['trans_grid']} --sigma {rec['sigma']}`; "
        f"standardized features: {rec.get('standardize', False)}), training seeds "
        f"{suite['seeds']}.",
        f"- Closed loop through `trainer serve --replan {rec['execute']}` and openpi-client: "
        f"{suite['eval_episodes']} evaluation layouts per task (seeds from 1,000,000), "
        f"{rec['execute']} of each {rec['chunk']}-action chunk executed; the first query of "
        "an episode carries `reset`.",
        f"- Decoder parameters, chosen before any evaluation layout was run, on "
        f"{suite['dev_episodes']} development layouts per task (seeds from 3,000,000) with the "
        f"{100 * fr[0]:g}% seed-{suite['seeds'][0]} heatmap head, best mean success (ties to the "
        f"first): radius {res['chosen']['radius']} among {suite['radii']}, then S "
        f"{res['chosen']['smooth']} among {suite['smooths']}; k = {suite['k']}, T = 1.",
        "",
        "## Results",
        "",
        "Success (mean ± std over seeds, min-max), collisions (share of episodes that entered "
        "the column between the two modes), and success relative to the expert:",
        "",
        "| policy | " + " | ".join(f"success {100 * f:g}% | collisions {100 * f:g}% | "
                                  f"/ expert {100 * f:g}%" for f in fr) + " |",
        "|---|" + "---:|---:|---:|" * len(fr),
    ]
    ex = expert["mean"]
    lines.append("| expert | " + " | ".join(f"{ex:.3f} | {_collisions(expert):.3f} | 1.00"
                                             for _ in fr) + " |")
    for kind, dec in _rows(res):
        cellsf = []
        for f in fr:
            es = cells[(kind, dec, f)]
            rates = [e["mean"] for e in es]
            cellsf.append(f"{_spread(rates)} | {np.mean([_collisions(e) for e in es]):.3f} | "
                          f"{np.mean(rates) / ex:.2f}")
        lines.append(f"| {label(dec)} | " + " | ".join(cellsf) + " |")
    lines += ["", f"![trajectories]({fig})", "", "### Against `topk:10:1.0`", "",
              "Paired by training seed (same head), mean difference in success with a 95 % t "
              "interval over the seeds; failures removed = 1 - failures / topk's failures:", "",
              "| decoder | " + " | ".join(f"Δ success {100 * f:g}% | failures removed "
                                         f"{100 * f:g}%" for f in fr) + " |",
              "|---|" + "---:|---:|" * len(fr)]
    new = [d for d in res["decoders"] if d != "topk:10:1.0"]
    verdict = []
    for dec in new:
        row = []
        for f in fr:
            base = cells[("heatmap", "topk:10:1.0", f)]
            mine = cells[("heatmap", dec, f)]
            diffs = [m["mean"] - b["mean"] for m, b in zip(mine, base)]
            fb, fm = 1 - np.mean([b["mean"] for b in base]), 1 - np.mean([m["mean"] for m in mine])
            removed = 1 - fm / fb if fb > 0 else float("nan")
            row.append(f"{_interval(diffs)} | {removed:.2f}")
        lines.append(f"| {label(dec)} | " + " | ".join(row) + " |")
    lines += ["", "### The issue's targets, as measured", ""]
    for f in fr:
        base = cells[("heatmap", "topk:10:1.0", f)]
        fb = 1 - np.mean([b["mean"] for b in base])
        best = max(new, key=lambda d: np.mean([e["mean"] for e in cells[("heatmap", d, f)]]))
        es = cells[("heatmap", best, f)]
        rate = float(np.mean([e["mean"] for e in es]))
        coll = float(np.mean([_collisions(e) for e in es]))
        removed = 1 - (1 - rate) / fb if fb > 0 else float("nan")
        checks = [("success >= 0.95 x expert", rate >= 0.95 * ex, f"{rate:.3f} vs "
                   f"{0.95 * ex:.3f}"),
                  ("removes >= half of topk's failures", removed >= 0.5, f"{removed:.2f}"),
                  ("collisions < 5 % of episodes", coll < 0.05, f"{coll:.3f}")]
        verdict.append(f"- {100 * f:g}% data, best new decoder `{best}`: " + "; ".join(
            f"{n}: {'met' if ok else 'MISSED'} ({v})" for n, ok, v in checks))
    lines += verdict
    lines += ["", "### Per task (mean over seeds)", "",
              "| policy | " + " | ".join(f"{t} {100 * f:g}%" for f in fr for t in suite["tasks"])
              + " |", "|---|" + "---:|" * (len(fr) * len(suite["tasks"]))]
    lines.append("| expert | " + " | ".join(f"{expert['tasks'][t]['rate']:.2f}" for _ in fr
                                           for t in suite["tasks"]) + " |")
    for kind, dec in _rows(res):
        vals = [np.mean([e["tasks"][t]["rate"] for e in cells[(kind, dec, f)]])
                for f in fr for t in suite["tasks"]]
        lines.append(f"| {label(dec)} | " + " | ".join(f"{v:.2f}" for v in vals) + " |")
    lines += ["", "### Development layouts (the parameter choice)", "",
              "| decoder | success |", "|---|---:|"]
    lines += [f"| `{e['decoder']}` | {e['mean']:.3f} |" for e in res["dev"]]
    lines += ["", f"Timings: this invocation {res['total_seconds'] / 60:.1f} min (training "
              f"{res['train_seconds'] / 60:.1f}, choosing {res['tune_seconds'] / 60:.1f}; jobs "
              "an earlier invocation finished in the work folder are reused, not rerun) on "
              f"{res['machine']['cores']} cores ({res['machine']['cpu']}), load average at the "
              f"end {res['load'][0]:.2f}. {_job_time(res)}"]
    return lines


def _job_time(res: dict[str, Any]) -> str:
    """The jobs' own times, whichever invocation ran them (results written before they were
    recorded have none)."""
    js = res.get("job_seconds")
    if js is None:
        return ""
    return (f"The jobs' own times, whenever they ran: trainings {js['train'] / 60:.1f} min, "
            f"evaluations {js['eval'] / 60:.1f} min of one worker each.")


def mt10_section(mt: dict[str, Any]) -> list[str]:
    by: dict[str, list[tuple[int, dict[str, Any]]]] = {}
    heads = {h["name"]: h for h in mt["heads"]}
    for e in mt["evals"]:
        by.setdefault(e["decoder"], []).append((heads[e["name"]]["seed"], e))
    for v in by.values():
        v.sort(key=lambda p: p[0])
    base = [e["mean"] for _, e in by["topk:10:1.0"]]
    n = sum(len(t["success"]) for t in by["topk:10:1.0"][0][1]["tasks"].values())
    se = float(np.mean([np.sqrt(b * (1 - b) / n) for b in base]))
    rec = mt["recipe"]
    lines = ["## The same decoders on MT10", "",
             f"`experiment.py`'s recipe (`--steps {rec['steps']}`, MT10, 100 % of the "
             f"demonstrations), heatmap heads of seeds {[s for s, _ in by['topk:10:1.0']]}, "
             f"the MT10 protocol ({rec['eval_episodes']} evaluation layouts per task, "
             f"{rec['execute']} actions per query, `trainer serve --replan {rec['execute']}`); "
             "the decoders' parameters are those the multimodal suite chose"
             + (f"; the heads are those `experiment.py` trained in `{mt['heads_from']}`"
                if mt.get("heads_from") else "") + ". One evaluation's "
             f"binomial s.e. is about {se:.3f}.", "",
             "| decoder | MT10 success (mean ± std over seeds) | Δ vs topk (paired) | "
             "within one s.e. |", "|---|---:|---:|---|"]
    for dec, es in by.items():
        rates = [e["mean"] for _, e in es]
        diffs = [r - b for r, b in zip(rates, base)]
        within = abs(float(np.mean(diffs))) <= se or float(np.mean(diffs)) >= 0
        lines.append(f"| `{dec}` | {_spread(rates)} | {_interval(diffs)} | "
                     f"{'-' if dec == 'topk:10:1.0' else ('yes' if within else 'NO')} |")
    lines += ["", f"Whole MT10 part: this invocation {mt['total_seconds'] / 60:.1f} min. "
              + _job_time(mt)]
    return lines


def write(work: Path, out: Path) -> None:
    """MULTIMODAL.md (and its figure) into `out` from the results in `work`."""
    out.mkdir(parents=True, exist_ok=True)
    res = json.loads((work / "results.json").read_text())
    lines = ["# Multimodal demonstrations: mode-seeking and temporally coherent decoding", "",
             "Generated by `bash bench/metaworld/run.sh --suite multimodal` (`multimodal.py`, "
             "then `mm_report.py`); the tasks are in `detour.py`, the decoders in "
             "`core/src/mode.rs` and `core/src/coherence.rs`; the reading of the numbers is in "
             "the repository's README (closed loop).", ""]
    lines += multimodal_section(res, figure(res, out))
    if (work / "mt10.json").is_file():
        lines += [""] + mt10_section(json.loads((work / "mt10.json").read_text()))
    (out / "MULTIMODAL.md").write_text("\n".join(lines) + "\n")


def check_quick(work: Path) -> None:
    """The quick mode's end-to-end checks; raises naming the first that fails."""
    res = json.loads((work / "results.json").read_text())
    expert = next(e for e in res["evals"] if e["name"] == "expert")
    if expert["mean"] < 0.8 or _collisions(expert) > 0:
        raise RuntimeError(f"the multimodal expert succeeds {expert['mean']:.2f} with "
                           f"{_collisions(expert):.2f} collisions: the task is broken")
    want = len(res["heads"]) // 2 * (len(res["decoders"]) + 1) + 1
    if len([e for e in res["evals"] if e["layouts"] == "eval"]) != want:
        raise RuntimeError("not every row was evaluated")
    for e in res["evals"]:
        if not 0.0 <= e["mean"] <= 1.0 or e["queries"] <= 0:
            raise RuntimeError(f"evaluation {e['name']} {e['decoder']}: bad result")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("work", type=Path, help="the multimodal work folder")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    a = p.parse_args()
    write(a.work, a.out)


if __name__ == "__main__":
    main()
