"""R-LASA on S^3 and SPD(2): every vendored shape loads onto its manifold with Log-map
velocities and the goal; malformed files are refused naming the file and the demonstration."""

import math

import numpy as np
import pytest
import scipy.io
import torch

from models.manifolds import SPD, Sphere
from skills.demoset import subsample_indices
from skills.lasa import PAPER_SHAPES
from skills.rlasa import DATA_DIR, MANIFOLDS, available_shapes, load_rlasa, rlasa_path

torch.set_num_threads(1)  # the machine is shared

GOALS = {"uq": [0.0, 0.0, 0.0, 1.0], "spd": [100.0, 0.0, 0.0, 100.0]}
KINDS = {"uq": Sphere(3), "spd": SPD(2)}


def test_thirty_shapes_on_both_manifolds():
    assert len(available_shapes("uq")) == 30
    assert available_shapes("uq") == available_shapes("spd")
    assert set(PAPER_SHAPES) <= set(available_shapes("uq"))


@pytest.mark.parametrize("manifold", MANIFOLDS)
def test_every_shape_loads_on_the_manifold(manifold):
    m = KINDS[manifold]
    for shape in available_shapes(manifold):
        skill = load_rlasa(shape, manifold, subsample=50)
        assert skill.manifold == m and len(skill.demos) == 4 and skill.held_out == 3
        assert torch.equal(skill.goal, torch.tensor(GOALS[manifold], dtype=torch.float64))
        for x, v in skill.demos:
            assert x.shape == (21, 4) and m.check_point(x, atol=1e-12) is None, shape
            assert m.check_tangent(x, v, atol=1e-12) is None, shape
            assert m.dist(x[-1], skill.goal) < 1e-9 and torch.equal(v[-1], torch.zeros(4))
        assert 0.1 < skill.radius < 3.0


@pytest.mark.parametrize("manifold", MANIFOLDS)
@pytest.mark.parametrize("shape", ["GShape", "Sshape"])
def test_velocities_are_log_maps_and_match_finite_differences(manifold, shape):
    m = KINDS[manifold]
    skill = load_rlasa(shape, manifold, subsample=5)
    for (x, v), t in zip(skill.demos, skill.times, strict=True):
        dt = (t[1:] - t[:-1]).unsqueeze(-1)
        gaps = np.diff(subsample_indices(1000, 5)) * 0.003  # the last gap is 4 samples
        assert torch.allclose(dt[:, 0], torch.as_tensor(gaps))
        # Exp_{x_t}(dt v_t) is the next sample (exactly: v is the Log map divided by dt)
        assert torch.allclose(m.expmap(x[:-1], dt * v[:-1]), x[1:], atol=1e-10)
        # and, to first order, the ambient finite difference (SPD is open in Sym(2), the
        # sphere's chord differs from the arc by O(dt^2))
        fd = (x[1:] - x[:-1]) / dt
        err = (fd - v[:-1]).norm(dim=-1) / (1e-9 + v[:-1].norm(dim=-1))
        assert err.median() < 0.1, err.median()


def test_quaternions_reordered_and_sign_continuous():
    skill = load_rlasa("GShape", "uq", subsample=1)
    raw = scipy.io.loadmat(rlasa_path("GShape", "uq"), squeeze_me=True,
                           struct_as_record=False)["demoUQ"]
    x, _ = skill.train_demos[0]
    want = torch.as_tensor(raw[0].quat[[1, 2, 3, 0]].T)
    sign = torch.sign((x * want).sum(-1, keepdim=True))
    assert torch.allclose(x, sign * want, atol=1e-15), "(w, x, y, z) -> (x, y, z, w)"
    for x, _ in skill.demos:
        assert ((x[1:] * x[:-1]).sum(-1) > 0).all() and x[-1] @ skill.goal > 0


def test_spd_matrices_flattened_row_major():
    skill = load_rlasa("Angle", "spd", subsample=1, held_out=0)
    raw = scipy.io.loadmat(rlasa_path("Angle", "spd"), squeeze_me=True,
                           struct_as_record=False)["demoSPD"]
    x, _ = skill.test_demo
    assert torch.equal(x.reshape(-1, 2, 2), torch.as_tensor(raw[0].spd.transpose(2, 0, 1)))


def _write(root, manifold, demos, shape="GShape"):
    folder = root / manifold
    folder.mkdir(parents=True, exist_ok=True)
    key, var = ("quat", "demoUQ") if manifold == "uq" else ("spd", "demoSPD")
    arr = np.empty(len(demos), dtype=object)
    for i, d in enumerate(demos):
        arr[i] = {key: d, "dt": 0.003}
    path = rlasa_path(shape, manifold, root)
    scipy.io.savemat(path, {var: arr})
    return path


def _good(manifold, n=4, t=50):
    """Synthetic demonstrations in the file's layout, ending at the goal."""
    s = np.linspace(1.0, 0.0, t)
    if manifold == "uq":  # rotations about a fixed axis by angle s, (w, x, y, z)
        q = np.stack([np.cos(s / 2), np.sin(s / 2) * 0.6, np.sin(s / 2) * 0.8, 0 * s])
        return [q.copy() for _ in range(n)]
    mats = np.stack([100 * np.array([[1 + a, 0.2 * a], [0.2 * a, 1 + 0.5 * a]]) for a in s], -1)
    return [mats.copy() for _ in range(n)]


