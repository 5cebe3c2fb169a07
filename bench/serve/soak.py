"""Soak test of `trainer serve`: N clients for M minutes, each mixing valid requests with
garbage, NaN, oversized, truncated and slow-drip messages and abrupt disconnects.

Prints requests served, the errors returned by kind, p50 / p99 of the valid requests per time
window, and the server's RSS after warm-up / peak / at the end; exits 1 if a valid request
failed or the end RSS exceeds the after-warm-up RSS by more than 10 % plus one message (the
largest sent). Run by bench/serve/soak.sh, which builds, fits and starts the server.

    python soak.py --port P --pid PID [--clients 8] [--minutes 5] [--max-message-bytes B]
"""

import argparse
import base64
import os
import random
import socket
import struct
import threading
import time

import msgpack
import numpy as np
from openpi_client import msgpack_numpy
from websockets.sync.client import connect

KINDS = ["valid", "garbage", "nan", "oversized", "truncated", "slow-drip", "disconnect"]
# Out of 20 actions per client: mostly valid, every abuse often.
WEIGHTS = [10, 2, 2, 1, 2, 2, 1]


def rss_kb(pid, field):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(field):
                return int(line.split()[1])
    raise RuntimeError(f"no {field} for pid {pid}")


def observation(key, shape, rng, nan=False):
    x = rng.standard_normal(shape).astype(np.float32)
    if nan:
        x.flat[rng.integers(x.size)] = np.nan
    return msgpack_numpy.packb({key: x, "prompt": "soak"})


def raw_ws(port):
    """A websocket opened by hand, for what the library will not send: dripped and cut frames."""
    s = socket.create_connection(("127.0.0.1", port), timeout=30)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = s.recv(4096)
        if not chunk:
            raise ConnectionError("closed during the handshake")
        head += chunk
    if not head.startswith(b"HTTP/1.1 101"):
        raise ConnectionError(head.split(b"\r\n")[0].decode())
    rest = head.split(b"\r\n\r\n", 1)[1]
    return s, rest


def frame(payload, opcode=2):
    """A masked client frame."""
    mask = os.urandom(4)
    n = len(payload)
    if n < 126:
        hdr = struct.pack("!BB", 0x80 | opcode, 0x80 | n)
    elif n < 1 << 16:
        hdr = struct.pack("!BBH", 0x80 | opcode, 0x80 | 126, n)
    else:
        hdr = struct.pack("!BBQ", 0x80 | opcode, 0x80 | 127, n)
    body = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    return hdr + mask + body


def read_frame(s, buf):
    """One server frame (unmasked): (opcode, payload, leftover)."""
    def need(n):
        nonlocal buf
        while len(buf) < n:
            chunk = s.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            buf += chunk
    need(2)
    op, n = buf[0] & 0x0F, buf[1] & 0x7F
    off = 2
    if n == 126:
        need(4)
        n, off = struct.unpack("!H", buf[2:4])[0], 4
    elif n == 127:
        need(10)
        n, off = struct.unpack("!Q", buf[2:10])[0], 10
    need(off + n)
    return op, buf[off : off + n], buf[off + n :]


class Stats:
    def __init__(self):
        self.lock = threading.Lock()
        self.sent = {k: 0 for k in KINDS}
        self.errors = {}  # error kind -> count
        self.valid = []  # (t, latency s)
        self.failures = []  # valid requests that failed

    # What an error text says, by a phrase of it (the first that matches).
    PROBES = [
        ("not msgpack", "not msgpack"),
        ("after its msgpack value", "trailing bytes"),
        ("exceeds the limit", "oversized"),
        ("not a finite", "non-finite value"),
        ("must be a msgpack map", "not a map"),
        ("no key", "missing key"),
        ("must be a numpy array", "not an ndarray"),
    ]

    def error(self, text):
        kind = next((k for probe, k in self.PROBES if probe in text), text[:40])
        with self.lock:
            self.errors[kind] = self.errors.get(kind, 0) + 1


