"""``rsds demo``: the main job on its embedded default.

Brings the stack up if it is not running, executes a skill toward a goal on the simulated
Panda, shifts the goal mid-way, pushes the robot, and prints a result table. Writes
``out/demo/result.json``, camera snapshots at key moments and a plot of the tool path and the
errors over time. A stack the demo started is stopped at the end (``--keep`` leaves it up).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from clients import Pose, ServiceUnavailable, SkillClient
from services.launcher import Stack

# The default scene: start at home, a goal to the side with the hand turned 90 deg about the
# tool axis, then a shift to a second goal; a 30 N push while moving.
GOAL_A = Pose((0.45, 0.25, 0.35), Pose.HAND_DOWN)
GOAL_B = Pose((0.50, -0.20, 0.30), (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0))
SHIFT_AFTER = 1.0  # s of execution
PUSH_AFTER = 2.2  # s
PUSH = (0.0, 0.0, 30.0)  # N, world frame: upward, across the motion
PUSH_DURATION = 0.2  # s


def _ensure_stack(client: SkillClient, args) -> Stack | None:
    """Start the local stack if the services are not alive; return it if we started it."""
    try:
        client.wait_for("skill_server", "sim", timeout=2.0)
        return None
    except ServiceUnavailable:
        pass
    stack = Stack(root=args.root)
    print(f"starting the stack under {stack.root} ...")
    stack.up(detach=True)
    client.wait_for("skill_server", "sim", timeout=120.0)
    return stack


def _wait_execution_time(execution, seconds: float, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        fb = execution.feedback
        if execution.done or (fb is not None and fb.time >= seconds):
            return
        time.sleep(0.01)


def run(args) -> dict:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with SkillClient(timeout=10.0) as client:
        started = _ensure_stack(client, args)
        try:
            skills = {s.name: s for s in client.skills()}
            skill = args.skill if args.skill in skills else "geodesic"
            hosted = (f"{n} (v{s.model_version}, {s.manifold})" for n, s in skills.items())
            print(f"skills: {', '.join(hosted)}")
            client.reset()
            time.sleep(0.2)
            snapshots = {"start": client.camera(480, 360)}
            execution = client.execute(skill, GOAL_A, timeout=args.timeout)
            print(f"executing {skill} toward {GOAL_A.position} (goal {execution.goal_id})")
            _wait_execution_time(execution, SHIFT_AFTER)
            execution.shift_goal(GOAL_B)
            print(f"shifted the goal to {GOAL_B.position}")
            _wait_execution_time(execution, SHIFT_AFTER + 0.3)
            snapshots["after_shift"] = client.camera(480, 360)
            _wait_execution_time(execution, PUSH_AFTER)
            client.perturb(PUSH, duration=PUSH_DURATION)
            print(f"pushed the hand with {PUSH} N for {PUSH_DURATION} s")
            result = execution.result(timeout=args.timeout + 30, records=True)
            snapshots["end"] = client.camera(480, 360)
        finally:
            if started is not None and not args.keep:
                started.down()
    rec = result.records
    jerk = rec.get("jerk", np.zeros((0, 6)))
    summary = {
        "skill": skill,
        "status": result.status,
        "reason": result.reason,
        "success": result.succeeded,
        "final_position_error_mm": result.position_error * 1e3,
        "final_orientation_error_deg": math.degrees(result.orientation_error),
        "duration_s": result.duration,
        "wall_time_s": result.wall_time,
        "peak_jerk_linear_m_s3": result.peak_jerk_linear,
        "peak_jerk_angular_rad_s3": result.peak_jerk_angular,
        "model_version": result.model_version,
        "goal_a": list(GOAL_A.position) + list(GOAL_A.orientation),
        "goal_b": list(GOAL_B.position) + list(GOAL_B.orientation),
        "push_N": list(PUSH),
        "records_at_100Hz": int(len(jerk)),
    }
    (out / "result.json").write_text(json.dumps(summary, indent=2))
    _pictures(out, snapshots, rec, GOAL_A, GOAL_B, _demonstrations(skill, GOAL_B))
    return summary


def _demonstrations(skill: str, goal: Pose) -> list[np.ndarray]:
    """The shipped skill's recorded demonstrations (skills/shipped/<skill>_demos.npz), their
    positions (T, 3) moved to end at `goal` as the goal shift moves the skill; [] if none."""
    from services.trainer.demofile import DemoFileError, load_demos

    path = Path(__file__).resolve().parent.parent / "skills" / "shipped" / f"{skill}_demos.npz"
    try:
        _, demos = load_demos(path)
    except DemoFileError:
        return []
    return [x[:, :3] - x[-1, :3] + np.asarray(goal.position) for x, _ in demos]


def _pictures(out: Path, snapshots: dict, rec: dict, goal_a: Pose, goal_b: Pose,
              demos: list | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for name, image in snapshots.items():
        plt.imsave(out / f"camera_{name}.png", image)
    if not rec:
        return
    t, measured, reference = rec["time"].reshape(-1), rec["measured"], rec["reference"]
    fig = plt.figure(figsize=(15, 4.5))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot(*measured[:, :3].T, label="tool (measured)")
    ax.plot(*reference[:, :3].T, "--", label="reference (Ruckig)")
    for i, d in enumerate(demos or []):
        ax.plot(*d.T, color="gray", lw=0.6, alpha=0.6,
                label="demonstrations (moved to goal B)" if i == 0 else None)
    ax.scatter(*goal_a.position, marker="x", color="gray", label="goal A (before shift)")
    ax.scatter(*goal_b.position, marker="*", s=80, color="red", label="goal B")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.legend(fontsize=8)
    ax.set_title("tool path")
    shifted = (t >= SHIFT_AFTER)[:, None]
    goal = np.where(shifted, np.array(goal_b.position), np.array(goal_a.position))
    q_goal = np.where(shifted, np.array(goal_b.orientation), np.array(goal_a.orientation))
    dots = np.clip(np.abs(np.sum(measured[:, 3:] * q_goal, axis=1)), 0, 1)
    errors = [("position error [mm]", np.linalg.norm(measured[:, :3] - goal, axis=1) * 1e3, 10.0),
              ("orientation error [deg]", np.degrees(2 * np.arccos(dots)), 2.0)]
    for i, (label, err, tol) in enumerate(errors):
        axe = fig.add_subplot(1, 3, 2 + i)
        axe.plot(t, np.maximum(err, 1e-2), label=label)
        axe.axhline(tol, color="green", ls="--", lw=0.8, label="tolerance")
        axe.axvline(SHIFT_AFTER, color="gray", ls=":", label="goal shift")
        axe.axvspan(PUSH_AFTER, PUSH_AFTER + PUSH_DURATION, color="orange", alpha=0.3,
                    label="30 N push")
        axe.set_xlabel("execution time [s]")
        axe.set_yscale("log")
        axe.set_title(label + " to the current goal")
        axe.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "path_and_errors.png", dpi=110)
    plt.close(fig)


def print_table(summary: dict) -> None:
    rows = [
        ("skill", summary["skill"]),
        ("status", summary["status"]),
        ("success", summary["success"]),
        ("final position error", f"{summary['final_position_error_mm']:.2f} mm"),
        ("final orientation error", f"{summary['final_orientation_error_deg']:.2f} deg"),
        ("time to converge",
         f"{summary['duration_s']:.2f} s (sim), {summary['wall_time_s']:.2f} s (wall)"),
        ("peak commanded jerk", f"{summary['peak_jerk_linear_m_s3']:.1f} m/s^3, "
                                f"{summary['peak_jerk_angular_rad_s3']:.1f} rad/s^3"),
        ("model version", summary["model_version"]),
    ]
    width = max(len(k) for k, _ in rows)
    print("\n" + "-" * (width + 40))
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    print("-" * (width + 40))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rsds demo", description=__doc__.splitlines()[0])
    parser.add_argument("--skill", default="grasp",
                        help="skill to execute: grasp, draw, ... (falls back to geodesic)")
    parser.add_argument("--out", default="out/demo")
    parser.add_argument("--timeout", type=float, default=30.0, help="execution timeout, s")
    parser.add_argument("--keep", action="store_true",
                        help="leave a stack the demo started running")
    parser.add_argument("--root", default=None, help="stack state folder")
    args = parser.parse_args(argv)
    summary = run(args)
    print_table(summary)
    print(f"wrote {args.out}/result.json and pictures")
    return 0 if summary["success"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
