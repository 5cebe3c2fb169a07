"""The MetaWorld MT10 experiment: heatmap head vs L1 head vs 1-NN, in two regimes, closed loop.

Per regime (`onehot`: features with the MT10 task one-hot; `state`: the observation alone):
collect the demonstrations (`collect.py`); train every (head, fraction, seed) under the budget
rule (`trainer fit --patience P --eval-every E --steps CAP`: stop once the validation MAE has
not improved for P validations, keep the best weights), the runs at `curve_fractions` also
writing `--save-at` snapshots; evaluate closed loop through `trainer serve` (`evaluate.py`)
the kept heads, the snapshots (learning curves), the 1-NN lookup over each (fraction, seed)'s
training episodes, and the expert and trivial policies; write `WORK/REGIME/results.json`, then
the report of all regimes (`report.py`). The full run's report (RESULTS.md, the default
`--out`) keeps each regime's results in `results/REGIME.json.gz` and reports a regime not run
this time from that file, so `--regimes state` on one day and `--regimes onehot` on another
give one report. At most `--workers` jobs run at once (trainings get `--threads 1` each). A
job whose record exists with the same configuration (trainer binary included) is not redone
(`--fresh` discards them), so an interrupted run resumes job by job. The trainer binary is
copied into each work folder first.
"""

from __future__ import annotations

import argparse
import gzip
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Callable

import mw
import report

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
# Each regime's results.json of the report of record (RESULTS.md), gzipped (per-episode
# diagnostics make it megabytes), one file per regime.
RECORDS = HERE / "results"


def record(regime: str) -> Path:
    """The kept results of `regime`."""
    return RECORDS / f"{regime}.json.gz"


@dataclass
class Config:
    """Everything that determines the results."""

    tasks: list[str]
    demos: int  # demonstrations collected per task (validation episodes included)
    val_fraction: float
    chunk: int
    settle: int  # demonstration steps kept past the first success
    execute: int
    noise: float
    fractions: list[float]
    seeds: list[int]
    eval_episodes: int
    steps: int  # the cap; the budget rule stops earlier
    patience: int  # validations without improvement of the val MAE before the rule stops
    eval_every: int  # steps between validations
    curve_fractions: list[float]  # fractions whose runs write learning-curve snapshots
    curve_steps: list[int]  # the snapshots' steps (multiples of eval_every)
    decoders: bool  # also the decoder study on one heatmap head
    batch: int
    lr: float
    trans_grid: str
    hidden: int
    blocks: int
    trans_hidden: int
    sigma: float
    layouts: str  # "eval": the evaluation seeds (tables); "dev": development seeds (ablations)
    one_hot: bool  # the regime: features with the MT10 task one-hot, or the observation alone
    standardize: bool  # features standardized per dimension (stats in the features file)


# The recipe as chosen on the development layouts (ablations.md): standardized features and
# DART noise 0.1 (0.2 before), 4 of 8 actions executed.
FULL = Config(tasks=list(mw.MT10), demos=52, val_fraction=0.04, chunk=8, settle=0, execute=4,
              noise=0.1, fractions=[1.0, 0.5, 0.25, 0.1], seeds=[0, 1, 2], eval_episodes=50,
              steps=12000, patience=6, eval_every=500, curve_fractions=[1.0, 0.1],
              curve_steps=[1000, 3000, 6000, 12000], decoders=False, batch=32, lr=5e-4,
              trans_grid="24x24x12", hidden=256, blocks=2, trans_hidden=128, sigma=0.1,
              layouts="eval", one_hot=True, standardize=True)
QUICK = Config(tasks=["reach-v3", "drawer-close-v3", "button-press-topdown-v3"], demos=6,
               val_fraction=0.2, chunk=8, settle=0, execute=4, noise=0.1, fractions=[1.0, 0.5],
               seeds=[0], eval_episodes=3, steps=100, patience=2, eval_every=20,
               curve_fractions=[1.0], curve_steps=[40, 100], decoders=True, batch=32, lr=5e-4,
               trans_grid="16x16x8", hidden=64, blocks=1, trans_hidden=64, sigma=0.1,
               layouts="eval", one_hot=True, standardize=True)


