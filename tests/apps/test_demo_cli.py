"""`rsds demo` as a user runs it: a subprocess that brings the whole stack up on a private Zenoh
port, executes, shifts the goal, pushes, prints its result table and writes its files."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from services.launcher import Stack
from tests.conftest import REPO

DEMO_TIMEOUT = 420  # s: three services import torch and PyBullet on a shared 2-core machine
TABLE_ROWS = ("skill", "status", "success", "final position error", "final orientation error",
              "time to converge", "peak commanded jerk", "model version")
PICTURES = ("camera_start.png", "camera_after_shift.png", "camera_end.png", "path_and_errors.png")


@pytest.mark.slow
@pytest.mark.timeout(DEMO_TIMEOUT + 60)
def test_demo_starts_the_stack_prints_its_table_writes_its_files_and_stops(zenoh_env, tmp_path):
    root, out = tmp_path / "stack", tmp_path / "out"
    root.mkdir()
    env = dict(zenoh_env, MPLBACKEND="Agg")
    try:
        done = subprocess.run([sys.executable, "-m", "apps.cli", "--root", str(root), "demo",
                               "--out", str(out)], env=env, cwd=REPO, capture_output=True,
                              text=True, timeout=DEMO_TIMEOUT)
    finally:
        Stack(root).down()  # the demo stops a stack it started; this is for a demo killed early
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    lines = done.stdout.splitlines()
    assert lines[0] == f"starting the stack under {root.resolve()} ..."
    assert any(line.startswith("skills: ") and "geodesic (v" in line for line in lines)
    assert any(line.startswith("shifted the goal to (0.5, -0.2, 0.3)") for line in lines)
    assert "pushed the hand with (0.0, 0.0, 30.0) N for 0.2 s" in lines
    assert lines[-1] == f"wrote {out}/result.json and pictures"

    summary = json.loads((out / "result.json").read_text())
    assert summary["status"] == "succeeded" and summary["success"] is True
    assert summary["final_position_error_mm"] < 10.0
    assert summary["final_orientation_error_deg"] < 2.0
    assert summary["records_at_100Hz"] > 100 and summary["push_N"] == [0.0, 0.0, 30.0]
    table = {}
    for line in lines[lines.index("-" * 63) + 1:-2]:  # between the two rules of the table
        key, _, value = line.partition("  ")
        table[key.strip()] = value.strip()
    assert tuple(table) == TABLE_ROWS, lines
    assert table["skill"] == summary["skill"] and table["status"] == "succeeded"
    assert table["final position error"] == f"{summary['final_position_error_mm']:.2f} mm"
    assert table["model version"] == str(summary["model_version"])
    for name in PICTURES:
        assert (out / name).stat().st_size > 1000, name
    assert not Stack(root).is_running()  # the stack the demo started is down again
