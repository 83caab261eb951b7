"""fg_rfid.factors.interval: a moving tag's residuals between two states, against numerical derivatives."""

import numpy as np
import pytest

from fg_rfid.factors import (
    interval_phase_residual,
    pair_link_residual,
    radial_velocity_residual,
)
from tests.factors.numerical import gtsam_numerical

TOL = 1e-6


@pytest.mark.parametrize("dim", [2, 3])
def test_interval_phase_jacobians(reads, dim):
    rng = np.random.default_rng(dim)
    p_a, p_b = rng.uniform(0.5, 3.0, dim), rng.uniform(0.5, 3.0, dim)
    r = reads

    def res(pa=p_a, pb=p_b, off=r["offsets"]):
        return interval_phase_residual(pa, pb, off, r["alpha"], r["antenna_xyz"], 1.0, r["kappa"], r["phase"], r["index"])

    value, (j_a, j_b, j_off) = res()
    assert value.shape == (r["alpha"].size,) and np.all(np.abs(value) <= np.pi)
    assert np.allclose(j_a, gtsam_numerical(lambda x: res(pa=x)[0], p_a), atol=TOL)
    assert np.allclose(j_b, gtsam_numerical(lambda x: res(pb=x)[0], p_b), atol=TOL)
    assert np.allclose(j_off, gtsam_numerical(lambda x: res(off=x)[0], r["offsets"]), atol=TOL)


def test_interval_phase_is_zero_on_the_model(reads):
    r = reads
    p_a, p_b = np.array([1.0, 2.0]), np.array([1.1, 2.05])
    w = r["alpha"][:, None]
    tag = np.c_[(1 - w) * p_a + w * p_b, np.ones(w.size)]
    d = np.linalg.norm(tag - r["antenna_xyz"], axis=1)
    phase = np.mod(r["kappa"] * d + r["offsets"][r["index"]], np.pi)  # a pi-ambiguous reader
    value, _ = interval_phase_residual(p_a, p_b, r["offsets"], r["alpha"], r["antenna_xyz"], 1.0, r["kappa"],
                                       phase, r["index"], wrap_rad=np.pi)
    assert np.allclose(value, 0.0, atol=1e-9)


@pytest.mark.parametrize("dim", [2, 3])
def test_radial_velocity_jacobians(reads, dim):
    rng = np.random.default_rng(10 + dim)
    states = [rng.uniform(0.5, 3.0, dim), rng.uniform(0.5, 3.0, dim), rng.normal(size=dim), rng.normal(size=dim)]
    rate = rng.normal(size=reads["alpha"].size)

    def res(i, x):
        args = list(states)
        args[i] = x
        return radial_velocity_residual(*args, reads["alpha"], reads["antenna_xyz"], 1.0, rate)[0]

    _, jacobians = radial_velocity_residual(*states, reads["alpha"], reads["antenna_xyz"], 1.0, rate)
    for i, jac in enumerate(jacobians):
        assert np.allclose(jac, gtsam_numerical(lambda x, i=i: res(i, x), states[i]), atol=TOL)


def test_radial_velocity_of_a_tag_walking_away():
    antenna = np.array([[0.0, 0.0, 1.0]])
    p = np.array([0.0, 2.0])
    v = np.array([0.0, 0.7])  # straight away from the antenna
    value, _ = radial_velocity_residual(p, p, v, v, np.array([0.5]), antenna, 1.0, np.array([0.7]))
    assert value == pytest.approx([0.0], abs=1e-12)


def test_pair_link_jacobian_and_wrap(reads):
    offsets = reads["offsets"]
    a, b = np.array([0, 2, 1]), np.array([1, 0, 2])
    target = np.array([0.3, -1.0, 3.0])
    value, (jac,) = pair_link_residual(offsets, a, b, target)
    assert np.allclose(jac, gtsam_numerical(lambda x: pair_link_residual(x, a, b, target)[0], offsets), atol=TOL)
    shifted, _ = pair_link_residual(offsets + np.array([2 * np.pi, 0.0, -4 * np.pi]), a, b, target)
    assert np.allclose(shifted, value)  # offsets are known only up to whole wraps
