"""The trajectory loss (models/rollout_loss.py) and its training settings."""

import pytest
import torch
from pose_helper import R3S3, line_and_turn_demos

from models import RSDS, TrainSettings, train
from models.manifolds import Sphere
from models.rollout_loss import rollout_loss, rollout_windows

S2 = Sphere(2)
NORTH = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
DT = 0.05  # s, the demonstrations' sample time


def _field_demos(model, starts, steps, dt=DT):
    """Demonstrations that ARE the model's discrete map: x_{t+1} = Exp(x_t, dt v(x_t)), with
    the Log-map velocities a data set gives (equal to v(x_t) for an Exp-Euler step)."""
    m = model.manifold
    with torch.no_grad():
        x = [starts]
        for _ in range(steps):
            x.append(m.projx(m.expmap(x[-1], dt * model.velocity(x[-1]))))
    x = torch.stack(x, dim=1)  # (N, T, n)
    demos = []
    for path in x:
        v = torch.zeros_like(path)
        v[:-1] = m.logmap(path[:-1], path[1:]) / dt
        demos.append((path, v))
    return demos


def _starts(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return S2.random_uniform(n, generator=g, dtype=torch.float64, center=NORTH, radius=1.0)


def test_windows_read_the_sample_time_and_stop_at_the_end():
    model = RSDS.geodesic(S2, NORTH, speed=0.5, goal_radius=0.05)
    demos = _field_demos(model, _starts(2), steps=9)  # 10 samples each
    w = rollout_windows(S2, demos, horizon=4, stride=2)
    assert w.starts.shape == (10, 3)  # starts 0, 2, 4, 6, 8 of each demonstration
    assert w.targets.shape == (4, 10, 3) and w.dts.shape == (4, 10)
    assert torch.allclose(w.dts[w.mask], torch.full_like(w.dts[w.mask], DT), rtol=1e-9)
    # the window from sample 8 has one target (sample 9), the one from 6 three
    assert w.mask[:, 4].tolist() == [True, False, False, False]
    assert w.mask[:, 3].tolist() == [True, True, True, False]
    assert torch.allclose(w.tau[:, 0], DT * torch.arange(1, 5, dtype=torch.float64))


def test_zero_on_the_models_own_discrete_map_and_positive_off_it():
    """Demonstrations made by the model's own Exp-Euler map are reproduced exactly: the loss
    rolls the real discrete map (a continuous-time or differently stepped rollout would not
    give 0)."""
    model = RSDS(S2, NORTH, dtype=torch.float64, seed=3)
    demos = _field_demos(model, _starts(3), steps=12)
    w = rollout_windows(S2, demos, horizon=6, stride=3)
    other = RSDS(S2, NORTH, dtype=torch.float64, seed=4)
    with torch.no_grad():
        assert float(rollout_loss(model, w)) < 1e-20
        assert float(rollout_loss(model, w, substeps=2)) > 1e-8  # another map: not 0
        assert float(rollout_loss(other, w)) > 1e-4


def test_one_interval_is_the_velocity_mse():
    """For one step of a short sample time the loss is the velocity MSE (same units, so the
    two add without a scale): dist(Exp_x(dt u), Exp_x(dt v)) = dt |u - v| + O(dt^2)."""
    truth = RSDS(S2, NORTH, dtype=torch.float64, seed=1)
    model = RSDS(S2, NORTH, dtype=torch.float64, seed=2)
    demos = _field_demos(truth, _starts(4), steps=8, dt=1e-3)
    w = rollout_windows(S2, demos, horizon=1, stride=1)
    xs = torch.cat([x[:-1] for x, _ in demos])
    vs = torch.cat([v[:-1] for _, v in demos])
    with torch.no_grad():
        mse = float(((model.velocity(xs) - vs) ** 2).mean())
        assert float(rollout_loss(model, w)) == pytest.approx(mse, rel=0.02)


def test_gradients_reach_every_weight_through_the_rollout():
    truth = RSDS(S2, NORTH, dtype=torch.float64, seed=1)
    model = RSDS(S2, NORTH, dtype=torch.float64, seed=2)
    w = rollout_windows(S2, _field_demos(truth, _starts(2), steps=10), horizon=5, stride=2)
    rollout_loss(model, w).backward()
    grads = [p.grad for p in model.eta.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert all(float(g.abs().max()) > 0 for g in grads)


def test_settings_are_validated_with_help():
    help_ = TrainSettings.fields_help()
    for name in ("rollout_weight", "rollout_horizon", "rollout_start"):
        assert "trajectory" in help_[name]
    for bad in (dict(rollout_weight=-1.0), dict(rollout_weight=float("nan")),
                dict(rollout_horizon=0), dict(rollout_horizon=2.5), dict(rollout_start=1.0),
                dict(rollout_start=-0.1)):
        (name,) = bad
        with pytest.raises(ValueError, match=f"setting {name} must be"):
            TrainSettings(**bad)
    s = TrainSettings.from_dict({"rollout_weight": 0, "rollout_horizon": 3})
    assert s.rollout_weight == 0.0 and isinstance(s.rollout_weight, float)
    assert TrainSettings.from_dict(s.to_dict()) == s


def test_train_records_both_parts_and_reaches_product_manifolds():
    """The trajectory loss is part of ``train`` on every manifold (here R3xS3, as the pose
    skills and the trainer use it), and can be switched off."""
    demos = line_and_turn_demos(2, 30, 0.6)
    fast = dict(epochs=4, samples_per_demo=None, progress=False, check_invertibility=False)
    on = train(demos, R3S3, rollout_weight=1.0, rollout_start=0.5, rollout_horizon=3,
               **fast).metadata
    assert on["rollout_loss_final"] > 0 and on["velocity_loss_final"] > 0
    assert on["final_loss"] == pytest.approx(on["velocity_loss_final"]
                                             + on["rollout_loss_final"], rel=1e-9)
    off = train(demos, R3S3, **fast).metadata  # the default: off (docs/models.md "Fidelity")
    assert "rollout_loss_final" not in off and off["rollout_weight"] == 0.0

