"""The MetaWorld MT10 experiment: heatmap head vs L1 head, data efficiency, decoders, sanity rows.

Steps: collect the demonstrations (`collect.py`); train every (head, fraction, seed) with the
same features, steps, batch and optimizer (`trainer fit`); evaluate each head closed loop
through `trainer serve` (`evaluate.py`), the eleven decoders on one heatmap head, and the expert
and trivial policies; write `results.json` and the report (`report.py`). At most `--workers`
jobs run at once (trainings get `--threads 1` each). A job whose record exists with the same
configuration (trainer binary included) is not redone (`--fresh` discards them), so an
interrupted run resumes. The trainer binary is copied into the work folder first.
"""

from __future__ import annotations

import argparse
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
    steps: int
    batch: int
    lr: float
    trans_grid: str
    hidden: int
    blocks: int
    trans_hidden: int
    sigma: float


FULL = Config(tasks=list(mw.MT10), demos=52, val_fraction=0.04, chunk=8, settle=0, execute=4,
              noise=0.2, fractions=[1.0, 0.5, 0.25, 0.1], seeds=[0, 1, 2], eval_episodes=50,
              steps=6000, batch=32, lr=5e-4, trans_grid="24x24x12", hidden=256, blocks=2,
              trans_hidden=128, sigma=0.1)
