"""From recorded poses to training demonstrations: the one pipeline (docs/trainer.md).

A recording is poses x_t (T, n) at times t (T,) s, no velocities. `preprocess` runs, in order:

1. `sign_continuity`  q_t -> -q_t wherever q_t . q_{t-1} < 0 (the same rotation; S^3 covers
                      SO(3) twice, and a filter or a Log map across a flip would be wrong).
2. `lowpass`          a zero-lag filter: a 2nd-order Butterworth run forward and backward
                      (scipy's filtfilt), cut-off `cutoff_hz`; quaternions renormalised.
                      Before the trim, so tremor at rest does not count as motion.
3. `trim_rest`        drop the samples at both ends where the tool rests (speed below
                      `rest_speed`, m/s and rad/s alike), keeping the last resting sample.
4. `resample`         onto one rate `rate_hz`: linear in position, slerp in orientation.
5. `goal_hemisphere`  each demonstration put on the hemisphere of the common goal q*
                      (q -> -q for the whole demonstration if its end has q_T . q* < 0).
6. `shift_to_target`  each demonstration moved so it ends exactly at the common target x*:
                      the position by a translation p - p_T + p*, the orientation by the
                      *left multiplication* q -> (q* ⊗ q_T^*) ⊗ q. Left multiplication is an
                      isometry of S^3 (it keeps every geodesic distance and angle of the
                      path) that carries q_T to q*, so the demonstration's shape is kept and
                      all of them end at one attractor, which the learned field's stability
                      needs; the same map shifts a goal at execution (sim/goal_frame.py).
                      Parallel transport moves tangent vectors, not points, so it cannot move
                      the path itself; it would be the right map for the velocities, but
                      these are computed after the shift instead (step 7).
7. `velocities`       v_t = Log_{x_t}(x_{t+1}) * rate (the manifold's Log map), v_T = 0.

Poses are (px, py, pz, qx, qy, qz, qw) on R3xS3, or points of R^n (steps 1 and 5 skipped).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.signal import butter, filtfilt

from models.manifolds import Sphere, manifold_from_spec, pose_manifold

from .demoset import log_velocities, on_goal_hemisphere, sign_continuous

__all__ = ["preprocess", "sign_continuity", "lowpass", "trim_rest", "resample",
           "goal_hemisphere", "shift_to_target", "velocities", "DEFAULTS"]

DEFAULTS = {"rate_hz": 10.0, "cutoff_hz": 2.0, "rest_speed": 0.005}
_MIN_SAMPLES = 2
_S3 = Sphere(3)
MAX_END_SPREAD = (0.05, 20.0)  # m, deg: how far a demonstration may end from the target


def _slerp_rows(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Row by row, the rotation a fraction s of the way from q0 to q1 (the shorter arc): the
    geodesic of S^3, Exp_q0(s Log_q0(q1)), after putting q1 on q0's hemisphere."""
    q1 = np.where(np.sum(q0 * q1, axis=1)[:, None] < 0, -q1, q1)
    a, b = torch.as_tensor(q0, dtype=torch.float64), torch.as_tensor(q1, dtype=torch.float64)
    u = _S3.logmap(a, b) * torch.as_tensor(s, dtype=torch.float64)[:, None]
    return _S3.expmap(a, u).numpy()


def sign_continuity(x: np.ndarray) -> np.ndarray:
    """Poses (T, 7) with each quaternion on the hemisphere of the one before."""
    x = np.array(x, dtype=float)
    x[:, 3:] = sign_continuous(x[:, 3:])
    return x


def _speeds(t: np.ndarray, x: np.ndarray, pose: bool) -> np.ndarray:
    d = np.diff(x, axis=0)
    dt = np.diff(t)
    if not pose:
        return np.linalg.norm(d, axis=1) / dt
    lin = np.linalg.norm(d[:, :3], axis=1)
    ang = 2.0 * np.arccos(np.clip(np.abs(np.sum(x[1:, 3:] * x[:-1, 3:], axis=1)), 0, 1))
    return np.maximum(lin, ang) / dt


