"""The goal shift: the skill's frame, in which its attractor x* = (p*, q*) is the goal g.

With r = q* ⊗ qg^* a measured tool pose x = (p, q) is asked of the skill as

    p' = p - pg + p*                 q' = s r ⊗ q   (s = ±1, the lift of q to S^3)

and the skill's answer (v', qdot') at x' is brought back as

    v = v'                           qdot = r^* ⊗ (s qdot')
    twist = (v, 2 vec(qdot ⊗ q^*))

Left multiplication by r is an isometry of S^3 that carries qg to q*, so the skill's
stability carries over to the goal.

The sign s lifts the rotation q (q and -q are one rotation) to a point of S^3, where the skill
lives. The first query of a frame takes q*'s hemisphere; every later one keeps the lift
continuous (s such that q' is on the previous q''s hemisphere). Choosing q*'s hemisphere at
every tick would make the field discontinuous on the hemisphere's boundary (a half turn from
the goal): a learned field whose path leaves the hemisphere there, as stable fields may, meets
the mirrored field of the other lift and chatters on the boundary instead of converging. The
continuous lift follows the skill's own trajectory on S^3, which converges.

Both objects are immutable: a goal shift makes a new `GoalFrame`, and a query in flight keeps
the `SkillQuery` it was asked with.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from . import _pose_kernel as _kernel
from . import quaternion as quat

__all__ = ["GoalFrame", "SkillQuery"]


class SkillQuery(NamedTuple):
    """One state asked of the skill, with what its answer needs to come back to the world."""

    state: np.ndarray  # (7,) x' in the skill's frame, what the velocity source is asked
    r_conj: np.ndarray  # (4,) r^* of the frame it was asked in
    sign: float  # s, the hemisphere flip applied to q'
    orientation: np.ndarray  # (4,) q, the measured orientation it was asked at

    def twist(self, answer: np.ndarray) -> np.ndarray:
        """The world-frame twist (6,) of the skill's velocity `answer` (7,) at `state`.

        Converted at the state and with the frame it was asked with, since a goal shift
        may come between a query and its answer.
        """
        return _kernel.world_twist(_kernel.vector(answer, 7, "a skill velocity"), self.r_conj,
                                   self.sign, self.orientation)


@dataclass(frozen=True)
class GoalFrame:
    """The transform between the world, toward `goal` (7,), and the skill's frame, toward
    its `attractor` (7,); both validated poses with unit quaternions."""

    attractor: np.ndarray
    goal: np.ndarray
    _r: np.ndarray = field(init=False, repr=False)
    _r_conj: np.ndarray = field(init=False, repr=False)
    _offset: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        r = quat.multiply(self.attractor[3:], quat.conjugate(self.goal[3:]))
        object.__setattr__(self, "_r", r)
        object.__setattr__(self, "_r_conj", quat.conjugate(r))
        object.__setattr__(self, "_offset", self.attractor[:3] - self.goal[:3])

    def query(self, position: np.ndarray, orientation: np.ndarray,
              near: np.ndarray | None = None) -> SkillQuery:
        """The measured tool pose (p (3,), q (4,)) as a state of the skill's frame, its
        quaternion on the hemisphere of `near` (4,), the previous state's lifted quaternion
        in this frame, or of q* when there is none."""
        p = _kernel.vector(position, 3, "a tool position")
        q = _kernel.vector(orientation, 4, "a tool quaternion")
        near = _kernel.vector(self.attractor[3:] if near is None else near, 4, "a hemisphere")
        state, sign = _kernel.skill_state(p, q, self._offset, self._r, near)
        return SkillQuery(state, self._r_conj, sign, q.copy())
