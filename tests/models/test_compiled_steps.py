"""``compile_steps``: training with every framed chart step one ``torch.compile``d graph gives
the model that eager training gives (to rounding), on S^2, R^3 x S^3 and SPD(2); without a
C++ compiler the setting is refused with the reason."""

import pytest
import torch
from pose_helper import R3S3, line_and_turn_demos
from torch._dynamo.utils import counters

from models import train
from models.manifolds import Sphere
from skills.rlasa import load_rlasa

EPOCHS = 4


def _s2_demos(gshape_demos):
    return Sphere(2), gshape_demos[:3]


def _pose_demos(_):
    return R3S3, line_and_turn_demos(3, 12, 0.8)


def _spd_demos(_):
    skill = load_rlasa("GShape", "spd", subsample=40, unit_goal=True)
    return skill.manifold, skill.train_demos[:3]


@pytest.mark.parametrize("demos_of", [_s2_demos, _pose_demos, _spd_demos],
                         ids=["S2", "R3xS3", "SPD2"])
def test_compiled_steps_train_the_same_model(demos_of, gshape_demos):
    manifold, demos = demos_of(gshape_demos)
    settings = dict(epochs=EPOCHS, lr=1e-2, samples_per_demo=10, progress=False,
                    check_invertibility=False, seed=3)
    eager = train(demos, manifold, **settings)
    graphs_before = counters["stats"]["unique_graphs"]
    breaks_before = sum(counters["graph_break"].values())
    compiled = train(demos, manifold, compile_steps=True, **settings)
    assert counters["stats"]["unique_graphs"] > graphs_before  # the steps did run compiled
    # each step is one graph: a break (a host-side test of a tensor, say) runs the rest eagerly
    # and loses much of the gain (SPD's Cholesky check did: 0.42 s an epoch against 0.185)
    assert sum(counters["graph_break"].values()) == breaks_before, dict(counters["graph_break"])
    assert compiled.metadata["compile_steps"] and not eager.metadata["compile_steps"]
    a, b = eager.metadata["loss_history"], compiled.metadata["loss_history"]
    assert len(a) == len(b) == EPOCHS and a[-1] < a[0]  # it trained
    for la, lb in zip(a, b, strict=True):
        assert lb == pytest.approx(la, rel=1e-9, abs=1e-14)
    weights_a, weights_b = eager.state_dict(), compiled.state_dict()
    for key, value in weights_a.items():
        assert torch.allclose(weights_b[key], value, rtol=0, atol=1e-10), key


def test_compile_steps_without_a_compiler_is_refused(gshape_demos, monkeypatch):
    monkeypatch.setenv("CXX", "/nonexistent/c++")
    manifold, demos = _s2_demos(gshape_demos)
    with pytest.raises(ValueError, match="compile_steps needs a C\\+\\+ compiler"):
        train(demos, manifold, epochs=1, compile_steps=True, progress=False)
