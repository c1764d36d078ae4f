"""``.rsds`` model files: a msgpack map, validated field by field on load; never pickle.

    {"format": "rsds-model", "format_version": 1,
     "kind": "rsds" | "euclidean_flow" | "projected_euclidean_flow",
     "manifold": <manifold spec>, "attractor": <array>, "hyper": {<hyper-parameters>},
     "weights": {<state-dict name>: <array>}, "metadata": {<JSON-able values>}}

An <array> is {"dtype": "float32" | "float64", "shape": [..], "data": <bin, little-endian>}.
Loading checks, in order: size, that it is msgpack at all (and not a pickle or torch.save zip),
the exact key set, format name and version, the kind, the manifold spec, the hyper-parameters,
every array's dtype, shape, byte length and finiteness against the model that the kind,
manifold and hyper-parameters define, that the attractor and RBF centres lie on the
manifold, that the metadata is plain JSON data, and that the model answers finite velocities.
Any failure raises ``ModelFileError`` (a ValueError) with the reason; nothing is executed.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

import msgpack
import numpy as np
import torch

from .manifolds import manifold_from_spec
from .rsds import MODEL_KINDS, build_model, validate_hyper

FORMAT = "rsds-model"
FORMAT_VERSION = 1
MAX_FILE_BYTES = 64 * 1024 * 1024
_DTYPES = {"float32": (torch.float32, "<f4"), "float64": (torch.float64, "<f8")}
_DTYPE_NAMES = {torch_dtype: name for name, (torch_dtype, _) in _DTYPES.items()}
_KEYS = {"format", "format_version", "kind", "manifold", "attractor", "hyper", "weights",
         "metadata"}


class ModelFileError(ValueError):
    """A model file (or bytes) that is not a valid .rsds model; the message says why."""


# --- writing -----------------------------------------------------------------------------------
def _array(t: torch.Tensor) -> dict:
    t = t.detach().cpu().contiguous()
    name = _DTYPE_NAMES.get(t.dtype)
    if name is None:
        raise ValueError(f"cannot store a {t.dtype} array in a model file")
    data = np.ascontiguousarray(t.numpy().astype(_DTYPES[name][1], copy=False)).tobytes()
    return {"dtype": name, "shape": list(t.shape), "data": data}


def _check_json(value: Any, where: str = "metadata", depth: int = 0) -> None:
    if depth > 32:
        raise ValueError(f"{where}: nested too deeply")
    if value is None or isinstance(value, (bool, str, int)):
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"{where}: non-finite number {value!r}")
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_json(v, f"{where}[{i}]", depth + 1)
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValueError(f"{where}: key {k!r} is not a string")
            _check_json(v, f"{where}.{k}", depth + 1)
        return
    raise ValueError(f"{where}: {type(value).__name__} is not JSON data")


def model_to_bytes(model) -> bytes:
    """Serialise a model (RSDS or EuclideanFlow) to ``.rsds`` bytes."""
    metadata = dict(getattr(model, "metadata", {}) or {})
    _check_json(metadata)
    metadata = json.loads(json.dumps(metadata))  # tuples -> lists, a plain copy
    doc = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "kind": model.kind,
        "manifold": model.manifold.spec(),
        "attractor": _array(model.attractor),
        "hyper": dict(model.hyper),
        "weights": {name: _array(t) for name, t in model.state_dict().items()},
        "metadata": metadata,
    }
    return msgpack.packb(doc, use_bin_type=True)


def save_model(model, path: str | os.PathLike) -> None:
    """Write ``model`` to ``path`` atomically (temporary file, then rename)."""
    data = model_to_bytes(model)
    tmp = f"{os.fspath(path)}.tmp-{os.getpid()}"
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


# --- reading -----------------------------------------------------------------------------------
def _refuse_ext(code, data):
    raise ModelFileError(f"msgpack extension type {code} is not allowed in a model file")


def _decode_array(entry: Any, name: str, shape: tuple[int, ...] | None = None,
                  dtype: str | None = None) -> torch.Tensor:
    if not isinstance(entry, dict) or set(entry) != {"dtype", "shape", "data"}:
        raise ModelFileError(f"{name}: expected an array {{dtype, shape, data}}")
    dt, shp, data = entry["dtype"], entry["shape"], entry["data"]
    if not isinstance(dt, str) or dt not in _DTYPES:  # a map or list would raise TypeError
        raise ModelFileError(f"{name}: dtype {dt!r} not allowed; valid: {sorted(_DTYPES)}")
    if dtype is not None and dt != dtype:
        raise ModelFileError(f"{name}: dtype {dt} differs from the model's {dtype}")
    if not isinstance(shp, list) or len(shp) > 8 or not all(
            isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= 1 << 24 for s in shp):
        raise ModelFileError(f"{name}: bad shape {shp!r}")
    if shape is not None and tuple(shp) != tuple(shape):
        raise ModelFileError(f"{name}: shape {tuple(shp)} but the model needs {tuple(shape)}")
    if not isinstance(data, bytes):
        raise ModelFileError(f"{name}: data must be binary")
    torch_dtype, np_dtype = _DTYPES[dt]
    count = int(np.prod(shp)) if shp else 1
    if len(data) != count * np.dtype(np_dtype).itemsize:
        raise ModelFileError(f"{name}: {len(data)} data bytes for shape {tuple(shp)} {dt}")
    arr = np.frombuffer(data, dtype=np_dtype).reshape(shp).astype(np_dtype[1:], copy=True)
    if not np.isfinite(arr).all():
        raise ModelFileError(f"{name}: non-finite values")
    return torch.from_numpy(arr).to(torch_dtype)


def _unpack(data) -> dict:
    """The msgpack document of ``.rsds`` bytes, with its format checked (not yet its fields)."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ModelFileError(f"model data must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) == 0:
        raise ModelFileError("empty model file")
    if len(data) > MAX_FILE_BYTES:
        raise ModelFileError(f"model file of {len(data)} bytes exceeds {MAX_FILE_BYTES}")
    if data[:1] == b"\x80" or data[:4] == b"PK\x03\x04":
        raise ModelFileError("this is a pickle / torch.save file, not an .rsds model "
                             "(refused: .rsds files are msgpack and are never unpickled)")
    try:
        doc = msgpack.unpackb(data, raw=False, strict_map_key=True, use_list=True,
                              ext_hook=_refuse_ext)
    except ModelFileError:
        raise
    except Exception as exc:  # msgpack raises several types for truncated / corrupt input
        raise ModelFileError(f"not a valid .rsds file (truncated or corrupt msgpack: "
                             f"{type(exc).__name__}: {exc})") from None
    if not isinstance(doc, dict):
        raise ModelFileError(f"not an .rsds model: top level is a {type(doc).__name__}")
    if doc.get("format") != FORMAT:
        raise ModelFileError(f"not an .rsds model: format is {doc.get('format')!r}")
    if doc.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(f"unsupported format_version {doc.get('format_version')!r} "
                             f"(this library reads {FORMAT_VERSION})")
    if set(doc) != _KEYS:
        raise ModelFileError(f"keys {sorted(doc)} differ from {sorted(_KEYS)}")
    return doc


