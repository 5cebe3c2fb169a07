"""Policies the evaluator can query: a state (`mw.state`, 49-D) in, an action chunk [T, 4] out.

- `ExpertPolicy`: MetaWorld's scripted expert, raw (`labels=False`) or as the training labels
  (`labels=True`: clipped, gripper binarized), one action per query.
- `ZeroPolicy`: the trivial policy, holds still with the gripper open.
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
    """Maps one state to a chunk of actions."""

    def infer(self, state: np.ndarray) -> np.ndarray:
        """The action chunk [T, 4] (T >= 1) for `state` [49]."""
        ...


class ExpertPolicy:
    """MetaWorld's scripted expert (a pure function of the observation), chunk of one."""

    def __init__(self, labels: bool) -> None:
        self.labels = labels
        self.experts: dict[str, Any] = {}

    def infer(self, state: np.ndarray) -> np.ndarray:
        obs, task = mw.split_state(state)
        if task not in self.experts:
            self.experts[task] = mw.make_expert(task)
        raw = self.experts[task].get_action(obs)
        return (mw.label(raw) if self.labels else np.asarray(raw, np.float32))[None]


class ZeroPolicy:
    """Zero xyz motion, gripper open."""

    def infer(self, state: np.ndarray) -> np.ndarray:
        return np.array([[0.0, 0.0, 0.0, mw.GRIPPER_OPEN]], np.float32)


class RemotePolicy:
    """A policy behind openpi's websocket protocol; the state goes under `key`."""

    def __init__(self, host: str, port: int, key: str = "state") -> None:
        from openpi_client.websocket_client_policy import WebsocketClientPolicy

        self.client = WebsocketClientPolicy(host, port)
        self.key = key

    def infer(self, state: np.ndarray) -> np.ndarray:
        return np.asarray(self.client.infer({self.key: state.astype(np.float32)})["actions"])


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
