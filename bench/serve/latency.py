"""Round-trip latency of `trainer serve` through openpi's client, on loopback.

    python latency.py [--obs-key state] [--requests N] [--seconds S] NAME=PORT [...]

Per server, with float64 39-D observations (what MetaWorld sends), one client and then two
clients at once: the client's round trip (`WebsocketClientPolicy.infer`, msgpack packing and
unpacking included), the server's own `infer_ms` (forward pass and decoding) as the in-run peer,
and its `prev_total_ms` (message arrival to reply sent). Prints a Markdown table of p50 / p99.
Each row stops after N requests or S seconds, whichever comes first.
"""

import argparse
import concurrent.futures
import os
import time

import numpy as np
from openpi_client import websocket_client_policy

WARMUP = 20
POOL = 64


def run_client(port, key, shape, requests, seconds, seed):
    rng = np.random.default_rng(seed)
    pool = [rng.uniform(-1, 1, size=shape) for _ in range(POOL)]
    policy = websocket_client_policy.WebsocketClientPolicy("127.0.0.1", port)
    for i in range(WARMUP):
        policy.infer({key: pool[i % POOL]})
    rt, infer, total = [], [], []
    deadline = time.perf_counter() + seconds
    for i in range(requests):
        t0 = time.perf_counter()
        out = policy.infer({key: pool[i % POOL]})
        rt.append((time.perf_counter() - t0) * 1e3)
        timing = out["server_timing"]
        infer.append(timing["infer_ms"])
        if i > 0:
            total.append(timing["prev_total_ms"])
        if time.perf_counter() > deadline:
            break
    return rt, infer, total


def row(name, port, key, clients, requests, seconds):
    shape = tuple(
        websocket_client_policy.WebsocketClientPolicy("127.0.0.1", port)
        .get_server_metadata()["features_shape"]
    )
    with concurrent.futures.ThreadPoolExecutor(clients) as pool:
        parts = [
            pool.submit(run_client, port, key, shape, requests // clients, seconds, c)
            for c in range(clients)
        ]
        results = [p.result() for p in parts]
    rt, infer, total = (np.concatenate([r[k] for r in results]) for k in range(3))

    def p(x):
        return np.percentile(x, [50, 99])

    (rt50, rt99), (in50, in99), (to50, to99) = p(rt), p(infer), p(total)
    return (
        f"| {name} | {clients} | {len(rt)} | {rt50:.3f} | {rt99:.3f} | {in50:.3f} | {in99:.3f} "
        f"| {to50:.3f} | {to99:.3f} | {rt50 - in50:.3f} |"
    )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--obs-key", default="features")
    ap.add_argument("--requests", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("servers", nargs="+", help="NAME=PORT")
    a = ap.parse_args()
    print(f"loopback, {os.cpu_count()} cores shared by client and server; times in ms\n")
    print(
        "| head | clients | requests | round trip p50 | p99 | server infer_ms p50 | p99 "
        "| server total p50 | p99 | round trip - infer (p50) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for spec in a.servers:
        name, port = spec.split("=", 1)
        for clients in (1, 2):
            print(row(name, int(port), a.obs_key, clients, a.requests, a.seconds), flush=True)


if __name__ == "__main__":
    main()
