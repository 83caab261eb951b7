"""What a command loads (issue 14, start-up): ``info`` none of the estimators' libraries, each
``track`` method only its own; and where the compiled kernels are cached."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.recording.recordings import handheld

REPO = Path(__file__).resolve().parents[2]
#: The libraries of the estimators, the plots and the training: seconds of start-up together.
HEAVY = ("gtsam", "casadi", "torch", "numba", "llvmlite", "scipy", "matplotlib")


def _loaded_after(code: str, env: dict[str, str] | None = None) -> set[str]:
    """The top-level packages a fresh interpreter has loaded after ``code``."""
    probe = f"{code}\nimport sys, json\nprint(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}})), file=sys.stderr)"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=REPO, timeout=300,
                          env=env)
    assert proc.returncode == 0, proc.stderr
    return set(json.loads(proc.stderr.strip().splitlines()[-1]))


@pytest.mark.parametrize("recording", ["handheld", "fixed"])
def test_info_loads_no_estimator_library(tmp_path, recording):
    path = handheld(tmp_path) if recording == "handheld" else REPO / "data" / "fixed-human-seed1.mcap"
    loaded = _loaded_after(f"from fg_rfid.cli import main\nassert main(['info', {str(path)!r}, '--json']) == 0")
    assert "fg_rfid" in loaded and "numpy" in loaded
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))


def test_each_track_method_loads_its_own_modules():
    nn_kf = _loaded_after("import fg_rfid.fixed.track, fg_rfid.fixed.nn_kf")
    assert not nn_kf & {"gtsam", "numba", "llvmlite"}, sorted(nn_kf & set(HEAVY))
    fg = _loaded_after("import fg_rfid.fixed.track, fg_rfid.fixed.factor_graph, sys\n"
                       "assert 'scipy.linalg' not in sys.modules and 'scipy.signal' not in sys.modules")
    assert {"gtsam", "numba"} <= fg


def test_the_particle_filter_starts_without_casadi():
    """casadi (ipopt) is the single-SCAN least squares' alone: ``locate --method pf`` skips it."""
    pf = _loaded_after("import fg_rfid.handheld.particle_filter")
    assert "casadi" not in pf
    scan = _loaded_after("from fg_rfid.handheld.scan_ls import _ipopt_solver\n_ipopt_solver(12, 1)")
    assert "casadi" in scan


def test_the_kernel_cache_is_numba_cache_dir(tmp_path):
    """NUMBA_CACHE_DIR is respected; without it, a writable folder is chosen before the kernels
    are decorated, also when the home folder cannot be written."""
    given = tmp_path / "given"
    probe = "import fg_rfid._kernels, numba.core.config as c, os\nassert c.CACHE_DIR == os.environ['NUMBA_CACHE_DIR'], c.CACHE_DIR\nprint(c.CACHE_DIR)"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(given)}
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=REPO, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(given) and given.is_dir()
    home = tmp_path / "home"
    home.mkdir()
    home.chmod(0o500)
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"} | {"HOME": str(home), "TMPDIR": str(tmp_path)}
    try:
        out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=REPO, env=env, timeout=300)
    finally:
        home.chmod(0o700)
    assert out.returncode == 0, out.stderr
    chosen = Path(out.stdout.strip())
    assert chosen.is_dir() and os.access(chosen, os.W_OK)
    if os.geteuid() != 0:  # root writes to a read-only folder anyway
        assert chosen.parent == tmp_path
