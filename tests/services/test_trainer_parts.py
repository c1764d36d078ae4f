"""The trainer's parts without processes: submission checks, the demonstration file, the store."""

from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest

from models.manifolds import ON_MANIFOLD_ATOL
from protocol import ErrorCode, ProtocolError
from services.model_store import ModelStore
from services.trainer.demofile import DemoFileError, load_demos, save_demos
from services.trainer.validation import (
    SETTINGS,
    check_demos,
    check_manifold,
    check_settings,
    check_skill,
)

S2 = {"type": "sphere", "dim": 2}


def arc_demo(start_angle: float, n: int = 20, goal=(0.0, 0.0, 1.0)):
    """A great-circle arc on S^2 from polar angle ``start_angle`` (rad) to the north pole."""
    theta = np.linspace(start_angle, 0.0, n)
    x = np.stack([np.sin(theta), np.zeros(n), np.cos(theta)], axis=1)
    v = np.stack([np.cos(theta), np.zeros(n), -np.sin(theta)], axis=1) * (-1.0)
    v[-1] = 0.0
    return x, v


def good_demos():
    return [arc_demo(1.0), arc_demo(0.8), arc_demo(1.2)]


def refusal(fn, *args) -> str:
    with pytest.raises(ProtocolError) as err:
        fn(*args)
    assert err.value.code == ErrorCode.INVALID_ARGUMENT
    return err.value.message


