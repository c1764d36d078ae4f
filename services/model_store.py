"""The model store: ``<root>/<skill>/<version>.rsds``, written atomically, versions 1, 2, ...

The trainer writes it; the skill server reads the same layout (``version_of``) from its model
directories.

A version is installed by writing a hidden temporary file in the skill's folder and hard-linking
it to its final name: ``os.link`` never replaces an existing file, so two trainers sharing one
store cannot both take a version, and a reader sees a whole file or none. (Where hard links are
not supported, ``os.replace`` after an existence check is the fallback.)
"""

from __future__ import annotations

import logging
import os
import re
import tempfile
from pathlib import Path
from typing import Callable

from protocol.keys import check_name

log = logging.getLogger("rsds.trainer")

_VERSION_FILE = re.compile(r"^(\d+)\.rsds$")
_TEMP_PREFIX = ".incoming-"


def version_of(file_name: str) -> int | None:
    """The version a store file's name gives (``<version>.rsds``), or None for another name."""
    match = _VERSION_FILE.match(file_name)
    return int(match.group(1)) if match else None


def version_file(version: int) -> str:
    """The file name of ``version`` in a skill's folder."""
    return f"{int(version)}.rsds"


class ModelStore:
    """Versioned model files under ``root``."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    def skills(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.is_dir() and self.versions(p.name))

    def versions(self, skill: str) -> list[int]:
        folder = self.root / check_name("skill", skill)
        if not folder.is_dir():
            return []
        found = (version_of(p.name) for p in folder.iterdir())
        return sorted(v for v in found if v is not None)

    def path(self, skill: str, version: int) -> Path:
        return self.root / check_name("skill", skill) / version_file(version)

    def newest(self, skill: str,
               valid: Callable[[bytes], bool] | None = None) -> tuple[int, bytes] | None:
        """(version, file bytes) of the newest version (that ``valid`` accepts), or None."""
        for version in reversed(self.versions(skill)):
            try:
                data = self.path(skill, version).read_bytes()
            except OSError as exc:
                log.warning("cannot read %s version %d: %s", skill, version, exc)
                continue
            if valid is None or valid(data):
                return version, data
        return None

    def install(self, skill: str, make_bytes: Callable[[int], bytes]) -> tuple[int, Path]:
        """Store a new version max+1 of ``skill``; ``make_bytes(version)`` gives the file's
        bytes (the version is written inside the file too). Returns (version, path)."""
        folder = self.root / check_name("skill", skill)
        folder.mkdir(parents=True, exist_ok=True)
        for _ in range(100):  # only a concurrent writer can make us go round again
            version = max(self.versions(skill), default=0) + 1
            fd, tmp = tempfile.mkstemp(prefix=_TEMP_PREFIX, suffix=".tmp", dir=folder)
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(make_bytes(version))
                    f.flush()
                    os.fsync(f.fileno())
                final = self.path(skill, version)
                if _link_new(tmp, final):
                    _fsync_dir(folder)
                    return version, final
            finally:
                if os.path.exists(tmp):
                    os.unlink(tmp)
        raise RuntimeError(f"could not take a new version of {skill} in {folder}")

    def clean_temporaries(self) -> int:
        """Remove temporary files a killed writer left behind; return how many."""
        removed = 0
        if self.root.is_dir():
            for tmp in self.root.glob(f"*/{_TEMP_PREFIX}*"):
                try:
                    tmp.unlink()
                    removed += 1
                except OSError:
                    pass
        return removed


def _link_new(src: str, dst: Path) -> bool:
    """Give ``src`` the name ``dst`` unless ``dst`` exists; True on success."""
    try:
        os.link(src, dst)
        return True
    except FileExistsError:
        return False
    except OSError:  # no hard links here (some network or FUSE filesystems)
        if dst.exists():
            return False
        os.replace(src, dst)
        return True


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