def override(cfg: Config, items: list[str]) -> Config:
    """`cfg` with `KEY=VALUE` items applied; a list field takes comma-separated values."""
    changes: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not hasattr(cfg, key):
            raise SystemExit(f"--set {item!r}: expected KEY=VALUE with KEY one of "
                             f"{[f.name for f in fields(Config)]}")
        cur = getattr(cfg, key)
        try:
            if isinstance(cur, bool):
                if value not in ("true", "false"):
                    raise ValueError(f"expected true or false, got {value!r}")
                changes[key] = value == "true"
            elif isinstance(cur, list):
                changes[key] = [type(cur[0])(v) for v in value.split(",")]
            else:
                changes[key] = type(cur)(value)
        except ValueError as e:
            raise SystemExit(f"--set {item!r}: {e}") from e
    return replace(cfg, **changes)


def default_decoder(trainer: Path, head: Path) -> str:
    """The decoder a head's weights file names as its default (`trainer inspect --json`)."""
    out = subprocess.run([str(trainer), "inspect", str(head), "--json"], capture_output=True,
                         text=True, cwd=ROOT)
    if out.returncode != 0:
        raise RuntimeError(f"`trainer inspect {head} --json` exited {out.returncode}: "
                           f"{out.stderr.strip()}")
    return str(json.loads(out.stdout)["decoder"])


def cached(record: Path, config: dict[str, Any], run: Callable[[], dict[str, Any]]
           ) -> dict[str, Any]:
    """`run()`'s record, reused from `record` if it was made with the same `config`."""
    if record.is_file():
        old = json.loads(record.read_text())
        if old.get("config") == config:
            return old
    out = run()
    out["config"] = config
    record.parent.mkdir(parents=True, exist_ok=True)
    tmp = record.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(record)
    return out


def job_seconds(heads: list[dict[str, Any]], evals: list[dict[str, Any]]) -> dict[str, float]:
    """The seconds each job took when it ran, summed: unlike the wall time of an invocation,
    the same whether jobs were reused from an earlier one or not."""
    return {"train": sum(h["seconds"] for h in heads), "eval": sum(e["seconds"] for e in evals)}


def run_logged(cmd: list[str], log: Path) -> float:
    """Runs `cmd` with output to `log`; its wall seconds. Raises naming the log on failure."""
    log.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(log, "w") as out:
        rc = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT).returncode
    if rc != 0:
        tail = "".join(log.read_text().splitlines(keepends=True)[-15:])
        raise RuntimeError(f"`{' '.join(cmd)}` exited {rc}; log {log}:\n{tail}")
    return time.perf_counter() - t0


_ROW = re.compile(r"^\| `([^`]+)` \|(.*)\|\s*$", re.M)
_HEAD = re.compile(r"samples (\d+) \| loss ([\d.]+) \| gripper accuracy ([\d.]+|-)")


def parse_fit(text: str, where: Path) -> dict[str, Any]:
    """The validation report `trainer fit` prints: loss, gripper accuracy, MAE per decoder."""
    head = _HEAD.search(text)
    rows = _ROW.findall(text)
    if head is None or not rows:
        raise RuntimeError(f"{where}: no `samples N | loss L | gripper accuracy A` line and "
                           "decoder table in the trainer's output")
    mae = {name: [float(c) for c in cells.split("|")] for name, cells in rows}
    return {"val_samples": int(head.group(1)), "val_loss": float(head.group(2)),
            "gripper_accuracy": None if head.group(3) == "-" else float(head.group(3)),
            "val_mae": {name: m[-1] for name, m in mae.items()},
            "val_mae_axes": {name: m[:-1] for name, m in mae.items()}}


