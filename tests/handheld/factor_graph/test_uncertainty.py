"""The reported covariance from the residuals (fg_rfid.handheld.factor_graph.uncertainty)."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import A, N, T, X

from fg_rfid import dense_lm
from fg_rfid.factors import ArcPhase, ArcReads
from fg_rfid.handheld.factor_graph import run_session
from fg_rfid.handheld.factor_graph.uncertainty import sandwich_covariance
from fg_rfid.handheld.session import session_from_messages
from fg_rfid.sim.handheld import simulate_handheld

WAVENUMBER = 4 * np.pi / 0.346


def _one_sweep(true_sigma: float, model_sigma: float, seed: int, shared_reads: int = 1,
               correlation_m: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """A target 2 m away seen by several sweeps of a still user (pose and radius known), the
    reads' noise ``true_sigma`` (a moving average over ``shared_reads`` neighbours along the
    path), the model's ``model_sigma``: (model, reported) covariance of the target."""
    rng = np.random.default_rng(seed)
    n = 400
    rot = np.radians(60.0) * np.sin(np.linspace(0.0, 8 * np.pi, n))
    target = np.array([-0.7, 1.9])
    device = 0.45 * np.stack([np.cos(np.pi / 2 + rot), np.sin(np.pi / 2 + rot)], axis=1)
    noise = np.convolve(rng.normal(0.0, true_sigma, n + shared_reads - 1), np.ones(shared_reads), "valid")
    phase = WAVENUMBER * np.linalg.norm(target - device, axis=1) + 1.3 + noise / math.sqrt(shared_reads)
    reads = ArcReads(phase_rad=phase, wavenumber=np.full(n, WAVENUMBER), rot_rad=rot,
                     run=np.zeros(n, dtype=np.int64), sigma_rad=np.full(n, model_sigma))
    factor = ArcPhase(reads, X(0), A(0), T(0), N(0), loss="gaussian")
    graph = gtsam.NonlinearFactorGraph()
    graph.add(dense_lm.custom_factor(factor))
    graph.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(0.0, 0.0, math.pi / 2), gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    graph.add(gtsam.PriorFactorVector(A(0), np.array([0.45]), gtsam.noiseModel.Isotropic.Sigma(1, 1e-6)))
    graph.add(gtsam.PriorFactorVector(N(0), np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, 1e4)))
    graph.add(gtsam.PriorFactorPoint2(T(0), np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, 15.0)))
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose2(0.0, 0.0, math.pi / 2))
    values.insert(A(0), np.array([0.45]))
    values.insert(N(0), np.array([1.3]))
    values.insert(T(0), target + 0.02)
    natives = [factor, None, None, None, None]
    solution = dense_lm.solve(graph, values, 30, 1e-9, natives=natives)
    return solution.covariance([T(0)]), sandwich_covariance(graph, natives, solution, [T(0)], correlation_m)


@pytest.mark.parametrize("true_sigma", [0.05, 0.1, 0.4])
def test_sandwich_scales_the_target_sigma_by_the_residuals(true_sigma: float) -> None:
    model, reported = _one_sweep(true_sigma, model_sigma=0.1, seed=3)
    ratio = math.sqrt(np.trace(reported) / np.trace(model))
    assert ratio == pytest.approx(true_sigma / 0.1, rel=0.15)


def test_reported_covariance_is_positive_definite_on_a_walk() -> None:
    sim = simulate_handheld("exp2a", 2, channel_plan="fcc", scatterers=6)
    graph = run_session(session_from_messages(sim.messages, sim.setup.phase_wrap_rad, sim.setup.target_epc))
    for h in graph.bank:
        assert np.all(np.linalg.eigvalsh(h.reported_covariance) > 0)
    for est in graph.estimates:
        assert est.sigma_distance_m > 0 and est.sigma_bearing_deg > 0