def _untrained(doc: dict):
    """(the model that the kind, manifold, hyper-parameters and attractor define, with
    untrained weights; the attractor as stored)."""
    kind = doc["kind"]
    if kind not in MODEL_KINDS:
        raise ModelFileError(f"unknown model kind {kind!r}; valid kinds: {', '.join(MODEL_KINDS)}")
    try:
        manifold = manifold_from_spec(doc["manifold"])
        hyper = validate_hyper(doc["hyper"])
        _check_json(doc["metadata"])
    except ValueError as exc:
        raise ModelFileError(str(exc)) from None
    if not isinstance(doc["metadata"], dict):
        raise ModelFileError("metadata must be a map")
    attractor = _decode_array(doc["attractor"], "attractor", (manifold.ambient_dim,))
    # stricter than ON_MANIFOLD_ATOL: a file's attractor was projected when it was written
    reason = manifold.check_point(attractor, atol=1e-6)
    if reason:
        raise ModelFileError(f"attractor is not on {manifold}: {reason}")
    return build_model(kind, manifold, attractor, hyper, dtype=attractor.dtype), attractor


def _load_weights(model, weights: Any, attractor: torch.Tensor) -> None:
    """Check the weights against the model's state dict (names, shapes, the attractor's dtype)
    and load them."""
    expected = model.state_dict()
    n = model.manifold.ambient_dim
    dtype_name = _DTYPE_NAMES[attractor.dtype]
    if not isinstance(weights, dict):
        raise ModelFileError("weights must be a map")
    if "attractor" in weights:  # files written before the attractor left the state dict
        weights = dict(weights)
        dup = _decode_array(weights.pop("attractor"), "weights['attractor']", (n,), dtype_name)
        if not torch.equal(dup, attractor):
            raise ModelFileError("weights['attractor'] differs from the attractor")
    if set(weights) != set(expected):
        missing, extra = set(expected) - set(weights), set(weights) - set(expected)
        raise ModelFileError(f"weights do not match a {model.kind} model with these "
                             f"hyper-parameters (missing {sorted(missing)}, unexpected "
                             f"{sorted(extra)})")
    state = {name: _decode_array(weights[name], f"weights[{name!r}]", tuple(ref.shape),
                                 dtype_name) for name, ref in expected.items()}
    model.load_state_dict(state)
    centers = model.magnitude.centers
    if centers.shape[0] and model.magnitude.manifold.check_point(centers, atol=1e-6):
        raise ModelFileError("RBF centres are not on the manifold")


def model_from_bytes(data: bytes):
    """Parse and validate ``.rsds`` bytes into a model; ModelFileError says what is wrong."""
    doc = _unpack(data)
    model, attractor = _untrained(doc)
    _load_weights(model, doc["weights"], attractor)
    model.metadata = doc["metadata"]
    with torch.no_grad():
        probe = torch.cat([model.attractor.unsqueeze(0), model.manifold.random_uniform(
            4, generator=torch.Generator().manual_seed(0), dtype=model.dtype,
            center=model.attractor)])
        if not torch.isfinite(model.velocity(probe)).all():
            raise ModelFileError("the model answers non-finite velocities")
    return model.eval()


def load_model(path: str | os.PathLike):
    """Read and validate an ``.rsds`` file."""
    try:
        size = os.path.getsize(path)
    except OSError as exc:
        raise ModelFileError(f"cannot read model file {os.fspath(path)!r}: {exc}") from None
    if size > MAX_FILE_BYTES:
        raise ModelFileError(f"model file of {size} bytes exceeds {MAX_FILE_BYTES}")
    with open(path, "rb") as fh:
        return model_from_bytes(fh.read())