def trim_rest(t: np.ndarray, x: np.ndarray, rest_speed: float, *,
              pose: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) without the resting samples at both ends (one resting sample kept at each)."""
    moving = np.flatnonzero(_speeds(t, x, pose) >= rest_speed)
    if len(moving) == 0:
        raise ValueError("the demonstration never moves (speed below "
                         f"{rest_speed} throughout)")
    first, last = moving[0], moving[-1] + 1  # the interval i moves from sample i to i + 1
    return t[first:last + 1] - t[first], x[first:last + 1]


def lowpass(t: np.ndarray, x: np.ndarray, cutoff_hz: float, *, pose: bool = True) -> np.ndarray:
    """Zero-lag low-pass of x (T, n) sampled at times t (uniform enough: the mean rate)."""
    rate = (len(t) - 1) / (t[-1] - t[0])
    if cutoff_hz >= rate / 2 or len(t) < 10:
        return np.array(x, dtype=float)  # nothing to remove, or too short to filter
    b, a = butter(2, cutoff_hz / (rate / 2))
    pad = min(len(t) - 1, max(9, int(3 * rate / cutoff_hz)))  # a few filter time constants
    y = filtfilt(b, a, x, axis=0, padtype="odd", padlen=pad)
    y[0], y[-1] = x[0], x[-1]  # the ends are where the motion starts and its goal
    if pose:
        y[:, 3:] /= np.linalg.norm(y[:, 3:], axis=1, keepdims=True)
    return y


def resample(t: np.ndarray, x: np.ndarray, rate_hz: float, *,
             pose: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """x (T, n) at times t onto the grid 0, 1/rate, ..., with the last sample at t[-1]."""
    grid = np.arange(0.0, t[-1], 1.0 / rate_hz)
    grid = np.append(grid, t[-1]) if t[-1] - grid[-1] > 0.25 / rate_hz else \
        np.append(grid[:-1], t[-1])
    if len(grid) < _MIN_SAMPLES:
        grid = np.array([0.0, t[-1]])
    i = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(t) - 2)
    s = np.clip((grid - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
    out = x[i] + s[:, None] * (x[i + 1] - x[i])
    if pose:
        out[:, 3:] = _slerp_rows(x[i, 3:], x[i + 1, 3:], s)
    return grid, out


def goal_hemisphere(x: np.ndarray, goal_q: np.ndarray) -> np.ndarray:
    """The whole demonstration's quaternions negated if its end is off goal_q's hemisphere."""
    x = np.array(x, dtype=float)
    x[:, 3:] = on_goal_hemisphere(x[:, 3:], goal_q)
    return x


def shift_to_target(x: np.ndarray, target: np.ndarray, *, pose: bool = True) -> np.ndarray:
    """x (T, n) moved to end exactly at `target`: a translation, and for the orientation the
    left multiplication by r = q* ⊗ q_T^* (an isometry of S^3)."""
    y = np.array(x, dtype=float)
    if not pose:
        return y - y[-1] + target
    y[:, :3] += target[:3] - y[-1, :3]
    qt = y[-1, 3:]
    r = _multiply(target[3:], qt * np.array([-1.0, -1.0, -1.0, 1.0]))
    y[:, 3:] = _multiply(r[None, :], y[:, 3:])
    y[-1] = target
    return y


def _multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (x, y, z, w), broadcast."""
    ax, ay, az, aw = np.moveaxis(np.broadcast_to(a, np.broadcast(a, b).shape), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.broadcast_to(b, np.broadcast(a, b).shape), -1, 0)
    return np.stack((aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz), axis=-1)


def velocities(x: np.ndarray, rate_hz: float, manifold) -> np.ndarray:
    """Log maps between consecutive samples at ``rate_hz``; the last sample at rest."""
    xt = torch.as_tensor(np.asarray(x, dtype=np.float64))
    times = torch.arange(len(xt), dtype=torch.float64) / rate_hz
    return manifold.proju(xt, log_velocities(manifold, xt, times)).numpy()


