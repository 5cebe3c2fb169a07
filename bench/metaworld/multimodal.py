"""The multimodal benchmark: detours around a virtual obstacle (`detour.py`), where averaging the
two demonstrated strategies steers into it; and the same decoders on MT10.

`run`: collect the multimodal expert's DART-noised demonstrations (`collect.rollout` and
`collect.write`, so the feature convention is `experiment.py`'s); train both heads per
(fraction, seed) with exactly `experiment.py`'s recipe (`Experiment.train`, its configuration
with this suite's tasks, demonstrations, fractions and seeds); choose the new decoders'
parameters closed loop on development layouts (seeds from `mw.DEV_SEED_BASE`) with the 100 %
seed-0 heatmap head, by a rule fixed here (best mean success, ties to the first listed); then
evaluate every row closed loop on the evaluation layouts (from `mw.EVAL_SEED_BASE`) through
`trainer serve` and openpi's client (`evaluate.episode`): the expert, the L1 head, and the
heatmap head with `topk:10:1.0`, the mode-seeking decoder, the chain, the chain with `:carry` and
with `:ensemble` (the server runs with `--replan EXECUTE`; the client marks each episode's first
query with the `reset` key). `mt10`: the MT10 heatmap heads of `experiment.py`'s recipe (100 %),
each evaluated with `topk:10:1.0` and the new decoders (the parameters `run` chose) under the
MT10 protocol. `suite` (the default, what `run.sh --suite multimodal` runs) does both. Each
rewrites `MULTIMODAL.md` (`mm_report.py`). Every job is cached by its configuration
(`experiment.cached`), so an interrupted run resumes. `eval` is one evaluation job (what `run`
and `mt10` start, at most `--workers` at a time).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Iterator

import numpy as np

import collect
import detour
import evaluate
import experiment
import mm_report
import mw
from experiment import ROOT, cached, run_logged
from policies import RemotePolicy, Server

HERE = Path(__file__).resolve().parent
TOPK = "topk:10:1.0"
# Trajectories kept per (evaluation, task) for the figure.
KEEP_TRAJECTORIES = 4


@dataclasses.dataclass
class Suite:
    """Everything about the multimodal suite that is not `experiment.py`'s recipe."""

    tasks: list[str]
    demos: int  # demonstrations per task (validation episodes included)
    fractions: list[float]
    seeds: list[int]
    eval_episodes: int  # per task
    dev_episodes: int  # per task, for choosing the parameters
    k: int  # top-k of the mode search
    radii: list[float]  # candidates for the mode radius
    smooths: list[float]  # candidates for the chain's S
    mt10_seeds: list[int]  # training seeds of the MT10 heads


FULL = Suite(tasks=[t.name for t in detour.TASKS], demos=52, fractions=[1.0, 0.1],
             seeds=[0, 1, 2], eval_episodes=50, dev_episodes=25, k=64, radii=[0.2, 0.35, 0.5],
             smooths=[0.1, 0.25, 0.6], mt10_seeds=[0, 1, 2])
QUICK = Suite(tasks=["reach-detour"], demos=6, fractions=[1.0], seeds=[0], eval_episodes=3,
              dev_episodes=2, k=32, radii=[0.35], smooths=[0.25], mt10_seeds=[0])


def recipe(base: experiment.Config, **changes: Any) -> experiment.Config:
    """`experiment.py`'s configuration `base` with `changes` (no learning-curve snapshots)."""
    return dataclasses.replace(base, curve_fractions=[], decoders=False, **changes)


# -------------------------------------------------------------------------------------------
# demonstrations


