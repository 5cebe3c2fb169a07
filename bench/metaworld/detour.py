"""Multimodal MetaWorld tasks: a virtual obstacle between the hand and its target, passed on a
side the scripted expert picks at random per episode.

Geometry (the xy plane, metres): for `reach-v3` the obstacle's center `c` is the midpoint of the
hand's start and the goal; for `pick-place-v3` the midpoint of the puck's start and the goal (the
carry is what crosses it). It is a vertical column of radius `RADIUS`; a step that ends with the
hand inside it is a collision, which ends the episode as a failure. `u` is the unit vector from
`c` toward the goal and `n` its left normal.

The expert (`DetourExpert`) is MetaWorld's own scripted policy, except while its target lies
beyond the obstacle and the hand is still before it (`(h - c) . u < 0`): it then steers for the
waypoint `c + LEAD u + side OFFSET n` (the target's height), with the task expert's gain. The
episode's `side`, +1 or -1, is drawn by the env at reset from the layout seed (a generator of its
own, so it says nothing about the layout); the policy never sees it. Both detours are equally
long; the start (reach) or the grasp point (pick-place) lies on the axis, so the two are equally
likely from there and the observation does not say which one a demonstration took. Averaging
them steers into the column.

The env's observation is the 39-D MetaWorld observation followed by the obstacle's center: 41-D,
which `mw.Features` turns into the policy input like any observation (with the MT10 one-hot of
the base task: 51-D).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

import mw

RADIUS = 0.04  # the column's radius
OFFSET = 0.10  # the waypoint's distance from the axis
LEAD = 0.02  # the waypoint's distance past the center, so the hand crosses (h - c) . u = 0
OBS_DIM = mw.OBS_DIM + 2


@dataclass(frozen=True)
class Task:
    """A multimodal task over MetaWorld task `base`."""

    base: str
    gain: float  # the base expert's proportional gain (MetaWorld's `move(..., p=gain)`)

    @property
    def name(self) -> str:
        return f"{self.base.removesuffix('-v3')}-detour"

    def start(self, obs: np.ndarray) -> np.ndarray:
        """The xy point the obstacle's axis starts from: the hand (reach) or the puck."""
        return np.asarray(obs[:2] if self.base == "reach-v3" else obs[4:6], np.float64)

    def target(self, expert: Any, obs: np.ndarray) -> np.ndarray:
        """Where the base expert steers the hand now (its `move` target)."""
        if self.base == "reach-v3":
            return np.asarray(obs[-3:], np.float64)
        return np.asarray(expert._desired_pos(expert._parse_obs(obs)), np.float64)


TASKS: tuple[Task, ...] = (Task("reach-v3", 5.0), Task("pick-place-v3", 10.0))


def task_named(name: str) -> Task:
    """The task called `name` (`reach-detour`, `pick-place-detour`)."""
    for t in TASKS:
        if t.name == name:
            return t
    raise ValueError(f"unknown multimodal task {name!r}; choose from {[t.name for t in TASKS]}")


def frame(center: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(u, n)`: the unit axis from the obstacle toward the goal and its left normal."""
    d = np.asarray(goal[:2], np.float64) - center
    u = d / max(float(np.linalg.norm(d)), 1e-9)
    return u, np.array([-u[1], u[0]])


# Salt of the side's generator, so that the side is not a function of anything else drawn from
# the seed.
SIDE_SALT = 0x51DE


class DetourEnv:
    """A MetaWorld env with the virtual obstacle: observations gain its center, a step into it
    ends the episode (`truncated`, `success` 0, `collided` True in `info`). Draws the episode's
    detour side at reset and records the hand's trajectory."""

    def __init__(self, task: Task) -> None:
        self.task = task
        self.env = mw.make_env(task.base)
        self.center = np.zeros(2)
        self.goal = np.zeros(3)
        self.side = 1.0
        self.collided = False
        self.trajectory: list[np.ndarray] = []
        self._seed = 0

    def seed(self, seed: int) -> None:
        self.env.seed(seed)
        self._seed = seed

    def reset(self) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset()
        rng = np.random.default_rng([SIDE_SALT, self._seed])
        self.side = 1.0 if rng.random() < 0.5 else -1.0
        self.goal = np.asarray(obs[-3:], np.float64)
        self.center = 0.5 * (self.task.start(obs) + self.goal[:2])
        self.collided = False
        self.trajectory = [np.asarray(obs[:3], np.float64)]
        return self.observe(obs), info

    def observe(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(obs, np.float64), self.center])

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.trajectory.append(np.asarray(obs[:3], np.float64))
        if np.linalg.norm(obs[:2] - self.center) < RADIUS:
            self.collided = True
            info = dict(info, success=0.0, collided=True)
            truncated = True
        return self.observe(obs), reward, terminated, truncated, info


@dataclass
class DetourExpert:
    """The base task's scripted expert with the detour on `env`'s side of this episode."""

    env: DetourEnv
    expert: Any = field(init=False)

    def __post_init__(self) -> None:
        self.expert = mw.make_expert(self.env.task.base)

    def get_action(self, obs_ext: np.ndarray) -> np.ndarray:
        """The raw expert action (4-D, float32) for an extended observation."""
        obs, center = obs_ext[:mw.OBS_DIM], obs_ext[mw.OBS_DIM:OBS_DIM]
        raw = np.asarray(self.expert.get_action(obs), np.float32).copy()
        task = self.env.task
        hand, target = np.asarray(obs[:3], np.float64), task.target(self.expert, obs)
        u, n = frame(center, obs[-3:])
        if np.dot(target[:2] - center, u) > 0 and np.dot(hand[:2] - center, u) < 0:
            w = center + LEAD * u + self.env.side * OFFSET * n
            raw[:3] = task.gain * (np.array([w[0], w[1], target[2]]) - hand)
        return raw
