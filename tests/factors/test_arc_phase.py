"""fg_rfid.factors.arc_phase: the handheld reads' phase on an arc, against numerical derivatives.

Pose2 derivatives are taken in GTSAM's local tangent space (``pose.retract(xi)``), the
convention the residuals document; vectors by central differences.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import A, N, T, X

from fg_rfid.factors import (
    ArcReads,
    arc_phase_factor,
    arc_phase_residual,
)
from tests.factors.numerical import EPS, numeric_pose, numeric_vector


def random_reads(rng: np.random.Generator, n: int, runs: int, moving: bool, nuisance: bool) -> ArcReads:
    return ArcReads(
        phase_rad=rng.uniform(0.0, 60.0, n),
        wavenumber=4 * np.pi / rng.uniform(0.32, 0.35, n),
        rot_rad=rng.uniform(-1.2, 1.2, n),
        run=rng.integers(0, runs, n),
        sigma_rad=rng.uniform(0.1, 0.4, n),
        fraction=rng.uniform(0.0, 1.0, n) if moving else None,
        basis=rng.uniform(0.0, 1.0, (n, 5)) if nuisance else None,
        heading_basis=rng.uniform(-1.0, 1.0, (n, 3)) if nuisance else None,
    )


@pytest.mark.parametrize("moving", [False, True])
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", range(4))
def test_arc_phase_residual_jacobians(moving: bool, dim: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    runs = 3
    reads = random_reads(rng, 40, runs, moving, nuisance=True)
    pose_a = np.array([*rng.normal(0, 2, 2), rng.uniform(-3, 3)])
    pose_b = np.array([*rng.normal(0, 2, 2), rng.uniform(-3, 3)]) if moving else None
    radius = rng.uniform(0.3, 0.6)
    # A Point3 target's third coordinate is the squared height (fg_rfid.factors.arc_phase).
    target = np.append(rng.normal(0, 3, 2), rng.uniform(0.0, 0.3, dim - 2))
    offsets = rng.normal(0, 3, runs)
    wobble = rng.normal(0, 0.02, 5)
    heading = rng.normal(0, 0.03, 3)

    def res(pa=pose_a, pb=pose_b, a=radius, t=target, o=offsets, w=wobble, v=heading):
        return arc_phase_residual(pa, a, t, o, reads, pose_b=pb, wobble=w, heading_wobble=v)[0]

    _, jac = arc_phase_residual(pose_a, radius, target, offsets, reads, pose_b=pose_b, wobble=wobble, heading_wobble=heading)
    np.testing.assert_allclose(jac.pose_a, numeric_pose(lambda p: res(pa=p), pose_a), atol=1e-5)
    np.testing.assert_allclose(jac.radius, numeric_vector(lambda x: res(a=x[0]), np.array([radius])), atol=1e-5)
    np.testing.assert_allclose(jac.target, numeric_vector(lambda x: res(t=x), target), atol=1e-5)
    np.testing.assert_allclose(jac.offsets, numeric_vector(lambda x: res(o=x), offsets), atol=1e-5)
    np.testing.assert_allclose(jac.wobble, numeric_vector(lambda x: res(w=x), wobble), atol=1e-5)
    np.testing.assert_allclose(jac.heading_wobble, numeric_vector(lambda x: res(v=x), heading), atol=1e-5)
    if moving:
        np.testing.assert_allclose(jac.pose_b, numeric_pose(lambda p: res(pb=p), pose_b), atol=1e-5)
    else:
        assert jac.pose_b is None


def test_wrapped_residual_is_blind_to_whole_wraps() -> None:
    rng = np.random.default_rng(7)
    reads = random_reads(rng, 20, 2, False, nuisance=False)
    args = (np.array([0.0, 0.0, np.pi / 2]), 0.45, np.array([0.5, 3.0]), np.zeros(2))
    r, _ = arc_phase_residual(*args, reads, wrap_rad=2 * np.pi)
    shifted = ArcReads(reads.phase_rad + 2 * np.pi * rng.integers(-3, 4, 20), reads.wavenumber, reads.rot_rad,
                       reads.run, reads.sigma_rad)
    r_shifted, _ = arc_phase_residual(*args, shifted, wrap_rad=2 * np.pi)
    np.testing.assert_allclose(r, r_shifted, atol=1e-9)
    assert np.all(np.abs(r) <= np.pi)


@pytest.mark.parametrize("moving", [False, True])
@pytest.mark.parametrize("loss", ["huber", "cauchy", "gaussian"])
def test_arc_phase_factor_linearization_matches_numerical(moving: bool, loss: str) -> None:
    """The GTSAM factor (robust, whitened, one vector residual) against numerical derivatives
    of its whitened error over every key, in each key's local coordinates."""
    rng = np.random.default_rng(11)
    runs = 2
    reads = random_reads(rng, 30, runs, moving, nuisance=True)
    keys_pose = [X(0), X(1)] if moving else [X(0)]
    factor = arc_phase_factor(reads, X(0), A(0), T(0), N(0), pose_b_key=X(1) if moving else None,
                              loss=loss, threshold=1.0)
    values = gtsam.Values()
    values.insert(X(0), gtsam.Pose2(0.1, -0.2, 1.3))
    if moving:
        values.insert(X(1), gtsam.Pose2(0.6, 0.9, 1.35))
    values.insert(A(0), np.array([0.47]))
    values.insert(T(0), np.array([1.2, 3.5]))
    values.insert(N(0), np.concatenate([rng.normal(0, 2, runs), rng.normal(0, 0.02, 5), rng.normal(0, 0.02, 3)]))
    keys = [*keys_pose, A(0), T(0), N(0)]
    dims = {key: 3 if key in keys_pose else values.atVector(key).size for key in keys}
    columns = []
    for key in keys:
        for j in range(dims[key]):
            plus, minus = gtsam.VectorValues(), gtsam.VectorValues()
            for other in keys:
                step = np.zeros(dims[other])
                if other == key:
                    step[j] = EPS
                plus.insert(other, step)
                minus.insert(other, -step)
            columns.append((factor.whitenedError(values.retract(plus)) - factor.whitenedError(values.retract(minus))) / (2 * EPS))
    # A of the linearised factor ||A dx - b||^2 is the whitened Jacobian.
    np.testing.assert_allclose(factor.linearize(values).jacobian()[0], np.column_stack(columns), atol=1e-5)
