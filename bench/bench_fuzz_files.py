"""Bad files at scale: generated model files through their loader (models.model_from_bytes,
what the skill server and the trainer read) and demonstration files through theirs
(services/trainer/demofile.py load_demos, then the trainer's submission check,
services/trainer/validation.py check_submission), N cases each from a seeded generator.

Each case starts from a valid file (a shipped skill's .rsds and its recorded demonstrations)
and breaks it: truncation, flipped bytes, random bytes, a pickle or zip header; or, in the
decoded document, a field removed, added, renamed, of the wrong type, dtype, shape or byte
count, NaN and Inf, huge values, deep maps, unknown kinds and manifolds, extension types;
for archives also entries renamed, numbered with gaps, object (pickled) arrays, bad JSON.
A case must be refused with the loader's own error (ModelFileError, DemoFileError or the
trainer's ProtocolError); anything else raised is a bug and is printed. A case the loaders
accept must be sound: a model answers finite velocities, demonstrations pass the checks.
Prints JSON.

    .venv/bin/python bench/bench_fuzz_files.py [--cases 10000] [--seed 0]
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tempfile
import time
import traceback
from pathlib import Path

import msgpack
import numpy as np
from _stack import REPO

SHIPPED = REPO / "skills" / "shipped"
BAD_VALUES = [None, True, -1, 0, 2**40, -2**63, 1e308, float("nan"), float("inf"), "", "x" * 5000,
              b"\x80\x04", [], [1, "a"], {}, {"v": {"v": {}}}, 3.5]


def pick(rng, items):
    return items[int(rng.integers(len(items)))]


# -- model files -----------------------------------------------------------------------------
def mutate_value(rng, value, depth: int = 0):
    """A broken version of one document value (recursing into maps and lists now and then)."""
    if isinstance(value, dict) and value and depth < 4 and rng.random() < 0.6:
        out = dict(value)
        key = pick(rng, sorted(out))
        choice = rng.random()
        if choice < 0.2:
            del out[key]
        elif choice < 0.3:
            out[key + "_x"] = out.pop(key)
        else:
            out[key] = mutate_value(rng, out[key], depth + 1)
        return out
    if isinstance(value, bytes) and rng.random() < 0.7:  # array data: wrong length or NaN/Inf
        if rng.random() < 0.5 and len(value) >= 8:
            arr = bytearray(value)
            at = 8 * int(rng.integers(len(value) // 8))
            arr[at:at + 8] = np.array([pick(rng, [np.nan, np.inf, -np.inf, 1e300])]).tobytes()
            return bytes(arr)
        return value[: int(rng.integers(len(value) + 1))] + rng.bytes(int(rng.integers(3)))
    if isinstance(value, list) and value and rng.random() < 0.5:  # a shape
        return [int(v) * pick(rng, [0, 2, -1, 1 << 30]) if isinstance(v, int) else v
                for v in value]
    if isinstance(value, (int, float)) and not isinstance(value, bool) and rng.random() < 0.5:
        return value * pick(rng, [0, -1, 1e6, 1e-9, 2**31, np.nan, np.inf])
    if isinstance(value, str) and rng.random() < 0.5:
        return pick(rng, ["<f2", "<i8", "|O", "nope", "sphere", "rsds", value + "x", ""])
    if rng.random() < 0.1:
        deep: dict = {}
        for _ in range(int(rng.integers(50, 300))):
            deep = {"a": deep}
        return deep
    return pick(rng, BAD_VALUES)


def damaged_bytes(rng, good: bytes, kind: int) -> bytes:
    """A good file truncated (kind 0), with up to 20 bytes overwritten (1), or random bytes (2)."""
    if kind == 0:
        return good[: int(rng.integers(len(good)))]
    if kind == 1:
        data = bytearray(good)
        for _ in range(int(rng.integers(1, 20))):
            data[int(rng.integers(len(data)))] = int(rng.integers(256))
        return bytes(data)
    return rng.bytes(int(rng.integers(0, 4000)))


def bad_model(rng, good: bytes, doc: dict) -> bytes:
    kind = int(rng.integers(10))
    if kind < 3:
        return damaged_bytes(rng, good, kind)
    if kind == 3:
        return pick(rng, [b"\x80\x04\x95", b"PK\x03\x04", b""]) + good[: int(rng.integers(200))]
    if kind == 4:  # an extension type inside the document
        broken = dict(doc, metadata={"x": msgpack.ExtType(int(rng.integers(128)), b"\x00")})
        return msgpack.packb(broken, use_bin_type=True)
    while True:
        out = doc
        for _ in range(int(rng.integers(1, 4))):
            out = mutate_value(rng, out)
        try:
            return msgpack.packb(out, use_bin_type=True)
        except (OverflowError, ValueError):  # an integer msgpack cannot hold: another case
            continue


def fuzz_models(n: int, rng) -> dict:
    import torch

    import models
    from models.modelfile import ModelFileError

    good = (SHIPPED / "grasp.rsds").read_bytes()
    doc = msgpack.unpackb(good, raw=False)

    def sound(model) -> bool:
        x = model.manifold.random_uniform(8, generator=torch.Generator().manual_seed(1),
                                          dtype=model.dtype, center=model.attractor)
        with torch.no_grad():
            return bool(torch.isfinite(model.velocity(x)).all())

    return run_cases(n, rng, lambda r: bad_model(r, good, doc), models.model_from_bytes,
                     (ModelFileError,), sound)


# -- demonstration files ---------------------------------------------------------------------
def bad_archive(rng, entries: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = dict(entries)
    for _ in range(int(rng.integers(1, 4))):
        name = pick(rng, sorted(out)) if out else "manifold"
        choice = int(rng.integers(9))
        if choice == 0:
            out.pop(name, None)
        elif choice == 1:
            out[pick(rng, ["positions_7", "times_0x", "evil", "velocities_0", "positions_-1"])] \
                = out.get(name, np.zeros(3))
        elif choice == 2:  # a pickled object array (refused: pickle is off when loading)
            out[name] = np.array([{"a": 1}, None], dtype=object)
        elif choice == 3:
            try:
                out[name] = np.asarray(out.get(name, 0)).astype(
                    pick(rng, [np.int64, np.complex128, np.bool_, np.float16, "U3"]))
            except (TypeError, ValueError):  # text that is no number, an object array
                out[name] = np.array(["a", "b"])
        elif choice == 4:
            a = np.atleast_1d(out.get(name, np.zeros(3)))
            out[name] = pick(rng, [a.T, a.reshape(-1), a[:0], a[:1], a[None], np.zeros((5, 2))])
        elif choice == 5 and np.asarray(out.get(name)).dtype.kind == "f" \
                and np.asarray(out[name]).size:
            a = np.array(out[name], dtype=float)
            a.reshape(-1)[int(rng.integers(a.size))] = pick(rng, [np.nan, np.inf, 1e300])
            out[name] = a
        elif choice == 6:
            out[pick(rng, ["manifold", "metadata"])] = np.array(pick(rng, [
                "{", "[]", '{"type": "sphere", "dim": -1}', '{"type": "nope"}', "null",
                '{"type": "sphere", "dim": 100000}', '{"type": "product", "factors": 7}']))
        elif choice == 7 and name.startswith("times"):
            out[name] = np.asarray(out[name])[::-1].copy()  # times going back
        else:  # many demonstrations, or none
            out = {k: v for k, v in out.items() if not k.startswith(("positions", "times"))}
            for i in range(pick(rng, [0, 1001])):
                out[f"positions_{i}"], out[f"times_{i}"] = np.zeros((2, 7)), np.arange(2.0)
    return out


def archive_bytes(entries: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **entries)
    return buf.getvalue()


def bad_demo_file(rng, good: bytes, entries: dict) -> bytes:
    kind = int(rng.integers(5))
    if kind < 3:
        return damaged_bytes(rng, good, kind)
    return archive_bytes(bad_archive(rng, entries))


def fuzz_demos(n: int, rng) -> dict:
    from protocol import ProtocolError, encode_array
    from services.trainer.demofile import DemoFileError, load_demos
    from services.trainer.validation import check_submission

    source = SHIPPED / "grasp_demos.npz"
    with np.load(source, allow_pickle=False) as archive:
        entries = {k: archive[k] for k in archive.files}
    good = source.read_bytes()
    path = Path(tempfile.mkdtemp(prefix="rsds-fuzz-demos-")) / "demos.npz"

    def load(data: bytes):
        path.write_bytes(data)
        manifold, demos = load_demos(path)
        wire = [{"positions": encode_array(x),
                 ("times" if v.ndim == 1 else "velocities"): encode_array(v)} for x, v in demos]
        return check_submission({"skill": "fuzzed", "manifold": manifold, "demos": wire})

    return run_cases(n, rng, lambda r: bad_demo_file(r, good, entries), load,
                     (DemoFileError, ProtocolError), lambda submission: bool(submission.demos))


# -- the loop --------------------------------------------------------------------------------
def run_cases(n: int, rng, make, load, refusals: tuple, sound) -> dict:
    refused, accepted, unsound, bugs, worst = 0, 0, 0, [], 0.0
    for i in range(n):
        data = make(rng)
        t0 = time.perf_counter()
        try:
            loaded = load(data)
        except refusals:
            refused += 1
        except Exception as exc:  # not the loader's error: a bug
            bugs.append({"case": i, "error": f"{type(exc).__name__}: {exc}"[:300],
                         "where": traceback.format_exc().strip().splitlines()[-3][:200]})
        else:
            accepted += 1
            unsound += not sound(loaded)
        worst = max(worst, time.perf_counter() - t0)
    return {"cases": n, "refused": refused, "accepted_sound": accepted - unsound,
            "accepted_unsound": unsound, "other_exceptions": len(bugs),
            "other_exception_types": sorted({b["error"].split(":")[0] for b in bugs}),
            "examples": list({b["error"].split(":")[0]: b for b in bugs}.values())[:10],
            "worst_ms": worst * 1e3}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cases", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    t0 = time.perf_counter()
    out = {"model_files": fuzz_models(args.cases, np.random.default_rng(args.seed)),
           "demonstration_files": fuzz_demos(args.cases, np.random.default_rng(args.seed + 1))}
    out["seconds"] = time.perf_counter() - t0
    print(json.dumps(out, indent=1))
    bad = sum(r["other_exceptions"] + r["accepted_unsound"] for r in out.values()
              if isinstance(r, dict))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
