"""Hot swap on the skill server (real process): 1 kHz queries through 10 swaps, bad publications."""

from __future__ import annotations

import pickle
import threading
import time

import msgpack
import numpy as np
import pytest

from protocol import decode, decode_array, encode, encode_array, parse_error
from tests.services.trainer_helpers import (
    POSE_GOAL,
    STARTUP_TIMEOUT,
    client_for,
    geodesic_bytes,
    wait_log,
    wait_served,
)

QUERY_PERIOD = 0.001  # s: the control loop's 1 kHz
SPEED_RTOL = 1e-9  # the speed of a reply matches the speed of the version it names
X_FAR = POSE_GOAL + np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # 0.3 m from the goal: full speed


GOAL_FACTOR = np.tanh(0.3 / 0.05)  # the geodesic field's slow-down at 0.3 m (goal radius 0.05 m)


def speed_of(version: int) -> float:
    return 0.5 + 0.1 * version  # m/s of the geodesic field published as ``version``


@pytest.fixture
def server(processes, zenoh_env):
    proc = processes.start("serve", "skill-server", name="skill-server")
    client = client_for(zenoh_env)
    client.wait_for(timeout=STARTUP_TIMEOUT)
    yield client, proc
    client.close()


class ControlLoop:
    """A 1 kHz control loop on a thread: one velocity query issued every millisecond without
    waiting for the previous reply (as a real-time loop cannot), every reply recorded."""

    def __init__(self, client):
        self.client = client
        self.key = client.keys.velocity("geodesic")
        self.payload = encode({"x": encode_array(X_FAR[None, :])})
        self.replies: dict[int, list] = {}  # query number -> [(time, version, speed) or error text]
        self.issued: list[float] = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _on_reply(self, seq: int):
        def callback(reply):  # Zenoh thread: decode and store only
            if reply.ok is not None:
                msg = decode(reply.ok.payload.to_bytes())
                xdot = decode_array(msg["xdot"], "xdot")
                item = (time.perf_counter(), int(msg["model_version"]), float(np.linalg.norm(xdot)))
            else:
                item = parse_error(reply.err.payload.to_bytes())
            with self._lock:
                self.replies.setdefault(seq, []).append(item)
        return callback

    def _run(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set():
            seq = len(self.issued)
            self.issued.append(time.perf_counter())
            self.client.session.get(self.key, handler=self._on_reply(seq), payload=self.payload,
                                    timeout=5.0)
            next_t += QUERY_PERIOD
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)

    def newest_version(self) -> int:
        with self._lock:
            done = [self.replies[i][0] for i in sorted(self.replies)[-20:]
                    if isinstance(self.replies[i][0][0], float)]
        return max((v for _, v, _ in done), default=0)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Stop issuing, then wait for the last queries' replies (or timeouts)."""
        self._stop.set()
        self._thread.join(5)
        deadline = time.monotonic() + 6.0
        while len(self.replies) < len(self.issued) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.1)  # a second reply to one query would show here


def _swap_ten_times(client, loop: ControlLoop) -> tuple[float, float]:
    """Publish versions 2..11, each once the loop is served the one before; (start, end) time."""
    # made before the clock runs
    files = {v: geodesic_bytes("geodesic", v, speed=speed_of(v)) for v in range(2, 12)}
    loop.start()
    try:
        time.sleep(0.5)
        t_swaps = time.perf_counter()
        for version in range(2, 12):
            client.session.put(client.keys.model("geodesic"), files[version])
            deadline = time.monotonic() + 10
            while loop.newest_version() < version:
                assert time.monotonic() < deadline, f"version {version} not served within 10 s"
                time.sleep(0.005)
            time.sleep(0.2)
        return t_swaps, time.perf_counter()
    finally:
        loop.stop()


def _check_every_reply(loop: ControlLoop) -> list:
    """Every query answered once, without an error, by the version it names, versions never
    going back; returns the replies in query order."""
    n = len(loop.issued)
    missing = [i for i in range(n) if i not in loop.replies]
    bad = {i: r for i, r in loop.replies.items() if len(r) != 1 or not isinstance(r[0][0], float)}
    assert not missing and not bad, (f"{len(missing)} unanswered, {len(bad)} errors, "
                                     f"e.g. {list(bad.items())[:3]}")
    ordered = [loop.replies[i][0] for i in range(n)]
    versions = [v for _, v, _ in ordered]
    assert all(a <= b for a, b in zip(versions, versions[1:], strict=False)), \
        "a version went backwards"
    assert set(versions) == set(range(1, 12))
    builtin = ordered[0][2]  # version 1 is the server's built-in field
    # every reply computed by the version it names
    for i, (_, version, speed) in enumerate(ordered):
        expected = builtin if version == 1 else speed_of(version) * GOAL_FACTOR
        assert speed == pytest.approx(expected, rel=SPEED_RTOL), f"query {i}, version {version}"
    return ordered