@pytest.mark.parametrize("manifold", MANIFOLDS)
def test_a_written_file_loads(tmp_path, manifold):
    _write(tmp_path, manifold, _good(manifold))
    skill = load_rlasa("GShape", manifold, subsample=7, root=tmp_path)
    assert len(skill.train_demos) == 3 and skill.test_demo[0].shape == (8, 4)
    assert torch.allclose(skill.goal, torch.tensor(GOALS[manifold], dtype=torch.float64))


def _bad_cases(manifold):
    good = _good(manifold)
    nan, other, worse = (list(map(np.copy, good)) for _ in range(3))
    nan[2][..., 5] = np.nan
    other[1] = other[1][:3] if manifold == "uq" else other[1][:, :1]
    if manifold == "uq":
        worse[2][:, 7] *= 1.1
        return {"non-finite": nan, "must have shape": other, "not a unit quaternion": worse}
    indefinite = list(map(np.copy, good))
    worse[2][0, 1, 7] += 5.0
    indefinite[2][:, :, 7] = [[1.0, 2.0], [2.0, 1.0]]
    return {"non-finite": nan, "must have shape": other, "not symmetric": worse,
            "not positive definite": indefinite}


@pytest.mark.parametrize("manifold", MANIFOLDS)
def test_bad_files_name_the_file_and_the_demonstration(tmp_path, manifold):
    for reason, demos in _bad_cases(manifold).items():
        path = _write(tmp_path, manifold, demos)
        with pytest.raises(ValueError, match=reason) as err:
            load_rlasa("GShape", manifold, root=tmp_path)
        msg = str(err.value)
        assert str(path) in msg and "demonstration" in msg, msg
        assert ("sample 7" in msg) == (reason not in ("non-finite", "must have shape")), msg


@pytest.mark.parametrize("manifold", MANIFOLDS)
def test_missing_truncated_and_foreign_files(tmp_path, manifold):
    with pytest.raises(ValueError, match="not found"):
        load_rlasa("GShape", manifold, root=tmp_path)
    path = rlasa_path("GShape", manifold, DATA_DIR)
    target = rlasa_path("GShape", manifold, tmp_path)
    target.parent.mkdir(parents=True)
    target.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 3])
    with pytest.raises(ValueError, match="unreadable") as err:
        load_rlasa("GShape", manifold, root=tmp_path)
    assert str(target) in str(err.value)
    target.write_bytes(b"not a MATLAB file at all")
    with pytest.raises(ValueError, match="unreadable"):
        load_rlasa("GShape", manifold, root=tmp_path)
    scipy.io.savemat(target, {"something": np.zeros(3)})
    with pytest.raises(ValueError, match="no variable"):
        load_rlasa("GShape", manifold, root=tmp_path)


def test_no_common_goal_and_bad_arguments(tmp_path):
    demos = _good("spd")
    demos[1] = demos[1] * 1.1
    _write(tmp_path, "spd", demos)
    with pytest.raises(ValueError, match="demonstration 1: ends .* no common goal"):
        load_rlasa("GShape", "spd", root=tmp_path)
    for kwargs, reason in (({"manifold": "so3"}, "manifold must be one of"),
                           ({"subsample": 0}, "subsample"), ({"held_out": 4}, "held_out"),
                           ({"shape": "../uq/GShape"}, "shape name")):
        args = {"shape": "GShape", **kwargs}
        with pytest.raises(ValueError, match=reason):
            load_rlasa(args.pop("shape"), **args)


def _train_spd_gshape(epochs: int):
    from models import train

    skill = load_rlasa("GShape", "spd", subsample=20, unit_goal=True)
    model = train(skill.train_demos, skill.manifold, method="rsds", epochs=epochs, lr=1e-2,
                  lr_decay_epoch=0, seed=0, progress=False,
                  samples_per_demo=None)
    xs = torch.cat([x for x, _ in skill.train_demos])
    with torch.no_grad():
        y = model.psi(xs).reshape(-1, 2, 2)
    return model, y


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_rsds_on_spd_trains_at_lr_1e_2_without_running_into_the_boundary():
    """The study's learning rate on SPD(2): with the flow's output read as matrix entries,
    psi ran into SPD's boundary within 4 epochs (loss NaN, psi(I) with determinant ~1e-4);
    read in the affine-orthonormal frame (SPD.output_tangent_jvp) the loss falls and psi
    stays well inside SPD on every training sample."""
    model, y = _train_spd_gshape(12)
    history = model.metadata["loss_history"]
    assert len(history) == 12 and all(math.isfinite(v) for v in history)
    assert history[-1] < 0.9 * history[0]
    lam = torch.linalg.eigvalsh(y)
    assert torch.isfinite(y).all() and (lam[:, 0] > 0.02 * lam[:, 1]).all()
