"""Dependencies point one way (DESIGN.md section 1): checked on the real imports, in fresh processes."""

import subprocess
import sys

import pytest

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

# module -> modules it must not pull in
RULES = {
    "clients": ["torch", "pybullet", "models", "sim", "services.skill_server", "services.sim"],
    "services.protocol": ["torch", "pybullet", "models", "sim"],
    "models": ["zenoh", "pybullet", "services", "clients", "sim"],
    "sim": ["services", "models", "torch", "zenoh", "clients"],
}


@pytest.mark.parametrize("module", sorted(RULES))
def test_imports_point_one_way(module):
    code = (
        f"import sys, {module}\n"
        f"bad = [m for m in {RULES[module]!r} if m in sys.modules]\n"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"{module} imports {out.stdout.strip()}"
