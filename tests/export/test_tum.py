"""``track --tum`` and ``export --tum``: trajectories that evo scores (``evo_ape tum truth.tum est.tum``)."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fg_rfid.errors import ExportError
from fg_rfid.export.tum import export_truth_tum, resample, write_tum
from fg_rfid.recording import open_recording
from fg_rfid.sim.fixed import simulate_fixed
from tests.cli_helpers import assert_clean_error, run_cli


def _evo_ape() -> str | None:
    here = Path(sys.executable).parent / "evo_ape"
    return str(here) if here.exists() else shutil.which("evo_ape")


def _rows(path):
    return [line.split() for line in Path(path).read_text().splitlines()]


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    """A simulated walk, its track as TUM and its truth as TUM."""
    d = tmp_path_factory.mktemp("tum")
    rec = d / "straight.mcap"
    simulate_fixed("straight", 5, out=rec, duration_s=6.0)
    proc = run_cli("track", rec, "--tum", d / "est.tum", "--json")
    assert proc.returncode == 0, proc.stderr
    exported = run_cli("export", rec, "--tum", d / "truth", "--json")
    assert exported.returncode == 0, exported.stderr
    (epc, truth), = json.loads(exported.stdout)["tum"].items()
    return rec, d / "est.tum", Path(truth), json.loads(proc.stdout)


def test_tum_format_is_seconds_position_and_unit_quaternion(scored):
    rec, est, truth, doc = scored
    rows = _rows(est)
    assert len(rows) == len(doc["positions"]) and all(len(r) == 8 for r in rows)
    values = np.array(rows, dtype=float)
    t_ns = [int(r[0].replace(".", "")) for r in rows]  # nine decimals: the exact nanoseconds
    assert t_ns == [p["t_ns"] for p in doc["positions"]]
    assert np.allclose(values[:, 1:3], [[p["x"], p["y"]] for p in doc["positions"]], atol=1e-6)
    assert np.allclose(values[:, 3], open_recording(rec).setup.tag_height_m)
    assert np.allclose(values[:, 4:], [0, 0, 0, 1])
    truth_rows = np.array(_rows(truth), dtype=float)
    assert np.all(np.diff(truth_rows[:, 0]) == pytest.approx(0.01, abs=1e-6))  # resampled at 100 Hz


def test_truth_resampling_keeps_the_recorded_samples():
    t = np.array([0, 50_000_000, 100_000_000], dtype=np.int64)
    xyz = np.array([[0.0, 0.0, 1.0], [0.5, 0.1, 1.0], [1.0, 0.0, 1.0]])
    grid, at = resample(t, xyz, 100.0)
    assert grid.tolist() == list(range(0, 100_000_001, 10_000_000))
    assert at[5] == pytest.approx(xyz[1]) and at[-1] == pytest.approx(xyz[2]) and at[1] == pytest.approx([0.1, 0.02, 1.0])
    one, same = resample(t[:1], xyz[:1], 100.0)
    assert one.tolist() == [0] and same.tolist() == xyz[:1].tolist()


def test_write_tum_keeps_nanoseconds(tmp_path):
    path = tmp_path / "a" / "b.tum"
    assert write_tum(path, [1_700_000_000_123_456_789], [[1.0, 2.0, 3.0]]) == 1
    assert path.read_text() == "1700000000.123456789 1.000000 2.000000 3.000000 0 0 0 1\n"


@pytest.mark.skipif(_evo_ape() is None, reason="evo is not installed (pip install evo, part of the test extra)")
def test_evo_ape_scores_the_track_against_the_truth(scored):
    _, est, truth, _ = scored
    proc = subprocess.run([_evo_ape(), "tum", str(truth), str(est)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rmse = float(next(line.split()[1] for line in proc.stdout.splitlines() if line.strip().startswith("rmse")))
    assert 0.0 < rmse < 0.2


def test_export_without_truth_is_a_clean_error(tmp_path):
    from fg_rfid.recording import Setup, write_recording

    rec = tmp_path / "no-truth.mcap"
    read = {"t_ns": 0, "epc": "AB", "antenna": 1, "phase_rad": 1.0, "frequency_hz": 866.9e6}
    write_recording(rec, Setup(mode="fixed"), {"/rfid/reads": [read]})
    line = assert_clean_error(run_cli("export", rec, "--tum", tmp_path / "out"))
    assert "no /truth/tag_position" in line
    with pytest.raises(ExportError, match="positive"):
        export_truth_tum(rec, tmp_path / "out", rate_hz=0.0)
