"""``train``'s candidates and the reproduction score they are picked by
(``models.candidates``, ``models.reproduction``)."""

import pytest
import torch

from models import RSDS, train
from models.manifolds import Sphere
from models.reproduction import demo_duration, reproduction_dtwd, rollout

S2 = Sphere(2)
QUICK = dict(epochs=8, samples_per_demo=20, progress=False, lr=1e-2)


@pytest.fixture(scope="module")
def demos(gshape_demos):
    return gshape_demos[:3]


def test_demo_duration_of_a_geodesic_at_constant_speed():
    """Samples of Exp_x0(t v) at 0.05 s for 2 s: the duration is 2 s (the speed is constant,
    so the trapezoid rule is exact up to rounding)."""
    x0 = torch.tensor([[0.0, 0.6, 0.8]], dtype=torch.float64)
    v = S2.proju(x0, torch.tensor([[0.3, 0.1, -0.2]], dtype=torch.float64))
    t = torch.arange(41, dtype=torch.float64)[:, None] * 0.05
    x = S2.expmap(x0.expand(41, 3), t * v)
    vel = S2.transp(x0.expand(41, 3), x, v.expand(41, 3))
    assert demo_duration(S2, x, vel) == pytest.approx(2.0, rel=1e-9)


def test_a_model_reproduces_its_own_rollouts_and_not_another_models(demos):
    """Demonstrations made by a model's own rollouts score (almost) 0 with it, and clearly
    more with a different field (the geodesic one of the same goal)."""
    model = train(demos, S2, **QUICK)
    starts = torch.stack([x[0] for x, _ in demos])
    paths = rollout(model, starts, 0.02, 150)  # 3 s
    own = []
    with torch.no_grad():
        for i in range(len(demos)):
            x = paths[:, i]
            own.append((x, model.velocity(x)))
    mine = reproduction_dtwd(model, own)
    other = reproduction_dtwd(RSDS.geodesic(S2, model.attractor), own)
    # the two rollouts differ only by their Euler steps (0.02 s here, 3 s / 200 there): a few
    # mrad, and the trained model's last digits depend on the CPU (on a Zen 3 with AVX2: 2.0e-3
    # against the geodesic field's 1.95e-2; below 2e-3 and over 10x on the AVX-512 machines)
    assert mine < 5e-3 and other > 5 * mine


def test_candidates_keep_the_best_reproduction(demos):
    """K = 2 trains the seeds 2 * seed and 2 * seed + 1 and returns the one with the smaller
    reproduction DTWD, the same model (bit for bit) as a plain training from its seed; the
    callback counts through both trainings."""
    seen = []
    model = train(demos, S2, seed=3, candidates=2, callback=lambda e, loss: seen.append(e),
                  **QUICK)
    meta = model.metadata
    assert meta["candidates"] == 2 and meta["candidate_seeds"] == [6, 7]
    scores = meta["candidate_reproduction_dtwd"]
    assert meta["reproduction_dtwd"] == min(scores)
    assert meta["seed"] == [6, 7][scores.index(min(scores))]
    assert seen == list(range(2 * QUICK["epochs"]))
    plain = train(demos, S2, seed=meta["seed"], **QUICK)
    assert all(torch.equal(a, b) for a, b in zip(model.state_dict().values(),
                                                 plain.state_dict().values(), strict=True))
    stopped = train(demos, S2, candidates=3, callback=lambda e, loss: e < 2, **QUICK)
    assert stopped.metadata["candidate_seeds"] == [0] and stopped.metadata["stopped_early"]
    with pytest.raises(ValueError, match="candidates"):
        train(demos, S2, seed=2**31 - 1, candidates=2, **QUICK)
    with pytest.raises(ValueError, match="candidates"):
        train(demos, S2, candidates=0, **QUICK)
