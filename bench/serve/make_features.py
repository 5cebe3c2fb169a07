"""Writes a small MetaWorld-shaped features file for `trainer fit`.

`features` [N, 39] float32 (one state vector per observation, as MetaWorld's observation),
`actions` [N, T, 4] float32 (`xyz g`: a smooth function of the state, clipped to [-1, 1] like
MetaWorld's action space, and a gripper that closes when the "hand" nears the "object"),
`task` / `episode` [N] int64, metadata `layout` = "xyz g". Deterministic for a given seed.
With `--per-slot` the features are [N, T, 39] instead: the state plus a per-slot offset, the
shape of VLA action-token features. With `--layout "xyz rpy g"` the actions are 7-D (LIBERO's
layout): the rotation a further smooth function of the state.

    python make_features.py OUT.safetensors [--samples N] [--chunk T] [--seed S] [--per-slot]
                            [--layout "xyz rpy g"]
"""

import argparse

import numpy as np
from safetensors.numpy import save_file


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--samples", type=int, default=2048)
    ap.add_argument("--chunk", type=int, default=8)
    ap.add_argument("--episodes", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--per-slot", action="store_true")
    ap.add_argument("--layout", default="xyz g", choices=["xyz g", "xyz rpy g"])
    a = ap.parse_args()

    rng = np.random.default_rng(a.seed)
    n, t, h = a.samples, a.chunk, 39
    states = rng.uniform(-1.0, 1.0, size=(n, h)).astype(np.float32)
    hand, obj = states[:, 0:3], states[:, 4:7]
    rot = a.layout == "xyz rpy g"
    actions = np.empty((n, t, 7 if rot else 4), dtype=np.float32)
    for k in range(t):
        # Each slot moves a further fraction of the way from hand to object.
        step = (obj - hand) * (0.5 + 0.1 * k)
        actions[:, k, :3] = np.clip(step, -1.0, 1.0)
        if rot:
            actions[:, k, 3:6] = np.clip(0.5 * np.sin(states[:, 7:10] * (1 + 0.1 * k)), -1, 1)
        near = np.linalg.norm(obj - hand, axis=1) < 0.6 + 0.05 * k
        actions[:, k, -1] = np.where(near, 1.0, -1.0)
    episode = (np.arange(n) * a.episodes // n).astype(np.int64)
    task = (episode % 4).astype(np.int64)
    features = states
    if a.per_slot:
        offsets = 0.1 * np.arange(t, dtype=np.float32)[None, :, None]
        features = (states[:, None, :] + offsets).astype(np.float32)
    save_file(
        {"features": features, "actions": actions, "task": task, "episode": episode},
        a.out,
        metadata={"layout": a.layout},
    )


if __name__ == "__main__":
    main()
