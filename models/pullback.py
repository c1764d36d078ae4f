"""The pullback D psi*(y) = D(psi^-1)(y): T_y N -> T_x M, from the exact forward differential.

``integrate`` carries a frame through the discrete psi: the images J e_a of an orthonormal
basis e_a of T_x.  With an orthonormal basis f_b of T_y, M[b, a] = <f_b, J e_a> is the matrix
of D psi in these bases, and D psi*(v) = sum_a (M^-1 [<f_b, v>]_b)_a e_a.  The answer does
not depend on the bases.  A single d x d solve replaces the per-step updates
A' = A (I + h DF)^-1: the product of the exact step differentials, inverted once, is the same
operator, and it is the exact inverse differential of the psi the code computes.

The sphere-only method of paper eq. 6 is ``constrained_pullback``: it needs the full ambient
Jacobian (frame = identity) and agrees with ``pullback_solve`` whenever J is invertible on T_x.
"""

from __future__ import annotations

import torch


def pullback_matrix(ex: torch.Tensor, jex: torch.Tensor, fy: torch.Tensor) -> torch.Tensor:
    """Ambient matrix of D psi*: ex (N,d,n) basis of T_x, jex (N,d,n) its images, fy (N,d,n)
    basis of T_y -> (N, n, n) mapping ambient v in T_y to T_x."""
    m = fy @ jex.transpose(-1, -2)  # (N, d, d)
    return ex.transpose(-1, -2) @ torch.linalg.solve(m, fy)


def pullback_solve(ex, jex, fy, v: torch.Tensor) -> torch.Tensor:
    """D psi*(v) for v (N, n) in T_y -> (N, n) in T_x (one batched d x d solve)."""
    m = fy @ jex.transpose(-1, -2)
    beta = (fy @ v.unsqueeze(-1))  # (N, d, 1)
    alpha = torch.linalg.solve(m, beta)
    return (ex.transpose(-1, -2) @ alpha).squeeze(-1)


def constrained_pullback(jac: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Paper eq. 6 on S^d: [J^T J + x x^T]^-1 J^T, with J (N, n, n) the ambient Jacobian.

    The row x^T added to J enforces x^T xdot = 0; the normal equations square J's condition
    number, which is why the general path solves in tangent bases instead."""
    jt = jac.transpose(-1, -2)
    a = jt @ jac + x.unsqueeze(-1) * x.unsqueeze(-2)
    return torch.linalg.solve(a, jt)
