"""``train``: input validation, callback and early stop, seeds, dtypes, product manifolds."""

import math

import pytest
import torch
from pose_helper import R3S3, line_and_turn_demos

from models import RSDS, train
from models.manifolds import Euclidean, Sphere

S2 = Sphere(2)
FAST = dict(epochs=3, samples_per_demo=10, progress=False, check_invertibility=False)


@pytest.fixture(scope="module")
def demos(gshape_demos):
    return gshape_demos[:3]


def _numpy(demos):
    return [(x.numpy(), v.numpy()) for x, v in demos]


def test_bad_inputs_raise_clear_errors(demos):
    x, v = demos[0]
    cases = {
        "non-empty": [],
        "pair": [(x,)],
        "NaN": [(x, torch.full_like(v, math.nan))],
        r"shape \(T, 3\)": [(x[:, :2], v[:, :2])],
        "off": [(x * 2, v)],
        "single sample": [(x[-1:], v[-1:])],
        "inconsistent goals": [demos[0], (x[:-200], v[:-200])],
        "tangent": [(x, v + x)],
        "positions but": [(x, v[:-1])],
    }
    for match, bad in cases.items():
        with pytest.raises(ValueError, match=match):
            train(bad, S2, **FAST)
    with pytest.raises(ValueError, match="method"):
        train(demos, S2, method="magic", **FAST)
    with pytest.raises(ValueError, match="unknown training settings"):
        train(demos, S2, widht=3, **FAST)


def test_history_callback_early_stop_and_metadata(demos):
    seen = []

    def callback(epoch, loss):
        seen.append((epoch, loss))
        return epoch < 4  # stop after epoch 4

    model = train(_numpy(demos), S2, epochs=50, samples_per_demo=10, progress=False,
                  callback=callback)
    meta = model.metadata
    assert [e for e, _ in seen] == [0, 1, 2, 3, 4]
    assert meta["epochs_run"] == 5 and meta["stopped_early"] is True
    assert meta["loss_history"] == [loss for _, loss in seen]
    assert meta["max_step_lipschitz"] < 1
    assert isinstance(model, RSDS) and len(meta["data_sha256"]) == 64
    assert torch.allclose(model.attractor, demos[0][0][-1], atol=1e-9)


def test_seeds_are_reproducible_and_dtypes(demos):
    a = train(demos, S2, seed=7, **FAST).metadata["loss_history"]
    b = train(demos, S2, seed=7, **FAST).metadata["loss_history"]
    c = train(demos, S2, seed=8, **FAST).metadata["loss_history"]
    assert a == b and a != c
    m32 = train(demos, S2, dtype=torch.float32, **FAST)
    assert m32.dtype == torch.float32
    assert m32.velocity(demos[0][0][:5]).dtype == torch.float64  # the caller's dtype


def test_cosine_lr_schedule(demos):
    """cosine with lr_decay 1 is the constant rate; with 0.01 it anneals (another history)."""
    constant = train(demos, S2, lr_decay_epoch=0, **FAST).metadata
    flat = train(demos, S2, lr_schedule="cosine", lr_decay=1.0, **FAST).metadata
    annealed = train(demos, S2, lr_schedule="cosine", lr_decay=0.01, **FAST).metadata
    assert flat["loss_history"] == constant["loss_history"]
    # the first step is at the full rate in both (history[1] is the loss after it), then not
    assert annealed["loss_history"][:2] == constant["loss_history"][:2]
    assert annealed["loss_history"][2] != constant["loss_history"][2]
    assert annealed["lr_schedule"] == "cosine" and constant["lr_schedule"] == "step"
    with pytest.raises(ValueError, match="lr_schedule"):
        train(demos, S2, lr_schedule="linear", **FAST)