def demonstrations(path: Path, suite: Suite, cfg: experiment.Config) -> dict[str, Any]:
    """`suite.demos` successful demonstrations per task (DART noise `cfg.noise`, no collision)
    written to `path` in `cfg`'s feature convention."""
    t0 = time.perf_counter()
    eps: list[collect.Episode] = []
    failed: dict[str, int] = {}
    left = 0
    for name in suite.tasks:
        task = detour.task_named(name)
        env = detour.DetourEnv(task)
        expert, code = detour.DetourExpert(env), mw.MT10.index(task.base)
        failed[name], seed, kept = 0, 0, 0
        while kept < suite.demos:
            if failed[name] > suite.demos:
                raise RuntimeError(f"{name}: the noisy expert failed {failed[name]} episodes")
            rng = np.random.default_rng([0, code, seed])
            got = collect.rollout(env, expert, seed, cfg.chunk, cfg.settle, cfg.noise, rng)
            if got is None:
                failed[name] += 1
            else:
                eps.append(collect.Episode(code, seed, *got))
                left += env.side > 0
                kept += 1
            seed += 1
    meta = {"layout": "xyz g", "gripper_open": str(mw.GRIPPER_OPEN),
            "gripper_close": str(mw.GRIPPER_CLOSE), "tasks": json.dumps(suite.tasks),
            "observation_is": "39-D MetaWorld observation, then the obstacle's center (2-D)"}
    samples = collect.write(path, eps, cfg.one_hot, cfg.standardize, meta)
    return {"samples": samples, "episodes": len(eps), "left": int(left),
            "failed_episodes": failed, "wall_seconds": time.perf_counter() - t0}


class Multimodal(experiment.Experiment):
    """`experiment.Experiment` whose demonstrations are the multimodal expert's."""

    def __init__(self, suite: Suite, cfg: experiment.Config, work: Path, trainer: Path,
                 workers: int) -> None:
        super().__init__(cfg, work, trainer, workers)
        self.suite = suite

    def collect(self) -> dict[str, Any]:
        s, c = self.suite, self.cfg
        conf = {"multimodal": [s.tasks, s.demos, c.chunk, c.settle, c.noise, c.one_hot,
                               c.standardize, detour.RADIUS, detour.OFFSET, detour.LEAD]}
        return cached(self.work / "collect.json", conf,
                      lambda: demonstrations(self.demos, s, c))


# -------------------------------------------------------------------------------------------
# closed-loop evaluation


class SessionPolicy(RemotePolicy):
    """`RemotePolicy` whose first query of an episode carries `reset`, so the server's
    per-connection state (the chunk carried across queries) starts over."""

    def __init__(self, host: str, port: int, features: mw.Features) -> None:
        super().__init__(host, port, features)
        self.fresh = True

    def reset(self) -> None:
        self.fresh = True

    def infer(self, obs: np.ndarray, task: int) -> np.ndarray:
        msg: dict[str, Any] = {self.key: self.features(obs, task)}
        if self.fresh:
            msg["reset"] = True
            self.fresh = False
        return np.asarray(self.client.infer(msg)["actions"])


class DetourExpertPolicy:
    """The multimodal expert as its labels (clipped, gripper binarized), one action per query;
    it detours on the side of the env it drives."""

    def __init__(self, env: detour.DetourEnv) -> None:
        self.expert = detour.DetourExpert(env)

    def reset(self) -> None:
        """The side is the env's, drawn at its reset."""

    def infer(self, obs: np.ndarray, task: int) -> np.ndarray:
        return mw.label(self.expert.get_action(obs))[None]


def in_frame(env: detour.DetourEnv) -> list[list[float]]:
    """The episode's hand trajectory in the obstacle's frame: `[along u, along n]`, mm."""
    traj = np.array(env.trajectory)[:, :2] - env.center
    u, n = detour.frame(env.center, env.goal)
    return np.round(np.stack([traj @ u, traj @ n], axis=1) * 1000, 1).tolist()


@contextlib.contextmanager
def served(trainer: Path, head: Path, decoder: str | None, demos: Path, execute: int, log: Path
           ) -> Iterator[SessionPolicy]:
    """`trainer serve HEAD --replan EXECUTE` and a session on it in `demos`' convention."""
    srv = Server(trainer, head, decoder, log)
    srv.cmd += ["--replan", str(execute)]
    with srv:
        yield SessionPolicy(srv.host, srv.port, mw.Features.of_file(demos))


