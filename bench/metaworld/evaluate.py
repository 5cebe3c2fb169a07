"""Closed-loop MetaWorld evaluation of one policy over fixed evaluation seeds.

Per task and seed (`mw.EVAL_SEED_BASE + i`, or with `--layouts dev` the ablations'
`mw.DEV_SEED_BASE + i`; both disjoint from every demonstration seed): reset to
that layout, query the policy, execute the first `--execute` actions of its chunk open loop
(all of it if the chunk is shorter), re-query, until the env reports success (the episode
counts as a success) or the 500-step limit (a failure).

Policies: `expert` (MetaWorld's scripted expert, raw), `expert-labels` (the expert as the
training labels: clipped, gripper binarized), `zero` (holds still), `nearest:EPISODES` (1-NN over
the samples of `--demos` whose episode id is listed in the JSON file EPISODES, or `nearest:all`),
`head:PATH` (starts `trainer serve PATH` on a free port, with `--decoder`), `remote:HOST:PORT`
(a running server). Learned policies get the features the way `--demos` (the features file they
were trained on) records them (`mw.Features`: one-hot or not, standardized or not).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

import mw
from policies import ExpertPolicy, NearestPolicy, Policy, RemotePolicy, Server, ZeroPolicy


# MetaWorld's per-step diagnostics: did the hand get near the object, grasp it, and how close
# did the object come to the target; what tells the failure modes apart.
STAGES = ("near_object", "grasp_success")


def episode(env: Any, policy: Policy, task: int, seed: int, execute: int,
            latencies: list[float]) -> tuple[bool, int, dict[str, float]]:
    """One closed-loop episode: (success, steps taken, failure-mode diagnostics)."""
    obs = mw.reset(env, seed)
    steps = 0
    diag = {k: 0.0 for k in STAGES} | {"min_obj_to_target": float("inf")}
    while steps < mw.MAX_STEPS:
        t0 = time.perf_counter()
        chunk = policy.infer(obs, task)
        latencies.append(time.perf_counter() - t0)
        if chunk.ndim != 2 or chunk.shape[0] < 1 or chunk.shape[1] != mw.ACTION_DIM:
            raise ValueError(f"policy returned actions of shape {chunk.shape}, "
                             f"expected [T, {mw.ACTION_DIM}]")
        if not np.all(np.isfinite(chunk)):
            raise ValueError(f"policy returned non-finite actions {chunk.tolist()}")
        for a in chunk[:execute]:
            obs, _, _, truncated, info = env.step(np.clip(a, -1.0, 1.0).astype(np.float32))
            steps += 1
            for k in STAGES:
                diag[k] = max(diag[k], float(info.get(k, 0.0)))
            diag["min_obj_to_target"] = min(diag["min_obj_to_target"],
                                            float(info.get("obj_to_target", np.inf)))
            if info["success"]:
                return True, steps, diag
            if truncated:
                return False, steps, diag
    return False, steps, diag


def evaluate(policy: Policy, tasks: list[str], episodes: int, execute: int,
             seed_base: int = mw.EVAL_SEED_BASE) -> dict[str, Any]:
    """Success of `policy` on `episodes` layout seeds from `seed_base` of every task."""
    seeds = [seed_base + i for i in range(episodes)]
    t0 = time.perf_counter()
    latencies: list[float] = []
    per_task: dict[str, Any] = {}
    total_steps = 0
    for name in tasks:
        env = mw.make_env(name)
        task = mw.MT10.index(name)
        results = [episode(env, policy, task, s, execute, latencies) for s in seeds]
        success = [ok for ok, _, _ in results]
        total_steps += sum(n for _, n, _ in results)
        per_task[name] = {"rate": float(np.mean(success)), "success": success,
                          "mean_steps": float(np.mean([n for _, n, _ in results])),
                          "diagnostics": [{k: (v if np.isfinite(v) else None)
                                           for k, v in d.items()} for _, _, d in results]}
    lat = np.array(latencies) * 1e3
    return {
        "mean": float(np.mean([v["rate"] for v in per_task.values()])),
        "tasks": per_task,
        "seeds": seeds,
        "execute": execute,
        "seconds": time.perf_counter() - t0,
        "env_steps": total_steps,
        "queries": len(latencies),
        "query_ms_median": float(np.median(lat)),
        "query_ms_p99": float(np.percentile(lat, 99)),
    }


@contextlib.contextmanager
def open_policy(spec: str, decoder: str | None, trainer: Path, log: Path,
                demos: Path | None) -> Any:
    """The policy named by `spec` (see the module docstring), live for the `with` block."""
    def features() -> mw.Features:
        if demos is None:
            return mw.Features()
        if not demos.is_file():
            raise FileNotFoundError(f"--demos {demos} does not exist")
        return mw.Features.of_file(demos)

    if spec == "expert":
        yield ExpertPolicy(labels=False)
    elif spec == "expert-labels":
        yield ExpertPolicy(labels=True)
    elif spec == "zero":
        yield ZeroPolicy()
    elif spec.startswith("nearest:"):
        if demos is None or not demos.is_file():
            raise ValueError(f"policy {spec!r} needs --demos FEATURES_FILE")
        which = spec[len("nearest:"):]
        if which == "all":
            from safetensors import safe_open

            with safe_open(str(demos), "np") as f:
                episodes = sorted(set(f.get_tensor("episode").tolist()))
        else:
            episodes = json.loads(Path(which).read_text())
        yield NearestPolicy(demos, episodes)
    elif spec.startswith("head:"):
        head = Path(spec[len("head:"):])
        if not head.is_file():
            raise FileNotFoundError(f"head weights file {head} does not exist")
        conv = features()
        with Server(trainer, head, decoder, log) as srv:
            yield RemotePolicy(srv.host, srv.port, conv)
    elif spec.startswith("remote:"):
        host, _, port = spec[len("remote:"):].rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"policy {spec!r}: expected remote:HOST:PORT")
        yield RemotePolicy(host, int(port), features())
    else:
        raise ValueError(f"unknown policy {spec!r}: expected expert, expert-labels, zero, "
                         "nearest:EPISODES_JSON|all, head:PATH or remote:HOST:PORT")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="expert | expert-labels | zero | "
                   "nearest:EPISODES_JSON|all | head:PATH | remote:HOST:PORT")
    p.add_argument("--demos", type=Path, help="the features file the policy was trained on "
                   "(its feature convention; the 1-NN policy's table)")
    p.add_argument("--decoder", help="decoder spec passed to `trainer serve` (head: only)")
    p.add_argument("--tasks", nargs="+", default=list(mw.MT10), help="MT10 task names")
    p.add_argument("--episodes", type=int, default=50, help="evaluation seeds per task")
    p.add_argument("--execute", type=int, default=4, help="chunk actions executed per query")
    p.add_argument("--layouts", choices=["eval", "dev"], default="eval",
                   help="evaluation seeds (the tables) or development seeds (the ablations)")
    p.add_argument("--trainer", type=Path, default=Path("target/release/trainer"))
    p.add_argument("--server-log", type=Path, default=Path("target/metaworld/serve.log"))
    p.add_argument("--json", type=Path, help="write the result here")
    a = p.parse_args()
    if a.episodes < 1 or a.execute < 1:
        p.error("--episodes and --execute must be >= 1")
    tasks = mw.check_tasks(a.tasks)
    with open_policy(a.policy, a.decoder, a.trainer, a.server_log, a.demos) as policy:
        base = mw.EVAL_SEED_BASE if a.layouts == "eval" else mw.DEV_SEED_BASE
        result = evaluate(policy, tasks, a.episodes, a.execute, base)
    result.update(policy=a.policy, decoder=a.decoder)
    text = json.dumps(result, indent=1)
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(text)
    print(f"{a.policy} ({a.decoder or 'default decoder'}): mean success {result['mean']:.3f} "
          f"in {result['seconds']:.1f} s, query median {result['query_ms_median']:.2f} ms; "
          + ", ".join(f"{n} {v['rate']:.2f}" for n, v in result["tasks"].items()))


if __name__ == "__main__":
    main()
