"""nn_init.cache: a shipped or cached model for a geometry, trained when missing."""

from __future__ import annotations

import numpy as np
import pytest

from fg_rfid.geometry import Geometry, arrangement, load_geometry
from nn_init import cache
from nn_init.model import HyperbolaModel
from tests.geometries import REPO, WIDE_3D


def test_model_for_uses_the_cache_and_trains_when_missing(trained, tmp_path, monkeypatch, capsys):
    import nn_init.train

    monkeypatch.setenv("FG_RFID_CACHE", str(tmp_path))
    trained.save(tmp_path / f"{trained.fingerprint}.npz")
    calls = []
    real_train_model = nn_init.train.train_model

    def short_training(geometry, out_path, progress=True, warm_start=None):
        calls.append(geometry.name)
        return real_train_model(geometry, out_path, max_epochs=2, grid_step_m=0.05, progress=progress,
                                warm_start=warm_start)

    monkeypatch.setattr(nn_init.train, "train_model", short_training)
    found = cache.model_for(WIDE_3D, progress=False)
    assert calls == [] and np.array_equal(found.weights[0], trained.weights[0])

    other = Geometry({**WIDE_3D.antennas, 4: (1.3, 0.0, 1.5)}, WIDE_3D.pairs, WIDE_3D.area, 1.0, name="other")
    fresh = cache.model_for(other, progress=True)
    assert calls == ["other"]
    # started from the nearest known network, the cached one of WIDE_3D
    assert fresh.report.warm_start == trained.fingerprint
    assert (tmp_path / f"{fresh.fingerprint}.npz").is_file()
    assert "training" in capsys.readouterr().err
    cache.model_for(other, progress=False)
    assert calls == ["other"]

    (tmp_path / f"{fresh.fingerprint}.npz").write_bytes(b"not a model")
    cache.model_for(other, progress=False)
    assert calls == ["other", "other"]
    assert "ignoring the cached model" in capsys.readouterr().err


def test_shipped_model_and_example_geometry_match_arrangement_d():
    geometry = arrangement("D")
    assert load_geometry(REPO / "data" / "geometries" / "arrangement_D.toml").fingerprint() == geometry.fingerprint()
    path = cache.model_path(geometry)
    assert path is not None and path.parent == cache.SHIPPED_MODELS_DIR
    assert path.stat().st_size < 1_000_000
    model = HyperbolaModel.load(path)
    model.check_geometry(geometry)
    assert model.report is not None and model.report.eval_step_m <= 0.005


def test_an_interrupted_save_leaves_the_previous_file_whole(trained, tmp_path, monkeypatch):
    """Ctrl-C (or a crash) while a model is written: the cache keeps the old file, no leftovers."""
    import os

    path = trained.save(tmp_path / "model.npz")
    before = path.read_bytes()
    other = HyperbolaModel(trained.weights, [b + 1.0 for b in trained.biases], trained.input_offset,
                           trained.input_scale, trained.output_offset, trained.output_scale, WIDE_3D)
    for step in ("fsync", "replace"):
        def interrupt(*args, **kwargs):
            raise KeyboardInterrupt

        with monkeypatch.context() as patch:
            patch.setattr(os, step, interrupt)
            with pytest.raises(KeyboardInterrupt):
                other.save(path)
        assert path.read_bytes() == before
        assert sorted(p.name for p in tmp_path.iterdir()) == ["model.npz"]
        HyperbolaModel.load(path)
    other.save(path)
    assert not np.array_equal(HyperbolaModel.load(path).biases[0], trained.biases[0])


def test_cached_model_looks_without_training(tmp_path, monkeypatch):
    monkeypatch.setenv("FG_RFID_CACHE", str(tmp_path))
    assert cache.cached_model(WIDE_3D) is None
    assert cache.cached_model(arrangement("D")) is not None
    assert list(tmp_path.iterdir()) == []


def test_nearest_network_is_the_known_one_that_fits_best(trained, tmp_path, monkeypatch):
    monkeypatch.setenv("FG_RFID_CACHE", str(tmp_path))
    trained.save(cache.cache_path(WIDE_3D))
    moved = Geometry({**WIDE_3D.antennas, 4: (1.27, 0.0, 1.5)}, WIDE_3D.pairs, WIDE_3D.area, 1.0, name="moved")
    found, error = cache.nearest_network(moved)
    assert found.fingerprint == trained.fingerprint
    assert error < 0.1
    # the shipped arrangement-D network was scored too, and fits worse
    _, d_errors = HyperbolaModel.load(cache.model_path(arrangement("D"))).renormalised(moved, 0.1).grid_errors(0.1)
    assert d_errors.mean() > error
    # a geometry's own network is not a warm start for it
    found, _ = cache.nearest_network(WIDE_3D)
    assert found.fingerprint != trained.fingerprint


def test_background_training_writes_the_cache_once(tmp_path, monkeypatch):
    import time

    from nn_init import background

    monkeypatch.setenv("FG_RFID_CACHE", str(tmp_path))
    options = {"max_epochs": 2, "grid_step_m": 0.1, "target_mean_error_m": 0.5}
    job = background.start_training(WIDE_3D, options=options)
    assert job.out == cache.cache_path(WIDE_3D) and not job.already_running
    again = background.start_training(WIDE_3D, options=options)
    assert again.already_running and again.pid == job.pid
    deadline = time.monotonic() + 300
    while background.running_training(job.out) is not None and time.monotonic() < deadline:
        time.sleep(0.5)
    model = cache.cached_model(WIDE_3D)
    assert model is not None and model.report.epochs == 2, job.log.read_text()
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".log", ".npz"]
    assert "wrote" in job.log.read_text()


def test_a_lock_of_a_dead_process_is_taken_over(tmp_path, monkeypatch):
    import subprocess
    import sys

    from nn_init import background

    monkeypatch.setenv("FG_RFID_CACHE", str(tmp_path))
    finished = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    lock = cache.cache_path(WIDE_3D).with_suffix(".training")
    lock.write_text(finished.stdout.strip())
    assert background.running_training(cache.cache_path(WIDE_3D)) is None