def _rate_and_latency(loop: ControlLoop, ordered: list, t_swaps: float, t_end: float) -> float:
    """Print the latencies; return the rate at which queries were issued during the swaps."""
    issued = loop.issued
    during = [i for i, t in enumerate(issued) if t_swaps <= t <= t_end]
    rate = len(during) / (t_end - t_swaps)
    latency = np.array([ordered[i][0] - issued[i] for i in during]) * 1e3
    before = np.array([ordered[i][0] - issued[i] for i, t in enumerate(issued)
                       if t < t_swaps]) * 1e3
    answered = [ordered[i][0] for i in during]
    print(f"\nbefore the swaps: latency median {np.median(before):.2f} ms; during: replies at "
          f"{len(answered) / (max(answered) - min(answered)):.0f} Hz")
    print(f"{len(during)} queries in {t_end - t_swaps:.2f} s during 10 swaps: {rate:.0f} Hz, "
          "0 errors, "
          f"latency median {np.median(latency):.2f} ms, p99 {np.percentile(latency, 99):.2f} ms, "
          f"max {latency.max():.1f} ms")
    return rate


def test_1khz_queries_through_10_swaps_without_an_error(server):
    """A 1 kHz control loop: one velocity query issued every millisecond (without waiting for
    the previous reply, as a real-time loop cannot), while versions 2..11 are published."""
    client, _ = server
    loop = ControlLoop(client)
    t_swaps, t_end = _swap_ten_times(client, loop)
    ordered = _check_every_reply(loop)
    rate = _rate_and_latency(loop, ordered, t_swaps, t_end)
    # The premise, not a timing target: queries kept coming at a control loop's rate during
    # the swaps (1 kHz is asked for; a loaded 2-core machine issues fewer, measured 855).
    assert rate > 500, f"only {rate:.0f} queries/s issued: the loop did not exercise the swaps"


def _bad_publications(tmp_path):
    import torch

    import models
    from models.manifolds import pose_manifold

    good = geodesic_bytes("geodesic", 5, speed=3.0)
    flow = models.RSDS(pose_manifold(), torch.as_tensor(POSE_GOAL), {"width": 8, "n_centers": 2})
    flow.metadata.update({"skill": "geodesic", "version": 5})
    doc = msgpack.unpackb(models.model_to_bytes(flow), raw=False)
    name, w = next((k, v) for k, v in doc["weights"].items() if len(v["shape"]) == 2)
    transposed = {**w, "shape": [w["shape"][1], w["shape"][0] + 1],
                  "data": w["data"] + b"\0" * 8 * w["shape"][1]}
    wrong_shape = {**doc, "weights": {**doc["weights"], name: transposed}}
    nan = np.frombuffer(w["data"], dtype="<f8").copy()
    nan[0] = np.nan
    nan_bearing = {**doc, "weights": {**doc["weights"], name: {**w, "data": nan.tobytes()}}}
    marker = tmp_path / "pwned"

    class Exploit:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    pickled_doc = {**doc, "weights": pickle.dumps(Exploit())}
    return marker, [
        ("corrupt", b"\xde\xad\xbe\xef" * 64, "not a valid .rsds file"),
        ("truncated", good[: len(good) // 2], "truncated"),
        ("wrong shape", msgpack.packb(wrong_shape, use_bin_type=True), "shape"),
        ("NaN-bearing", msgpack.packb(nan_bearing, use_bin_type=True), "non-finite"),
        ("pickle", pickle.dumps(Exploit()), "pickle"),
        ("torch.save", _torch_save_bytes(flow, tmp_path), "pickle"),
        ("pickle inside msgpack", msgpack.packb(pickled_doc, use_bin_type=True), "weights"),
        ("another skill's model", geodesic_bytes("other", 5), "it is for skill 'other'"),
    ]


def _torch_save_bytes(model, tmp_path) -> bytes:
    import torch

    path = tmp_path / "model.pt"
    torch.save(model, path)
    return path.read_bytes()


def test_bad_model_publications_are_refused_with_a_reason_and_v1_keeps_serving(server, tmp_path):
    client, proc = server
    marker, cases = _bad_publications(tmp_path)
    builtin = np.linalg.norm(client.velocity("geodesic", X_FAR))
    for case, data, words in cases:
        start = proc.log_path.stat().st_size
        client.session.put(client.keys.model("geodesic"), data)
        line = wait_log(proc.log_path, "refused model", start=start)
        assert words in line, f"{case}: {line}"
        reply = client.velocity_with_version("geodesic", X_FAR)
        xdot, version = reply.xdot, reply.model_version
        assert version == 1 and np.linalg.norm(xdot) == pytest.approx(builtin), case
    assert not marker.exists(), "a pickle was unpickled"
    # and a good one still goes in
    client.session.put(client.keys.model("geodesic"), geodesic_bytes("geodesic", 6, speed=3.0))
    assert wait_served(client, "geodesic", 6) == 6
    assert np.linalg.norm(client.velocity("geodesic", X_FAR)) == pytest.approx(3.0 * GOAL_FACTOR)
