"""Collects MetaWorld expert demonstrations with DART noise into the trainer's features file.

Per task, episodes are drawn from consecutive seeds (fresh layouts) starting at `--first-seed`.
At every step the scripted expert labels the visited state (`mw.label`: xyz clipped to [-1, 1],
gripper binarized to -1 open / 0.6 close); the env executes that label plus DART noise: i.i.d.
Gaussian noise of std `--noise` on xyz (clipped to [-1, 1]; the gripper is executed clean).
An episode that reaches success is kept: its samples are the steps up to the first success
and `--settle` steps beyond (default 0: 20 settle steps, the expert holding the goal, lowered
closed-loop success for both heads: bench/metaworld/README.md); the label of sample t
is the chunk of the clean expert labels at the states actually visited t .. t+T-1 (the rollout
continues T-1 more steps for them; a chunk cut short by the 500-step limit repeats its last
label). Episodes that fail are dropped and
the next seed is tried.

Written tensors: `features` [N, H] f32 (`mw.Features`: the observation and the MT10 one-hot,
H = 49, or with `--no-one-hot` the observation alone, H = 39; with `--standardize` each
dimension standardized by the mean and std of all the collected samples), `actions`
[N, T, 4] f32, `task` [N] i32 (index in MT10), `episode` [N] i32 (unique over the file);
metadata `layout` "xyz g", `gripper_open` -1, `gripper_close` 0.6, the feature convention
(`one_hot`, `feature_mean`, `feature_std`) and the collection settings.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from safetensors.numpy import save_file

import mw


@dataclass
class Episode:
    """One kept demonstration."""

    task: int
    seed: int
    obs: np.ndarray  # [L, 39] observations at the sample steps
    chunks: np.ndarray  # [L, T, 4] clean label chunks


def rollout(env: object, expert: object, seed: int, chunk: int, settle: int,
            noise: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray] | None:
    """One noisy expert episode; `(observations [L, 39], chunks [L, T, 4])` if it succeeds."""
    obs = mw.reset(env, seed)
    observations, labels = [], []
    success_at = None
    for step in range(mw.MAX_STEPS):
        a = mw.label(expert.get_action(obs))
        observations.append(np.asarray(obs, np.float32))
        labels.append(a)
        executed = a.copy()
        executed[:3] = np.clip(a[:3] + rng.normal(0.0, noise, 3), -1.0, 1.0)
        obs, _, _, truncated, info = env.step(executed)
        if success_at is None and info["success"]:
            success_at = step
        if truncated or (success_at is not None and step >= success_at + settle + chunk - 1):
            break
    if success_at is None:
        return None
    lab = np.stack(labels)
    pad = np.repeat(lab[-1:], chunk, axis=0)
    lab = np.concatenate([lab, pad])
    n = min(success_at + 1 + settle, len(observations))
    chunks = np.stack([lab[t:t + chunk] for t in range(n)])
    return np.stack(observations[:n]), chunks


def collect_task(name: str, episodes: int, chunk: int, settle: int, noise: float,
                 noise_seed: int, first_seed: int) -> tuple[list[Episode], int]:
    """`episodes` successful demonstrations of `name` and the number of failed seeds skipped."""
    task = mw.MT10.index(name)
    env, expert = mw.make_env(name), mw.make_expert(name)
    kept: list[Episode] = []
    failed = 0
    seed = first_seed
    while len(kept) < episodes:
        if seed >= mw.EVAL_SEED_BASE:
            raise RuntimeError(f"{name}: demonstration seeds ran into the evaluation seeds")
        if failed > episodes:
            raise RuntimeError(f"{name}: the noisy expert failed {failed} of "
                               f"{failed + len(kept)} episodes; lower --noise")
        rng = np.random.default_rng([noise_seed, task, seed])
        got = rollout(env, expert, seed, chunk, settle, noise, rng)
        if got is None:
            failed += 1
        else:
            kept.append(Episode(task, seed, *got))
        seed += 1
    return kept, failed


def write(path: Path, eps: list[Episode], one_hot: bool, standardize: bool,
          meta: dict[str, str]) -> int:
    """Writes the episodes as a features file; returns the number of samples."""
    raw = np.concatenate([np.stack([mw.state(o, e.task, one_hot) for o in e.obs]) for e in eps])
    conv = mw.Features.fit(raw, one_hot) if standardize else mw.Features(one_hot)
    features = np.stack([conv(o, e.task) for e in eps for o in e.obs]).astype(np.float32)
    actions = np.concatenate([e.chunks for e in eps]).astype(np.float32)
    task = np.concatenate([np.full(len(e.obs), e.task, np.int32) for e in eps])
    episode = np.concatenate([np.full(len(e.obs), i, np.int32) for i, e in enumerate(eps)])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file({"features": features, "actions": actions, "task": task, "episode": episode},
              str(tmp), metadata={**meta, **conv.metadata()})
    tmp.replace(path)
    return len(features)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("-o", "--output", type=Path, required=True, help="features file to write")
    p.add_argument("--tasks", nargs="+", default=list(mw.MT10), help="MT10 task names")
    p.add_argument("--episodes", type=int, default=50, help="successful demos per task")
    p.add_argument("--chunk", type=int, default=8, help="actions per label chunk (T)")
    p.add_argument("--settle", type=int, default=0, help="steps kept past the first success")
    p.add_argument("--noise", type=float, default=0.2, help="DART noise std on executed xyz")
    p.add_argument("--noise-seed", type=int, default=0, help="seed of the noise generator")
    p.add_argument("--first-seed", type=int, default=0, help="first layout seed of every task")
    p.add_argument("--no-one-hot", action="store_true",
                   help="features without the task id: the 39-D observation alone")
    p.add_argument("--standardize", action="store_true",
                   help="standardize each feature dimension (mean, std of the samples)")
    a = p.parse_args()
    if a.episodes < 1 or a.chunk < 1 or a.settle < 0 or a.noise < 0:
        p.error("--episodes and --chunk must be >= 1, --settle and --noise >= 0")
    tasks = mw.check_tasks(a.tasks)

    t0 = time.perf_counter()
    eps: list[Episode] = []
    failed: dict[str, int] = {}
    for name in tasks:
        kept, failed[name] = collect_task(name, a.episodes, a.chunk, a.settle, a.noise,
                                          a.noise_seed, a.first_seed)
        eps += kept
    meta = {
        "layout": "xyz g",
        "gripper_open": str(mw.GRIPPER_OPEN),
        "gripper_close": str(mw.GRIPPER_CLOSE),
        "source": "MetaWorld 3.1.1 scripted experts (metaworld.policies), MT10, goal-observable",
        "features_are": ("39-D observation" + ("" if a.no_one_hot else
                         " then the 10-D MT10 one-hot task id") + ", float32"
                         + (", standardized per dimension (feature_mean, feature_std)"
                            if a.standardize else "")),
        "labels_are": "clean expert actions at the visited states t..t+T-1; xyz clipped to "
                      "[-1, 1]; gripper -1 open (expert <= 0) / 0.6 close (expert > 0)",
        "task_names": json.dumps({mw.MT10.index(n): n for n in tasks}),
        "chunk": str(a.chunk),
        "settle_steps": str(a.settle),
        "dart_noise_std": str(a.noise),
        "noise_seed": str(a.noise_seed),
        "episodes_per_task": str(a.episodes),
        "episode_seeds": json.dumps([e.seed for e in eps]),
        "failed_episodes": json.dumps(failed),
        "eval_seed_base": str(mw.EVAL_SEED_BASE),
    }
    n = write(a.output, eps, not a.no_one_hot, a.standardize, meta)
    dt = time.perf_counter() - t0
    print(json.dumps({"output": str(a.output), "samples": n, "episodes": len(eps),
                      "failed_episodes": failed, "seconds": round(dt, 1),
                      "bytes": a.output.stat().st_size}))


if __name__ == "__main__":
    main()