def eval_main(a: argparse.Namespace) -> None:
    """One evaluation job: `--policy expert` or `head:PATH` (with `--decoder`), on MT10 or
    multimodal tasks; success, collisions, steps and a few trajectories per task."""
    t0, latencies, per_task = time.perf_counter(), [], {}
    with contextlib.ExitStack() as stack:
        remote = None
        if a.policy != "expert":
            head = Path(a.policy.removeprefix("head:"))
            remote = stack.enter_context(served(a.trainer, head, a.decoder, a.demos, a.execute,
                                                a.log))
        for name in a.tasks:
            multimodal = name.endswith("-detour")
            task = detour.task_named(name) if multimodal else None
            env = detour.DetourEnv(task) if task else mw.make_env(name)
            code = mw.MT10.index(task.base if task else name)
            policy = remote or DetourExpertPolicy(env)
            rec: dict[str, list[Any]] = {"success": [], "collided": [], "steps": [],
                                         "trajectories": []}
            for i in range(a.episodes):
                policy.reset()
                ok, n, _ = evaluate.episode(env, policy, code, a.seed_base + i, a.execute,
                                            latencies)
                rec["success"].append(ok)
                rec["steps"].append(n)
                if multimodal:
                    rec["collided"].append(bool(env.collided))
                    if i < KEEP_TRAJECTORIES:
                        rec["trajectories"].append(in_frame(env))
            per_task[name] = {"rate": float(np.mean(rec["success"])), **rec}
    lat = np.array(latencies) * 1e3
    out = {"policy": a.policy, "decoder": a.decoder,
           "mean": float(np.mean([v["rate"] for v in per_task.values()])), "tasks": per_task,
           "seed_base": a.seed_base, "episodes": a.episodes, "execute": a.execute,
           "seconds": time.perf_counter() - t0, "queries": len(latencies),
           "query_ms_median": float(np.median(lat)) if len(lat) else None}
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(out))


class Runner:
    """Evaluation jobs of one experiment's work folder, cached."""

    def __init__(self, exp: experiment.Experiment, tasks: list[str], episodes: dict[str, int]
                 ) -> None:
        self.exp, self.tasks, self.episodes = exp, tasks, episodes

    def evaluate(self, name: str, policy: str, decoder: str | None, layouts: str
                 ) -> dict[str, Any]:
        work, c = self.exp.work, self.exp.cfg
        base = mw.EVAL_SEED_BASE if layouts == "eval" else mw.DEV_SEED_BASE
        tag = f"{layouts}-{name}" + (f"-{decoder.replace(':', '_')}" if decoder else "")
        out = work / "evals" / f"{tag}.json"
        cmd = [sys.executable, str(HERE / "multimodal.py"), "eval", "--policy", policy,
               "--tasks", *self.tasks, "--episodes", str(self.episodes[layouts]),
               "--seed-base", str(base), "--execute", str(c.execute),
               "--trainer", str(self.exp.trainer), "--demos", str(self.exp.demos),
               "--log", str(work / "logs" / f"serve-{tag}.log")]
        if decoder:
            cmd += ["--decoder", decoder]
        stamp: Any = policy
        if policy.startswith("head:"):
            stamp = json.loads(Path(policy[5:]).with_suffix(".json").read_text())["config"]
        conf = {"cmd": cmd[3:], "policy": stamp, "demos": self.exp.collect()["config"],
                "trainer": self.exp.trainer_sha}

        def run() -> dict[str, Any]:
            tmp = out.with_suffix(".part.json")
            run_logged(cmd + ["--json", str(tmp)], work / "logs" / f"eval-{tag}.log")
            rec = json.loads(tmp.read_text())
            tmp.unlink()
            return rec
        rec = cached(out, conf, run)
        rec.update(name=name, decoder=decoder, layouts=layouts)
        print(f"eval {layouts} {name} [{decoder or '-'}]: success {rec['mean']:.3f} "
              f"({rec['seconds']:.0f} s)", flush=True)
        return rec


def trained(exp: experiment.Experiment, head: str, fraction: float, seed: int
            ) -> dict[str, Any]:
    rec = exp.train(head, fraction, seed)
    print(f"fit {rec['name']}: val MAE {next(iter(rec['val_mae'].values())):.4f} "
          f"({rec['seconds']:.0f} s)", flush=True)
    return rec


def mode_spec(k: int, radius: float) -> str:
    return f"mode:{k}:{radius}:1.0"


def chain_spec(k: int, radius: float, smooth: float, carry: str = "") -> str:
    return f"chain:{k}:{radius}:{smooth}:1.0" + (f":{carry}" if carry else "")


def choose(pool: ThreadPoolExecutor, run: Runner, head: dict[str, Any], specs: list[str]
           ) -> tuple[str, list[dict[str, Any]]]:
    """The spec of best mean success on the development layouts (ties: the first listed)."""
    recs = list(pool.map(lambda d: run.evaluate(head["name"], f"head:{head['path']}", d, "dev"),
                         specs))
    best = max(range(len(specs)), key=lambda i: (recs[i]["mean"], -i))
    return specs[best], recs


