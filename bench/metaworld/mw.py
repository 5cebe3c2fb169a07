"""MetaWorld pieces shared by the collector and the evaluator: tasks, seeds, envs, the label map.

Conventions (documented in RESULTS.md and README.md of this folder):

- Tasks are MetaWorld's MT10, in MetaWorld's own order; task id = index in `MT10`.
- Layouts: the goal-observable env classes with `_freeze_rand_vec = False` and
  `seeded_rand_vec = True`, so `env.seed(s); env.reset()` gives a fresh, reproducible layout
  per seed `s`. Demonstration seeds are `[0, EVAL_SEED_BASE)`, evaluation seeds start at
  `EVAL_SEED_BASE`, the ablations' development seeds at `DEV_SEED_BASE`: the sets never overlap.
- Policy input (the feature, `Features`): the 39-D observation followed by the 10-D MT10 one-hot
  task id, float32, 49-D: MetaWorld's MT10 convention (`metaworld.wrappers.OneHotWrapper`);
  or, in the no-one-hot regime, the 39-D observation alone (reach / push / pick-place then share
  one observation layout and the task is ambiguous). Optionally standardized per dimension
  with the demonstrations' mean and std (stored in the features file's metadata).
- Labels: xyz clipped to [-1, 1] (the env clips anyway), gripper binarized to
  `GRIPPER_OPEN` (-1) when the expert's effort is <= 0 (it emits 0.0 or -1.0) and to
  `GRIPPER_CLOSE` (0.6) when it is > 0 (it emits 0.6 or 1.0). Closing with 0.6 rather than 1.0
  keeps peg-insert-side at the expert's success rate (1.0 squeezes the peg out of the grasp).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MT10: tuple[str, ...] = (
    "reach-v3",
    "push-v3",
    "pick-place-v3",
    "door-open-v3",
    "drawer-open-v3",
    "drawer-close-v3",
    "button-press-topdown-v3",
    "peg-insert-side-v3",
    "window-open-v3",
    "window-close-v3",
)
OBS_DIM = 39
ACTION_DIM = 4
MAX_STEPS = 500
GRIPPER_OPEN = -1.0
GRIPPER_CLOSE = 0.6
EVAL_SEED_BASE = 1_000_000
# Layouts for the investigations (ablations) only, disjoint from both sets above: what the
# recipe is chosen on, so that the evaluation seeds never choose anything.
DEV_SEED_BASE = 2_000_000


def check_tasks(names: list[str]) -> list[str]:
    """Returns `names` if every one is an MT10 task, else raises naming the unknown ones."""
    unknown = [n for n in names if n not in MT10]
    if unknown:
        raise ValueError(f"not MT10 tasks: {unknown}; choose from {list(MT10)}")
    return names


def make_env(name: str) -> Any:
    """A goal-observable env for task `name` whose layout is re-drawn from the seed at reset."""
    # Imported here so that modules which only read results do not pay for mujoco.
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

    env = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{name}-goal-observable"]()
    env._freeze_rand_vec = False
    env.seeded_rand_vec = True
    return env


def reset(env: Any, seed: int) -> np.ndarray:
    """Resets `env` to the layout of `seed`; returns the first observation (39-D float64)."""
    env.seed(seed)
    obs, _ = env.reset()
    return obs


def make_expert(name: str) -> Any:
    """MetaWorld's scripted expert for task `name` (`get_action(obs)` is a pure function)."""
    from metaworld.policies import ENV_POLICY_MAP

    # The experts' gains exceed the action box on purpose; MetaWorld warns about it once.
    warnings.filterwarnings("ignore", message="Constant\\(s\\) may be too high")
    return ENV_POLICY_MAP[name]()


def state(obs: np.ndarray, task: int, one_hot: bool = True) -> np.ndarray:
    """The raw policy input: the observation, then (if `one_hot`) the MT10 one-hot of `task`."""
    o = np.asarray(obs, np.float32)
    if not one_hot:
        return o
    code = np.zeros(len(MT10), np.float32)
    code[task] = 1.0
    return np.concatenate([o, code])


@dataclass(frozen=True)
class Features:
    """How an observation becomes the feature a learned policy sees (one convention per file)."""

    one_hot: bool = True
    mean: np.ndarray | None = None  # per-dimension standardization, None: raw
    std: np.ndarray | None = None

    def __call__(self, obs: np.ndarray, task: int) -> np.ndarray:
        x = state(obs, task, self.one_hot)
        if self.mean is None or self.std is None:
            return x
        return ((x - self.mean) / self.std).astype(np.float32)

    @staticmethod
    def fit(raw: np.ndarray, one_hot: bool) -> Features:
        """Standardization by `raw`'s per-dimension mean and std (constant dimensions: std 1)."""
        std = raw.std(axis=0)
        return Features(one_hot, raw.mean(axis=0).astype(np.float32),
                        np.where(std > 1e-6, std, 1.0).astype(np.float32))

    def metadata(self) -> dict[str, str]:
        """The features file metadata that records this convention."""
        meta = {"one_hot": json.dumps(self.one_hot)}
        if self.mean is not None and self.std is not None:
            meta["feature_mean"] = json.dumps([float(v) for v in self.mean])
            meta["feature_std"] = json.dumps([float(v) for v in self.std])
        return meta

    @staticmethod
    def of_file(path: Path) -> Features:
        """The convention a features file was written with (`collect.py` records it)."""
        from safetensors import safe_open

        with safe_open(str(path), "np") as f:
            meta = f.metadata() or {}
        one_hot = json.loads(meta.get("one_hot", "true"))
        if "feature_mean" not in meta:
            return Features(one_hot)
        return Features(one_hot, np.array(json.loads(meta["feature_mean"]), np.float32),
                        np.array(json.loads(meta["feature_std"]), np.float32))


def label(raw: np.ndarray) -> np.ndarray:
    """The training label of an expert action: xyz clipped to [-1, 1], the gripper binarized."""
    out = np.clip(np.asarray(raw, dtype=np.float32), -1.0, 1.0)
    out[3] = GRIPPER_CLOSE if raw[3] > 0 else GRIPPER_OPEN
    return out
