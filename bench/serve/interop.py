"""openpi's published client against running `trainer serve` servers, unchanged.

    python interop.py --obs-key state NAME=PORT:FEATURES:PREDICTED [...]

For each server: `/healthz`, the metadata, actions equal to `trainer predict` on the same
features (the trainer's own batch path), float64 and float32 observations alike, per-slot
confidence, openpi's `server_timing`, `ActionChunkBroker` stepping through the chunk, a text
error for each bad observation with the connection still usable, raw garbage and text frames,
and several clients at once. Prints one line per check and a closing `N passed, M failed` line;
exits 1 if any check failed.
"""

import argparse
import concurrent.futures
import traceback
import urllib.request

import numpy as np
import websockets.sync.client
from openpi_client import action_chunk_broker, msgpack_numpy, websocket_client_policy
from safetensors.numpy import load_file

# The trainer's forward pass (faer GEMM) and the core's (per-row dot products) sum in different
# orders; decoded actions agree to about 1e-6, and top-k near-ties can move a few more ulps.
TOLERANCE = 1e-4
SAMPLES = 12


class Checks:
    def __init__(self):
        self.passed = 0
        self.failed = 0

    def run(self, name, fn, *args):
        try:
            fn(*args)
        except Exception as e:  # noqa: BLE001 - every failure is reported, then counted
            self.failed += 1
            detail = "".join(traceback.format_exception_only(type(e), e)).strip()
            print(f"FAIL {name}: {detail}", flush=True)
        else:
            self.passed += 1
            print(f"ok   {name}", flush=True)


class Server:
    def __init__(self, spec, key):
        self.name, rest = spec.split("=", 1)
        port, features, predicted = rest.split(":", 2)
        self.port = int(port)
        self.key = key
        self.features = load_file(features)["features"]
        self.predicted = load_file(predicted)["actions"]
        self.t, self.d = self.predicted.shape[1:]

    def client(self):
        return websocket_client_policy.WebsocketClientPolicy("127.0.0.1", self.port)

    def obs(self, i, dtype=np.float32):
        return {self.key: self.features[i].astype(dtype), "prompt": "reach"}


def expect_error(policy, obs, fragment):
    try:
        policy.infer(obs)
    except RuntimeError as e:
        assert fragment in str(e), f"error {str(e)!r} lacks {fragment!r}"
    else:
        raise AssertionError(f"no error for an observation that should give {fragment!r}")


def healthz(s):
    with urllib.request.urlopen(f"http://127.0.0.1:{s.port}/healthz", timeout=10) as r:
        assert r.status == 200 and r.read() == b"OK\n", (r.status,)


def metadata(s):
    m = s.client().get_server_metadata()
    assert m["action_horizon"] == s.t and m["action_dim"] == s.d, m
    assert m["obs_key"] == s.key, m
    assert list(m["features_shape"]) == list(s.features.shape[1:]), m


def actions_match_predict(s):
    p = s.client()
    for i in range(min(SAMPLES, len(s.features))):
        for dtype in (np.float64, np.float32):
            a = p.infer(s.obs(i, dtype))["actions"]
            assert a.dtype == np.float32 and a.shape == (s.t, s.d), (a.dtype, a.shape)
            diff = float(np.max(np.abs(a - s.predicted[i])))
            assert diff <= TOLERANCE, f"sample {i} {dtype.__name__}: differs from predict by {diff:.3g}"


def confidence_and_timing(s):
    p = s.client()
    first = p.infer(s.obs(0))
    assert "prev_total_ms" not in first["server_timing"], first["server_timing"]
    r = p.infer(s.obs(1))
    timing = r["server_timing"]
    assert timing["infer_ms"] > 0 and timing["prev_total_ms"] > 0, timing
    grip = r["confidence"]["gripper"]["p_close"]
    assert grip.shape == (s.t,) and np.all((0 <= grip) & (grip <= 1)), grip
    for branch, v in r["confidence"].items():
        for field, x in v.items():
            assert x.shape == (s.t,) and np.all(np.isfinite(x)), (branch, field, x)


def chunk_broker(s):
    p = s.client()
    chunk = p.infer(s.obs(2))
    broker = action_chunk_broker.ActionChunkBroker(p, action_horizon=s.t)
    for step in range(2 * s.t):
        out = broker.infer(s.obs(2))
        a = out["actions"]
        assert a.shape == (s.d,), a.shape
        assert np.array_equal(a, chunk["actions"][step % s.t]), (step, a)
        if "translation" in out["confidence"]:
            assert out["confidence"]["translation"]["peak_mass"].shape == ()


def bad_observations_keep_the_connection(s):
    p = s.client()
    h = s.features.shape[1:]
    nan = s.features[0].copy()
    nan.flat[3] = np.nan
    bad = [
        ({"wrong": s.features[0]}, f'no key "{s.key}"'),
        ({s.key: s.features[0].astype(np.int64)}, 'dtype "<i8" is not supported'),
        ({s.key: np.zeros((*h[:-1], h[-1] + 1), np.float32)}, "does not fit the head"),
        ({s.key: nan}, "value NaN at index"),
        ({s.key: "a string"}, "must be a numpy array"),
        ({s.key: np.float32(1.0)}, "got a numpy scalar"),
    ]
    for obs, fragment in bad:
        expect_error(p, obs, fragment)
        a = p.infer(s.obs(0))["actions"]
        assert np.max(np.abs(a - s.predicted[0])) <= TOLERANCE


def raw_garbage_and_text_frames(s):
    with websockets.sync.client.connect(f"ws://127.0.0.1:{s.port}", compression=None, max_size=None) as ws:
        msgpack_numpy.unpackb(ws.recv())
        for frame, fragment in [
            (b"\xdd\xff\xff\xff\xff", "not msgpack"),
            (msgpack_numpy.packb([1, 2, 3]), "must be a msgpack map"),
            ("hello", "got a text frame"),
        ]:
            ws.send(frame)
            answer = ws.recv()
            assert isinstance(answer, str) and fragment in answer, answer
        ws.send(msgpack_numpy.packb(s.obs(0)))
        reply = msgpack_numpy.unpackb(ws.recv())
        assert reply["actions"].shape == (s.t, s.d)


def concurrent_clients(s):
    def one(c):
        p = s.client()
        for i in range(10):
            k = (c + i) % min(SAMPLES, len(s.features))
            a = p.infer(s.obs(k, np.float64))["actions"]
            assert np.max(np.abs(a - s.predicted[k])) <= TOLERANCE, (c, i)

    with concurrent.futures.ThreadPoolExecutor(3) as pool:
        for f in [pool.submit(one, c) for c in range(3)]:
            f.result(timeout=120)


CHECKS = [
    healthz,
    metadata,
    actions_match_predict,
    confidence_and_timing,
    chunk_broker,
    bad_observations_keep_the_connection,
    raw_garbage_and_text_frames,
    concurrent_clients,
]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--obs-key", default="features")
    ap.add_argument("servers", nargs="+", help="NAME=PORT:FEATURES:PREDICTED")
    a = ap.parse_args()
    checks = Checks()
    for spec in a.servers:
        s = Server(spec, a.obs_key)
        for fn in CHECKS:
            checks.run(f"{s.name}: {fn.__name__}", fn, s)
    print(f"interop: {checks.passed} passed, {checks.failed} failed")
    raise SystemExit(1 if checks.failed else 0)


if __name__ == "__main__":
    main()
