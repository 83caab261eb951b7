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
from fg_rfid.handheld.factor_graph.uncertainty import DENSE_KERNEL_READS, path_kernel_meat, sandwich_covariance, summary_middle
from fg_rfid.handheld.session import session_from_messages
from fg_rfid.sim.handheld import simulate_handheld

WAVENUMBER = 4 * np.pi / 0.346


#: The sweeps' target (user frame) and their number of reads.
TARGET = np.array([-0.7, 1.9])
N_READS = 400


def _sweep_rotations() -> tuple[np.ndarray, np.ndarray]:
    """Four sweeps of +-60 deg: each read's rotation and the device's position."""
    rot = np.radians(60.0) * np.sin(np.linspace(0.0, 8 * np.pi, N_READS))
    return rot, 0.45 * np.stack([np.cos(np.pi / 2 + rot), np.sin(np.pi / 2 + rot)], axis=1)


def _solve_sweeps(phase: np.ndarray, rot: np.ndarray, model_sigma: float, prior_mean: np.ndarray,
                  prior_sigma: float, start: np.ndarray, tolerance: float):
    """The sweeps' graph (pose and radius known, the offset free, a target prior), its natives
    and its solution."""
    n = phase.size
    reads = ArcReads(phase_rad=phase, wavenumber=np.full(n, WAVENUMBER), rot_rad=rot,
                     run=np.zeros(n, dtype=np.int64), sigma_rad=np.full(n, model_sigma))
    factor = ArcPhase(reads, X(0), A(0), T(0), N(0), loss="gaussian")
    graph = gtsam.NonlinearFactorGraph()
    graph.add(dense_lm.custom_factor(factor))
    graph.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(0.0, 0.0, math.pi / 2), gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    graph.add(gtsam.PriorFactorVector(A(0), np.array([0.45]), gtsam.noiseModel.Isotropic.Sigma(1, 1e-6)))
    graph.add(gtsam.PriorFactorVector(N(0), np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, 1e4)))
    graph.add(gtsam.PriorFactorPoint2(T(0), prior_mean, gtsam.noiseModel.Isotropic.Sigma(2, prior_sigma)))
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose2(0.0, 0.0, math.pi / 2))
    values.insert(A(0), np.array([0.45]))
    values.insert(N(0), np.array([1.3]))
    values.insert(T(0), start)
    natives = [factor, None, None, None, None]
    return graph, natives, dense_lm.solve(graph, values, 30, tolerance, natives=natives)


def _one_sweep(true_sigma: float, model_sigma: float, seed: int, shared_reads: int = 1,
               correlation_m: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """A target 2 m away seen by several sweeps of a still user (pose and radius known), the
    reads' noise ``true_sigma`` (a moving average over ``shared_reads`` neighbours along the
    path), the model's ``model_sigma``: (model, reported) covariance of the target."""
    rng = np.random.default_rng(seed)
    rot, device = _sweep_rotations()
    noise = np.convolve(rng.normal(0.0, true_sigma, N_READS + shared_reads - 1), np.ones(shared_reads), "valid")
    phase = WAVENUMBER * np.linalg.norm(TARGET - device, axis=1) + 1.3 + noise / math.sqrt(shared_reads)
    graph, natives, solution = _solve_sweeps(phase, rot, model_sigma, np.zeros(2), 15.0, TARGET + 0.02, 1e-9)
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


def _arc_scores(seed: int, n: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """Scores (n, 4) and device positions (n, 2) of a sweep out and back over +-60 deg: more
    reads than ``DENSE_KERNEL_READS``, so the kernel is the sparse one."""
    rng = np.random.default_rng(seed)
    rot = np.radians(60.0) * np.sin(np.linspace(0.0, 2 * np.pi, n))
    positions = 0.45 * np.stack([np.cos(np.pi / 2 + rot), np.sin(np.pi / 2 + rot)], axis=1)
    return rng.normal(size=(n, 4)), positions


@pytest.mark.parametrize("correlation_m", [0.02, 0.08, 0.3])
def test_sparse_path_kernel_gives_the_dense_meat(correlation_m: float) -> None:
    scores, positions = _arc_scores(5)
    assert scores.shape[0] > DENSE_KERNEL_READS
    gap2 = np.sum((positions[:, None, :] - positions[None, :, :]) ** 2, axis=2)
    dense = scores.T @ np.exp(-gap2 / (2 * correlation_m**2)) @ scores
    sparse = path_kernel_meat(scores, positions, correlation_m)
    assert np.linalg.norm(sparse - dense) <= 1e-5 * np.linalg.norm(dense)


def test_sparse_path_kernel_couples_the_reads_of_the_way_back() -> None:
    # The sweep comes back over its own path: reads far apart in time but close in space share
    # their multipath, and the kernel must couple them (a band in read order would not).
    scores, positions = _arc_scores(6)
    n = scores.shape[0]
    first, back = np.arange(n // 4), n // 2 - np.arange(n // 4)
    assert np.max(np.linalg.norm(positions[first] - positions[back], axis=1)) < 0.02
    shared = np.zeros_like(scores)
    shared[first], shared[back] = 1.0, 1.0  # the same error on the way out and back
    assert path_kernel_meat(shared, positions, 0.01)[0, 0] > 1.9 * float(np.sum(shared[:, 0] ** 2))


def _two_sweeps(true_sigma: float, seed: int) -> tuple[gtsam.NonlinearFactorGraph, list, gtsam.Values]:
    """Two sweeps of one still user at a target 2 m away, each with its own offset (N0, N1);
    the reads' noise ``true_sigma``, the model's 0.1 rad. The pose and radius are known."""
    rng = np.random.default_rng(seed)
    target = np.array([-0.7, 1.9])
    graph, natives = gtsam.NonlinearFactorGraph(), []
    for k in range(2):
        n = 300
        rot = np.radians(60.0) * np.sin(np.linspace(0.0, 4 * np.pi, n) + k)
        device = 0.45 * np.stack([np.cos(np.pi / 2 + rot), np.sin(np.pi / 2 + rot)], axis=1)
        phase = WAVENUMBER * np.linalg.norm(target - device, axis=1) + 1.3 * k + rng.normal(0.0, true_sigma, n)
        reads = ArcReads(phase_rad=phase, wavenumber=np.full(n, WAVENUMBER), rot_rad=rot,
                         run=np.zeros(n, dtype=np.int64), sigma_rad=np.full(n, 0.1))
        factor = ArcPhase(reads, X(0), A(0), T(0), N(k), loss="gaussian")
        graph.add(dense_lm.custom_factor(factor))
        graph.add(gtsam.PriorFactorVector(N(k), np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, 1e4)))
        natives += [factor, None]
    graph.add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(0.0, 0.0, math.pi / 2), gtsam.noiseModel.Isotropic.Sigma(3, 1e-6)))
    graph.add(gtsam.PriorFactorVector(A(0), np.array([0.45]), gtsam.noiseModel.Isotropic.Sigma(1, 1e-6)))
    graph.add(gtsam.PriorFactorPoint2(T(0), np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, 15.0)))
    natives += [None, None, None]
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose2(0.0, 0.0, math.pi / 2))
    values.insert(A(0), np.array([0.45]))
    values.insert(N(0), np.array([0.0]))
    values.insert(N(1), np.array([1.3]))
    values.insert(T(0), target + 0.02)
    solution = dense_lm.solve(graph, values, 30, 1e-12, natives=natives)
    return graph, natives, solution.values


