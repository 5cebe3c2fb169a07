"""Round-trip latency of policy servers through openpi's client, on loopback, in alternating rounds.

    python latency.py [--obs-key state] [--requests N] [--rounds R] [--seconds S]
                      [--clients 1,4] [--check-p50 NAME=MS] [--check-ratio NAME/PEER=X] NAME=PORT...

Before timing, every `--check-ratio` pair is sent the same 16 observations and must answer the
same actions (1e-4) and confidences (1e-3): a peer that computes something else is no peer.

Per server and client count (1, then 4 at once), with float64 observations shaped as the
server's metadata says: the client's round trip (`WebsocketClientPolicy.infer`, msgpack packing
and unpacking included), the server's own `infer_ms` and its `prev_total_ms` (message arrival to
reply sent). The N requests of a row are spread over R rounds that visit the servers in turn,
the order reversed every round, so a load on the shared machine hits every server alike.
Prints a Markdown table of p50 / p99 and, for each `--check-ratio A/B=X`, B's p50 over A's;
exits 1 if a `--check-p50` (A's 1-client p50 at most MS) or `--check-ratio` (at least X at
every client count) target is missed.
"""

import argparse
import concurrent.futures
import os
import sys
import time

import numpy as np
from openpi_client import websocket_client_policy

WARMUP = 10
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


def shape_of(port):
    meta = websocket_client_policy.WebsocketClientPolicy("127.0.0.1", port).get_server_metadata()
    return tuple(meta["features_shape"])


def same_answers(ours, peer, key, shape):
    """The largest differences of actions and confidences between two servers' replies."""
    rng = np.random.default_rng(7)
    a = websocket_client_policy.WebsocketClientPolicy("127.0.0.1", ours)
    b = websocket_client_policy.WebsocketClientPolicy("127.0.0.1", peer)
    worst_a, worst_c = 0.0, 0.0
    for _ in range(16):
        obs = {key: rng.uniform(-1, 1, size=shape)}
        x, y = a.infer(obs), b.infer(obs)
        worst_a = max(worst_a, float(np.abs(x["actions"] - y["actions"]).max()))
        for branch, fields in x["confidence"].items():
            for field, v in fields.items():
                worst_c = max(worst_c, float(np.abs(v - y["confidence"][branch][field]).max()))
    return worst_a, worst_c


def one_round(port, key, shape, clients, requests, seconds, seed):
    with concurrent.futures.ThreadPoolExecutor(clients) as pool:
        parts = [
            pool.submit(run_client, port, key, shape, max(1, requests // clients), seconds,
                        seed + c)
            for c in range(clients)
        ]
        return [p.result() for p in parts]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--obs-key", default="features")
    ap.add_argument("--requests", type=int, default=1000, help="per server and client count")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=60.0, help="cap per round and server")
    ap.add_argument("--clients", default="1,4")
    ap.add_argument("--check-p50", action="append", default=[], metavar="NAME=MS")
    ap.add_argument("--check-ratio", action="append", default=[], metavar="NAME/PEER=X")
    ap.add_argument("servers", nargs="+", help="NAME=PORT")
    a = ap.parse_args()
    servers = [(n, int(p)) for n, p in (s.split("=", 1) for s in a.servers)]
    shapes = {name: shape_of(port) for name, port in servers}
    clients = [int(c) for c in a.clients.split(",")]
    per_round = max(1, a.requests // a.rounds)
    ports = dict(servers)
    for spec in a.check_ratio:
        ours, peer = spec.split("=")[0].split("/")
        da, dc = same_answers(ports[ours], ports[peer], a.obs_key, shapes[ours])
        print(f"{ours} vs {peer} on the same 16 observations: actions differ by at most "
              f"{da:.1e}, confidences by {dc:.1e}", file=sys.stderr)
        if da > 1e-4 or dc > 1e-3:
            sys.exit(f"{peer} does not answer what {ours} answers (actions {da:.1e}, "
                     f"confidences {dc:.1e})")
    got = {}
    for c in clients:
        for r in range(a.rounds):
            order = servers if r % 2 == 0 else servers[::-1]
            for name, port in order:
                parts = one_round(port, a.obs_key, shapes[name], c, per_round, a.seconds,
                                  1000 * r)
                acc = got.setdefault((name, c), ([], [], []))
                for part in parts:
                    for k in range(3):
                        acc[k].extend(part[k])

    def p(x):
        return np.percentile(x, [50, 99]) if len(x) else (float("nan"), float("nan"))

    load = open("/proc/loadavg").read().split()[:3]
    print(f"loopback, {os.cpu_count()} cores shared by clients and servers, {a.rounds} "
          f"alternating rounds; load average {' '.join(load)} at the end; times in ms\n")
    print("| server | clients | requests | round trip p50 | p99 | server infer_ms p50 | p99 "
          "| server total p50 | p99 |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    p50 = {}
    for name, _ in servers:
        for c in clients:
            rt, infer, total = got[(name, c)]
            (rt50, rt99), (in50, in99), (to50, to99) = p(rt), p(infer), p(total)
            p50[(name, c)] = rt50
            print(f"| {name} | {c} | {len(rt)} | {rt50:.3f} | {rt99:.3f} | {in50:.3f} "
                  f"| {in99:.3f} | {to50:.3f} | {to99:.3f} |", flush=True)
    missed, ratios, p50s = [], [], []
    if a.check_ratio:
        print("\n| head | clients | round trip p50, this project | PyTorch peer | peer / this |")
        print("|---|---:|---:|---:|---:|")
    for spec in a.check_ratio:
        pair, x = spec.split("=")
        ours, peer = pair.split("/")
        # A ratio checked at 0 is reported only (its table rows), not a target.
        if float(x) > 0:
            ratios.append(f"{pair} >= {x}x")
        for c in clients:
            ratio = p50[(peer, c)] / p50[(ours, c)]
            print(f"| {ours} | {c} | {p50[(ours, c)]:.3f} | {p50[(peer, c)]:.3f} "
                  f"| {ratio:.2f}x |")
            if ratio < float(x):
                missed.append(f"{ours} with {c} clients: {ratio:.2f}x {peer} (< {x}x)")
    for spec in a.check_p50:
        name, ms = spec.split("=")
        p50s.append(f"{name} 1-client p50 <= {ms} ms")
        c = clients[0]
        if p50[(name, c)] > float(ms):
            missed.append(f"{name} with {c} client: round trip p50 {p50[(name, c)]:.3f} ms "
                          f"(> {ms} ms)")
    print()
    for m in missed:
        print(f"TARGET MISSED: {m}")
    if missed:
        sys.exit(1)
    print("All targets met: " + ", ".join(p50s + ratios) + ".")


if __name__ == "__main__":
    main()
