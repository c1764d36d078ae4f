"""The skill server as a real OS process, queried over real Zenoh by the client library."""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest

from clients import InvalidRequest, ServiceUnavailable, SkillClient, SkillNotFound
from protocol import SCHEMA_VERSION, Keys, parse_error

STARTUP_TIMEOUT = 60.0  # s: the server imports torch
GOAL = np.array([0.5, 0.0, 0.4, 1.0, 0.0, 0.0, 0.0])  # the built-in skill's attractor


def quat_log_direction(q, q_star):
    """Log_q(q*) on S^3 (unit 4-vectors), by the sphere formula, in numpy."""
    c = np.clip(q @ q_star, -1.0, 1.0)
    u = q_star - c * q
    return np.arccos(c) * u / np.linalg.norm(u)


@pytest.fixture(scope="module")
def server(module_stack):
    env, procs = module_stack
    proc = procs.start("serve", "skill-server", name="skill-server")
    client = SkillClient(config=env["RSDS_ZENOH_CONFIG"], prefix=env["RSDS_PREFIX"], timeout=5.0)
    client.wait_for(timeout=STARTUP_TIMEOUT)
    yield client, proc
    client.close()


def test_lists_and_describes_the_builtin_skill(server):
    client, _ = server
    names = [s.name for s in client.skills()]
    assert "geodesic" in names
    info = client.info("geodesic")
    assert info.manifold_name == "R3xS3" and info.ambient_dim == 7 and info.dim == 6
    np.testing.assert_allclose(info.attractor, GOAL)