class Experiment:
    """One run's jobs under `work/`."""

    def __init__(self, cfg: Config, work: Path, trainer: Path, workers: int) -> None:
        work = work.resolve()  # the jobs run in the repository root
        work.mkdir(parents=True, exist_ok=True)
        self.cfg, self.work, self.workers = cfg, work, workers
        self.demos = work / "demos.safetensors"
        # A private copy: a rebuild of target/release/trainer mid-run changes nothing here.
        self.trainer = work / "trainer"
        shutil.copy2(trainer, self.trainer)
        self.trainer_sha = hashlib.sha256(self.trainer.read_bytes()).hexdigest()

    def collect(self) -> dict[str, Any]:
        c = self.cfg
        conf = {"tasks": c.tasks, "demos": c.demos, "chunk": c.chunk, "settle": c.settle,
                "noise": c.noise, "one_hot": c.one_hot, "standardize": c.standardize}
        flags = (["--no-one-hot"] if not c.one_hot else []) + (
            ["--standardize"] if c.standardize else [])

        def run() -> dict[str, Any]:
            log = self.work / "logs" / "collect.log"
            secs = run_logged([sys.executable, str(HERE / "collect.py"), "-o", str(self.demos),
                               "--tasks", *c.tasks, "--episodes", str(c.demos),
                               "--chunk", str(c.chunk), "--settle", str(c.settle),
                               "--noise", str(c.noise), *flags], log)
            rec = json.loads(log.read_text().strip().splitlines()[-1])
            rec["wall_seconds"] = secs
            return rec
        return cached(self.work / "collect.json", conf, run)

    def train(self, head: str, fraction: float, seed: int) -> dict[str, Any]:
        c = self.cfg
        name = f"{head}-f{fraction:g}-s{seed}"
        out = self.work / "heads" / f"{name}.amap"
        cmd = [str(self.trainer), "fit", str(self.demos), "-o", str(out), "--head", head,
               "--steps", str(c.steps), "--batch", str(c.batch), "--lr", str(c.lr),
               "--schedule", "constant", "--trans-grid", c.trans_grid, "--sigma", str(c.sigma),
               "--hidden", str(c.hidden), "--blocks", str(c.blocks),
               "--trans-hidden", str(c.trans_hidden), "--fraction", str(fraction),
               "--val-fraction", str(c.val_fraction), "--seed", str(seed), "--threads", "1",
               "--checkpoint-every", "0", "--quiet", "--patience", str(c.patience),
               "--metric", "mae", "--eval-every", str(c.eval_every)]
        if fraction in c.curve_fractions:
            cmd += ["--save-at", ",".join(str(s) for s in c.curve_steps)]
        summary = self.work / "heads" / f"{name}.summary.json"
        conf = {"cmd": cmd[3:], "demos": self.collect()["config"], "trainer": self.trainer_sha}

        def run() -> dict[str, Any]:
            log = self.work / "logs" / f"fit-{name}.log"
            secs = run_logged(cmd + ["--summary", str(summary)], log)
            rec = parse_fit(log.read_text(), log)
            m = re.search(r"\((\d+) parameters, (\d+) train / (\d+) val samples\)",
                          log.read_text())
            if m is None:
                raise RuntimeError(f"{log}: no `(P parameters, N train / M val samples)` line")
            rec.update(params=int(m.group(1)), train_samples=int(m.group(2)), seconds=secs,
                       fit=json.loads(summary.read_text()))
            return rec
        rec = cached(self.work / "heads" / f"{name}.json", conf, run)
        rec.update(name=name, head=head, fraction=fraction, seed=seed, path=str(out))
        return rec

    def evaluate(self, name: str, policy: str, decoder: str | None = None,
                 execute: int | None = None) -> dict[str, Any]:
        c = self.cfg
        execute = c.execute if execute is None else execute
        tag = name if decoder is None else f"{name}-{decoder.replace(':', '_')}"
        tag += f"-x{execute}"
        cmd = [sys.executable, str(HERE / "evaluate.py"), "--policy", policy,
               "--tasks", *c.tasks, "--episodes", str(c.eval_episodes),
               "--execute", str(execute), "--layouts", c.layouts, "--trainer", str(self.trainer),
               "--demos", str(self.demos),
               "--server-log", str(self.work / "logs" / f"serve-{tag}.log")]
        if decoder is not None:
            cmd += ["--decoder", decoder]
        out = self.work / "evals" / f"{tag}.json"
        stamp = policy
        if policy.startswith("head:"):
            # A snapshot `NAME.stepN.amap` belongs to the training record `NAME.json`.
            head = Path(policy[5:])
            stem, _, step = head.stem.partition(".step")
            stamp = {"fit": json.loads(head.with_name(f"{stem}.json").read_text())["config"],
                     "step": step}
        elif policy.startswith("nearest:"):
            split = Path(policy[len("nearest:"):])
            stamp = {"demos": self.collect()["config"], "episodes": split.read_text()}
        conf = {"cmd": cmd[2:], "policy": stamp}

        def run() -> dict[str, Any]:
            tmp = out.with_suffix(".eval.json")
            run_logged(cmd + ["--json", str(tmp)], self.work / "logs" / f"eval-{tag}.log")
            rec = json.loads(tmp.read_text())
            tmp.unlink()
            return rec
        rec = cached(out, conf, run)
        rec.update(name=name, decoder=decoder, execute=execute)
        return rec

    def split_file(self, fraction: float, seed: int, heads: list[dict[str, Any]]) -> Path:
        """The training episodes of (fraction, seed) as JSON, for the 1-NN policy; both heads
        of that cell must have trained on exactly them."""
        cell = [h for h in heads if (h["fraction"], h["seed"]) == (fraction, seed)]
        eps = {json.dumps(h["fit"]["train_episodes"]) for h in cell}
        if len(eps) != 1:
            raise RuntimeError(f"fraction {fraction:g} seed {seed}: the heads trained on "
                               "different episodes; the comparison would not be paired")
        path = self.work / "splits" / f"f{fraction:g}-s{seed}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(eps.pop())
        return path

    def run(self) -> dict[str, Any]:
        c = self.cfg
        t0 = time.perf_counter()
        collected = self.collect()
        print(f"collected {collected['samples']} samples ({collected['episodes']} episodes) "
              f"in {collected['wall_seconds']:.0f} s", flush=True)
        t_collect = time.perf_counter() - t0
        # The longest trainings first, so that the two workers finish together.
        jobs = [(h, f, s) for h in ("heatmap", "l1") for f in c.fractions for s in c.seeds]
        with ThreadPoolExecutor(self.workers) as pool:
            heads = list(pool.map(lambda j: self._say(self.train(*j)), jobs))
            t_train = time.perf_counter() - t0 - t_collect
            evals: list[tuple[str, str, str | None]] = [
                ("expert", "expert", None), ("expert-labels", "expert-labels", None),
                ("zero", "zero", None)]
            evals += [(h["name"], f"head:{h['path']}", None) for h in heads]
            evals += [(f"nearest-f{f:g}-s{s}", f"nearest:{self.split_file(f, s, heads)}", None)
                      for f in c.fractions for s in c.seeds]
            evals += [(f"{h['name']}@{snap['step']}", f"head:{snap['path']}", None)
                      for h in heads for snap in h["fit"]["snapshots"]]
            main = self._first(heads, "heatmap", c.fractions[0], c.seeds[0])
            decoders: list[str] = []
            default = default_decoder(self.trainer, Path(main["path"]))
            if c.decoders:
                # The eleven decoders of the ablation, in the order the trainer's table lists
                # them; the head's default decoder is already evaluated with the other heads.
                decoders = list(main["val_mae"])
                evals += [(main["name"], f"head:{main['path']}", d)
                          for d in decoders if d != default]
            results = list(pool.map(lambda e: self._say(self.evaluate(*e)), evals))
        total = time.perf_counter() - t0
        return {"config": asdict(c), "collect": collected, "heads": heads, "evals": results,
                "decoder_head": main["name"], "decoders": decoders, "default_decoder": default,
                "collect_seconds": t_collect, "train_seconds": t_train,
                "eval_seconds": total - t_collect - t_train, "total_seconds": total,
                "job_seconds": job_seconds(heads, results), "workers": self.workers,
                "load_average": os.getloadavg(), "machine": machine(), "versions": versions(),
                "trainer_sha256": self.trainer_sha}

    @staticmethod
    def _first(heads: list[dict[str, Any]], head: str, fraction: float, seed: int
               ) -> dict[str, Any]:
        return next(h for h in heads
                    if (h["head"], h["fraction"], h["seed"]) == (head, fraction, seed))

    @staticmethod
    def _say(rec: dict[str, Any]) -> dict[str, Any]:
        if "mean" in rec:
            dec = f" [{rec['decoder']}]" if rec.get("decoder") else ""
            print(f"eval {rec['name']}{dec}: success {rec['mean']:.3f} "
                  f"({rec['seconds']:.0f} s)", flush=True)
        else:
            print(f"fit {rec['name']}: val MAE {next(iter(rec['val_mae'].values())):.4f} "
                  f"({rec['seconds']:.0f} s)", flush=True)
        return rec


