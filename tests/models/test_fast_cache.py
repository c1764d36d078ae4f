"""numba's disk cache of the fast path is keyed by the kernels' sources (models/fast/__init__.py):
an edit of any kernel module or of models/manifolds, not only of the module that defines the
compiled function, gives another cache folder, so no stale kernel is loaded."""

import shutil
from pathlib import Path

import numba

import models.fast
from models.fast import kernel_cache_dir, kernel_sources_digest

FAST = Path(models.fast.__file__).resolve().parent


def test_the_digest_follows_every_source(tmp_path):
    sources = [*FAST.glob("*.py"), *(FAST.parent / "manifolds").glob("*.py")]
    copies = []
    for p in sources:
        folder = tmp_path / p.parent.name
        folder.mkdir(exist_ok=True)
        copies.append(Path(shutil.copy(p, folder / p.name)))
    base = kernel_sources_digest(copies)
    assert base == kernel_sources_digest(sources) == kernel_sources_digest(reversed(copies))
    for name in ("_spdn_kernels.py", "_series.py"):  # a callee module, a manifold threshold
        edited = next(c for c in copies if c.name == name)
        text = edited.read_text()
        edited.write_text(text + "\n# edited\n")
        assert kernel_sources_digest(copies) != base, name
        edited.write_text(text)
    assert kernel_sources_digest(copies) == base


def test_the_cache_folder_is_set_before_the_kernels_compile(monkeypatch, tmp_path):
    assert numba.config.CACHE_DIR == kernel_cache_dir()
    assert Path(kernel_cache_dir()).name.startswith("kernels-")
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert Path(kernel_cache_dir()).parent == FAST / "__pycache__"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert Path(kernel_cache_dir()).parent == tmp_path  # the user's cache root is kept
