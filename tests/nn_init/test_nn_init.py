"""Tests of the hyperbola network (nn_init): accuracy, files, geometry checks, II-D candidates.

One network is trained once for the module on a small 3-D geometry with one pair wider than
lambda / 2 (``WIDE_3D``), and shared by the tests that need a trained model.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fg_rfid.errors import GeometryError
from fg_rfid.geometry import Area, Geometry, arrangement, load_geometry
from fg_rfid.signal import TWO_PI, wrap_to_pi
from nn_init import cache
from nn_init import model as model_module
from nn_init.ambiguity import find_twins
from nn_init.model import (
    HyperbolaModel,
    ModelFileError,
    max_phase_difference_rad,
    phase_difference_candidates,
)

REPO = Path(__file__).resolve().parents[2]

#: 1 x 1 m area; pair 1 is 0.5 m wide (> lambda / 2 = 0.173 m) and 0.5 m below the tag plane,
#: pair 2 is 0.15 m wide and 0.5 m above it. Both pair axes lie on y = 0, outside the area.
WIDE_3D = Geometry(
    antennas={1: (-0.5, 0.0, 0.5), 2: (0.0, 0.0, 0.5), 3: (1.1, 0.0, 1.5), 4: (1.25, 0.0, 1.5)},
    pairs=((1, 2), (3, 4)),
    area=Area(0.0, 1.0, 0.5, 1.5),
    tag_height_m=1.0,
    name="test-wide-3d",
)


@pytest.fixture(scope="module")
def trained() -> HyperbolaModel:
    from nn_init.train import fit

    return fit(WIDE_3D, seed=0, target_mean_error_m=0.02, grid_step_m=0.02, progress=False)


def _random_points(geometry: Geometry, n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    a = geometry.area
    return np.column_stack([rng.uniform(a.x_min, a.x_max, n), rng.uniform(a.y_min, a.y_max, n)])


def test_network_reaches_small_mean_error(trained):
    report = trained.report
    assert report.reached_target
    assert report.mean_error_m < 0.02
    assert report.eval_points == 201 * 201
    # Independently of the report: random points, none of them on the training grid.
    points = _random_points(WIDE_3D, 5000)
    errors = np.linalg.norm(trained.predict(WIDE_3D.phase_differences(points[:, 0], points[:, 1])) - points, axis=1)
    assert errors.mean() < 0.025
    assert np.percentile(errors, 95) < 0.06
    assert report.twin_fraction == 0.0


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


def test_numpy_inference_equals_torch_forward(trained):
    import torch

    from nn_init.train import torch_network

    dphi = np.random.default_rng(3).uniform(-18.0, 18.0, (2000, 2))
    with torch.no_grad():
        expected = torch_network(trained)(torch.as_tensor(dphi, dtype=torch.float32)).numpy()
    assert np.allclose(trained.predict(dphi), expected, atol=1e-5, rtol=0)


def test_inference_modules_do_not_import_torch():
    code = "import sys, nn_init, nn_init.model, nn_init.cache, nn_init.ambiguity; print('torch' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert result.stdout.strip() == "False"


def test_predict_distance_differences_scales_by_wavelength(trained):
    points = _random_points(WIDE_3D, 200, seed=4)
    dd = WIDE_3D.distance_differences(points[:, 0], points[:, 1])
    dphi = WIDE_3D.phase_differences(points[:, 0], points[:, 1])
    assert np.allclose(trained.predict_distance_differences(dd), trained.predict(dphi), atol=1e-9)


def test_distance_differences_use_3d_distances():
    points = _random_points(WIDE_3D, 50, seed=5)
    tag = np.column_stack([points, np.full(len(points), WIDE_3D.tag_height_m)])
    expected = np.stack(
        [
            np.linalg.norm(tag - WIDE_3D.antennas[a], axis=1) - np.linalg.norm(tag - WIDE_3D.antennas[b], axis=1)
            for a, b in WIDE_3D.pairs
        ],
        axis=1,
    )
    assert np.allclose(WIDE_3D.distance_differences(points[:, 0], points[:, 1]), expected, atol=1e-12)
    flat = Geometry({p: (x, y, 1.0) for p, (x, y, _) in WIDE_3D.antennas.items()}, WIDE_3D.pairs, WIDE_3D.area, 1.0)
    # The heights matter: projecting the antennas onto the tag plane changes the inputs a lot.
    assert np.abs(flat.phase_differences(points[:, 0], points[:, 1]) - WIDE_3D.phase_differences(points[:, 0], points[:, 1])).max() > 0.5


def test_candidate_shifts_cover_the_range_the_spacing_permits():
    k, shifted = phase_difference_candidates(np.array([[0.5, -3.0]]), np.array([7.0, 3.5]))
    assert k.tolist() == [[-1, 0], [-1, 1], [0, 0], [0, 1], [1, 0], [1, 1]]
    assert np.allclose(shifted[:, 0, :], np.array([[0.5, -3.0]]) + TWO_PI * k)
    limit = max_phase_difference_rad(WIDE_3D)
    lam = WIDE_3D.wavelength_m
    assert np.allclose(limit, [4 * np.pi * 0.5 / lam, 4 * np.pi * 0.15 / lam])


def test_wide_pair_candidates_contain_the_truth_and_flag_impossible_ones(trained):
    points = _random_points(WIDE_3D, 20, seed=6)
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
    inside = _random_points(WIDE_3D, 3, seed=7)
    ok = trained.candidates(WIDE_3D.phase_differences(inside[:, 0], inside[:, 1]))
    assert ok.possible[int(np.flatnonzero((ok.k == 0).all(axis=1))[0])].all()


def test_training_is_deterministic_for_a_seed(tmp_path):
    from nn_init.train import train_model

    a = train_model(WIDE_3D, tmp_path / "a.npz", seed=3, max_epochs=3, grid_step_m=0.05, progress=False)
    train_model(WIDE_3D, tmp_path / "b.npz", seed=3, max_epochs=3, grid_step_m=0.05, progress=False)
    train_model(WIDE_3D, tmp_path / "c.npz", seed=4, max_epochs=3, grid_step_m=0.05, progress=False)
    ma, mb, mc = (HyperbolaModel.load(tmp_path / f"{n}.npz") for n in "abc")
    assert all(np.array_equal(wa, wb) for wa, wb in zip(ma.weights, mb.weights))
    assert not np.array_equal(ma.weights[2], mc.weights[2])
    assert a.epochs == 3 and a.training_points == 21 * 21 and not a.reached_target


def test_model_for_uses_the_cache_and_trains_when_missing(trained, tmp_path, monkeypatch, capsys):
    import nn_init.train

    monkeypatch.setenv("FG_RFID_CACHE", str(tmp_path))
    trained.save(tmp_path / f"{trained.fingerprint}.npz")
    calls = []
    real_train_model = nn_init.train.train_model

    def short_training(geometry, out_path, progress=True):
        calls.append(geometry.name)
        return real_train_model(geometry, out_path, max_epochs=2, grid_step_m=0.05, progress=progress)

    monkeypatch.setattr(nn_init.train, "train_model", short_training)
    found = cache.model_for(WIDE_3D, progress=False)
    assert calls == [] and np.array_equal(found.weights[0], trained.weights[0])

    other = Geometry({**WIDE_3D.antennas, 4: (1.3, 0.0, 1.5)}, WIDE_3D.pairs, WIDE_3D.area, 1.0, name="other")
    fresh = cache.model_for(other, progress=True)
    assert calls == ["other"]
    assert (tmp_path / f"{fresh.fingerprint}.npz").is_file()
    assert "training" in capsys.readouterr().err
    cache.model_for(other, progress=False)
    assert calls == ["other"]

    (tmp_path / f"{fresh.fingerprint}.npz").write_bytes(b"not a model")
    cache.model_for(other, progress=False)
    assert calls == ["other", "other"]
    assert "ignoring the cached model" in capsys.readouterr().err


def test_twins_are_found_where_both_pairs_are_mirror_symmetric():
    # Both pair axes are the line x = 0.5, so (x, y) and (1 - x, y) always share both inputs.
    mirrored = Geometry(
        {1: (0.5, -0.3, 1.0), 2: (0.5, -0.15, 1.0), 3: (0.5, 1.15, 1.0), 4: (0.5, 1.3, 1.0)},
        ((1, 2), (3, 4)),
        Area(0.0, 1.0, 0.0, 1.0),
        tag_height_m=1.0,
    )
    report = find_twins(mirrored, step_m=0.1)
    assert report.fraction > 0.7
    assert np.allclose(report.twins_m[:, 0], 1.0 - report.points_m[:, 0], atol=1e-4)
    back = mirrored.phase_differences(report.twins_m[:, 0], report.twins_m[:, 1])
    assert np.allclose(back, mirrored.phase_differences(report.points_m[:, 0], report.points_m[:, 1]), atol=1e-5)
    assert find_twins(WIDE_3D, step_m=0.1).fraction == 0.0


def test_twin_search_jacobian_matches_numerical_derivatives():
    from nn_init.ambiguity import _residual_and_jacobian

    q = _random_points(WIDE_3D, 30, seed=9)
    residual, jacobian = _residual_and_jacobian(WIDE_3D, q, np.zeros((30, 2)))
    assert np.allclose(residual, WIDE_3D.phase_differences(q[:, 0], q[:, 1]), atol=1e-12)
    h = 1e-6
    for axis in range(2):
        step = np.zeros(2)
        step[axis] = h
        plus, minus = q + step, q - step
        numerical = (WIDE_3D.phase_differences(plus[:, 0], plus[:, 1]) - WIDE_3D.phase_differences(minus[:, 0], minus[:, 1])) / (2 * h)
        assert np.allclose(jacobian[:, :, axis], numerical, atol=1e-5)


def test_shipped_model_and_example_geometry_match_arrangement_d():
    geometry = arrangement("D")
    assert load_geometry(REPO / "data" / "geometries" / "arrangement_D.toml").fingerprint() == geometry.fingerprint()
    path = cache.model_path(geometry)
    assert path is not None and path.parent == cache.SHIPPED_MODELS_DIR
    assert path.stat().st_size < 1_000_000
    model = HyperbolaModel.load(path)
    model.check_geometry(geometry)
    assert model.report is not None and model.report.eval_step_m <= 0.005