def client(i, a, stats, t0, deadline):
    rng = np.random.default_rng(1000 + i)
    pick = random.Random(i)
    ws = None
    while time.monotonic() < deadline:
        kind = pick.choices(KINDS, WEIGHTS)[0]
        with stats.lock:
            stats.sent[kind] += 1
        try:
            if kind in ("slow-drip", "disconnect"):
                s, buf = raw_ws(a.port)
                _, meta, buf = read_frame(s, buf)
                msg = frame(observation(a.obs_key, a.shape, rng))
                if kind == "disconnect":
                    s.sendall(msg[: len(msg) // 2])
                    s.close()
                    continue
                for k in range(0, len(msg), 16):
                    s.sendall(msg[k : k + 16])
                    time.sleep(0.002)
                op, payload, buf = read_frame(s, buf)
                if op != 2:
                    raise RuntimeError(f"slow-drip request got opcode {op}: {payload[:200]!r}")
                s.close()
                continue
            if ws is None:
                ws = connect(f"ws://127.0.0.1:{a.port}", compression=None, max_size=None)
                ws.recv()
            if kind == "valid":
                start = time.perf_counter()
                ws.send(observation(a.obs_key, a.shape, rng))
                reply = ws.recv()
                took = time.perf_counter() - start
                if isinstance(reply, str):
                    stats.failures.append(reply)
                else:
                    actions = msgpack_numpy.unpackb(reply)["actions"]
                    if not np.all(np.isfinite(actions)):
                        stats.failures.append("non-finite actions")
                    with stats.lock:
                        stats.valid.append((time.monotonic() - t0, took))
                continue
            if kind == "garbage":
                msg = bytes(rng.integers(0, 256, int(rng.integers(1, 512)), dtype=np.uint8))
            elif kind == "nan":
                msg = observation(a.obs_key, a.shape, rng, nan=True)
            elif kind == "oversized":
                msg = msgpack.packb({"blob": b"\0" * (a.max_message_bytes + 1024)})
            else:  # truncated
                whole = observation(a.obs_key, a.shape, rng)
                msg = whole[: int(rng.integers(1, len(whole)))]
            ws.send(msg)
            reply = ws.recv()
            if isinstance(reply, str):
                stats.error(reply)
            else:
                # Random bytes may be a valid msgpack map with the key: rare, and fine.
                stats.error("answered with actions")
        except Exception as e:  # noqa: BLE001 - every failure is counted
            if kind == "valid":
                stats.failures.append(f"{type(e).__name__}: {e}")
            else:
                stats.error(f"client side: {type(e).__name__}")
            if ws is not None:
                try:
                    ws.close()
                except Exception:  # noqa: BLE001
                    pass
            ws = None
    if ws is not None:
        ws.close()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--pid", type=int, required=True)
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--obs-key", default="state")
    ap.add_argument("--features", type=int, default=39)
    ap.add_argument("--max-message-bytes", type=int, default=1 << 20)
    ap.add_argument("--windows", type=int, default=5)
    a = ap.parse_args()
    a.shape = (a.features,)
    seconds = a.minutes * 60
    warmup = min(30.0, 0.2 * seconds)
    stats = Stats()
    t0 = time.monotonic()
    deadline = t0 + seconds
    threads = [
        threading.Thread(target=client, args=(i, a, stats, t0, deadline)) for i in range(a.clients)
    ]
    for t in threads:
        t.start()
    time.sleep(warmup)
    warm = rss_kb(a.pid, "VmRSS:")
    peak_rss = warm
    while any(t.is_alive() for t in threads):
        peak_rss = max(peak_rss, rss_kb(a.pid, "VmRSS:"))
        time.sleep(0.5)
    time.sleep(1.0)
    end = rss_kb(a.pid, "VmRSS:")
    hwm = rss_kb(a.pid, "VmHWM:")

    print(f"soak: {a.clients} clients for {a.minutes:g} min on port {a.port}\n")
    print("| kind | sent |")
    print("|---|---:|")
    for k in KINDS:
        print(f"| {k} | {stats.sent[k]} |")
    print("\n| errors returned, by kind | count |")
    print("|---|---:|")
    for k, n in sorted(stats.errors.items(), key=lambda kv: -kv[1]):
        print(f"| {k} | {n} |")
    print("\n| window (s) | valid served | p50 (ms) | p99 (ms) |")
    print("|---|---:|---:|---:|")
    width = seconds / a.windows
    for w in range(a.windows):
        lat = [x for t, x in stats.valid if w * width <= t < (w + 1) * width]
        if lat:
            p50, p99 = np.percentile(np.array(lat) * 1e3, [50, 99])
            print(f"| {w * width:.0f}-{(w + 1) * width:.0f} | {len(lat)} | {p50:.2f} | {p99:.2f} |")
        else:
            print(f"| {w * width:.0f}-{(w + 1) * width:.0f} | 0 | - | - |")
    largest = a.max_message_bytes + 1024 + 64
    allowed = warm * 1.10 + largest / 1024
    print("\n| server RSS (MB) | after warm-up | peak | end | end allowed |")
    print("|---|---:|---:|---:|---:|")
    print(
        f"| VmRSS (peak also VmHWM {hwm / 1024:.1f}) | {warm / 1024:.1f} | {peak_rss / 1024:.1f} "
        f"| {end / 1024:.1f} | {allowed / 1024:.1f} |"
    )
    print(f"\nvalid requests served: {len(stats.valid)}, failed: {len(stats.failures)}")
    ok = True
    if stats.failures:
        print("FAILED valid requests (first 5):", *stats.failures[:5], sep="\n  ")
        ok = False
    if not stats.valid:
        print("FAILED: no valid request was served")
        ok = False
    if end > allowed:
        print(f"FAILED: end RSS {end} kB exceeds {allowed:.0f} kB (after warm-up + 10 % + a message)")
        ok = False
    raise SystemExit(0 if ok else 1)


if __name__ == "__main__":
    main()
