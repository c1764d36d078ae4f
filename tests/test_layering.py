"""Dependencies point one way (docs/architecture.md): every import of every file, read from its
syntax tree (function-level imports too), and the heavy libraries checked again on the real
imports in fresh processes.

    apps  ->  clients, services, skills
    clients  ->  protocol
    services ->  protocol, realtime, skills, sim, models
    skills   ->  models
    sim, models, protocol, realtime: nothing of ours
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

OURS = {"apps", "clients", "models", "protocol", "realtime", "services", "sim", "skills"}

# package -> (our packages it may import, third-party packages it must not import)
RULES: dict[str, tuple[set[str], set[str]]] = {
    "models": (set(), {"zenoh", "pybullet", "ruckig"}),
    "sim": (set(), {"zenoh", "torch"}),
    "skills": ({"models"}, {"zenoh", "pybullet"}),
    "protocol": (set(), {"torch", "pybullet", "numba"}),
    "realtime": (set(), {"torch", "pybullet", "numba", "zenoh", "numpy"}),
    "clients": ({"protocol"}, {"torch", "pybullet", "numba"}),
    "services": ({"protocol", "realtime", "skills", "sim", "models"}, set()),
    "apps": (OURS - {"apps"}, set()),
}


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, top-level package) of every absolute import in a file."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name.split(".")[0]) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module.split(".")[0]))
    return found


def violations(package: str) -> list[str]:
    allowed, banned = RULES[package]
    bad = []
    for path in sorted((REPO / package).rglob("*.py")):
        for line, top in imports_of(path):
            if (top in OURS and top != package and top not in allowed) or top in banned:
                bad.append(f"{path.relative_to(REPO)}:{line} imports {top}")
    return bad


def test_every_package_has_a_rule():
    packages = {p.name for p in REPO.iterdir() if (p / "__init__.py").exists()}
    assert packages == OURS, f"packages without a layering rule: {sorted(packages - OURS)}"


@pytest.mark.parametrize("package", sorted(RULES))
def test_imports_point_one_way(package):
    assert violations(package) == []


@pytest.mark.parametrize("folder", ["bench", "tests"])
def test_nothing_outside_apps_imports_apps(folder):
    bad = [f"{path.relative_to(REPO)}:{line}" for path in sorted((REPO / folder).rglob("*.py"))
           for line, top in imports_of(path) if top == "apps"]
    assert bad == [], "apps is run, not imported (a subprocess in tests): " + ", ".join(bad)


def test_the_checker_names_a_violation(tmp_path, monkeypatch):
    """The rule above can fail: a clients module importing torch is reported with its line."""
    (tmp_path / "clients").mkdir()
    source = "import numpy\n\ndef f():\n    from torch import nn\n"
    (tmp_path / "clients" / "bad.py").write_text(source)
    monkeypatch.setattr(sys.modules[__name__], "REPO", tmp_path)
    assert violations("clients") == ["clients/bad.py:4 imports torch"]


# The heavy third-party libraries once more, on what an import really pulls in.
RUNTIME = {
    "clients": ["torch", "pybullet", "numba", "models", "sim", "services"],
    "protocol": ["torch", "pybullet", "numba", "models", "sim", "services"],
    "models": ["zenoh", "pybullet", "services", "clients", "sim"],
    "sim": ["services", "models", "torch", "zenoh", "clients"],
}


@pytest.mark.parametrize("module", sorted(RUNTIME))
def test_real_imports_point_one_way(module):
    code = (
        f"import sys, {module}\n"
        f"bad = [m for m in {RUNTIME[module]!r} if m in sys.modules]\n"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"{module} imports {out.stdout.strip()}"