def _check_ends(demos: list, target: np.ndarray, pose: bool) -> None:
    """Refuse a demonstration whose end is far from the target: shifting it would distort the
    task, so it is more likely a different task or a recording stopped early."""
    for i, x in enumerate(demos):
        dp = float(np.linalg.norm(x[-1, :3] - target[:3]) if pose else
                   np.linalg.norm(x[-1] - target))
        if dp > MAX_END_SPREAD[0]:
            raise ValueError(f"demonstration {i}: inconsistent end, {dp:.3f} m from the "
                             f"common target (at most {MAX_END_SPREAD[0]} m)")
        if pose:
            da = float(np.degrees(2 * np.arccos(min(1.0, abs(float(x[-1, 3:] @ target[3:]))))))
            if da > MAX_END_SPREAD[1]:
                raise ValueError(f"demonstration {i}: inconsistent end, {da:.1f} deg from the "
                                 f"common target (at most {MAX_END_SPREAD[1]} deg)")


def preprocess(recordings, manifold_spec: dict, *, target: np.ndarray | None = None,
               rate_hz: float = DEFAULTS["rate_hz"], cutoff_hz: float = DEFAULTS["cutoff_hz"],
               rest_speed: float = DEFAULTS["rest_speed"]) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(times (T,), poses (T, n)), ...] -> [(positions, velocities), ...] at `rate_hz`,
    all ending at `target` (default: the median end; the mean end quaternion).

    Raises ValueError naming the demonstration for too few samples, NaN, times that do not
    increase, or a manifold other than R^n and R3xS3.
    """
    manifold = manifold_from_spec(manifold_spec)
    spec = manifold.spec()
    pose = manifold == pose_manifold()
    if not pose and spec.get("type") != "euclidean":
        raise ValueError(f"demonstrations without velocities need R^n or R3xS3, not "
                         f"{manifold.type_name}; send velocities for this manifold")
    cleaned = []
    for i, (t, x) in enumerate(recordings):
        t, x = np.asarray(t, dtype=float).reshape(-1), np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != manifold.ambient_dim or len(t) != len(x):
            raise ValueError(f"demonstration {i}: positions must be (T, {manifold.ambient_dim})"
                             f" with one time each, got {x.shape} and {t.shape[0]} times")
        if len(x) < _MIN_SAMPLES:
            raise ValueError(f"demonstration {i}: {len(x)} sample(s); at least {_MIN_SAMPLES}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(t))):
            raise ValueError(f"demonstration {i}: positions or times contain NaN or Inf")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"demonstration {i}: times must increase strictly")
        if pose:
            norms = np.linalg.norm(x[:, 3:], axis=1)
            if np.any(np.abs(norms - 1.0) > 1e-3):
                raise ValueError(f"demonstration {i}: sample {int(np.argmax(abs(norms - 1)))} "
                                 "has a non-unit quaternion")
            x = x.copy()
            x[:, 3:] /= norms[:, None]
            x = sign_continuity(x)
        x = lowpass(t, x, cutoff_hz, pose=pose)
        try:
            t, x = trim_rest(t, x, rest_speed, pose=pose)
        except ValueError as exc:
            raise ValueError(f"demonstration {i}: {exc}") from None
        cleaned.append(resample(t, x, rate_hz, pose=pose)[1])
    if not cleaned:
        raise ValueError("no demonstrations")
    if target is None:
        ends = np.array([c[-1] for c in cleaned])
        target = np.median(ends, axis=0)  # robust: one odd demonstration does not move it
        if pose:
            ref = ends[0, 3:]
            qs = np.where((ends[:, 3:] @ ref)[:, None] < 0, -ends[:, 3:], ends[:, 3:])
            target[3:] = qs.mean(axis=0) / np.linalg.norm(qs.mean(axis=0))
    target = np.asarray(target, dtype=float)
    _check_ends(cleaned, target, pose)
    out = []
    for x in cleaned:
        if pose:
            x = goal_hemisphere(x, target[3:])
        x = shift_to_target(x, target, pose=pose)
        out.append((x, velocities(x, rate_hz, manifold)))
    return out