def test_summary_carries_the_sandwich_of_the_factors_it_replaces() -> None:
    # The first sweep summarised onto (X0, A0, T0): the sandwich of the summary and the second
    # sweep is the sandwich of both sweeps; with the summary's own information standing in the
    # middle instead, the first sweep counts at the model's 0.1 rad although its reads show 0.3.
    graph, natives, values = _two_sweeps(true_sigma=0.3, seed=4)
    full = sandwich_covariance(graph, natives, dense_lm.solve(graph, values, 0, 1e-12, natives=natives), [T(0)], 1e-4)
    old = gtsam.NonlinearFactorGraph()
    for i in (0, 1):
        old.add(graph.at(i))
    old_values = gtsam.Values()
    for key in (X(0), A(0), T(0), N(0)):
        old_values.insert(key, values.atPose2(key) if key == X(0) else values.atVector(key))
    keep = [X(0), A(0), T(0)]
    summary, _ = dense_lm.marginalize(old, old_values, keep, natives[:2], pose_keys={X(0)})
    summary.middle = summary_middle(old, natives[:2], old_values, {X(0)}, keep, 1e-4)
    recent = gtsam.NonlinearFactorGraph()
    for i in range(2, graph.size()):
        recent.add(graph.at(i))
    recent.add(dense_lm.custom_factor(summary))
    recent_natives = natives[2:] + [summary]
    recent_values = gtsam.Values()
    for key in (X(0), A(0), T(0), N(1)):
        recent_values.insert(key, values.atPose2(key) if key == X(0) else values.atVector(key))
    solution = dense_lm.solve(recent, recent_values, 0, 1e-12, natives=recent_natives)
    carried = sandwich_covariance(recent, recent_natives, solution, [T(0)], 1e-4)
    assert np.trace(carried) == pytest.approx(np.trace(full), rel=0.02)
    summary.middle = None
    as_modelled = sandwich_covariance(recent, recent_natives, solution, [T(0)], 1e-4)
    assert np.trace(as_modelled) < 0.75 * np.trace(full)


def test_a_prior_on_the_scene_shrinks_the_sigma_it_adds_no_error_to() -> None:
    # A target prior as informative as the reads, centred on the truth: over repeated sweeps
    # of the same scene the estimate scatters by the penalised estimator's sandwich
    # (H + P)^-1 H (H + P)^-1, well inside the posterior (H + P)^-1 the model reports.
    estimates, reported, model = [], [], []
    for seed in range(40):
        model_cov, _ = _one_sweep(0.1, 0.1, seed)
        prior_sigma = math.sqrt(np.trace(model_cov) / 2)
        rng = np.random.default_rng(seed)
        rot, device = _sweep_rotations()
        phase = WAVENUMBER * np.linalg.norm(TARGET - device, axis=1) + 1.3 + rng.normal(0.0, 0.1, N_READS)
        graph, natives, solution = _solve_sweeps(phase, rot, 0.1, TARGET, prior_sigma, TARGET + 0.002, 1e-12)
        estimates.append(np.asarray(solution.values.atVector(T(0))))
        reported.append(np.trace(sandwich_covariance(graph, natives, solution, [T(0)], 1e-4)))
        model.append(np.trace(solution.covariance([T(0)])))
    # The sandwich is the estimate's variance: its scatter about its mean (the reads' offset is
    # free, so the range's nonlinearity leaves a bias of a few millimetres apart from it).
    scatter = float(np.trace(np.cov(np.array(estimates).T)))
    assert np.mean(reported) == pytest.approx(scatter, rel=0.3)
    assert np.mean(model) > 1.5 * scatter