def run_suite(suite: Suite, cfg: experiment.Config, work: Path, trainer: Path, workers: int
              ) -> dict[str, Any]:
    t0 = time.perf_counter()
    exp = Multimodal(suite, cfg, work, trainer, workers)
    collected = exp.collect()
    print(f"collected {collected['samples']} samples ({collected['episodes']} episodes, "
          f"{collected['left']} left detours)", flush=True)
    run = Runner(exp, suite.tasks, {"eval": suite.eval_episodes, "dev": suite.dev_episodes})
    # The heatmap heads (the long trainings) first, so the two workers finish together.
    jobs = [(h, f, s) for h in ("heatmap", "l1") for f in suite.fractions for s in suite.seeds]
    with ThreadPoolExecutor(workers) as pool:
        heads = list(pool.map(lambda j: trained(exp, *j), jobs))
        t_train = time.perf_counter() - t0
        tuner = next(h for h in heads if (h["head"], h["fraction"], h["seed"]) ==
                     ("heatmap", suite.fractions[0], suite.seeds[0]))
        mode, dev_mode = choose(pool, run, tuner, [mode_spec(suite.k, r) for r in suite.radii])
        radius = float(mode.split(":")[2])
        chain, dev_chain = choose(pool, run, tuner,
                                  [chain_spec(suite.k, radius, s) for s in suite.smooths])
        smooth = float(chain.split(":")[3])
        t_tune = time.perf_counter() - t0 - t_train
        decoders = [TOPK, mode, chain, chain_spec(suite.k, radius, smooth, "carry"),
                    chain_spec(suite.k, radius, smooth, "ensemble")]
        evals: list[tuple[str, str, str | None]] = [("expert", "expert", None)]
        for h in heads:
            for d in (decoders if h["head"] == "heatmap" else [None]):
                evals.append((h["name"], f"head:{h['path']}", d))
        results = list(pool.map(lambda e: run.evaluate(*e, "eval"), evals))
    return {"suite": dataclasses.asdict(suite), "recipe": dataclasses.asdict(exp.cfg),
            "collect": collected, "heads": heads, "evals": results,
            "dev": dev_mode + dev_chain, "chosen": {"mode": mode, "chain": chain,
                                                   "radius": radius, "smooth": smooth},
            "decoders": decoders, "obstacle": {"radius": detour.RADIUS, "offset": detour.OFFSET,
                                               "lead": detour.LEAD},
            "train_seconds": t_train, "tune_seconds": t_tune,
            "total_seconds": time.perf_counter() - t0,
            "job_seconds": experiment.job_seconds(heads, [*dev_mode, *dev_chain, *results]),
            "machine": experiment.machine(),
            "load": os.getloadavg()}


class Trained(experiment.Experiment):
    """The heads an `experiment.py` run already trained in `source` (its demonstrations and
    training records), evaluated from this work folder: nothing is retrained."""

    def __init__(self, cfg: experiment.Config, work: Path, trainer: Path, workers: int,
                 source: Path) -> None:
        super().__init__(cfg, work, trainer, workers)
        self.source, self.demos = source.resolve(), source.resolve() / "demos.safetensors"

    def collect(self) -> dict[str, Any]:
        return json.loads((self.source / "collect.json").read_text())

    def train(self, head: str, fraction: float, seed: int) -> dict[str, Any]:
        name = f"{head}-f{fraction:g}-s{seed}"
        path = self.source / "heads" / f"{name}.amap"
        record = path.with_suffix(".json")
        if not record.is_file() or not path.is_file():
            raise SystemExit(f"{record}: {self.source} has no trained {name} (yet)")
        rec = json.loads(record.read_text())
        rec.update(name=name, head=head, fraction=fraction, seed=seed, path=str(path))
        return rec