def test_velocity_is_the_geodesic_field(server):
    client, _ = server
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.3, 0.3, size=(64, 3)) + GOAL[:3]
    q = rng.normal(size=(64, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    x = np.hstack([p, q])
    reply = client.velocity_with_version("geodesic", x)
    xdot, version = reply.xdot, reply.model_version
    assert xdot.shape == x.shape and version >= 1
    for xi, vi in zip(x, xdot, strict=True):
        # tangent to S^3 at q, and parallel to Log_x(x*) (the product's log map) with positive speed
        assert abs(vi[3:] @ xi[3:]) < 1e-9
        log = np.concatenate([GOAL[:3] - xi[:3], quat_log_direction(xi[3:], GOAL[3:])])
        cos = vi @ log / (np.linalg.norm(vi) * np.linalg.norm(log))
        assert cos > 1 - 1e-9
    # one state in, one state out
    single = client.velocity("geodesic", x[0])
    np.testing.assert_allclose(single, xdot[0], rtol=1e-12, atol=1e-15)
    # a batch equals its items one by one
    np.testing.assert_allclose(client.velocity("geodesic", x[:5]), xdot[:5], rtol=1e-12, atol=1e-15)


def test_velocity_vanishes_at_the_attractor(server):
    client, _ = server
    assert np.linalg.norm(client.velocity("geodesic", GOAL)) < 1e-9


def test_largest_batch_is_served(server):
    client, _ = server
    x = np.tile(GOAL + np.array([0.1, 0, 0, 0, 0, 0, 0]), (10_000, 1))
    assert client.velocity("geodesic", x).shape == (10_000, 7)


BAD_STATES = [
    ("wrong dimension", np.zeros((1, 6)), "7 coordinates"),
    ("NaN", np.array([[np.nan, 0, 0, 0, 0, 0, 1]]), "NaN or Inf"),
    ("Inf", np.array([[0, np.inf, 0, 0, 0, 0, 1]]), "NaN or Inf"),
    ("non-unit quaternion", np.array([[0.5, 0, 0.4, 0, 0, 0, 1.5]]), "state 0 is off R3xS3"),
    ("empty batch", np.zeros((0, 7)), "empty batch"),
    ("oversized batch", np.tile(GOAL, (10_001, 1)), "exceeds the limit"),
    ("3-D array", np.zeros((2, 2, 7)), "shape"),
]


@pytest.mark.parametrize("case, x, words", BAD_STATES, ids=[c[0] for c in BAD_STATES])
def test_bad_states_are_refused_with_a_reason(server, case, x, words):
    client, _ = server
    with pytest.raises(InvalidRequest) as err:
        client.velocity("geodesic", x)
    assert words in str(err.value), f"{case}: {err.value}"
    # and the server keeps serving
    assert client.velocity("geodesic", GOAL).shape == (7,)


def test_unknown_skill_is_refused(server):
    client, _ = server
    with pytest.raises(SkillNotFound) as err:
        client.velocity("no_such_skill", GOAL)
    assert "no_such_skill" in str(err.value) and "geodesic" in str(err.value)
    with pytest.raises(SkillNotFound):
        client.info("no_such_skill")


RAW_PAYLOADS = [
    ("not msgpack", b"\xc1\x00\xff", "malformed", "msgpack"),
    ("not a map", msgpack.packb([1, 2]), "malformed", "map"),
    ("wrong schema version", msgpack.packb({"v": SCHEMA_VERSION + 1, "x": 0}),
     "unsupported_version", "version"),
    ("no x", msgpack.packb({"v": SCHEMA_VERSION}), "malformed", "missing field"),
    ("x not an array", msgpack.packb({"v": SCHEMA_VERSION, "x": [1, 2, 3]}), "malformed",
     "array map"),
    ("bytes do not fit",
     msgpack.packb({"v": SCHEMA_VERSION, "x": {"dtype": "<f8", "shape": [1, 7], "data": b"12"}}),
     "malformed", "do not fit"),
    ("integer states",
     msgpack.packb({"v": SCHEMA_VERSION,
                    "x": {"dtype": "<i8", "shape": [1, 7], "data": b"\0" * 56}}),
     "invalid_argument", "float"),
    ("no payload", None, "malformed", "no payload"),
]


@pytest.mark.parametrize("case, payload, code, words", RAW_PAYLOADS,
                         ids=[c[0] for c in RAW_PAYLOADS])
def test_malformed_payloads_get_error_replies(server, case, payload, code, words):
    client, _ = server
    key = Keys(client.keys.prefix).velocity("geodesic")
    replies = list(client.session.get(key, payload=payload, timeout=5.0))
    assert len(replies) == 1 and replies[0].err is not None, case
    got_code, message = parse_error(replies[0].err.payload.to_bytes())
    assert got_code == code and words in message, f"{case}: {got_code} {message}"
    assert client.velocity("geodesic", GOAL).shape == (7,)


def test_killed_server_is_unavailable_and_a_restart_serves_again(processes, zenoh_env):
    proc = processes.start("serve", "skill-server", name="skill-server")
    with SkillClient(timeout=2.0) as client:
        client.wait_for(timeout=STARTUP_TIMEOUT)
        before = client.velocity("geodesic", GOAL + [0.1, 0, 0, 0, 0, 0, 0])
        processes.stop(proc, sig=9)
        t0 = time.monotonic()
        with pytest.raises(ServiceUnavailable):
            # the first query may still meet the dying session; within the timeout it is unavailable
            for _ in range(50):
                client.velocity("geodesic", GOAL)
                time.sleep(0.05)
        assert time.monotonic() - t0 < 2.0 + 1.0
        processes.start("serve", "skill-server", name="skill-server-2")
        client.wait_for(timeout=STARTUP_TIMEOUT)
        deadline = time.monotonic() + 10
        while True:  # liveliness may precede the queryable by a moment
            try:
                after = client.velocity("geodesic", GOAL + [0.1, 0, 0, 0, 0, 0, 0])
                break
            except ServiceUnavailable:
                assert time.monotonic() < deadline
                time.sleep(0.1)
        np.testing.assert_allclose(after, before)


def test_concurrent_queries_each_get_their_own_answer(server):
    """Queries sent at once queue up and are answered together (one model call per skill):
    each reply must still be the velocity at its own state, and a query with a bad state
    among them (off the sphere, NaN) fails alone, with its reason."""
    import threading

    from protocol import decode, decode_array, encode, encode_array

    client, _ = server
    rng = np.random.default_rng(1)
    x = np.hstack([GOAL[:3] + rng.uniform(-0.3, 0.3, (200, 3)), rng.normal(size=(200, 4))])
    x[:, 3:] /= np.linalg.norm(x[:, 3:], axis=1, keepdims=True)
    expected = client.velocity("geodesic", x)
    bad = set(range(7, len(x), 25))
    for i in bad:
        x[i, 3:] *= 3.0 if i % 2 else np.nan
    answers: dict[int, np.ndarray] = {}
    done = threading.Event()
    lock = threading.Lock()

    def on_reply(i):
        def cb(reply):
            with lock:
                answers[i] = (decode_array(decode(reply.ok.payload.to_bytes())["xdot"])
                              if reply.ok else decode(reply.err.payload.to_bytes()))
                if len(answers) == len(x):
                    done.set()
        return cb

    key = client.keys.velocity("geodesic")
    for i in range(len(x)):
        client.session.get(key, handler=on_reply(i),
                           payload=encode({"x": encode_array(x[i:i + 1])}), timeout=10.0)
    assert done.wait(30), f"{len(answers)} of {len(x)} answered"
    for i in range(len(x)):
        if i in bad:
            assert answers[i]["code"] == "invalid_argument", answers[i]
            assert ("NaN" if i % 2 == 0 else "unit") in answers[i]["message"], answers[i]
            continue
        assert isinstance(answers[i], np.ndarray), f"query {i} got an error: {answers[i]}"
        np.testing.assert_allclose(answers[i][0], expected[i], rtol=1e-12, atol=1e-15)


def test_the_demonstrations_of_a_shipped_skill_are_served(server):
    """Beside skills/shipped/grasp.rsds lies grasp_demos.npz: the server sends its positions
    (few enough to go unthinned); the built-in skill has none, and says so."""
    from services.skill_server.server import SHIPPED

    client, _ = server
    recorded = np.load(SHIPPED / "grasp_demos.npz")
    count = sum(1 for k in recorded.files if k.startswith("positions_"))
    info = client.info("grasp")
    assert info.demos == count > 0
    demos = client.demonstrations("grasp")
    assert len(demos) == count
    for i, x in enumerate(demos):
        np.testing.assert_array_equal(x, recorded[f"positions_{i}"])
    assert client.info("geodesic").demos == 0
    with pytest.raises(SkillNotFound, match="not known to this server"):
        client.demonstrations("geodesic")