def machine() -> dict[str, Any]:
    """CPU model and core count."""
    model = "unknown"
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        m = re.search(r"model name\s*:\s*(.*)", cpuinfo.read_text())
        model = m.group(1).strip() if m else model
    return {"cpu": model, "cores": os.cpu_count()}


def versions() -> dict[str, str]:
    """Versions of the pinned packages that shape the results."""
    from importlib.metadata import version

    return {p: version(p) for p in ("metaworld", "mujoco", "gymnasium", "numpy",
                                    "openpi-client", "safetensors", "matplotlib")}


def check_quick(res: dict[str, Any]) -> None:
    """The quick mode's end-to-end checks; raises naming the first that fails."""
    by = {(e["name"], e["decoder"]): e for e in res["evals"]}
    expert = by[("expert-labels", None)]["mean"]
    if expert < 0.8:
        raise RuntimeError(f"the label expert succeeds only {expert:.2f} (< 0.8): the env or "
                           "the label conventions are broken")
    if by[("zero", None)]["mean"] > 0.0:
        raise RuntimeError("the zero policy succeeds: success detection is broken")
    if len(res["heads"]) != 2 * len(res["config"]["fractions"]) * len(res["config"]["seeds"]):
        raise RuntimeError("not every (head, fraction, seed) was trained")
    c = res["config"]
    for h in res["heads"]:
        fit = h["fit"]
        if not 0 < fit["kept_step"] <= fit["steps"] <= c["steps"] or not fit["validations"]:
            raise RuntimeError(f"{h['name']}: the budget rule's summary is inconsistent: {fit}")
        want = [s for s in c["curve_steps"] if s <= fit["steps"]] \
            if h["fraction"] in c["curve_fractions"] else []
        if [s["step"] for s in fit["snapshots"]] != want:
            raise RuntimeError(f"{h['name']}: snapshots {fit['snapshots']}, expected steps {want}")
        if any((f"{h['name']}@{s}", None) not in by for s in want):
            raise RuntimeError(f"{h['name']}: a learning-curve snapshot was not evaluated")
    for f in c["fractions"]:
        for s in c["seeds"]:
            if (f"nearest-f{f:g}-s{s}", None) not in by:
                raise RuntimeError(f"no 1-NN evaluation at fraction {f:g} seed {s}")
    for e in res["evals"]:
        if not 0.0 <= e["mean"] <= 1.0 or e["env_steps"] <= 0:
            raise RuntimeError(f"evaluation {e['name']} {e['decoder']}: bad result {e['mean']}")


