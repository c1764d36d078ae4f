"""``.rsds`` files: a round trip answers identically; malformed or hostile files are refused."""

import io
import pickle
import zipfile

import msgpack
import numpy as np
import pytest
import torch

from models import (
    RSDS,
    EuclideanFlow,
    ModelFileError,
    load_model,
    model_from_bytes,
    model_to_bytes,
    save_model,
)
from models.manifolds import Euclidean, Product, Sphere

R3S3 = Product(Euclidean(3), Sphere(3))
ATT7 = torch.tensor([0.4, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0], dtype=torch.float64)
ATT3 = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)


def _models():
    rsds = RSDS(Sphere(2), ATT3, seed=1)
    with torch.no_grad():
        rsds.magnitude.weights.uniform_(-1, 1)
    return {
        "geodesic": RSDS.geodesic(R3S3, ATT7, speed=0.3),
        "rsds_s2": rsds,
        "rsds_r3s3_f32": RSDS(R3S3, ATT7, {"width": 16}, dtype=torch.float32, seed=2),
        "rsds_rk4": RSDS(Sphere(2), ATT3, {"solver": "rk4", "n_charts": 2}, seed=3),
        "ef": EuclideanFlow(Sphere(2), ATT3, seed=4),
        "pef": EuclideanFlow(Sphere(2), ATT3, projected=True, seed=5),
    }


@pytest.mark.parametrize("name", list(_models()))
def test_roundtrip_answers_identically(name, tmp_path):
    model = _models()[name]
    model.metadata = {"skill": name, "version": 3, "metrics": {"success": 1.0}, "h": [1, 2.5]}
    path = tmp_path / f"{name}.rsds"
    save_model(model, path)
    loaded = load_model(path)
    again = model_from_bytes(model_to_bytes(model))
    x = model.manifold.random_uniform(50, generator=torch.Generator().manual_seed(0),
                                      dtype=model.dtype, center=model.attractor)
    with torch.no_grad():
        for other in (loaded, again):
            assert type(other) is type(model) and other.kind == model.kind
            assert other.manifold == model.manifold and other.hyper == model.hyper
            assert torch.equal(other.velocity(x), model.velocity(x))
            assert torch.equal(other.psi(x), model.psi(x))
            assert torch.equal(other.attractor, model.attractor)
            assert other.metadata == model.metadata and other.dtype == model.dtype


def test_trained_model_roundtrip(trained_gshape):
    back = model_from_bytes(model_to_bytes(trained_gshape))
    x = trained_gshape.manifold.random_uniform(20, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        assert torch.equal(back.velocity(x), trained_gshape.velocity(x))
    assert back.metadata["loss_history"] == trained_gshape.metadata["loss_history"]


def _doc(model=None):
    return msgpack.unpackb(model_to_bytes(model or RSDS(Sphere(2), ATT3)), raw=False)


def _pack(doc):
    return msgpack.packb(doc, use_bin_type=True)


def _bad_docs():
    out = {}
    d = _doc()
    name = next(iter(d["weights"]))
    d["weights"][name]["shape"] = d["weights"][name]["shape"][::-1] + [1]
    out["wrong shape"] = (d, "shape")
    d = _doc()
    w = d["weights"]["eta.weights.0"]
    arr = np.frombuffer(w["data"], "<f8").copy()
    arr[3] = np.nan
    w["data"] = arr.tobytes()
    out["NaN weight"] = (d, "non-finite")
    d = _doc()
    d["weights"]["eta.weights.0"]["data"] = pickle.dumps(
        {"__reduce__": "os.system"})
    out["pickle as weight data"] = (d, "data bytes")
    d = _doc()
    d["metadata"] = {"payload": pickle.dumps(print)}
    out["pickle in metadata"] = (d, "not JSON")
    d = _doc()
    d["attractor"]["data"] = np.array([1.0, 1.0, 1.0]).tobytes()
    out["attractor off manifold"] = (d, "attractor")
    d = _doc()
    d["format"] = "something"
    out["format"] = (d, "format")
    d = _doc()
    d["format_version"] = 99
    out["version"] = (d, "format_version")
    d = _doc()
    d["kind"] = "os.system"
    out["kind"] = (d, "kind")
    d = _doc()
    d["manifold"] = {"type": "torus"}
    out["manifold"] = (d, "manifold")
    d = _doc()
    d["hyper"]["width"] = -3
    out["hyper"] = (d, "width")
    d = _doc()
    d["hyper"]["width"] = 16
    out["hyper/weights mismatch"] = (d, "shape")
    d = _doc()
    d["extra"] = 1
    out["extra key"] = (d, "keys")
    d = _doc()
    del d["weights"]["eta.biases.0"]
    out["missing weight"] = (d, "missing")
    d = _doc()
    d["weights"]["eta.weights.0"]["dtype"] = "object"
    out["dtype"] = (d, "dtype")
    d = _doc()
    d["weights"]["eta.weights.0"]["dtype"] = "float32"
    out["mixed dtype"] = (d, "dtype")
    return out


@pytest.mark.parametrize("case", list(_bad_docs()))
def test_malformed_documents_are_refused(case):
    doc, reason = _bad_docs()[case]
    with pytest.raises(ModelFileError, match=reason):
        model_from_bytes(_pack(doc))


def test_truncated_and_garbage_files_are_refused(tmp_path):
    data = model_to_bytes(RSDS(Sphere(2), ATT3))
    for cut in (1, 10, len(data) // 2, len(data) - 1):
        with pytest.raises(ModelFileError, match="truncated|corrupt|not an"):
            model_from_bytes(data[:cut])
    with pytest.raises(ModelFileError):
        model_from_bytes(data + b"\x00")
    for junk in (b"", b"hello world", msgpack.packb([1, 2, 3]), msgpack.packb("rsds")):
        with pytest.raises(ModelFileError):
            model_from_bytes(junk)
    with pytest.raises(ModelFileError, match="cannot read"):
        load_model(tmp_path / "missing.rsds")
    with pytest.raises(ModelFileError, match="bytes"):
        model_from_bytes("a string")


class _Boom:
    def __reduce__(self):
        return (pytest.fail, ("unpickled!",))


def test_pickle_files_are_refused_and_never_executed(tmp_path):
    for data in (pickle.dumps(_Boom()), pickle.dumps(_Boom(), protocol=0)):
        with pytest.raises(ModelFileError):
            model_from_bytes(data)
    buf = io.BytesIO()
    torch.save({"w": torch.zeros(3)}, buf)
    with pytest.raises(ModelFileError, match="pickle"):
        model_from_bytes(buf.getvalue())
    zbuf = io.BytesIO()
    with zipfile.ZipFile(zbuf, "w") as z:
        z.writestr("data.pkl", pickle.dumps(_Boom()))
    path = tmp_path / "evil.rsds"
    path.write_bytes(zbuf.getvalue())
    with pytest.raises(ModelFileError, match="pickle"):
        load_model(path)
    # msgpack extension types (a hook some loaders map to objects) are refused
    ext = msgpack.packb({"format": msgpack.ExtType(1, pickle.dumps(_Boom()))})
    with pytest.raises(ModelFileError, match="extension"):
        model_from_bytes(ext)


def test_save_refuses_non_json_metadata():
    model = RSDS.geodesic(Sphere(2), ATT3)
    model.metadata["bad"] = object()
    with pytest.raises(ValueError, match="JSON"):
        model_to_bytes(model)
    model.metadata = {"nan": float("nan")}
    with pytest.raises(ValueError, match="non-finite"):
        model_to_bytes(model)
