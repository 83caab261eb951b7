"""A geometry without a hyperbola network: ``fg`` tracks at once, ``nn-kf`` trains first."""

import numpy as np
import pytest

from fg_rfid import progress
from fg_rfid.errors import TrainingUnavailableError
from fg_rfid.fixed import inputs
from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver
from fg_rfid.fixed.inputs import open_fixed
from fg_rfid.fixed.track import track
from fg_rfid.sim.fixed import simulate_fixed
from fg_rfid.geometry import arrangement
from nn_init import cache
from nn_init.model import HyperbolaModel


@pytest.fixture()
def unseen(tmp_path, monkeypatch):
    """A recording of arrangement C, for which no network ships, and an empty model cache in
    which any training is refused: ``(path, simulation)``."""
    import nn_init.train

    monkeypatch.setenv("FG_RFID_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(inputs, "_ANNOUNCED", set())

    def refuse(*args, **kwargs):
        raise TrainingUnavailableError("training was asked for")

    monkeypatch.setattr(nn_init.train, "train_model", refuse)
    path = tmp_path / "c.mcap"
    sim = simulate_fixed("straight", 3, path, arrangement="C", duration_s=8.0)
    assert cache.model_path(sim.truth.geometry) is None
    return path, sim


def test_fg_tracks_an_unseen_geometry_without_a_network(unseen, capsys):
    path, sim = unseen
    progress.set_verbosity(progress.NORMAL)
    try:
        fixed = open_fixed(path, train_missing=False)
        open_fixed(path, train_missing=False)
        result = track(path)
    finally:
        progress.set_verbosity(progress.QUIET)
    assert isinstance(fixed.model, ExactHyperbolaSolver)
    t, xy = result.as_arrays()
    assert len(t) > 40
    error = np.linalg.norm(xy - sim.truth.position_at(t)[:, :2], axis=1)
    assert np.median(error) < 0.1
    notes = [line for line in capsys.readouterr().err.splitlines() if "no hyperbola network" in line]
    assert len(notes) == 1 and "train-nn" in notes[0]
    assert not (path.parent / "cache").exists()


def test_nn_kf_trains_the_network_first(unseen):
    path, _ = unseen
    with pytest.raises(TrainingUnavailableError, match="training was asked for"):
        track(path, method="nn-kf")


def test_fg_takes_the_network_once_it_is_cached(unseen):
    path, sim = unseen
    geometry = sim.truth.geometry
    # any network of the geometry will do: which map is taken is the point, not its accuracy
    shipped = HyperbolaModel.load(cache.model_path(arrangement("D")))
    network = shipped.renormalised(geometry, 0.1)
    network.save(cache.cache_path(geometry))
    fixed = open_fixed(path, train_missing=False)
    assert isinstance(fixed.model, HyperbolaModel) and fixed.model.fingerprint == geometry.fingerprint()


def test_the_exact_solver_is_exact_near_the_antennas():
    """Near the wall's corners, where the hyperbolas bend sharply, a start far away diverged."""
    geometry = arrangement("D")
    solver = ExactHyperbolaSolver(geometry)
    corners = np.array([[0.22, 0.11], [2.79, 0.17], [0.23, 0.25], [2.73, 0.14], [1.5, 0.02]])
    rng = np.random.default_rng(5)
    points = np.vstack([corners, np.column_stack([rng.uniform(0, 3, 2000), rng.uniform(0, 6, 2000)])])
    found = solver.predict_distance_differences(geometry.distance_differences(points[:, 0], points[:, 1]))
    errors = np.linalg.norm(found - points, axis=1)
    assert np.all(errors[: len(corners)] < 1e-6)
    # the rest are twins (nn_init.ambiguity: 0.1 % of D's area), which no map can tell apart
    assert np.mean(errors < 1e-6) > 0.997
    # one row or many: the same answer
    assert np.allclose(solver.predict_distance_differences(geometry.distance_differences(*corners[:1].T)), found[:1])


def test_the_exact_solver_keeps_to_the_area_like_the_network():
    """A reading whose only solutions lie behind the antennas' wall maps into the area, where it
    does not explain the reading (the caller drops it), as the network's output would."""
    geometry = arrangement("D")
    behind = np.array([[0.1, -0.13], [2.6, -0.25]])
    dd = geometry.distance_differences(behind[:, 0], behind[:, 1])
    found = ExactHyperbolaSolver(geometry).predict_distance_differences(dd)
    assert np.all(geometry.area.contains(found[:, 0], found[:, 1]))
    assert np.all(np.abs(geometry.distance_differences(found[:, 0], found[:, 1]) - dd).max(axis=1) > 0.01)
