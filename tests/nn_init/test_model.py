"""nn_init.model: saving, loading and checking a model, numpy inference, [P2] section II-D candidates."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fg_rfid.errors import GeometryError, ModelFileError
from fg_rfid.geometry import Area, Geometry
from fg_rfid.signal import TWO_PI, wrap_to_pi
from nn_init import model as model_module
from nn_init.model import HyperbolaModel, max_phase_difference_rad, phase_difference_candidates
from tests.geometries import REPO, WIDE_3D, random_points


def test_save_load_round_trip_gives_identical_predictions(trained, tmp_path):
    path = trained.save(tmp_path / "model.npz")
    loaded = HyperbolaModel.load(path)
    dphi = np.random.default_rng(2).uniform(-5.0, 5.0, (1000, 2))
    assert np.array_equal(loaded.predict(dphi), trained.predict(dphi))
    assert loaded.geometry == WIDE_3D
    assert loaded.fingerprint == trained.fingerprint
    assert loaded.report == trained.report
    assert path.stat().st_size < 1_000_000


def _rewrite(source: Path, target: Path, change) -> Path:
    with np.load(source) as npz:
        arrays = {name: npz[name].copy() for name in npz.files}
    change(arrays)
    np.savez(target, **arrays)
    return target


def _edit_meta(arrays: dict, edit, sign: bool = False) -> None:
    meta = json.loads(str(arrays["meta"]))
    edit(meta)
    if sign:
        files = {name: value for name, value in arrays.items() if name != "meta"}
        meta["sha256"] = model_module._digest(files, meta)
    arrays["meta"] = np.array(json.dumps(meta))


def test_load_rejects_damaged_files(trained, tmp_path):
    path = trained.save(tmp_path / "model.npz")

    def nudge_weight(arrays):
        arrays["weight_3"][0, 0] += 1e-3

    def move_antenna(meta):
        meta["geometry"]["antennas"][0]["x"] += 0.01

    def change_fingerprint(meta):
        meta["fingerprint"] = "0123456789abcdef"

    with pytest.raises(ModelFileError, match="checksum"):
        HyperbolaModel.load(_rewrite(path, tmp_path / "weight.npz", nudge_weight))
    with pytest.raises(ModelFileError, match="checksum"):
        HyperbolaModel.load(_rewrite(path, tmp_path / "moved.npz", lambda a: _edit_meta(a, move_antenna)))
    resigned = _rewrite(path, tmp_path / "resigned.npz", lambda a: _edit_meta(a, change_fingerprint, sign=True))
    with pytest.raises(ModelFileError, match="fingerprint"):
        HyperbolaModel.load(resigned)
    (tmp_path / "truncated.npz").write_bytes(path.read_bytes()[:2000])
    with pytest.raises(ModelFileError):
        HyperbolaModel.load(tmp_path / "truncated.npz")
    with pytest.raises(ModelFileError, match="no model file"):
        HyperbolaModel.load(tmp_path / "missing.npz")


def test_geometry_mismatch_raises(trained):
    trained.check_geometry(WIDE_3D)
    same_with_ints = Geometry(
        antennas={1: (-0.5, 0, 0.5), 2: (0, 0, 0.5), 3: (1.1, 0, 1.5), 4: (1.25, 0, 1.5)},
        pairs=((1, 2), (3, 4)),
        area=Area(0, 1, 0.5, 1.5),
        tag_height_m=1,
        name="renamed",
    )
    trained.check_geometry(same_with_ints)

    moved = Geometry({**WIDE_3D.antennas, 4: (1.26, 0.0, 1.5)}, WIDE_3D.pairs, WIDE_3D.area, 1.0, name="moved")
    with pytest.raises(GeometryError, match="differ in antennas"):
        trained.check_geometry(moved)
    other_frequency = Geometry(WIDE_3D.antennas, WIDE_3D.pairs, WIDE_3D.area, 1.0, frequency_hz=915e6)
    with pytest.raises(GeometryError, match="frequency_hz"):
        trained.check_geometry(other_frequency)
    with pytest.raises(GeometryError, match=r"shape \(n, 2\)"):
        trained.predict(np.zeros((4, 3)))


def test_inference_modules_do_not_import_torch():
    code = "import sys, nn_init, nn_init.model, nn_init.cache, nn_init.ambiguity; print('torch' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert result.stdout.strip() == "False"


def test_predict_distance_differences_scales_by_wavelength(trained):
    points = random_points(WIDE_3D, 200, seed=4)
    dd = WIDE_3D.distance_differences(points[:, 0], points[:, 1])
    dphi = WIDE_3D.phase_differences(points[:, 0], points[:, 1])
    assert np.allclose(trained.predict_distance_differences(dd), trained.predict(dphi), atol=1e-9)


def test_candidate_shifts_cover_the_range_the_spacing_permits():
    k, shifted = phase_difference_candidates(np.array([[0.5, -3.0]]), np.array([7.0, 3.5]))
    assert k.tolist() == [[-1, 0], [-1, 1], [0, 0], [0, 1], [1, 0], [1, 1]]
    assert np.allclose(shifted[:, 0, :], np.array([[0.5, -3.0]]) + TWO_PI * k)
    limit = max_phase_difference_rad(WIDE_3D)
    lam = WIDE_3D.wavelength_m
    assert np.allclose(limit, [4 * np.pi * 0.5 / lam, 4 * np.pi * 0.15 / lam])


def test_wide_pair_candidates_contain_the_truth_and_flag_impossible_ones(trained):
    points = random_points(WIDE_3D, 20, seed=6)
    true_dphi = WIDE_3D.phase_differences(points[:, 0], points[:, 1])
    assert np.abs(true_dphi[:, 0]).max() > TWO_PI  # the wide pair really is ambiguous
    for point, dphi in zip(points, true_dphi):
        measured = wrap_to_pi(dphi)[None, :]
        result = trained.candidates(measured)
        true_k = np.round((dphi - measured[0]) / TWO_PI).astype(int)
        index = int(np.flatnonzero((result.k == true_k).all(axis=1))[0])
        assert np.linalg.norm(result.positions_m[index, 0] - point) < 0.08
        assert result.possible[index, 0]
        assert len(result.k) >= 5
        assert (~result.possible[:, 0]).sum() >= len(result.k) // 2


def test_phase_differences_of_points_outside_the_area_are_flagged(trained):
    outside = np.array([[3.0, 1.0], [0.5, 4.0], [-1.5, 1.0], [0.5, 0.2], [1.2, 1.0]])
    dphi = WIDE_3D.phase_differences(outside[:, 0], outside[:, 1])
    result = trained.candidates(dphi)
    zero = int(np.flatnonzero((result.k == 0).all(axis=1))[0])
    assert not result.possible[zero].any()
    inside = random_points(WIDE_3D, 3, seed=7)
    ok = trained.candidates(WIDE_3D.phase_differences(inside[:, 0], inside[:, 1]))
    assert ok.possible[int(np.flatnonzero((ok.k == 0).all(axis=1))[0])].all()