def run_mt10(suite: Suite, cfg: experiment.Config, chosen: dict[str, Any], work: Path,
             trainer: Path, workers: int, heads_from: Path | None) -> dict[str, Any]:
    """The MT10 heatmap heads of `experiment.py`'s recipe (trained here, or taken from the
    `experiment.py` work folder `heads_from`) with `topk:10:1.0` and the new decoders (the
    parameters the multimodal suite chose), under the MT10 protocol."""
    t0 = time.perf_counter()
    if heads_from is None:
        exp = experiment.Experiment(cfg, work, trainer, workers)
    else:
        exp = Trained(cfg, work, trainer, workers, heads_from)
    exp.collect()
    run = Runner(exp, list(cfg.tasks), {"eval": cfg.eval_episodes})
    k, r, s = suite.k, chosen["radius"], chosen["smooth"]
    decoders = [TOPK, mode_spec(k, r), chain_spec(k, r, s), chain_spec(k, r, s, "carry")]
    with ThreadPoolExecutor(workers) as pool:
        heads = list(pool.map(lambda sd: trained(exp, "heatmap", 1.0, sd), suite.mt10_seeds))
        evals = list(pool.map(lambda e: run.evaluate(*e, "eval"),
                              [(h["name"], f"head:{h['path']}", d)
                               for h in heads for d in decoders]))
    return {"recipe": dataclasses.asdict(cfg), "heads": heads, "evals": evals,
            "decoders": decoders, "heads_from": str(heads_from) if heads_from else None,
            "total_seconds": time.perf_counter() - t0,
            "job_seconds": experiment.job_seconds(heads, evals),
            "machine": experiment.machine(), "load": os.getloadavg()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("command", nargs="?", default="suite", choices=["suite", "run", "mt10", "eval"],
                   help="suite: run, then mt10 (what run.sh --suite multimodal does)")
    p.add_argument("--quick", action="store_true", help="a tiny suite (CI smoke)")
    p.add_argument("--no-mt10", action="store_true", help="suite: skip the MT10 rows")
    p.add_argument("--mt10-heads", type=Path, help="mt10: evaluate the heads an experiment.py "
                   "run trained in this work folder (e.g. target/metaworld/full/onehot) "
                   "instead of training them")
    p.add_argument("--work", type=Path, help="work folder (default target/metaworld/multimodal"
                                             "[-quick])")
    p.add_argument("--out", type=Path, help="MULTIMODAL.md and figures (default: this folder; "
                                            "quick: the work folder)")
    p.add_argument("--trainer", type=Path, default=ROOT / "target" / "release" / "trainer")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--fresh", action="store_true", help="discard earlier results in --work")
    # `eval` only:
    p.add_argument("--policy")
    p.add_argument("--decoder")
    p.add_argument("--tasks", nargs="+")
    p.add_argument("--episodes", type=int)
    p.add_argument("--seed-base", type=int)
    p.add_argument("--execute", type=int, default=4)
    p.add_argument("--demos", type=Path, help="the features file the head was trained on")
    p.add_argument("--log", type=Path)
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    if a.command == "eval":
        return eval_main(a)
    suite, base = (QUICK, experiment.QUICK) if a.quick else (FULL, experiment.FULL)
    work = a.work or ROOT / "target" / "metaworld" / ("multimodal-quick" if a.quick
                                                       else "multimodal")
    out = a.out or (work if a.quick else HERE)
    if a.fresh and work.exists():
        shutil.rmtree(work)
    if not a.trainer.is_file():
        raise SystemExit(f"{a.trainer}: no trainer binary; `cargo build --release -p "
                         "actionmap-cli --bin trainer` first")
    results = work / "results.json"
    t0 = time.perf_counter()
    if a.command in ("suite", "run"):
        cfg = recipe(base, tasks=[detour.task_named(t).base for t in suite.tasks],
                     demos=suite.demos, fractions=suite.fractions, seeds=suite.seeds)
        res = run_suite(suite, cfg, work, a.trainer, a.workers)
        results.write_text(json.dumps(res))
        mm_report.write(work, out)
    if a.command == "mt10" or (a.command == "suite" and not a.no_mt10):
        if not results.is_file():
            raise SystemExit(f"{results}: run the multimodal suite first (it chooses the "
                             "decoders' parameters the MT10 rows use)")
        chosen = json.loads(results.read_text())["chosen"]
        cfg = recipe(base, fractions=[1.0], seeds=suite.mt10_seeds)
        mt = run_mt10(suite, cfg, chosen, work / "mt10", a.trainer, a.workers, a.mt10_heads)
        (work / "mt10.json").write_text(json.dumps(mt))
        mm_report.write(work, out)
    print(f"wrote {out / 'MULTIMODAL.md'} in {(time.perf_counter() - t0) / 60:.1f} min",
          flush=True)
    if a.quick:
        mm_report.check_quick(work)


if __name__ == "__main__":
    main()
