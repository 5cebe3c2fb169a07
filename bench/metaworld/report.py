"""Writes RESULTS.md and the PNG charts from the experiment's `results.json` (one per regime).

Usage: python report.py target/metaworld/full-onehot/results.json
       target/metaworld/full-state/results.json [--out bench/metaworld]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

HEADS = ("heatmap", "l1")
LABEL = {"heatmap": "heatmap head", "l1": "L1 head", "nearest": "1-NN"}
COLOR = {"heatmap": "tab:blue", "l1": "tab:orange", "nearest": "tab:green"}
SANITY = ("expert", "expert-labels", "zero")
ABLATIONS = Path(__file__).resolve().parent / "ablations.md"


def regime(res: dict[str, Any]) -> str:
    """The regime's name: with the MT10 one-hot, or the state alone."""
    return "one-hot" if res["config"]["one_hot"] else "no one-hot"


def _evals(res: dict[str, Any]) -> dict[tuple[str, str | None], dict[str, Any]]:
    return {(e["name"], e["decoder"]): e for e in res["evals"]}


def _cell(res: dict[str, Any], policy: str, fraction: float) -> list[dict[str, Any]]:
    """The default-decoder evaluations of `policy` (a head or `nearest`) at `fraction`, by seed."""
    ev = _evals(res)
    return [ev[(f"{policy}-f{fraction:g}-s{s}", None)] for s in res["config"]["seeds"]]


def _head(res: dict[str, Any], head: str, fraction: float, seed: int) -> dict[str, Any]:
    return next(h for h in res["heads"]
                if (h["head"], h["fraction"], h["seed"]) == (head, fraction, seed))


def _spread(xs: list[float]) -> str:
    """`mean ± std (min-max)` over seeds; the sample std (ddof 1)."""
    a = np.array(xs)
    if len(a) == 1:
        return f"{a[0]:.3f}"
    return f"{a.mean():.3f} ± {a.std(ddof=1):.3f} ({a.min():.2f}-{a.max():.2f})"


def paired(d: list[float]) -> tuple[float, float, float]:
    """Mean of the paired differences and its 95 % t interval (nan without two pairs)."""
    a = np.array(d, dtype=float)
    if len(a) < 2:
        return float(a.mean()), float("nan"), float("nan")
    half = stats.t.ppf(0.975, len(a) - 1) * a.std(ddof=1) / np.sqrt(len(a))
    return float(a.mean()), float(a.mean() - half), float(a.mean() + half)


def _ci(d: list[float]) -> str:
    m, lo, hi = paired(d)
    return f"{m:+.3f}" if np.isnan(lo) else f"{m:+.3f} [{lo:+.3f}, {hi:+.3f}]"


def _diffs(res: dict[str, Any], f: float) -> list[float]:
    """Heatmap - L1 success per training seed: same split, same layouts (paired)."""
    return [a["mean"] - b["mean"] for a, b in zip(_cell(res, "heatmap", f), _cell(res, "l1", f))]


def _val_mae_at(h: dict[str, Any], step: int) -> float:
    v = [x for x in h["fit"]["validations"] if x["step"] == step]
    return v[0]["mae"] if v else float("nan")


def _rule_stop(h: dict[str, Any]) -> str:
    """The step at which the rule stopped a run (its last validation), `-` if it never did:
    a curve run trains on to its last snapshot without validating."""
    if not h["fit"]["stopped_early"]:
        return "-"
    return str(max(v["step"] for v in h["fit"]["validations"]))


def _mean_mae(m: list[float]) -> float:
    """The mean of the seeds' validation MAEs at a step, NaN when none validated there (the
    rule had stopped validating them: a run past its stop only writes snapshots)."""
    known = [x for x in m if not np.isnan(x)]
    return float(np.mean(known)) if known else float("nan")


def _mae_cell(m: list[float]) -> str:
    mean, known = _mean_mae(m), sum(not np.isnan(x) for x in m)
    if not known:
        return "- (stopped)"
    part = "" if known == len(m) else f" ({known} of {len(m)} seeds)"
    return f"{mean:.4f}{part}"


def curves(res: dict[str, Any]) -> dict[tuple[str, float], dict[str, Any]]:
    """Per (head, curve fraction): steps, success per seed at each snapshot, val MAE, kept steps."""
    cfg, ev = res["config"], _evals(res)
    out = {}
    for f in cfg["curve_fractions"]:
        for h in HEADS:
            runs = [_head(res, h, f, s) for s in cfg["seeds"]]
            steps = sorted({p["step"] for r in runs for p in r["fit"]["snapshots"]})
            succ = [[ev[(f"{r['name']}@{st}", None)]["mean"] for r in runs
                     if (f"{r['name']}@{st}", None) in ev] for st in steps]
            mae = [[_val_mae_at(r, st) for r in runs] for st in steps]
            out[(h, f)] = {"steps": steps, "success": succ, "mae": mae,
                           "kept": [r["fit"]["kept_step"] for r in runs],
                           "kept_success": [e["mean"] for e in _cell(res, h, f)]}
    return out


