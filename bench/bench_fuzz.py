"""Bad input at scale: generated bad messages to every queryable and the model subscriber of a
private stack (skill server, simulator, trainer), over raw Zenoh, not through the client.

For each key, N messages from a seeded generator: random bytes, msgpack of the wrong type,
maps missing fields or with fields of the wrong type, deep and wide maps, arrays with wrong
dtypes, shapes and byte counts, NaN and Inf, empty and oversized batches, wrong schema
versions; unknown names are keys of their own. The teach keys are fuzzed while a teach
session records (TEACH_KEYS), and keys that would act on any map get fields that keep each
message invalid (POISON). One query in flight at a time; each must get a
reply (an error, or an answer where the key ignores its payload) within 100 ms. Model puts of
random bytes and truncated model files must leave the served version unchanged. Afterwards
every service must be alive, answer a valid request, and its resident size is given after a
warm-up pass (a tenth as many messages) and at the end. Prints JSON.

    nice -n 10 .venv/bin/python bench/bench_fuzz.py [--per-key 10000] [--seed 0]
    .venv/bin/python bench/bench_fuzz_files.py     # model and demonstration files
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np
from _stack import REPO, stop

from protocol import Keys, encode, encode_array, encode_with_array
from protocol.messages import MAX_BATCH, SCHEMA_VERSION
from services.launcher import private_env

REPLY_BUDGET = 0.1  # s
KEYS = ("skills", "skill/geodesic/velocity", "skill/geodesic/info", "skill/nope/velocity",
        "robot/panda/state", "robot/panda/execute", "robot/panda/perturb", "robot/panda/reset",
        "robot/panda/goal/nogoal/result", "robot/panda/goal/nogoal/shift",
        "robot/panda/goal/nogoal/cancel", "train", "train/nojob/progress",
        "train/nojob/cancel", "store/nope", "skill/geodesic/demos", "skill/nope/demos")
# Keys that act on a map without required fields get a poison that keeps every message
# invalid (the camera would render an image at its default size for any map).
POISON = {"robot/panda/camera": lambda rng: {"width": _pick(rng, [np.nan, 0, 1e9, "wide"])}}


# Keys of a teach session, fuzzed while one records (the session's own stop and cancel are
# left out: they read no payload, so the first message would end the session). "LIVE" is the
# session's id. Each has a poison: fields merged into every map, so that no message is a
# valid request (a start with a valid rate would begin teaching; a guide with a good pose would
# move the robot).
TEACH_KEYS = {
    "robot/panda/teach": lambda rng: {"rate_hz": _pick(rng, [np.nan, np.inf, -1.0, 0.0, 1e6,
                                                             "fast", [1], True])},
    "robot/panda/guide": lambda rng: {"teach_id": "LIVE", "pose": _pick(rng, [
        [np.nan] * 7, [5.0, 5.0, 5.0, 0, 0, 0, 1], [0.5] * 6, "home", {"a": 1}])},
    "robot/panda/guide#unknown-session": lambda rng: {"teach_id": "nope"},
    "robot/panda/teach/LIVE/result": None,
    "robot/panda/teach/nope/stop": None,
    "robot/panda/teach/nope/cancel": None,
    "robot/panda/teach/nope/result": None,
}


def _pick(rng, items):
    return items[int(rng.integers(len(items)))]


def bad_message(rng: np.random.Generator, poison: dict | None = None) -> bytes:
    """One generated bad payload (never a valid request of any key that acts on it); a map
    gets the ``poison`` fields too."""
    kind = int(rng.integers(9))
    if poison and kind >= 2:
        msg = msgpack.unpackb(_bad_message(rng, kind), raw=False, strict_map_key=False)
        return msgpack.packb({**msg, **poison}) if isinstance(msg, dict) else msgpack.packb(msg)
    return _bad_message(rng, kind)


def _bad_message(rng: np.random.Generator, kind: int) -> bytes:
    if kind == 0:
        return rng.bytes(int(rng.integers(0, 2000)))
    if kind == 1:
        return msgpack.packb([1, "x", None][: int(rng.integers(4))])
    if kind == 2:
        return msgpack.packb({"v": SCHEMA_VERSION + 1 + int(rng.integers(5)), "x": 1})
    if kind == 3:
        nested: dict = {"v": SCHEMA_VERSION}
        for _ in range(int(rng.integers(1, 200))):
            nested = {"v": SCHEMA_VERSION, "x": nested}
        return msgpack.packb(nested)
    if kind == 4:
        return msgpack.packb({"v": SCHEMA_VERSION, **{f"k{i}": i for i in range(2000)}})
    if kind == 5:  # an array whose byte count does not match
        return msgpack.packb({"v": SCHEMA_VERSION, "x": {"dtype": "<f8", "shape": [1, 7],
                                                         "data": rng.bytes(55)}})
    if kind == 6:  # wrong dtype or shape
        dtype = ["<i4", "|u1", "<c16", "object", ">f8"][int(rng.integers(5))]
        return msgpack.packb({"v": SCHEMA_VERSION, "x": {"dtype": dtype, "shape": [2, 3],
                                                         "data": b"\0" * 48},
                              "goal": "north", "force": [1, 2]})
    if kind == 7:  # NaN and Inf states, goals and forces
        bad = [np.nan, np.inf, -np.inf][int(rng.integers(3))]
        return encode({"x": encode_array(np.full((1, 7), bad)), "goal": [bad] * 7,
                       "force": [bad, 0.0, 0.0], "skill": "geodesic"})
    n = [0, MAX_BATCH + 1][int(rng.integers(2))]  # empty or oversized batch
    return encode_with_array({}, "x", np.zeros((n, 7)))


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def fuzz_key(session, key: str, n: int, rng, poison=None) -> dict:
    late, missing, ok, err, worst = 0, 0, 0, 0, 0.0
    for _ in range(n):
        payload = bad_message(rng, poison(rng) if poison else None)
        t0 = time.perf_counter()
        replies = list(session.get(key, payload=payload, timeout=1.0))
        dt = time.perf_counter() - t0
        worst = max(worst, dt)
        late += dt > REPLY_BUDGET
        if not replies:
            missing += 1
        ok += sum(r.ok is not None for r in replies)
        err += sum(r.err is not None for r in replies)
    return {"messages": n, "ok": ok, "error": err, "no_reply": missing, "over_100ms": late,
            "worst_ms": worst * 1e3}


def fuzz_teach(session, n: int, rng) -> dict:
    """TEACH_KEYS, n messages each, while a teach session (begun and canceled here) records."""
    from protocol import decode

    (reply,) = session.get("fuzz/robot/panda/teach", payload=encode({"rate_hz": 10.0}),
                           timeout=10.0)
    tid = decode(reply.ok.payload.to_bytes())["teach_id"]
    try:
        out = {}
        for label, poison in TEACH_KEYS.items():
            live = (lambda r, p=poison: {k: tid if v == "LIVE" else v
                                         for k, v in p(r).items()}) if poison else None
            key = "fuzz/" + label.split("#")[0].replace("LIVE", tid)
            out[label] = fuzz_key(session, key, n, rng, live)
        return out
    finally:
        list(session.get(f"fuzz/robot/panda/teach/{tid}/cancel", payload=encode({}),
                         timeout=10.0))


def fuzz_models(session, keys: Keys, n: int, rng) -> int:
    import models
    from services.skill_server.registry import builtin_skills
    good = models.model_to_bytes(builtin_skills()["geodesic"])
    for i in range(n):
        cut = good[: int(rng.integers(0, len(good)))] if i % 2 else rng.bytes(500)
        session.put(keys.model("geodesic"), cut)
    return n


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--per-key", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    import zenoh

    from protocol.config import zenoh_config

    env = private_env(Path(tempfile.mkdtemp(prefix="rsds-fuzz-")), prefix="fuzz",
                      log_level="WARNING")
    env["PYTHONPATH"] = str(REPO)
    names = {"skill_server": "skill-server", "sim": "sim", "trainer": "trainer"}
    logs = Path(env["RSDS_MODELS"]).parent
    procs = {s: subprocess.Popen([sys.executable, "-m", "apps.cli", "serve", c], env=env,
                                 stdout=open(logs / f"{c}.log", "wb"), stderr=subprocess.STDOUT)
             for s, c in names.items()}
    keys, rng = Keys("fuzz"), np.random.default_rng(args.seed)
    load = os.getloadavg()
    try:
        conf = zenoh_config(role="client", path=env["RSDS_ZENOH_CONFIG"])
        with zenoh.open(conf) as session:
            _wait_alive(session, keys, list(names))
            warmup = max(1, args.per_key // 10)
            for k in (*KEYS, *POISON):  # warm-up, a tenth as many: first allocations are no leak
                fuzz_key(session, f"fuzz/{k}", warmup, rng, POISON.get(k))
            fuzz_teach(session, warmup, rng)
            before = {s: rss_kib(p.pid) for s, p in procs.items()}
            started = time.perf_counter()
            per_key = {k: fuzz_key(session, f"fuzz/{k}", args.per_key, rng, POISON.get(k))
                       for k in (*KEYS, *POISON)}
            per_key.update(fuzz_teach(session, args.per_key, rng))
            fuzz_models(session, keys, args.per_key, rng)
            seconds = time.perf_counter() - started
            time.sleep(1.0)
            after = {s: rss_kib(p.pid) for s, p in procs.items()}
            valid = _valid_request(session, keys)
        print(json.dumps({"logs": str(logs), "load_average_before": load, "seconds": seconds,
                          "load_average_after": os.getloadavg(),
                          "totals": _totals(per_key), "per_key": per_key,
                          "rss_kib_before": before,
                          "rss_kib_after": after,
                          "alive_after": {s: p.poll() is None for s, p in procs.items()},
                          "valid_request_after": valid}, indent=1))
    finally:
        stop(procs.values(), 30.0)
    return 0


def _totals(per_key: dict) -> dict:
    return {"keys": len(per_key), "messages": sum(r["messages"] for r in per_key.values()),
            **{f: sum(r[f] for r in per_key.values()) for f in ("no_reply", "over_100ms")},
            "worst_ms": max(r["worst_ms"] for r in per_key.values())}


def _wait_alive(session, keys: Keys, services: list[str], timeout: float = 180) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        alive = {keys.name_at(str(r.ok.key_expr), 1) for r in
                 session.liveliness().get(keys.alive_any(), timeout=1.0) if r.ok}
        if set(services) <= alive:
            return
        time.sleep(0.5)
    raise SystemExit(f"services not alive after {timeout} s")


def _valid_request(session, keys: Keys) -> dict:
    from protocol import decode

    x = np.array([[0.4, 0.1, 0.3, 1.0, 0.0, 0.0, 0.0]])
    (reply,) = session.get(keys.velocity("geodesic"), payload=encode_with_array({}, "x", x),
                           timeout=5.0)
    (state,) = session.get(keys.robot("panda", "state"), payload=encode({}), timeout=5.0)
    out = {"robot_state_ok": state.ok is not None, "velocity_ok": reply.ok is not None}
    if reply.ok is not None:
        out["model_version"] = decode(reply.ok.payload.to_bytes())["model_version"]
    else:
        out["velocity_error"] = reply.err.payload.to_bytes().decode("utf-8", "replace")
    return out


if __name__ == "__main__":
    sys.exit(main())
