"""The demonstration file: a ``.npz`` archive that loads without pickle (docs/trainer.md).

Layout (every entry a plain numeric or unicode array; ``allow_pickle=False`` on load):

    manifold        0-d unicode array: the manifold spec as JSON,
                    e.g. '{"type": "sphere", "dim": 2}'
    positions_<i>   (T_i, n) float: the i-th demonstration's states, ambient coordinates
    velocities_<i>  (T_i, n) float: its velocities (tangent vectors, units per second)
    times_<i>       (T_i,) float: or, for a recording without velocities, its sample times
                    in s (the trainer computes the velocities, skills/preprocess.py)
    dt              optional 0-d float: the sampling period in s (informative)
    metadata        optional 0-d unicode array: JSON, e.g. {"robot": "panda", "rate_hz": 10,
                    "task": "grasp", "recorded": "2026-12-16T10:40:00+00:00"}

i runs 0, 1, 2, ... without gaps; each demonstration has velocities_<i> or times_<i>. Only
numpy is needed to read or write it. A demonstration is a (positions, velocities) pair, or
a (positions, times) pair for a recording (told apart by the second array being 1-D).
"""

from __future__ import annotations

import json
import os
import re
import zipfile
import zlib
from pathlib import Path

import numpy as np

# What reading a corrupt archive raises, at np.load or later when an entry is read (found by
# bench/bench_fuzz_files.py): a bad CRC, a zip version or compression zipfile does not know,
# a truncated deflate stream, a header numpy cannot parse.
_CORRUPT = (OSError, ValueError, EOFError, NotImplementedError, zipfile.BadZipFile, zlib.error)
_ENTRY = re.compile(r"^(positions|velocities|times)_(\d+)$")
MAX_DEMOS = 1000


class DemoFileError(ValueError):
    """A demonstration file that does not follow the format; the message says where."""


def save_demos(path: str | os.PathLike, manifold: dict, demos, *, dt: float | None = None,
               metadata: dict | None = None) -> Path:
    """Write ``demos`` (a list of (positions (T, n), velocities (T, n)) or (positions,
    times (T,)) pairs) on ``manifold`` (a spec dict) to ``path`` (an ``.npz`` file), with
    optional JSON ``metadata``. Returns the path."""
    if not isinstance(manifold, dict):
        raise DemoFileError(f"manifold must be a spec dict, got {type(manifold).__name__}")
    arrays: dict[str, np.ndarray] = {"manifold": np.array(json.dumps(manifold))}
    for i, (x, v) in enumerate(demos):
        arrays[f"positions_{i}"] = np.asarray(x, dtype=np.float64)
        second = np.asarray(v, dtype=np.float64)
        arrays[f"{'times' if second.ndim == 1 else 'velocities'}_{i}"] = second
    if dt is not None:
        arrays["dt"] = np.array(float(dt))
    if metadata is not None:
        arrays["metadata"] = np.array(json.dumps(metadata))
    path = Path(path)
    with open(path, "wb") as f:  # a file object, so numpy does not append '.npz' to the name
        np.savez(f, **arrays)
    return path


def load_demos(path: str | os.PathLike) -> tuple[dict, list[tuple[np.ndarray, np.ndarray]]]:
    """(manifold spec, [(positions, velocities), ...]) from a demonstration file.

    Structure only is checked here (entries, dtypes, pairing); whether the demonstrations are
    fit for training is the trainer's check at submission.
    """
    path = Path(path)
    try:
        archive = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise DemoFileError(f"{path}: no such file") from None
    except _CORRUPT as exc:
        raise DemoFileError(f"{path}: not a demonstration file (.npz): {exc}") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise DemoFileError(f"{path}: expected an .npz archive, found a single array")
    with archive:
        try:
            return _read(archive, path)
        except DemoFileError:
            raise
        except _CORRUPT as exc:  # an object array refused (pickle is off), a bad CRC, ...
            raise DemoFileError(f"{path}: {exc}") from None


def _json_entry(archive, name: str, path: Path) -> dict:
    """The JSON object held by the 0-d unicode entry ``name``."""
    raw = archive[name]
    if raw.dtype.kind != "U" or raw.ndim != 0:
        raise DemoFileError(f"{path}: '{name}' must be a 0-d unicode array holding JSON")
    try:
        value = json.loads(str(raw))
    except json.JSONDecodeError as exc:
        raise DemoFileError(f"{path}: '{name}' is not valid JSON ({exc})") from None
    if not isinstance(value, dict):
        raise DemoFileError(f"{path}: '{name}' must be a JSON object")
    return value


def _read(archive, path: Path):
    names = set(archive.files)
    if "manifold" not in names:
        raise DemoFileError(f"{path}: missing entry 'manifold' (a JSON manifold spec)")
    manifold = _json_entry(archive, "manifold", path)
    indices: dict[str, set[int]] = {"positions": set(), "velocities": set(), "times": set()}
    for name in names - {"manifold", "dt", "metadata"}:
        match = _ENTRY.match(name)
        if not match:
            raise DemoFileError(f"{path}: unexpected entry {name!r}; "
                                "expected positions_<i>, velocities_<i> or times_<i>")
        indices[match.group(1)].add(int(match.group(2)))
    both = indices["velocities"] & indices["times"]
    if both:
        raise DemoFileError(f"{path}: demonstrations {sorted(both)} have both velocities and "
                            "times; keep one")
    seconds = indices["velocities"] | indices["times"]
    if indices["positions"] != seconds:
        odd = sorted(indices["positions"] ^ seconds)
        raise DemoFileError(f"{path}: demonstrations {odd} lack their positions or their "
                            "velocities (or times)")
    count = len(indices["positions"])
    if indices["positions"] != set(range(count)):
        raise DemoFileError(f"{path}: demonstrations must be numbered 0..{count - 1} without gaps")
    if count > MAX_DEMOS:
        raise DemoFileError(f"{path}: {count} demonstrations exceed the limit of {MAX_DEMOS}")
    demos = []
    for i in range(count):
        second = f"velocities_{i}" if i in indices["velocities"] else f"times_{i}"
        x, v = archive[f"positions_{i}"], archive[second]
        for name, a in ((f"positions_{i}", x), (second, v)):
            if a.dtype.kind != "f":
                raise DemoFileError(f"{path}: {name} must be a float array, got {a.dtype}")
        demos.append((x.astype(np.float64), v.astype(np.float64)))
    return manifold, demos


def read_metadata(path: str | os.PathLike) -> dict:
    """The file's ``metadata`` entry (robot, rate, task, time), {} if it has none."""
    with np.load(Path(path), allow_pickle=False) as archive:
        if "metadata" not in archive.files:
            return {}
        return _json_entry(archive, "metadata", path)