def charts(results: list[dict[str, Any]], out: Path) -> list[str]:
    """Writes decisive.png, curves.png and per_task.png into `out`; returns their names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(results)
    fig, axes = plt.subplots(2, n, figsize=(6 * n, 7), squeeze=False)
    for col, res in enumerate(results):
        cfg, ev = res["config"], _evals(res)
        fr = sorted(cfg["fractions"])
        x = [100 * f for f in fr]
        ax = axes[0][col]
        for p in ("heatmap", "l1", "nearest"):
            rates = [[e["mean"] for e in _cell(res, p, f)] for f in fr]
            ax.plot(x, [np.mean(r) for r in rates], "o-", color=COLOR[p], label=LABEL[p])
            ax.fill_between(x, [min(r) for r in rates], [max(r) for r in rates],
                            color=COLOR[p], alpha=0.2)
        ax.axhline(ev[("expert-labels", None)]["mean"], ls="--", color="k", lw=1,
                   label="expert (labels)")
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel("MT10 mean success")
        ax.set_title(f"{regime(res)}: success (mean, min-max over {len(cfg['seeds'])} seeds)")
        ax.legend(fontsize=8, loc="lower right")
        ax = axes[1][col]
        for i, f in enumerate(fr):
            d = _diffs(res, f)
            m, lo, hi = paired(d)
            ax.plot([x[i]] * len(d), d, "k.", alpha=0.6)
            if not np.isnan(lo):
                ax.errorbar([x[i]], [m], yerr=[[m - lo], [hi - m]], fmt="o", color="tab:red",
                            capsize=4)
            else:
                ax.plot([x[i]], [m], "o", color="tab:red")
        ax.axhline(0, color="k", lw=0.8)
        ax.set_ylabel("heatmap - L1 (paired by seed)")
        ax.set_title("paired differences: seeds (dots), mean and 95 % t interval")
        for a in axes[:, col]:
            a.set_xscale("log")
            a.minorticks_off()
            a.set_xticks(x, [f"{v:g}%" for v in x])
            a.set_xlabel("fraction of the demonstrations (per task)")
    fig.tight_layout()
    fig.savefig(out / "decisive.png", dpi=100)
    plt.close(fig)

    cols = [(res, f) for res in results for f in res["config"]["curve_fractions"]]
    fig, axes = plt.subplots(2, len(cols), figsize=(4.5 * len(cols), 6.5), squeeze=False)
    for col, (res, f) in enumerate(cols):
        cv = curves(res)
        for h in HEADS:
            c = cv[(h, f)]
            s = [np.mean(v) if v else np.nan for v in c["success"]]
            axes[0][col].plot(c["steps"], s, "o-", color=COLOR[h], label=LABEL[h])
            axes[1][col].plot(c["steps"], [_mean_mae(v) for v in c["mae"]], "o-",
                              color=COLOR[h], label=LABEL[h])
            axes[0][col].plot(c["kept"], c["kept_success"], "*", color=COLOR[h], ms=11,
                              label=f"{LABEL[h]}: the rule's kept step")
        axes[0][col].set_title(f"{regime(res)}, {100 * f:g}%")
        axes[0][col].set_ylim(-0.02, 1.02)
        axes[0][col].set_ylabel("MT10 mean success")
        axes[1][col].set_ylabel("validation MAE (xyz)")
        for a in axes[:, col]:
            a.set_xscale("log")
            a.set_xlabel("training steps (batch 32)")
        axes[0][col].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(n, 1, figsize=(10, 3.6 * n), squeeze=False)
    for row, res in enumerate(results):
        cfg, ev, ax = res["config"], _evals(res), axes[row][0]
        tasks, full = cfg["tasks"], max(cfg["fractions"])
        x = np.arange(len(tasks))
        for i, p in enumerate(("nearest", "heatmap", "l1")):
            rates = [[e["tasks"][t]["rate"] for e in _cell(res, p, full)] for t in tasks]
            ax.bar(x + (i - 1) * 0.27, [np.mean(r) for r in rates], 0.27, color=COLOR[p],
                   yerr=[np.std(r) for r in rates], capsize=2, label=LABEL[p])
        ax.plot(x, [ev[("expert-labels", None)]["tasks"][t]["rate"] for t in tasks], "k_",
                ms=14, label="expert (labels)")
        ax.set_xticks(x, [t.removesuffix("-v3") for t in tasks], rotation=25, ha="right",
                      fontsize=8)
        ax.set_ylim(0, 1.25)
        ax.set_yticks(np.linspace(0, 1, 6))
        ax.set_title(f"{regime(res)}: per task at {100 * full:g}% (mean, std over seeds)")
        ax.legend(fontsize=8, ncol=4, loc="upper center")
    fig.tight_layout()
    fig.savefig(out / "per_task.png", dpi=100)
    plt.close(fig)
    return ["decisive.png", "curves.png", "per_task.png"]


def _failures(res: dict[str, Any], head: str, task: str, f: float) -> str:
    """Failed episodes of `head` on `task`: never near the object / near but no grasp / grasped."""
    diags = [d for e in _cell(res, head, f)
             for ok, d in zip(e["tasks"][task]["success"], e["tasks"][task]["diagnostics"])
             if not ok]
    if not diags:
        return "0 failures"
    grasp = sum(d["grasp_success"] > 0 for d in diags)
    near = sum(d["near_object"] > 0 and not d["grasp_success"] > 0 for d in diags)
    return f"{len(diags)}: {len(diags) - near - grasp} never near, {near} near but no grasp, " \
           f"{grasp} grasped"


def regime_section(res: dict[str, Any]) -> list[str]:
    """The markdown of one regime: budgets, the decisive table, per task, curves, timings."""
    cfg, ev = res["config"], _evals(res)
    fr = sorted(cfg["fractions"], reverse=True)
    seeds = cfg["seeds"]
    L = [f"## Regime: {regime(res)}", "",
         ("Features: the 39-D observation and the MT10 one-hot task id (49-D)." if cfg["one_hot"]
          else "Features: the 39-D observation alone (no task id: reach / push / pick-place "
               "share one observation layout, so their demonstrations are ambiguous).")
         + (" Standardized per dimension (mean, std of the demonstrations)."
            if cfg["standardize"] else ""), "",
         "| policy | MT10 mean success |", "|---|---:|",
         f"| expert (raw MetaWorld policy) | {ev[('expert', None)]['mean']:.3f} |",
         f"| expert as labels (clipped, binary gripper) | "
         f"{ev[('expert-labels', None)]['mean']:.3f} |",
         f"| trivial (zero action) | {ev[('zero', None)]['mean']:.3f} |", "",
         "### Budgets the rule picked (validation only)", "",
         "| fraction | head | kept step per seed | the rule stopped at (-: never) | "
         "steps run per seed | train s per seed |",
         "|---:|---|---|---|---|---|"]
    for f in fr:
        for h in HEADS:
            runs = [_head(res, h, f, s) for s in seeds]
            L.append(f"| {100 * f:g}% | {LABEL[h]} | "
                     + ", ".join(str(r["fit"]["kept_step"]) for r in runs) + " | "
                     + ", ".join(_rule_stop(r) for r in runs) + " | "
                     + ", ".join(str(r["fit"]["steps"]) for r in runs) + " | "
                     + ", ".join(f"{r['seconds']:.0f}" for r in runs) + " |")
    capped = {h: sum(not x["fit"]["stopped_early"] for x in res["heads"] if x["head"] == h)
              for h in HEADS}
    L += ["", "The rule never stopped " + " and ".join(
        f"{capped[h]} of {sum(x['head'] == h for x in res['heads'])} {LABEL[h]} runs"
        for h in HEADS) + f": their validation MAE had improved within the last "
        f"{res['config']['patience']} validations when the cap of {res['config']['steps']} "
        "steps ended them."]
    L += ["", "### The decisive table", "",
          "Success is the MT10 mean over the same evaluation layouts for every row; heatmap - L1 "
          "is paired by training seed (same split, same subset, same layouts): the per-seed "
          "differences, their mean and its 95 % t interval.", "",
          "| fraction | train samples | 1-NN | heatmap head | L1 head | heatmap - L1 per seed "
          "| mean [95 % CI] | val MAE heatmap | val MAE L1 |",
          "|---:|---:|---:|---:|---:|---|---:|---:|---:|"]
    all_d: list[float] = []
    for f in fr:
        d = _diffs(res, f)
        all_d += d
        mae = {h: np.mean([_head(res, h, f, s)["fit"]["best"]["mae"] for s in seeds])
               for h in HEADS}
        L.append(f"| {100 * f:g}% | {_head(res, 'heatmap', f, seeds[0])['train_samples']} | "
                 f"{_spread([e['mean'] for e in _cell(res, 'nearest', f)])} | "
                 f"{_spread([e['mean'] for e in _cell(res, 'heatmap', f)])} | "
                 f"{_spread([e['mean'] for e in _cell(res, 'l1', f)])} | "
                 + ", ".join(f"{x:+.3f}" for x in d) + f" | {_ci(d)} | "
                 f"{mae['heatmap']:.4f} | {mae['l1']:.4f} |")
    L += ["", f"All {len(all_d)} pairs: {_ci(all_d)}. Val MAE: the kept step's mean absolute "
          "error of the default decoder over x, y, z (robot units) on the held-out episodes, "
          "mean over seeds.", "",
          "### Per task (mean over seeds)", "",
          "| task | expert | " + " | ".join(f"{n} {100 * f:g}%" for f in fr
                                             for n in ("1-NN", "heatmap", "L1")) + " |",
          "|---|---:|" + "---:|" * (3 * len(fr))]
    for t in cfg["tasks"]:
        row = [f"{np.mean([e['tasks'][t]['rate'] for e in _cell(res, p, f)]):.2f}"
               for f in fr for p in ("nearest", "heatmap", "l1")]
        L.append(f"| {t} | {ev[('expert-labels', None)]['tasks'][t]['rate']:.2f} | "
                 + " | ".join(row) + " |")
    wins = [(t, f) for f in fr for t in cfg["tasks"]
            if np.mean([e["tasks"][t]["rate"] for e in _cell(res, "l1", f)])
            > np.mean([e["tasks"][t]["rate"] for e in _cell(res, "heatmap", f)]) + 0.05]
    L += ["", "### Where the L1 head wins by more than 0.05 (failure modes of the failed "
          "episodes, all seeds; MetaWorld's `near_object` / `grasp_success` flags)", ""]
    if wins:
        L += ["| task | fraction | heatmap success | L1 success | heatmap failures | "
              "L1 failures |", "|---|---:|---:|---:|---|---|"]
        for t, f in wins:
            r = {h: np.mean([e["tasks"][t]["rate"] for e in _cell(res, h, f)]) for h in HEADS}
            L.append(f"| {t} | {100 * f:g}% | {r['heatmap']:.2f} | {r['l1']:.2f} | "
                     f"{_failures(res, 'heatmap', t, f)} | {_failures(res, 'l1', t, f)} |")
    else:
        L.append("None.")
    L += ["", "### Learning curves (closed loop; snapshots of the same runs)", "",
          "| fraction | head | " + " | ".join(["step", "success", "val MAE"]) + " |",
          "|---:|---|---:|---|---:|"]
    for (h, f), c in curves(res).items():
        for st, s, m in zip(c["steps"], c["success"], c["mae"]):
            L.append(f"| {100 * f:g}% | {LABEL[h]} | {st} | {_spread(s) if s else '-'} | "
                     f"{_mae_cell(m)} |")
        L.append(f"| {100 * f:g}% | {LABEL[h]} | kept: {', '.join(map(str, c['kept']))} | "
                 f"{_spread(c['kept_success'])} | - |")
    L += ["", "The curve runs train to the last snapshot even where the rule stopped earlier; past "
          "the rule's stop they no longer validate (val MAE `-`), and the head the tables "
          "evaluate is always the kept one."]
    if res["decoders"]:
        main = next(h for h in res["heads"] if h["name"] == res["decoder_head"])
        L += ["", f"### Decoders, closed loop (head `{res['decoder_head']}`)", "",
              "| decoder | MT10 mean success | val MAE (xyz) |", "|---|---:|---:|"]
        for d in res["decoders"]:
            key = None if d == res["default_decoder"] else d
            L.append(f"| `{d}` | {ev[(res['decoder_head'], key)]['mean']:.3f} | "
                     f"{main['val_mae'][d]:.4f} |")
    heads_s = [e["seconds"] for e in res["evals"] if e["name"] not in SANITY]
    load = res.get("load_average", [float("nan")] * 3)
    per_run = ", ".join(
        f"{LABEL[h]} {np.mean([x['seconds'] for x in res['heads'] if x['head'] == h]):.0f} s"
        for h in HEADS)
    L += ["", "### Timings", ""]
    # A run done in parts (resumed job by job) has no single wall time: the jobs' own
    # seconds, whichever invocation ran them, are its cost.
    js, workers = res["job_seconds"], res["workers"]
    collect = res["collect"]["wall_seconds"]
    whole = collect + (js["train"] + js["eval"]) / workers
    L += [f"- the jobs' own times, whichever invocation ran them: collection "
          f"{collect / 60:.1f} min; {len(res['heads'])} trainings {js['train'] / 60:.1f} "
          f"min of one worker (mean per run: {per_run}); {len(res['evals'])} evaluations "
          f"{js['eval'] / 60:.1f} min of one worker (mean {np.mean(heads_s):.0f} s per "
          f"learned policy); on {workers} workers the whole regime is "
          f"**{whole / 60:.1f} min** (collection + jobs / {workers})",
          f"- the last invocation: {res['total_seconds'] / 60:.1f} min of wall time "
          "(jobs an earlier invocation finished are reused, not rerun)"]
    L += [f"- run on {res['machine']['cores']} cores ({res['machine']['cpu']}), finished "
          f"{res.get('finished', 'before runs were dated')}; trainer sha256 "
          f"{res['trainer_sha256'][:12]}"]
    L += [f"- load average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} on "
          f"{res['machine']['cores']} cores (the run's own jobs included: an evaluation is a "
          "server, a client and MuJoCo; other work beside the run would add to it and "
          "to every job's time)", ""]
    return L


def markdown(results: list[dict[str, Any]], pngs: list[str]) -> str:
    """RESULTS.md."""
    cfg = results[0]["config"]
    v = results[0]["versions"]
    L = ["# MetaWorld MT10: heatmap head vs L1 head vs 1-NN, closed loop", "",
         "Generated by `bash bench/metaworld/run.sh` (`experiment.py` per regime, then "
         f"`report.py`) on {results[0]['machine']['cores']} cores "
         f"({results[0]['machine']['cpu']}). MetaWorld {v['metaworld']}, mujoco {v['mujoco']}, "
         f"gymnasium {v['gymnasium']}, numpy {v['numpy']}, openpi-client {v['openpi-client']}. "
         "Conventions: [README.md](README.md).", "",
         "## Protocol (fixed before any closed-loop result was seen)", "",
         f"- Demonstrations: MetaWorld's scripted experts, {cfg['demos']} successful episodes "
         f"per task from layout seeds 0, 1, ...; DART noise N(0, {cfg['noise']}^2) on the "
         f"executed xyz; label: the next T = {cfg['chunk']} clean expert actions, xyz clipped "
         "to [-1, 1], gripper -1 open / 0.6 close.",
         f"- **Budget rule**: every head, fraction and seed trains (`trainer fit --patience "
         f"{cfg['patience']} --eval-every {cfg['eval_every']} --steps {cfg['steps']} --metric "
         f"mae`) until its validation MAE (default decoder, xyz, on {round(cfg['demos'] * cfg['val_fraction'])} "
         "held-out episodes per task) has not improved for "
         f"{cfg['patience']} validations in a row ({cfg['patience'] * cfg['eval_every']} steps), "
         f"or the cap of {cfg['steps']} steps; the weights of the best validation are kept. The "
         "closed-loop numbers never choose anything: the recipe's choices were made on "
         "development layouts (seeds from 2,000,000) and the tables use the evaluation "
         "layouts (from 1,000,000).",
         f"- Both heads: `--hidden {cfg['hidden']} --blocks {cfg['blocks']} --batch "
         f"{cfg['batch']} --lr {cfg['lr']} --schedule constant`, one thread each; heatmap "
         f"`--trans-grid {cfg['trans_grid']} --trans-hidden {cfg['trans_hidden']} --sigma "
         f"{cfg['sigma']}`, decoder `{results[0]['default_decoder']}`. 1-NN: the label chunk of "
         "the nearest training feature (Euclidean), over exactly the training episodes of the "
         "heads it is compared with.",
         f"- Closed loop, one protocol for every row: {cfg['eval_episodes']} evaluation layouts "
         f"per task, the first {cfg['execute']} actions of a chunk executed, then re-query "
         "(`trainer serve`, openpi websocket protocol); success = the env's `success` within "
         "500 steps.", ""]
    L += [f"![{p}]({p})" for p in pngs[:2]] + [""]
    for res in results:
        L += regime_section(res)
    L += [f"![{pngs[2]}]({pngs[2]})", ""]
    if ABLATIONS.is_file():
        L += [ABLATIONS.read_text().rstrip(), ""]
    return "\n".join(L)


def write(results: list[dict[str, Any]], out: Path) -> None:
    """Writes RESULTS.md and the charts into `out`."""
    out.mkdir(parents=True, exist_ok=True)
    pngs = charts(results, out)
    (out / "RESULTS.md").write_text(markdown(results, pngs))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", type=Path, nargs="+", help="results.json of experiment.py")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    a = p.parse_args()
    write([json.loads(r.read_text()) for r in a.results], a.out)


if __name__ == "__main__":
    main()
