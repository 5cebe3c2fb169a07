"""Policies the evaluator can query: an observation (39-D) and the task id in, an action chunk
[T, 4] out. Learned policies see only the feature `mw.Features` makes of the observation (the
task id only through the one-hot, and not at all in the no-one-hot regime); the scripted
expert reads the task to pick its script.

- `ExpertPolicy`: MetaWorld's scripted expert, raw (`labels=False`) or as the training labels
  (`labels=True`: clipped, gripper binarized), one action per query.
- `ZeroPolicy`: the trivial policy, holds still with the gripper open.
- `NearestPolicy`: 1-nearest-neighbour lookup over training features: the label chunk of the
  closest training sample (Euclidean, in the feature space the heads see).
- `RemotePolicy`: a policy server spoken to with openpi's websocket client.
- `Server`: starts `trainer serve HEAD` on a free port and stops it (SIGTERM) on exit.
"""

from __future__ import annotations

import re
import subprocess
import threading
import time
import urllib.request
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np

import mw


class Policy(Protocol):
    """Maps one observation to a chunk of actions."""

    def infer(self, obs: np.ndarray, task: int) -> np.ndarray:
        """The action chunk [T, 4] (T >= 1) for observation `obs` [39] of MT10 task `task`."""
        ...


class ExpertPolicy:
    """MetaWorld's scripted expert (a pure function of the observation), chunk of one."""

    def __init__(self, labels: bool) -> None:
        self.labels = labels
        self.experts: dict[str, Any] = {}

    def infer(self, obs: np.ndarray, task: int) -> np.ndarray:
        if task not in self.experts:
            self.experts[task] = mw.make_expert(mw.MT10[task])
        raw = self.experts[task].get_action(np.asarray(obs, np.float64))
        return (mw.label(raw) if self.labels else np.asarray(raw, np.float32))[None]


class ZeroPolicy:
    """Zero xyz motion, gripper open."""

    def infer(self, obs: np.ndarray, task: int) -> np.ndarray:
        return np.array([[0.0, 0.0, 0.0, mw.GRIPPER_OPEN]], np.float32)


class NearestPolicy:
    """The label chunk of the nearest training feature (a lookup table: the heads' floor)."""

    def __init__(self, demos: Path, episodes: list[int]) -> None:
        from safetensors.numpy import load_file

        t = load_file(str(demos))
        keep = np.isin(t["episode"], np.asarray(episodes))
        if not keep.any():
            raise ValueError(f"{demos}: none of the episodes {episodes[:5]}... is in the file")
        self.x = t["features"][keep].astype(np.float32)
        self.sq = np.einsum("ij,ij->i", self.x, self.x)
        self.chunks = t["actions"][keep]
        self.features = mw.Features.of_file(demos)

    def infer(self, obs: np.ndarray, task: int) -> np.ndarray:
        f = self.features(obs, task)
        # |x - f|^2 up to the constant |f|^2: one matrix-vector product per query.
        return self.chunks[int(np.argmin(self.sq - 2.0 * (self.x @ f)))]


class RemotePolicy:
    """A policy behind openpi's websocket protocol; the feature goes under `key`."""

    def __init__(self, host: str, port: int, features: mw.Features, key: str = "state") -> None:
        from openpi_client.websocket_client_policy import WebsocketClientPolicy

        self.client = WebsocketClientPolicy(host, port)
        self.features, self.key = features, key

    def infer(self, obs: np.ndarray, task: int) -> np.ndarray:
        state = self.features(obs, task)
        return np.asarray(self.client.infer({self.key: state})["actions"])


_SERVING = re.compile(r"serving .* on ws://([^:\s]+):(\d+)")


class Server:
    """`trainer serve HEAD` on a free port, as a context manager; its stderr goes to `log`."""

    def __init__(self, trainer: Path, head: Path, decoder: str | None, log: Path,
                 key: str = "state", timeout: float = 60.0) -> None:
        self.cmd = [str(trainer), "serve", str(head), "--host", "127.0.0.1", "--port", "0",
                    "--obs-key", key]
        if decoder is not None:
            self.cmd += ["--decoder", decoder]
        self.log, self.timeout = log, timeout
        self.proc: subprocess.Popen[str] | None = None
        self.host, self.port = "127.0.0.1", 0

    def __enter__(self) -> Server:
        self.log.parent.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True)
        assert self.proc.stderr is not None
        found: list[tuple[str, int]] = []
        ready = threading.Event()
        threading.Thread(target=self._drain, args=(self.proc.stderr, found, ready),
                         daemon=True).start()
        if not ready.wait(self.timeout) or not found:
            self.__exit__()
            raise RuntimeError(f"`{' '.join(self.cmd)}` did not print `serving ... on ws://HOST:"
                               f"PORT` within {self.timeout:.0f} s; its stderr is in {self.log}")
        self.host, self.port = found[0]
        self._wait_healthy()
        return self

    def _drain(self, stream: IO[str], found: list[tuple[str, int]],
               ready: threading.Event) -> None:
        """Copies the server's stderr to the log; signals the `serving` line (or EOF)."""
        with open(self.log, "w") as out:
            for line in stream:
                out.write(line)
                out.flush()
                m = _SERVING.search(line)
                if m and not ready.is_set():
                    found.append((m.group(1), int(m.group(2))))
                    ready.set()
        ready.set()

    def _wait_healthy(self) -> None:
        url = f"http://{self.host}:{self.port}/healthz"
        deadline = time.monotonic() + self.timeout
        while True:
            try:
                with urllib.request.urlopen(url, timeout=5) as r:
                    if r.status == 200:
                        return
            except OSError:
                pass
            if time.monotonic() > deadline:
                self.__exit__()
                raise RuntimeError(f"{url} did not answer 200 within {self.timeout:.0f} s")
            time.sleep(0.1)

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
