"""The wheel is the product: built, installed into a fresh virtual environment without the
``train`` extra (so without torch), it tracks the bundled visitor with the shipped network.

Slow (minutes: the dependencies are installed from the registry or pip's cache), and part of
``make test``.
"""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import fg_rfid

REPO = Path(__file__).resolve().parents[1]
VISITOR = REPO / "data" / "fixed-human-seed1.mcap"
INSTALL_TIMEOUT_S = 1800
TRACK_TIMEOUT_S = 900

pytestmark = pytest.mark.slow


def _run(args, timeout, **kwargs):
    return subprocess.run([str(a) for a in args], capture_output=True, text=True, timeout=timeout, **kwargs)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    proc = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--disable-pip-version-check",
                 "--quiet", "-w", out, REPO], timeout=INSTALL_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    (built,) = out.glob("fg_rfid-*.whl")
    return built


def _env(tmp_path):
    """No path into the repository (where a source checkout would pass for an installed
    fg_rfid), and an empty model cache: only the wheel's own network counts."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "FG_RFID_CACHE", "VIRTUAL_ENV")}
    env["FG_RFID_CACHE"] = str(tmp_path / "model-cache")
    env["MPLBACKEND"] = "Agg"
    return env


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory):
    """A fresh environment with the wheel and its dependencies, not the extras."""
    base = tmp_path_factory.mktemp("venv")
    root, env = base / "env", _env(base)
    made = _run([sys.executable, "-m", "venv", root], timeout=300, cwd=base, env=env)
    if made.returncode != 0:
        pytest.skip(f"cannot create a virtual environment here: {made.stderr.strip().splitlines()[-1:]}")
    python = root / "bin" / "python"
    proc = _run([python, "-m", "pip", "install", "--disable-pip-version-check", "--quiet", wheel],
                timeout=INSTALL_TIMEOUT_S, cwd=base, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (root / "bin" / "fg-rfid").exists(), proc.stdout[-3000:]
    return root


def test_the_wheel_carries_the_network_and_not_the_comparisons(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    shipped = sorted(p.name for p in (Path(fg_rfid.__file__).parent / "data" / "models").glob("*.npz"))
    assert shipped and all(f"fg_rfid/data/models/{name}" in names for name in shipped)
    assert not [n for n in names if n.startswith("comparisons/")]
    assert not [n for n in names if n.startswith("tests/")]
    metadata = next(n for n in names if n.endswith(".dist-info/METADATA"))
    requires = [line for line in zipfile.ZipFile(wheel).read(metadata).decode().splitlines() if line.startswith("Requires-Dist:")]
    torch = [line for line in requires if "torch" in line]
    assert torch and all('extra == "train"' in line for line in torch)


def test_the_installed_wheel_tracks_the_visitor_without_torch_or_training(venv, tmp_path):
    env = _env(tmp_path)
    python, cli = venv / "bin" / "python", venv / "bin" / "fg-rfid"
    no_torch = _run([python, "-c", "import torch"], timeout=120, cwd=tmp_path, env=env)
    assert no_torch.returncode != 0 and "No module named 'torch'" in no_torch.stderr
    version = _run([cli, "--version"], timeout=120, cwd=tmp_path, env=env)
    assert version.stdout.strip() == f"fg-rfid {fg_rfid.__version__}"
    proc = _run([cli, "track", VISITOR, "--json"], timeout=TRACK_TIMEOUT_S, cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""  # no training notice, no progress noise
    doc = json.loads(proc.stdout)
    t = [p["t_ns"] for p in doc["positions"]]
    assert len(t) > 100 and t == sorted(t)
    assert not (tmp_path / "model-cache").exists()  # the shipped network, nothing trained
    train = _run([cli, "train-nn", "D", "--out", tmp_path / "m.npz"], timeout=300, cwd=tmp_path, env=env)
    assert train.returncode != 0 and train.stderr.count("\n") == 1
    assert "pip install 'fg-rfid[train]'" in train.stderr and "Traceback" not in train.stderr
