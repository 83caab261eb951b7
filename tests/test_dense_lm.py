"""fg_rfid.dense_lm: the dense Levenberg-Marquardt against GTSAM's on the same graphs."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import A, N, T, X

from fg_rfid import dense_lm
from fg_rfid.factors import ArcPhase, ArcReads, Bounds, RssiRange, arc_phase_residual, robust_whiten


def _problem(seed: int) -> tuple[gtsam.NonlinearFactorGraph, list, gtsam.Values]:
    """Two SCAN-like phase factors from two poses on a Pose2 chain, soft bounds, an RSSI
    factor and priors: the kinds of factor the handheld graph holds, built-in and native."""
    rng = np.random.default_rng(seed)
    target = np.array([0.4, 3.0])
    poses = [np.array([0.0, 0.0, np.pi / 2]), np.array([0.1, 0.8, np.pi / 2 + 0.05])]
    graph, natives = gtsam.NonlinearFactorGraph(), []

    def add(factor, native=None):
        graph.add(factor if native is None else dense_lm.custom_factor(native))
        natives.append(native)

    add(gtsam.PriorFactorPose2(X(0), gtsam.Pose2(*poses[0]), gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
    add(gtsam.BetweenFactorPose2(X(0), X(1), gtsam.Pose2(0.8, -0.1, 0.05), gtsam.noiseModel.Diagonal.Sigmas(np.array([0.3, 0.05, 0.02]))))
    add(gtsam.PriorFactorPoint2(T(0), np.zeros(2), gtsam.noiseModel.Isotropic.Sigma(2, 15.0)))
    add(gtsam.PriorFactorVector(N(9), np.array([-40.0]), gtsam.noiseModel.Isotropic.Sigma(1, 10.0)))
    for i, pose in enumerate(poses):
        n = 120
        rot = np.linspace(-1.0, 1.0, n)
        k = 4 * np.pi / rng.uniform(0.32, 0.35, n)
        run = (np.arange(n) * 3 // n).astype(np.int64)
        offsets = rng.uniform(-3, 3, 3)
        reads = ArcReads(np.zeros(n), k, rot, run, np.full(n, 0.1))
        r, _ = arc_phase_residual(pose, 0.45, target, offsets, reads, jacobians=False)
        phase = -r + rng.normal(0.0, 0.1, n)
        phase[::17] += 2.5  # outliers for the robust loss
        reads = ArcReads(phase, k, rot, run, np.full(n, 0.1))
        add(None, ArcPhase(reads, X(i), A(i), T(0), N(i), loss="huber", threshold=2.0))
        add(gtsam.PriorFactorVector(N(i), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1e3)))
        add(gtsam.PriorFactorVector(A(i), np.array([0.45]), gtsam.noiseModel.Isotropic.Sigma(1, 0.15)))
        add(None, Bounds(A(i), 0.25, 0.8, 0.02))
        add(None, RssiRange(X(i), A(i), T(0), N(9), -40.0 - 40.0 * np.log10(2.5), 2.0))
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose2(*poses[0]))
    values.insert(X(1), gtsam.Pose2(0.0, 0.7, np.pi / 2))
    values.insert(T(0), np.array([0.2, 2.7]))
    for i in range(2):
        values.insert(A(i), np.array([0.45]))
        values.insert(N(i), np.zeros(3))
    values.insert(N(9), np.array([-38.0]))
    return graph, natives, values


def _gtsam_solution(graph, values):
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(1e-12)
    params.setMaxIterations(100)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    return optimizer.optimize(), optimizer.error()


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("use_natives", [False, True])
def test_solution_and_covariance_match_gtsam(seed: int, use_natives: bool) -> None:
    graph, natives, values = _problem(seed)
    expected, expected_error = _gtsam_solution(graph, values)
    got = dense_lm.solve(graph, values, max_iterations=50, relative_tolerance=1e-10, absolute_tolerance=1e-10,
                         natives=natives if use_natives else None)
    assert got.error == pytest.approx(expected_error, rel=1e-6, abs=1e-8)
    np.testing.assert_allclose(np.asarray(got.values.atPoint2(T(0))), np.asarray(expected.atPoint2(T(0))), atol=1e-6)
    keys = [T(0), X(1)]
    marginals = gtsam.Marginals(graph, expected).jointMarginalCovariance(keys)
    expected_cov = np.block([[marginals.at(i, j) for j in keys] for i in keys])
    np.testing.assert_allclose(got.covariance(keys), expected_cov, rtol=1e-4, atol=1e-12)


def test_native_evaluation_equals_the_gtsam_callback() -> None:
    """The same object evaluated directly and through its CustomFactor: same error, same
    linearisation."""
    graph, natives, values = _problem(0)
    reader = dense_lm.ValueReader(values)
    for i, native in enumerate(natives):
        if native is None:
            continue
        r, jac = native.evaluate(reader, True)
        assert 0.5 * r @ r == pytest.approx(graph.at(i).error(values), rel=1e-12)
        np.testing.assert_allclose(graph.at(i).linearize(values).jacobian()[0], jac, atol=1e-12)


def test_arc_phase_whitening_is_robust_whiten() -> None:
    """The compiled loop's per-read robust whitening is robust_whiten's, for every loss."""
    _, natives, values = _problem(1)
    native = natives[4]
    reader = dense_lm.ValueReader(values)
    r, _ = arc_phase_residual(reader.pose2(X(0)), 0.45, reader.point(T(0), 2), np.zeros(3), native.reads,
                              jacobians=False)
    for loss in ("gaussian", "huber", "cauchy"):
        f = ArcPhase(native.reads, X(0), A(0), T(0), N(0), loss=loss, threshold=2.0)
        out, _ = f.evaluate(reader, False)
        np.testing.assert_allclose(out, robust_whiten(r, native.reads.sigma_rad, loss, 2.0)[0], atol=1e-12)


def test_converged_start_takes_no_step() -> None:
    graph, natives, values = _problem(2)
    solved, _ = _gtsam_solution(graph, values)
    again = dense_lm.solve(graph, solved, natives=natives)
    assert again.iterations == 1
    assert again.error == pytest.approx(graph.error(solved), rel=1e-12)


def test_values_must_match_the_graph() -> None:
    graph, natives, values = _problem(0)
    values.insert(X(7), gtsam.Pose2())
    with pytest.raises(ValueError, match="exactly the graph's variables"):
        dense_lm.solve(graph, values, natives=natives)
    with pytest.raises(ValueError, match="one entry per factor"):
        dense_lm.solve(graph, _problem(0)[2], natives=natives[:-1])


def test_singular_information_raises_like_marginals() -> None:
    """A variable no factor determines: the covariance raises RuntimeError, as gtsam does."""
    graph = gtsam.NonlinearFactorGraph()
    graph.add(dense_lm.custom_factor(Bounds(A(0), 0.25, 0.8, 0.02)))  # flat inside the bounds
    values = gtsam.Values()
    values.insert(A(0), np.array([0.5]))
    solution = dense_lm.solve(graph, values)
    with pytest.raises(RuntimeError, match="indeterminate"):
        solution.covariance([A(0)])
