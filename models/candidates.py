"""``train``'s ``candidates``: several trainings from different seeds, and the one that
reproduces its training demonstrations best.

Why: at a short budget the held-out error of a trained model varies by up to 4x from seed to
seed on the same data, with a training loss that hardly differs (docs/results.md
"Candidates").  The rollouts from the training demonstrations' own starts tell the seeds that
went wide from the others without looking at any held-out data: on the studies' 3 seeds,
keeping the seed with the best reproduction of its training demonstrations came within 1-14%
of the best of the three on held-out data.  Every candidate is a model of its own with the
guarantee; the choice changes which one is returned, nothing about the field.
"""

from __future__ import annotations

import math
from typing import Any, Callable

from .reproduction import reproduction_dtwd
from .settings import MAX_SEED, TrainSettings


def candidate_seeds(s: TrainSettings) -> list[int]:
    """The seeds of the candidates: seed * K .. seed * K + K - 1, so that the candidates of
    different seeds never overlap (and K = 1 is the seed itself)."""
    first = s.seed * s.candidates
    if first + s.candidates - 1 > MAX_SEED:
        raise ValueError(f"setting seed {s.seed} with {s.candidates} candidates needs seeds up "
                         f"to {first + s.candidates - 1}, above {MAX_SEED}")
    return list(range(first, first + s.candidates))


def best_of(train_one: Callable[[TrainSettings, Callable | None], Any], demos,
            s: TrainSettings, callback: Callable[[int, float], Any] | None):
    """The candidate with the smallest ``reproduction_dtwd`` on ``demos`` (the training
    demonstrations, validated and subsampled as training saw them).  ``train_one(settings,
    callback)`` trains one; the callback sees the candidates' epochs one after another
    (candidate i's epoch e as i * epochs + e), and a False from it stops at once (the best
    candidate so far is returned).  Ties go to the first."""
    seeds = candidate_seeds(s)
    stopped = False
    best, scores, errors = None, [], []
    for i, seed in enumerate(seeds):
        def relay(epoch, loss, _offset=i * s.epochs):
            nonlocal stopped
            if callback is not None and callback(_offset + epoch, loss) is False:
                stopped = True
                return False
            return None
        try:
            model = train_one(s.replace(seed=seed, candidates=1), relay)
        except RuntimeError as exc:  # diverged, or a chart step not invertible: next seed
            scores.append(None)
            errors.append(f"seed {seed}: {exc}")
            continue
        score = reproduction_dtwd(model, demos)
        scores.append(score)
        rank = score if math.isfinite(score) else math.inf  # a rollout that failed ranks last
        if best is None or rank < best[2]:
            best = (model, score, rank)
        if stopped:
            break
    if best is None:
        raise RuntimeError("no candidate trained: " + "; ".join(errors))
    model = best[0]
    if stopped:  # the kept candidate may be one that ran to its end
        model.metadata["stopped_early"] = True
    model.metadata.update(candidates=s.candidates, candidate_seeds=seeds[:len(scores)],
                          candidate_reproduction_dtwd=scores, candidate_errors=errors,
                          reproduction_dtwd=best[1])
    return model