def test_good_demonstrations_pass_projected():
    m = check_manifold(S2)
    x, v = good_demos()[0]
    # slightly off (positions within models.manifolds.ON_MANIFOLD_ATOL; velocities with a
    # normal part, as finite differences have): projected back
    noisy = [(x * (1 + 0.2 * ON_MANIFOLD_ATOL), v + 0.01 * x)] + good_demos()[1:]
    out = check_demos(noisy, m)
    np.testing.assert_allclose(np.linalg.norm(out[0][0], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(out[0][0] * out[0][1], axis=1), 0.0, atol=1e-12)


BAD_DEMOS = [
    ("empty list", lambda: [], "no demonstrations"),
    ("empty demonstration", lambda: [(np.zeros((0, 3)), np.zeros((0, 3)))], "is empty"),
    ("NaN", lambda: [good_demos()[0]]
     + [(np.where(np.arange(3) == 1, np.nan, good_demos()[1][0]), good_demos()[1][1])],
     "NaN or Inf"),
    ("wrong dimension", lambda: [(np.ones((5, 2)), np.ones((5, 2)))], "wrong dimension"),
    ("off the manifold", lambda: [(2.0 * good_demos()[0][0], good_demos()[0][1])],
     "off the manifold"),
    ("single sample", lambda: [(good_demos()[0][0][-1:], good_demos()[0][1][-1:])],
     "single sample"),
    ("inconsistent goals",  # one demonstration run backwards: it ends at another goal
     lambda: good_demos() + [(arc_demo(1.0)[0][::-1].copy(), -arc_demo(1.0)[1][::-1])],
     "inconsistent goals"),
    ("shape mismatch", lambda: [(good_demos()[0][0], good_demos()[0][1][:-1])], "do not match"),
    ("integers", lambda: [(np.ones((5, 3), dtype=np.int64), np.ones((5, 3)))], "float"),
]


@pytest.mark.parametrize("case, demos, words", BAD_DEMOS, ids=[c[0] for c in BAD_DEMOS])
def test_bad_demonstrations_are_refused_with_a_reason(case, demos, words):
    message = refusal(check_demos, demos(), check_manifold(S2))
    assert words in message, f"{case}: {message}"


def test_settings_whitelist():
    s = check_settings({"epochs": 10, "lr": 0.01})
    assert s["epochs"] == 10 and s["lr"] == 0.01 and s["method"] == "rsds"
    assert set(s) == set(SETTINGS)
    assert "bogus" in refusal(check_settings, {"bogus": 1, "epochs": 3})
    assert "epochs" in refusal(check_settings, {"epochs": 0})
    assert "epochs" in refusal(check_settings, {"epochs": 2.5})
    assert "lr" in refusal(check_settings, {"lr": float("nan")})
    assert "method" in refusal(check_settings, {"method": "magic"})
    assert "min_success_rate" in refusal(check_settings, {"min_success_rate": 1.5})


def test_null_model_settings_mean_the_defaults():
    """The job schema's null: the default for the model's hyper-parameters (never "no bound"
    on the layers), "all samples" for samples_per_demo."""
    defaults = check_settings({})
    s = check_settings({"layer_lipschitz": None, "hidden_layers": None, "kappa_max": None,
                        "samples_per_demo": None})
    assert s["layer_lipschitz"] == defaults["layer_lipschitz"] is not None
    assert s["hidden_layers"] == defaults["hidden_layers"] and s["kappa_max"] is not None
    assert s["samples_per_demo"] is None


def test_skill_and_manifold_are_checked():
    assert check_skill("angle") == "angle"
    assert "invalid skill name" in refusal(check_skill, "a/b")
    assert "manifold" in refusal(check_manifold, {"type": "torus"})
    assert "manifold" in refusal(check_manifold, "S2")


def test_demo_file_round_trip_without_pickle(tmp_path):
    path = save_demos(tmp_path / "d.npz", S2, good_demos(), dt=0.01)
    manifold, demos = load_demos(path)
    assert manifold == S2 and len(demos) == 3
    for (x, v), (x0, v0) in zip(demos, good_demos(), strict=True):
        np.testing.assert_array_equal(x, x0)
        np.testing.assert_array_equal(v, v0)


def test_demo_file_refusals(tmp_path):
    bad = tmp_path / "bad.npz"
    with open(bad, "wb") as f:  # an object array needs pickle: refused
        np.savez(f, manifold=np.array(json.dumps(S2)), positions_0=np.array([object()]),
                 velocities_0=np.zeros((2, 3)))
    with pytest.raises(DemoFileError, match="pickle|float"):
        load_demos(bad)
    with open(bad, "wb") as f:
        np.savez(f, manifold=np.array(json.dumps(S2)), positions_0=np.zeros((2, 3)))
    with pytest.raises(DemoFileError, match="lack"):
        load_demos(bad)
    bad.write_bytes(pickle.dumps({"manifold": S2}))
    with pytest.raises(DemoFileError, match="not a demonstration file"):
        load_demos(bad)
    with pytest.raises(DemoFileError, match="no such file"):
        load_demos(tmp_path / "missing.npz")


def test_store_versions_are_atomic_and_increasing(tmp_path):
    store = ModelStore(tmp_path / "models")
    assert store.newest("a") is None and store.skills() == []
    v1, p1 = store.install("a", lambda v: f"model {v}".encode())
    v2, p2 = store.install("a", lambda v: f"model {v}".encode())
    assert (v1, v2) == (1, 2) and p2.name == "2.rsds"
    assert store.newest("a") == (2, b"model 2")
    assert store.newest("a", valid=lambda data: data == b"model 1") == (1, b"model 1")
    (p2.parent / ".incoming-x.tmp").write_bytes(b"half")
    assert store.clean_temporaries() == 1
    assert sorted(os.listdir(p2.parent)) == ["1.rsds", "2.rsds"] and store.skills() == ["a"]
    # a version taken by someone else in between is not overwritten
    def racing(v):
        if v == 3 and not store.path("a", 3).exists():
            store.path("a", 3).write_bytes(b"other writer")
        return f"model {v}".encode()
    v, _ = store.install("a", racing)
    assert v == 4 and store.path("a", 3).read_bytes() == b"other writer"


def test_skill_server_loads_the_newest_valid_version_of_each_skill(tmp_path):
    from services.skill_server.registry import SkillRegistry
    from tests.services.trainer_helpers import geodesic_bytes

    folder = tmp_path / "models" / "arc"
    folder.mkdir(parents=True)
    for version in (1, 2, 10):
        (folder / f"{version}.rsds").write_bytes(geodesic_bytes("arc", version, manifold="S2",
                                                                speed=version))
    # a truncated newest version
    (folder / "11.rsds").write_bytes(geodesic_bytes("arc", 11, manifold="S2")[:-40])
    (folder / ".incoming-abc.tmp").write_bytes(b"half a file")
    registry = SkillRegistry()
    assert registry.load_dir(tmp_path / "models") == 1
    assert registry.version("arc") == 10  # numeric order (10 > 2), and 11 is refused


def test_a_trained_model_is_validated_before_it_is_stored(tmp_path):
    from services.trainer.model_check import ModelInvalid, validate_model
    from tests.services.trainer_helpers import geodesic_bytes

    path = tmp_path / "model.rsds"
    path.write_bytes(geodesic_bytes("arc", 1, manifold="S2"))
    assert validate_model(path, success_rate=0.95, min_success_rate=0.9).metadata["skill"] == "arc"
    with pytest.raises(ModelInvalid, match="below the threshold 0.9"):
        validate_model(path, success_rate=0.5, min_success_rate=0.9)
    with pytest.raises(ModelInvalid, match="no success rate"):
        validate_model(path, success_rate=None, min_success_rate=0.9)
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(ModelInvalid, match="does not load"):
        validate_model(path, success_rate=1.0, min_success_rate=0.9)
