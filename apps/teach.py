"""``rsds teach NAME --waypoints FILE``: record demonstrations by hand guiding, over Zenoh.

The simulator service's robot goes into teach mode; the hand is guided along the waypoints
(a file of poses, one a row: px py pz qx qy qz qw, as .npy, .csv/.txt or .json) and the
robot's measured tool pose is recorded. Each run of the waypoints is one demonstration;
the file written (default ``NAME.npz``) is a demonstration file in the trainer's format
(docs/trainer.md) with the recording's metadata, ready for ``rsds train NAME --demos FILE``.

``record_task`` records the scripted teacher's demonstrations in process, on a simulator of
this process (no services): ``python -m apps.make_shipped`` uses it.
"""

from __future__ import annotations

import argparse
import datetime
import json
from pathlib import Path

import numpy as np

from clients import SkillClient
from models.manifolds import pose_manifold
from services.trainer.demofile import save_demos


def read_waypoints(path: str) -> np.ndarray:
    """(N, 7) poses from a .npy, .json or whitespace/comma separated text file."""
    p = Path(path)
    if p.suffix == ".npy":
        w = np.load(p, allow_pickle=False)
    elif p.suffix == ".json":
        w = np.asarray(json.loads(p.read_text()), dtype=float)
    else:
        w = np.loadtxt(p, delimiter="," if p.suffix == ".csv" else None, ndmin=2)
    w = np.asarray(w, dtype=float)
    if w.ndim != 2 or w.shape[1] != 7 or len(w) < 2:
        raise ValueError(f"{path}: waypoints must be at least 2 rows of 7 values "
                         f"(px py pz qx qy qz qw), got shape {list(w.shape)}")
    return w


def record_task(task: str, n: int = 10, seed: int = 0, rate_hz: float = 10.0):
    """The scripted teacher's `n` demonstrations of `task` by hand guiding in a simulator of
    this process: [(times (T,), poses (T, 7)), ...] of the measured tool pose."""
    import sim
    from skills.teacher import guide_paths

    out = []
    with sim.Simulation() as world:
        robot = sim.Robot(world)
        for poses, times in guide_paths(task, n, seed):
            rec = sim.teach_demonstration(robot, sim.GuidePath(poses, times), rate_hz=rate_hz)
            out.append((rec.times, rec.poses))
    return out


def save_recordings(path: Path, recordings, *, task: str, rate_hz: float, robot: str,
                    extra: dict | None = None) -> Path:
    """A demonstration file of recordings (times, poses) with their metadata."""
    meta = {"robot": robot, "rate_hz": rate_hz, "task": task,
            "recorded": datetime.datetime.now(datetime.timezone.utc).isoformat(
                timespec="seconds"), **(extra or {})}
    return save_demos(path, pose_manifold().spec(), [(x, t) for t, x in recordings],
                      dt=1.0 / rate_hz, metadata=meta)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rsds teach", description=__doc__.splitlines()[0])
    parser.add_argument("name", help="the task (and skill) name")
    parser.add_argument("--waypoints", required=True, help="file of guide poses (N, 7)")
    parser.add_argument("--demos", type=int, default=1, help="demonstrations to record")
    parser.add_argument("--rate", type=float, default=10.0, help="recording rate, 1-100 Hz")
    parser.add_argument("--speed", type=float, default=0.1, help="guide speed, m/s")
    parser.add_argument("--angular-speed", type=float, default=0.5, help="rad/s")
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--out", default=None, help="demonstration file (default NAME.npz)")
    args = parser.parse_args(argv)
    try:
        waypoints = read_waypoints(args.waypoints)
    except (OSError, ValueError) as exc:
        parser.error(str(exc))
    out = Path(args.out or f"{args.name}.npz")
    recordings = []
    with SkillClient(timeout=10.0) as client:
        client.wait_for("sim", timeout=30.0)
        for i in range(args.demos):
            with client.teach(robot=args.robot, rate_hz=args.rate, task=args.name) as rec:
                # from where the hand is: the recording starts there
                here = client.state(robot=args.robot)["pose"].as_array()
                rec.guide_along(np.vstack([here, waypoints]), speed=args.speed,
                                angular_speed=args.angular_speed)
                demo = rec.demonstration()
            recordings.append((demo.times, demo.poses))
            print(f"demonstration {i + 1}/{args.demos}: {len(demo.times)} samples, "
                  f"{demo.times[-1]:.2f} s")
    save_recordings(out, recordings, task=args.name, rate_hz=args.rate, robot=args.robot)
    print(f"wrote {out}; train it with: rsds train {args.name} --demos {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
