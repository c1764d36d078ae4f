"""The fast inference path: a trained model's velocity field compiled with numba.

>>> from models.fast import compile_field
>>> field = compile_field(model)          # ValueError if the model is not supported
>>> v = field.velocity(x)                 # x: (N, n) float64 numpy -> (N, n)

Same maths as ``model.velocity`` (agrees to 1e-9 in float64), no torch at query time.

numba's disk cache checks a compiled function against its own source file only, while the
velocity kernel inlines functions of the other kernel modules and reads thresholds of
``models/manifolds``: an edit there alone (a ``git pull``) would leave the old kernel in the
cache, silently.  So the cache lives in a folder named by a digest of those sources
(``NUMBA_CACHE_DIR`` or this package's ``__pycache__``, then ``kernels-<digest>``), set before
the kernel modules are imported; a changed source compiles afresh.
"""

import hashlib
import os
from pathlib import Path

import numba

_HERE = Path(__file__).resolve().parent


def kernel_sources_digest(paths) -> str:
    """16 hex digits of SHA-256 over the files' folder, name and bytes, in sorted order."""
    digest = hashlib.sha256()
    for path in sorted(Path(p) for p in paths):
        digest.update(f"{path.parent.name}/{path.name}\0".encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def kernel_cache_dir() -> str:
    """The cache folder of this version of the kernels' sources."""
    sources = [*_HERE.glob("*.py"), *(_HERE.parent / "manifolds").glob("*.py")]
    base = os.environ.get("NUMBA_CACHE_DIR") or str(_HERE / "__pycache__")
    return os.path.join(base, f"kernels-{kernel_sources_digest(sources)}")


numba.config.CACHE_DIR = kernel_cache_dir()

from .field import FastField, compile_field  # noqa: E402 -- after the cache folder is set

__all__ = ["FastField", "compile_field", "kernel_cache_dir"]
