"""fg_rfid.dense_lm's compiled and vectorised paths against the factor-by-factor ones and GTSAM:
batched phase, RSSI and bounds factors, GTSAM's Pose2 factors, the flat retraction, and the
marginal that summarises old factors."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import A, N, P, T, X

from fg_rfid import dense_lm
from fg_rfid.factors import ArcPhase, Bounds, RssiRange
from tests.factors.test_arc_phase import random_reads
from tests.test_dense_lm import _problem


def _one_by_one(natives: list, values: dense_lm.FlatValues, size: int) -> tuple[np.ndarray, np.ndarray, float]:
    """``(J'J, -J'r, error)`` of the natives, each evaluated on its own (the generic path)."""
    hessian, gradient, error = np.zeros((size, size)), np.zeros(size), 0.0
    for native in natives:
        r, jac = native.evaluate(values, True)
        cols = np.concatenate([np.arange(values.index[k][0], values.index[k][0] + values.index[k][1])
                               for k in native.keys])
        hessian[np.ix_(cols, cols)] += jac.T @ jac
        gradient[cols] -= jac.T @ r
        error += 0.5 * float(r @ r)
    return hessian, gradient, error


def _window(rng: np.random.Generator, dim: int) -> tuple[list, dense_lm.FlatValues]:
    """Phase factors of a SCAN, a TURN and a MOVE (splines, losses and wraps of every kind), the
    SCANs' RSSI and radius bounds, on random values."""
    index, at = {}, 0
    for key, size in [(X(0), 3), (X(1), 3), (X(2), 3), (A(0), 1), (A(1), 1), (T(0), dim), (P(0), 1),
                      (N(0), 3 + 5 + 3), (N(1), 2), (N(2), 3 + 5 + 3)]:
        index[key] = (at, size)
        at += size
    x = rng.normal(0.0, 1.0, at)
    for pose in (X(0), X(1), X(2)):
        x[index[pose][0] + 2] = rng.uniform(-3.0, 3.0)
    x[index[A(0)][0]], x[index[A(1)][0]] = 0.45, 0.9  # one inside the arm's bounds, one beyond
    x[index[T(0)][0] : index[T(0)][0] + 2] = [0.5, 3.0]
    if dim == 3:
        x[index[T(0)][0] + 2] = 0.1
    x[index[P(0)][0]] = -40.0
    scan, turn, move = (random_reads(rng, 40, 3, False, True), random_reads(rng, 25, 2, False, False),
                        random_reads(rng, 30, 3, True, True))
    natives = [
        ArcPhase(scan, X(0), A(0), T(0), N(0), target_dim=dim, loss="huber", threshold=2.0),
        ArcPhase(turn, X(0), A(0), T(0), N(1), target_dim=dim, loss="cauchy", threshold=1.5, wrap_rad=2 * np.pi),
        ArcPhase(move, X(1), A(1), T(0), N(2), pose_b_key=X(2), target_dim=dim, loss="gaussian"),
        RssiRange(X(0), A(0), T(0), P(0), -60.0, 2.0, dim),
        RssiRange(X(1), A(1), T(0), P(0), -55.0, 1.5, dim),
        Bounds(A(0), 0.25, 0.8, 0.02),
        Bounds(A(1), 0.25, 0.8, 0.02),
    ]
    return natives, dense_lm.FlatValues(x, index)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", range(3))
def test_batches_equal_the_factors_one_by_one(dim: int, seed: int) -> None:
    natives, values = _window(np.random.default_rng(seed), dim)
    size = values.x.size
    expected_h, expected_g, expected_error = _one_by_one(natives, values, size)
    hessian, gradient, error = np.zeros((size, size)), np.zeros(size), 0.0
    for kind in (ArcPhase, RssiRange, Bounds):
        batch = kind.batch([f for f in natives if type(f) is kind], values.index)
        error += batch.normal_equations(values.x, hessian, gradient)
        assert batch.error(values.x) == pytest.approx(batch.normal_equations(values.x, np.zeros((size, size)),
                                                                             np.zeros(size)), rel=1e-14)
    assert error == pytest.approx(expected_error, rel=1e-12)
    np.testing.assert_allclose(hessian, expected_h, rtol=1e-11, atol=1e-9)
    np.testing.assert_allclose(gradient, expected_g, rtol=1e-11, atol=1e-9)