QUICK = Config(tasks=["reach-v3", "drawer-close-v3", "button-press-topdown-v3"], demos=6,
               val_fraction=0.2, chunk=8, settle=0, execute=4, noise=0.2, fractions=[1.0, 0.5],
               seeds=[0], eval_episodes=3, steps=100, batch=32, lr=5e-4, trans_grid="16x16x8",
               hidden=64, blocks=1, trans_hidden=64, sigma=0.1)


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
            if isinstance(cur, list):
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
                "noise": c.noise}

        def run() -> dict[str, Any]:
            log = self.work / "logs" / "collect.log"
            secs = run_logged([sys.executable, str(HERE / "collect.py"), "-o", str(self.demos),
                               "--tasks", *c.tasks, "--episodes", str(c.demos),
                               "--chunk", str(c.chunk), "--settle", str(c.settle),
                               "--noise", str(c.noise)], log)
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
               "--checkpoint-every", "0", "--eval-every", str(c.steps), "--quiet"]
        conf = {"cmd": cmd[3:], "demos": self.collect()["config"], "trainer": self.trainer_sha}

        def run() -> dict[str, Any]:
            log = self.work / "logs" / f"fit-{name}.log"
            secs = run_logged(cmd, log)
            rec = parse_fit(log.read_text(), log)
            m = re.search(r"\((\d+) parameters, (\d+) train / (\d+) val samples\)",
                          log.read_text())
            if m is None:
                raise RuntimeError(f"{log}: no `(P parameters, N train / M val samples)` line")
            rec.update(params=int(m.group(1)), train_samples=int(m.group(2)), seconds=secs)
            return rec
        rec = cached(self.work / "heads" / f"{name}.json", conf, run)
        rec.update(name=name, head=head, fraction=fraction, seed=seed, path=str(out))
        return rec

    def evaluate(self, name: str, policy: str, decoder: str | None = None) -> dict[str, Any]:
        c = self.cfg
        tag = name if decoder is None else f"{name}-{decoder.replace(':', '_')}"
        cmd = [sys.executable, str(HERE / "evaluate.py"), "--policy", policy,
               "--tasks", *c.tasks, "--episodes", str(c.eval_episodes),
               "--execute", str(c.execute), "--trainer", str(self.trainer),
               "--server-log", str(self.work / "logs" / f"serve-{tag}.log")]
        if decoder is not None:
            cmd += ["--decoder", decoder]
        out = self.work / "evals" / f"{tag}.json"
        stamp = policy
        if policy.startswith("head:"):
            stamp = json.loads((Path(policy[5:]).with_suffix(".json")).read_text())["config"]
        conf = {"cmd": cmd[2:], "policy": stamp}

        def run() -> dict[str, Any]:
            tmp = out.with_suffix(".eval.json")
            run_logged(cmd + ["--json", str(tmp)], self.work / "logs" / f"eval-{tag}.log")
            rec = json.loads(tmp.read_text())
            tmp.unlink()
            return rec
        rec = cached(out, conf, run)
        rec.update(name=name, decoder=decoder)
        return rec

    def run(self) -> dict[str, Any]:
        c = self.cfg
        t0 = time.perf_counter()
        collected = self.collect()
        print(f"collected {collected['samples']} samples ({collected['episodes']} episodes) "
              f"in {collected['wall_seconds']:.0f} s", flush=True)
        jobs = [(h, f, s) for f in c.fractions for s in c.seeds for h in ("heatmap", "l1")]
        with ThreadPoolExecutor(self.workers) as pool:
            heads = list(pool.map(lambda j: self._say(self.train(*j)), jobs))
            t_train = time.perf_counter() - t0
            main = self._first(heads, "heatmap", c.fractions[0], c.seeds[0])
            # The eleven decoders of the ablation, in the order the trainer's table lists them;
            # the head's default decoder is already evaluated with the other heads.
            decoders = list(main["val_mae"])
            default = default_decoder(self.trainer, Path(main["path"]))
            evals: list[tuple[str, str, str | None]] = [
                ("expert", "expert", None), ("expert-labels", "expert-labels", None),
                ("zero", "zero", None)]
            evals += [(h["name"], f"head:{h['path']}", None) for h in heads]
            evals += [(main["name"], f"head:{main['path']}", d) for d in decoders if d != default]
            results = list(pool.map(lambda e: self._say(self.evaluate(*e)), evals))
        return {"config": asdict(c), "collect": collected, "heads": heads, "evals": results,
                "decoder_head": main["name"], "decoders": decoders, "default_decoder": default,
                "train_seconds": t_train, "total_seconds": time.perf_counter() - t0,
                "machine": machine(), "versions": versions(), "trainer_sha256": self.trainer_sha}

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
    for e in res["evals"]:
        if not 0.0 <= e["mean"] <= 1.0 or e["env_steps"] <= 0:
            raise RuntimeError(f"evaluation {e['name']} {e['decoder']}: bad result {e['mean']}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a few tasks, demos, steps, episodes")
    p.add_argument("--work", type=Path, help="work folder (default target/metaworld/full|quick)")
    p.add_argument("--out", type=Path, help="RESULTS.md and charts (default: this folder; "
                                            "quick: the work folder)")
    p.add_argument("--trainer", type=Path, default=ROOT / "target" / "release" / "trainer")
    p.add_argument("--workers", type=int, default=2, help="jobs at once (2-core machine: 2)")
    p.add_argument("--fresh", action="store_true", help="discard earlier results in --work")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a Config field, e.g. steps=6000, seeds=0,1 (lists: commas)")
    a = p.parse_args()
    cfg = override(QUICK if a.quick else FULL, a.set)
    if not a.trainer.is_file():
        raise SystemExit(f"{a.trainer}: no trainer binary; `cargo build --release -p "
                         "actionmap-cli --bin trainer` first")
    work = a.work or ROOT / "target" / "metaworld" / ("quick" if a.quick else "full")
    out = a.out or (work if a.quick else HERE)
    if a.fresh and work.exists():
        shutil.rmtree(work)
    res = Experiment(cfg, work, a.trainer, a.workers).run()
    (work / "results.json").write_text(json.dumps(res, indent=1))
    report.write(res, out)
    print(f"wrote {work / 'results.json'}, {out / 'RESULTS.md'} and charts in "
          f"{res['total_seconds'] / 60:.1f} min", flush=True)
    if a.quick:
        check_quick(res)
        print("quick mode: all checks passed")


if __name__ == "__main__":
    main()
