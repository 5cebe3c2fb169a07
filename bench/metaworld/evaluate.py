"""Closed-loop MetaWorld evaluation of one policy over fixed evaluation seeds.

Per task and seed (`mw.EVAL_SEED_BASE + i`, disjoint from every demonstration seed): reset to
that layout, query the policy, execute the first `--execute` actions of its chunk open loop
(all of it if the chunk is shorter), re-query, until the env reports success (the episode
counts as a success) or the 500-step limit (a failure).

Policies: `expert` (MetaWorld's scripted expert, raw), `expert-labels` (the expert as the
training labels: clipped, gripper binarized), `zero` (holds still), `head:PATH` (starts
`trainer serve PATH` on a free port, with `--decoder`), `remote:HOST:PORT` (a running server).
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
from policies import ExpertPolicy, Policy, RemotePolicy, Server, ZeroPolicy


def episode(env: Any, policy: Policy, task: int, seed: int, execute: int,
            latencies: list[float]) -> tuple[bool, int]:
    """One closed-loop episode: (success, steps taken)."""
    obs = mw.reset(env, seed)
    steps = 0
    while steps < mw.MAX_STEPS:
        t0 = time.perf_counter()
        chunk = policy.infer(mw.state(obs, task))
        latencies.append(time.perf_counter() - t0)
        if chunk.ndim != 2 or chunk.shape[0] < 1 or chunk.shape[1] != mw.ACTION_DIM:
            raise ValueError(f"policy returned actions of shape {chunk.shape}, "
                             f"expected [T, {mw.ACTION_DIM}]")
        if not np.all(np.isfinite(chunk)):
            raise ValueError(f"policy returned non-finite actions {chunk.tolist()}")
        for a in chunk[:execute]:
            obs, _, _, truncated, info = env.step(np.clip(a, -1.0, 1.0).astype(np.float32))
            steps += 1
            if info["success"]:
                return True, steps
            if truncated:
                return False, steps
    return False, steps


def evaluate(policy: Policy, tasks: list[str], episodes: int, execute: int) -> dict[str, Any]:
    """Success of `policy` on `episodes` evaluation seeds of every task, with timings."""
    seeds = [mw.EVAL_SEED_BASE + i for i in range(episodes)]
    t0 = time.perf_counter()
    latencies: list[float] = []
    per_task: dict[str, Any] = {}
    total_steps = 0
    for name in tasks:
        env = mw.make_env(name)
        task = mw.MT10.index(name)
        results = [episode(env, policy, task, s, execute, latencies) for s in seeds]
        success = [ok for ok, _ in results]
        total_steps += sum(n for _, n in results)
        per_task[name] = {"rate": float(np.mean(success)), "success": success,
                          "mean_steps": float(np.mean([n for _, n in results]))}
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
def open_policy(spec: str, decoder: str | None, trainer: Path, log: Path) -> Any:
    """The policy named by `spec` (see the module docstring), live for the `with` block."""
    if spec == "expert":
        yield ExpertPolicy(labels=False)
    elif spec == "expert-labels":
        yield ExpertPolicy(labels=True)
    elif spec == "zero":
        yield ZeroPolicy()
    elif spec.startswith("head:"):
        head = Path(spec[len("head:"):])
        if not head.is_file():
            raise FileNotFoundError(f"head weights file {head} does not exist")
        with Server(trainer, head, decoder, log) as srv:
            yield RemotePolicy(srv.host, srv.port)
    elif spec.startswith("remote:"):
        host, _, port = spec[len("remote:"):].rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"policy {spec!r}: expected remote:HOST:PORT")
        yield RemotePolicy(host, int(port))
    else:
        raise ValueError(f"unknown policy {spec!r}: expected expert, expert-labels, zero, "
                         "head:PATH or remote:HOST:PORT")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="expert | expert-labels | zero | head:PATH | "
                                                    "remote:HOST:PORT")
    p.add_argument("--decoder", help="decoder spec passed to `trainer serve` (head: only)")
    p.add_argument("--tasks", nargs="+", default=list(mw.MT10), help="MT10 task names")
    p.add_argument("--episodes", type=int, default=50, help="evaluation seeds per task")
    p.add_argument("--execute", type=int, default=4, help="chunk actions executed per query")
    p.add_argument("--trainer", type=Path, default=Path("target/release/trainer"))
    p.add_argument("--server-log", type=Path, default=Path("target/metaworld/serve.log"))
    p.add_argument("--json", type=Path, help="write the result here")
    a = p.parse_args()
    if a.episodes < 1 or a.execute < 1:
        p.error("--episodes and --execute must be >= 1")
    tasks = mw.check_tasks(a.tasks)
    with open_policy(a.policy, a.decoder, a.trainer, a.server_log) as policy:
        result = evaluate(policy, tasks, a.episodes, a.execute)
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