def test_mini_batches_draw_their_own_rows_and_a_whole_one_is_the_full_batch(demos):
    """batch_size at least the samples is the full batch, bit for bit; a smaller one trains on
    other rows each epoch (another history, the same again for the same seed), is recorded,
    and its model passes the invertibility check like any other."""
    full = train(demos, S2, **FAST)
    whole = train(demos, S2, batch_size=10_000, **FAST)
    assert whole.metadata["loss_history"] == full.metadata["loss_history"]
    n = full.metadata["n_train_samples"]
    a = train(demos, S2, batch_size=n - 1, **FAST)
    b = train(demos, S2, batch_size=n - 1, **FAST)
    other = train(demos, S2, batch_size=n - 1, seed=1, **FAST)
    history = a.metadata["loss_history"]
    assert history == b.metadata["loss_history"]
    assert history != full.metadata["loss_history"] != other.metadata["loss_history"]
    assert a.metadata["batch_size"] == n - 1 and full.metadata["batch_size"] is None
    assert a.metadata["n_train_samples"] == n
    # the first epoch's loss is the same untrained model's MSE, on n - 1 of the n rows
    assert history[0] != full.metadata["loss_history"][0]
    checked = train(demos, S2, batch_size=n - 1, **{**FAST, "check_invertibility": True})
    assert checked.metadata["max_step_lipschitz"] < 1
    with pytest.raises(ValueError, match="batch_size"):
        train(demos, S2, batch_size=0, **FAST)


def test_trains_on_r3xs3():
    """Synthetic pose demos: a straight line in R^3 and a rotation about z, to one goal."""
    demos = line_and_turn_demos(3, 50, 0.5)
    model = train(demos, R3S3, epochs=5, samples_per_demo=20, progress=False)
    assert model.hyper["width"] == 16
    x = R3S3.random_uniform(10, generator=torch.Generator().manual_seed(0), center=model.attractor)
    with torch.no_grad():
        assert R3S3.check_tangent(x, model.velocity(x), atol=1e-12) is None
    assert model.metadata["final_loss"] < model.metadata["loss_history"][0]


def test_flow_scale_defaults_to_half_the_extent_and_survives_the_model_file(demos, tmp_path):
    from models import load_model, save_model
    from models.demos import common_goal, validate_demos

    _, extent = common_goal(S2, validate_demos(demos, S2))
    model = train(demos, S2, **FAST)
    assert model.hyper["flow_scale"] == pytest.approx(0.5 * extent) == model.eta.scale
    assert train(demos, S2, flow_scale=2, **FAST).hyper["flow_scale"] == 2.0
    with pytest.raises(ValueError, match="flow_scale"):
        train(demos, S2, flow_scale=-1.0, **FAST)
    save_model(model, tmp_path / "m.rsds")
    back = load_model(tmp_path / "m.rsds")
    x = demos[1][0][::40]
    assert back.hyper["flow_scale"] == model.hyper["flow_scale"]
    assert torch.equal(back.velocity(x), model.velocity(x))