REGIMES = {"onehot": True, "state": False}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a few tasks, demos, steps, episodes")
    p.add_argument("--regimes", default="onehot,state",
                   help="comma-separated: onehot (features with the MT10 one-hot), state "
                        "(the observation alone); each runs into WORK/REGIME")
    p.add_argument("--work", type=Path, help="work folder (default target/metaworld/full|quick)")
    p.add_argument("--out", type=Path, help="RESULTS.md and charts (default: this folder; "
                                            "quick: the work folder)")
    p.add_argument("--trainer", type=Path, default=ROOT / "target" / "release" / "trainer")
    p.add_argument("--workers", type=int, default=2, help="jobs at once (2-core machine: 2)")
    p.add_argument("--fresh", action="store_true", help="discard earlier results in --work")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a Config field, e.g. steps=6000, seeds=0,1 (lists: commas)")
    a = p.parse_args()
    regimes = a.regimes.split(",")
    unknown = [r for r in regimes if r not in REGIMES]
    if unknown or not regimes:
        raise SystemExit(f"--regimes {a.regimes!r}: choose from {list(REGIMES)}")
    base = override(QUICK if a.quick else FULL, a.set)
    if not a.trainer.is_file():
        raise SystemExit(f"{a.trainer}: no trainer binary; `cargo build --release -p "
                         "actionmap-cli --bin trainer` first")
    work = a.work or ROOT / "target" / "metaworld" / ("quick" if a.quick else "full")
    out = a.out or (work if a.quick else HERE)
    if a.fresh and work.exists():
        shutil.rmtree(work)
    results: dict[str, dict[str, Any]] = {}
    for r in regimes:
        cfg = replace(base, one_hot=REGIMES[r])
        res = Experiment(cfg, work / r, a.trainer, a.workers).run()
        res["finished"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        (work / r / "results.json").write_text(json.dumps(res, indent=1))
        print(f"regime {r}: {res['total_seconds'] / 60:.1f} min", flush=True)
        results[r] = res
    if out == HERE:
        # The report of record: each regime's results are kept beside it, so a run done in
        # parts (one regime now, the other on another day or machine) reports both.
        RECORDS.mkdir(exist_ok=True)
        for r, res in results.items():
            record(r).write_bytes(gzip.compress(json.dumps(res).encode(), 9, mtime=0))
        for r in REGIMES:
            if r not in results and record(r).is_file():
                results[r] = json.loads(gzip.decompress(record(r).read_bytes()))
                print(f"regime {r}: from {record(r)} "
                      f"({results[r].get('finished', 'an earlier run')})", flush=True)
    report.write([results[r] for r in REGIMES if r in results], out)
    print(f"wrote {out / 'RESULTS.md'} and charts", flush=True)
    if a.quick:
        for res in results.values():
            check_quick(res)
        print("quick mode: all checks passed")


if __name__ == "__main__":
    main()
