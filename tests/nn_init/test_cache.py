"""nn_init.cache: a shipped or cached model for a geometry, trained when missing."""

from __future__ import annotations

import numpy as np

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


def test_shipped_model_and_example_geometry_match_arrangement_d():
    geometry = arrangement("D")
    assert load_geometry(REPO / "data" / "geometries" / "arrangement_D.toml").fingerprint() == geometry.fingerprint()
    path = cache.model_path(geometry)
    assert path is not None and path.parent == cache.SHIPPED_MODELS_DIR
    assert path.stat().st_size < 1_000_000
    model = HyperbolaModel.load(path)
    model.check_geometry(geometry)
    assert model.report is not None and model.report.eval_step_m <= 0.005