def test_speed_loss_pulls_the_speed_to_the_demonstrated_one(demos):
    """The speed loss is mean (|v| - |v_demo|)^2, with a zero (not NaN) gradient where v = 0,
    and training with it leaves the field's speed at the samples closer to the demonstrated
    speed than the velocity MSE alone does (same seed and epochs)."""
    from models.training import _speed_loss

    v = torch.tensor([[0.0, 0.0, 0.0], [0.3, 0.4, 0.0]], dtype=torch.float64, requires_grad=True)
    vd = torch.tensor([[0.1, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    loss = _speed_loss(v, vd)
    assert loss.item() == pytest.approx((0.1 ** 2 + 0.5 ** 2) / 2, rel=1e-12)
    loss.backward()
    assert torch.isfinite(v.grad).all() and torch.equal(v.grad[0], torch.zeros(3,
                                                                               dtype=v.dtype))
    # Two demonstrations through the same points with velocities 45 degrees either side of the
    # path: no field fits both directions, the best is along the path at cos 45 of the speed.
    # The velocity MSE's optimal speed there is |v| cos 45 = 1 (demonstrated: sqrt 2); with
    # the speed loss at weight w it is sqrt 2 (cos 45 + w) / (1 + w), 1.35 for w = 5.
    r2 = Euclidean(2)
    x = torch.stack([torch.linspace(1.0, 0.0, 30), torch.zeros(30)], -1).double()
    crossing = []
    for side in (1.0, -1.0):
        v = torch.tensor([-1.0, side], dtype=torch.float64).expand(30, 2).clone()
        v[-1] = 0.0
        crossing.append((x, v))
    settings = dict(FAST, epochs=150, lr=1e-2, samples_per_demo=None)
    probe = x[5:20]

    def speed(model):
        with torch.no_grad():
            return model.velocity(probe).norm(dim=-1).median().item()

    plain = train(crossing, r2, **settings)
    with_speed = train(crossing, r2, speed_weight=5.0, **settings)
    assert with_speed.metadata["speed_weight"] == 5.0 and "speed_loss_final" in with_speed.metadata
    assert plain.metadata["speed_weight"] == 0.0 and "speed_loss_final" not in plain.metadata
    assert speed(plain) == pytest.approx(1.0, abs=0.1)
    assert speed(with_speed) == pytest.approx(math.sqrt(2) * (math.sqrt(0.5) + 5) / 6, abs=0.1)
    with pytest.raises(ValueError, match="speed_weight"):
        train(demos, S2, speed_weight=-1.0, **FAST)


def _rollbacks_by_the_rule(history, factor, patience):
    """The epochs the rollback should take, read from a loss history (docs/models.md section 5):
    after patience epochs in a row above factor x the best so far (the count restarts there)."""
    best, above, epochs = math.inf, 0, []
    for epoch, value in enumerate(history):
        if value < best:
            best, above = value, 0
            continue
        above = above + 1 if value > factor * best else 0
        if above >= patience:
            epochs.append(epoch)
            above = 0
    return epochs


def test_rollback_restores_the_best_epoch_and_leaves_a_calm_run_alone(demos):
    """A loss that stays above rollback_factor x the best for rollback_patience epochs is
    rolled back: the next epoch's loss is the best one again (its weights restored); a jump
    that comes back sooner is left alone; up to the first rollback the run is the run without
    the guard, and a run that never stays up is it bit for bit."""
    jumpy = dict(FAST, epochs=15, lr=0.1)  # full-batch Adam at lr 0.1: the loss jumps by 10-40%
    free = train(demos, S2, rollback_factor=None, **jumpy).metadata
    guarded = train(demos, S2, rollback_factor=1.05, rollback_patience=2, **jumpy).metadata
    history, rolled = guarded["loss_history"], guarded["rollback_epochs"]
    assert rolled and free["rollback_epochs"] == []
    assert rolled == _rollbacks_by_the_rule(history, 1.05, 2)
    jumps = [e for e in range(1, len(history)) if history[e] > 1.05 * min(history[:e])]
    assert set(jumps) - set(rolled), "a jump left alone"  # e.g. one that came back at once
    assert history[:rolled[0] + 1] == free["loss_history"][:rolled[0] + 1]
    for e in rolled:
        if e + 1 < len(history):
            assert history[e + 1] == min(history[:e + 1])  # the best epoch's weights again
    calm = dict(FAST, epochs=6, lr=1e-2)
    a = train(demos, S2, rollback_factor=None, **calm)
    b = train(demos, S2, **calm)  # the default guard
    assert b.metadata["rollback_epochs"] == [] and b.metadata["rollback_factor"] == 3.0
    assert a.metadata["loss_history"] == b.metadata["loss_history"]
    sa, sb = a.state_dict(), b.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    for bad in (dict(rollback_factor=0.5), dict(rollback_patience=0)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            train(demos, S2, **bad, **FAST)