def _pose_graph(rng: np.random.Generator) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for k in range(3):
        values.insert(X(k), gtsam.Pose2(*rng.normal(0.0, 2.0, 2), rng.uniform(-3.0, 3.0)))

    def measured() -> gtsam.Pose2:
        return gtsam.Pose2(*rng.normal(0.0, 0.5, 2), rng.uniform(-3.0, 3.0))

    graph.add(gtsam.PriorFactorPose2(X(0), measured(), gtsam.noiseModel.Diagonal.Sigmas(rng.uniform(0.01, 0.5, 3))))
    graph.add(gtsam.BetweenFactorPose2(X(0), X(1), measured(), gtsam.noiseModel.Diagonal.Sigmas(rng.uniform(0.01, 0.5, 3))))
    graph.add(gtsam.BetweenFactorPose2(X(2), X(1), measured(), gtsam.noiseModel.Isotropic.Sigma(3, 0.1)))
    # A link its poses satisfy exactly: a residual of zero.
    graph.add(gtsam.BetweenFactorPose2(X(1), X(2), values.atPose2(X(1)).between(values.atPose2(X(2))),
                                       gtsam.noiseModel.Isotropic.Sigma(3, 0.05)))
    return graph, values


@pytest.mark.parametrize("seed", range(20))
def test_pose2_factors_equal_gtsam(seed: int) -> None:
    """GTSAM's Pose2 prior and between factors, compiled: GTSAM's error and linearisation."""
    graph, values = _pose_graph(np.random.default_rng(seed))
    layout = dense_lm._Layout(values, None)
    problem = dense_lm._Problem(graph, None, layout, values)
    ordering = gtsam.Ordering()
    for key in layout.keys:
        ordering.push_back(key)
    expected_h, expected_g = graph.linearize(values).hessian(ordering)
    hessian, gradient = problem.normal_equations(layout.x0)
    assert not problem.builtin.size()  # every factor took the compiled path
    scale = np.abs(expected_h).max()
    np.testing.assert_allclose(hessian, expected_h, atol=1e-9 * scale)
    np.testing.assert_allclose(gradient, np.ravel(expected_g), atol=1e-9 * scale)
    assert problem.error(layout.x0) == pytest.approx(graph.error(values), rel=1e-10)


@pytest.mark.parametrize("seed", range(5))
def test_retract_equals_gtsam(seed: int) -> None:
    rng = np.random.default_rng(seed)
    graph, values = _pose_graph(rng)
    values.insert(T(0), rng.normal(0.0, 1.0, 2))
    layout = dense_lm._Layout(values, None)
    step = rng.normal(0.0, 0.5, layout.size)
    step[layout.index[X(1)][0] + 2] = 1e-12  # Expmap's small-angle branch
    delta = gtsam.VectorValues()
    for key in layout.keys:
        start, dim = layout.index[key]
        delta.insert(key, step[start : start + dim])
    expected = dense_lm._Layout(values.retract(delta), None).x0
    np.testing.assert_allclose(layout.retract(layout.x0, step), expected, atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_marginal_equals_gtsam(seed: int) -> None:
    """The summary of a graph on some of its variables: GTSAM's marginal (information and
    gradient), and, away from the linearisation point, the change of GTSAM's
    LinearContainerFactor."""
    graph, natives, values = _problem(seed)
    keep = [X(1), A(1), T(0), N(9)]
    summary, error = dense_lm.marginalize(graph, values, keep, natives)
    assert error == pytest.approx(graph.error(values), rel=1e-12)
    marginal = graph.linearize(values).marginal(keep)
    ordering = gtsam.Ordering()
    for key in keep:
        ordering.push_back(key)
    expected_h, expected_g = marginal.hessian(ordering)
    information = summary.sqrt_information.T @ summary.sqrt_information
    np.testing.assert_allclose(information, expected_h, rtol=1e-8, atol=1e-8 * np.abs(expected_h).max())
    np.testing.assert_allclose(summary.sqrt_information.T @ summary.offset, np.ravel(expected_g), rtol=1e-8, atol=1e-8)

    at_keep = gtsam.Values()
    for key in keep:
        if key == X(1):
            at_keep.insert(key, values.atPose2(key))
        else:
            at_keep.insert(key, values.atVector(key))
    container = [gtsam.LinearContainerFactor(marginal.at(i), at_keep) for i in range(marginal.size())]
    moved = gtsam.Values(at_keep)
    moved.update(X(1), values.atPose2(X(1)).compose(gtsam.Pose2(0.05, -0.02, 0.3)))
    moved.update(T(0), np.asarray(values.atVector(T(0))) + np.array([0.1, -0.2]))

    def gtsam_error(v: gtsam.Values) -> float:
        return sum(float(f.error(v)) for f in container)

    def summary_error(v: gtsam.Values) -> float:
        r, _ = summary.evaluate(dense_lm.ValueReader(v), False)
        return 0.5 * float(r @ r)

    assert summary_error(moved) - summary_error(at_keep) == pytest.approx(
        gtsam_error(moved) - gtsam_error(at_keep), rel=1e-8, abs=1e-9)
