"""Robot demonstrations on R^3 x S^3 for the shipped pose skills.

A *grasp approach*: from a start above and beside the object, the tool comes down onto the
grasp pose while turning 90 degrees about its own axis. Ten demonstrations with human-like
variability (start pose, path bulge, timing, a little tremor), sampled at 10 Hz, low-pass
filtered, shifted to one common target (translation for the position, left multiplication, an
isometry of S^3, for the quaternion), sign-continuous on the goal's hemisphere. Velocities
are the Log maps between consecutive samples divided by the period.

States are (px, py, pz, qx, qy, qz, qw): metres and a unit quaternion, world frame.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from models.manifolds import Sphere, pose_manifold

RATE_HZ = 10.0
GRASP_TARGET = np.array([0.5, 0.0, 0.25, 1.0, 0.0, 0.0, 0.0])  # hand pointing down
TURN = math.radians(90.0)  # about the tool axis, over the approach

S3 = Sphere(3)


def _about_tool_z(q: np.ndarray, angle: float) -> np.ndarray:
    """q ⊗ (0, 0, sin(a/2), cos(a/2)): a turn of ``angle`` about the tool's own z axis."""
    x, y, z, w = q
    s, c = math.sin(angle / 2), math.cos(angle / 2)
    return np.array([c * x + s * y, c * y - s * x, c * z + s * w, c * w - s * z])


def _slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    a, b = torch.as_tensor(q0).expand(len(s), 4), torch.as_tensor(q1).expand(len(s), 4)
    u = S3.logmap(a, b) * torch.as_tensor(s)[:, None]
    return S3.expmap(a, u).numpy()


def _lowpass(x: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """Forward-backward first-order filter: smooths the tremor without lag; keeps both ends."""
    y = x.copy()
    for i in range(1, len(y)):
        y[i] = alpha * y[i] + (1 - alpha) * y[i - 1]
    for i in range(len(y) - 2, -1, -1):
        y[i] = alpha * y[i] + (1 - alpha) * y[i + 1]
    y[0], y[-1] = x[0], x[-1]
    return y


def velocities(x: np.ndarray, rate_hz: float = RATE_HZ) -> np.ndarray:
    """Log maps between consecutive states times the rate; the last sample is at rest."""
    m = pose_manifold()
    xt = torch.as_tensor(x)
    v = m.logmap(xt[:-1], xt[1:]) * rate_hz
    v = torch.cat([v, torch.zeros(1, x.shape[1], dtype=v.dtype)])
    return m.proju(xt, v).numpy()


def grasp_demos(n: int = 10, seed: int = 0, target: np.ndarray = GRASP_TARGET):
    """``n`` grasp-approach demonstrations: a list of (positions (T, 7), velocities (T, 7))."""
    rng = np.random.default_rng(seed)
    p_star, q_star = target[:3], target[3:]
    demos = []
    for _ in range(n):
        duration = rng.uniform(3.0, 4.5)  # s
        t = np.arange(0.0, duration + 1e-9, 1.0 / RATE_HZ)
        s = t / t[-1]
        ease = s * s * (3 - 2 * s)  # smooth start and stop
        start = p_star + np.array([rng.uniform(-0.15, 0.05), rng.uniform(-0.2, 0.2),
                                   rng.uniform(0.15, 0.25)])
        # a path that bulges sideways and comes down on the target from above
        above = p_star + np.array([0.0, 0.0, rng.uniform(0.06, 0.1)])
        bulge = rng.normal(0.0, 0.03, size=3) * np.array([1, 1, 0.3])
        b = ease[:, None]
        path = ((1 - b) ** 3 * start + 3 * (1 - b) ** 2 * b * (start + bulge)
                + 3 * (1 - b) * b ** 2 * above + b ** 3 * p_star)
        path += rng.normal(0.0, 0.0015, size=path.shape) * np.sin(np.pi * s)[:, None]  # tremor
        q0 = _about_tool_z(q_star, -TURN + rng.normal(0.0, math.radians(8)))
        tilt = torch.as_tensor(rng.normal(0.0, math.radians(5), size=4))
        q0 = S3.expmap(torch.as_tensor(q0), S3.proju(torch.as_tensor(q0), tilt)).numpy()
        jitter = rng.normal(0, 0.01, size=len(s)) * np.sin(np.pi * s)
        quats = _slerp(q0, q_star, np.clip(ease + jitter, 0, 1))
        x = np.hstack([_lowpass(path), quats])
        x[-1] = target  # shifted to the common target exactly
        x[:, 3:] /= np.linalg.norm(x[:, 3:], axis=1, keepdims=True)
        x[:, 3:] *= np.where(x[:, 3:] @ q_star < 0, -1.0, 1.0)[:, None]  # the goal's hemisphere
        demos.append((x, velocities(x)))
    return demos
