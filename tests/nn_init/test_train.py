"""nn_init.train: the network reaches its accuracy, equals its numpy inference, is deterministic."""

from __future__ import annotations

import numpy as np

from nn_init.model import HyperbolaModel
from tests.geometries import WIDE_3D, random_points


def test_network_reaches_small_mean_error(trained):
    report = trained.report
    assert report.reached_target
    assert report.mean_error_m < 0.02
    assert report.eval_points == 201 * 201
    # Independently of the report: random points, none of them on the training grid.
    points = random_points(WIDE_3D, 5000)
    errors = np.linalg.norm(trained.predict(WIDE_3D.phase_differences(points[:, 0], points[:, 1])) - points, axis=1)
    assert errors.mean() < 0.025
    assert np.percentile(errors, 95) < 0.06
    assert report.twin_fraction == 0.0


def test_numpy_inference_equals_torch_forward(trained):
    import torch

    from nn_init.train import torch_network

    dphi = np.random.default_rng(3).uniform(-18.0, 18.0, (2000, 2))
    with torch.no_grad():
        expected = torch_network(trained)(torch.as_tensor(dphi, dtype=torch.float32)).numpy()
    assert np.allclose(trained.predict(dphi), expected, atol=1e-5, rtol=0)


def test_training_is_deterministic_for_a_seed(tmp_path):
    from nn_init.train import train_model

    a = train_model(WIDE_3D, tmp_path / "a.npz", seed=3, max_epochs=3, grid_step_m=0.05, progress=False)
    train_model(WIDE_3D, tmp_path / "b.npz", seed=3, max_epochs=3, grid_step_m=0.05, progress=False)
    train_model(WIDE_3D, tmp_path / "c.npz", seed=4, max_epochs=3, grid_step_m=0.05, progress=False)
    ma, mb, mc = (HyperbolaModel.load(tmp_path / f"{n}.npz") for n in "abc")
    assert all(np.array_equal(wa, wb) for wa, wb in zip(ma.weights, mb.weights))
    assert not np.array_equal(ma.weights[2], mc.weights[2])
    assert a.epochs == 3 and a.training_points == 21 * 21 and not a.reached_target


def test_a_warm_start_is_deterministic_and_needs_as_many_pairs(trained, tmp_path):
    import pytest

    from fg_rfid.errors import GeometryError
    from fg_rfid.geometry import Area, Geometry
    from nn_init.train import PAPER, fit

    moved = Geometry({**WIDE_3D.antennas, 4: (1.27, 0.0, 1.5)}, WIDE_3D.pairs, WIDE_3D.area, 1.0, name="moved")
    a, b = (fit(moved, warm_start=trained, max_epochs=2, grid_step_m=0.05, progress=False) for _ in range(2))
    assert all(np.array_equal(wa, wb) for wa, wb in zip(a.weights, b.weights))
    assert a.report.warm_start == trained.fingerprint and a.report.optimiser == "adam"
    # it starts from the trained weights, with the new geometry's normalisation
    start = fit(moved, warm_start=trained, max_epochs=0, grid_step_m=0.05, progress=False)
    assert all(np.array_equal(ws, wt) for ws, wt in zip(start.weights, trained.weights))
    assert not np.array_equal(start.input_scale, trained.input_scale)
    assert fit(moved, schedule=PAPER, max_epochs=1, grid_step_m=0.1, progress=False).report.optimiser == "rmsprop"
    three = Geometry({**WIDE_3D.antennas, 5: (0.5, 0.0, 1.5), 6: (0.65, 0.0, 1.5)}, (*WIDE_3D.pairs, (5, 6)),
                     Area(0.0, 1.0, 0.5, 1.5), 1.0, name="three pairs")
    with pytest.raises(GeometryError, match="warm-start"):
        fit(three, warm_start=trained, max_epochs=1, grid_step_m=0.1, progress=False)
