"""Broken model and demonstration files are refused with the loader's own error: two cases
found by bench/bench_fuzz_files.py, and a short run of that benchmark (docs/reliability.md
"Bad input at scale" has the 10,000-case figures)."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from services.trainer.demofile import DemoFileError, load_demos, save_demos
from tests.conftest import REPO

DEMOS = [(np.tile([0.0, 0.0, 1.0], (4, 1)), np.zeros((4, 3)))]
SPHERE = {"type": "sphere", "dim": 2}


def test_a_demonstration_file_with_a_bad_crc_is_refused(tmp_path):
    path = save_demos(tmp_path / "d.npz", SPHERE, DEMOS)
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("positions_0.npy")
    data[info.header_offset + 30 + len(info.filename) + 130] ^= 0xFF  # inside the array data
    path.write_bytes(bytes(data))
    with pytest.raises(DemoFileError, match="CRC"):  # zipfile's BadZipFile, read lazily
        load_demos(path)


def test_a_demonstration_file_of_an_unknown_zip_version_is_refused(tmp_path):
    path = save_demos(tmp_path / "d.npz", SPHERE, DEMOS)
    data = bytearray(path.read_bytes())
    central = data.rfind(b"PK\x01\x02")
    data[central + 6] = 112  # "version needed to extract" 11.2: zipfile raises NotImplementedError
    path.write_bytes(bytes(data))
    with pytest.raises(DemoFileError, match="zip file version"):
        load_demos(path)


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_generated_bad_files_are_all_refused_or_sound():
    done = subprocess.run([sys.executable, "bench/bench_fuzz_files.py", "--cases", "100",
                           "--seed", "7"], cwd=REPO, capture_output=True, text=True, timeout=170)
    out = json.loads(done.stdout)
    for loader in ("model_files", "demonstration_files"):
        result = out[loader]
        assert result["other_exceptions"] == 0 and result["accepted_unsound"] == 0, result
        assert result["refused"] > result["cases"] // 2, result
    assert done.returncode == 0, done.stderr[-2000:]


def test_a_model_file_whose_manifold_type_is_a_list_is_refused():
    import msgpack

    import models
    from models.modelfile import ModelFileError

    doc = msgpack.unpackb((REPO / "skills/shipped/grasp.rsds").read_bytes(), raw=False)
    doc["manifold"] = {"type": ["sphere"], "dim": 2}  # unhashable: was a TypeError
    with pytest.raises(ModelFileError, match="unknown manifold type"):
        models.model_from_bytes(msgpack.packb(doc, use_bin_type=True))
