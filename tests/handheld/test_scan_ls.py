"""Single-scan least squares (fg_rfid.handheld.scan_ls), eqs. (9)-(15)."""

from __future__ import annotations

import numpy as np
import pytest

from fg_rfid.errors import EstimationError
from fg_rfid.handheld.scan_ls import (
    _run_matrix,
    bearing_deg,
    device_positions,
    fit_scan,
    locate_scans,
    pairwise_cost,
    scan_cost,
)
from fg_rfid.handheld.session import build_session
from fg_rfid.signal import wrap_deg
from tests.handheld.synthetic import EPC, LAM, synthetic_handheld

ROT = np.radians(np.linspace(-45, 45, 61))


def _phase(target, rot=ROT, radius=0.5, lam=LAM, offset=2.0):
    return 4 * np.pi / lam * np.linalg.norm(np.asarray(target) - device_positions(rot, radius), axis=1) + offset


def test_device_positions_eq9():
    p = device_positions(np.radians([0.0, 90.0, -90.0]), 0.5)
    np.testing.assert_allclose(p, [[0, 0.5], [-0.5, 0], [0.5, 0]], atol=1e-12)


def test_pairwise_identity_matches_double_sum():
    rng = np.random.default_rng(1)
    e = rng.normal(100.0, 3.0, 15)
    run = np.array([0] * 6 + [3] * 5 + [7] * 4)
    naive = sum((e[i] - e[j]) ** 2 for i in range(15) for j in range(i + 1, 15) if run[i] == run[j])
    assert pairwise_cost(e, _run_matrix(run)) == pytest.approx(naive, rel=1e-12)
    # eq. (11) from phases and a candidate target, against the double sum of (12)-(13).
    target, phase = np.array([0.7, 2.5]), _phase([1.0, 3.0])[:15] + rng.normal(0, 0.1, 15)
    d = np.linalg.norm(target - device_positions(ROT[:15], 0.45), axis=1)
    k = 4 * np.pi / LAM
    naive = sum(((phase[i] - phase[j]) - k * (d[i] - d[j])) ** 2 for i in range(15) for j in range(i + 1, 15))
    assert scan_cost(target, phase, ROT[:15], LAM, 0.45) == pytest.approx(naive, rel=1e-10)


def test_bearing_sign_convention():
    assert bearing_deg(0.0, 3.0) == pytest.approx(0.0)
    assert bearing_deg(-1.0, 1.0) == pytest.approx(45.0)  # left of the facing direction: positive
    assert bearing_deg(1.0, 1.0) == pytest.approx(-45.0)
    assert bearing_deg(0.0, -1.0) == pytest.approx(180.0)  # behind: 180, not -180
    np.testing.assert_allclose(wrap_deg([-180.0, 180.0, 190.0, -190.0, 540.0]), [180, 180, -170, 170, 180])


@pytest.mark.parametrize("bounds", [(-10.0, 10.0, 0.0, 20.0), None])
@pytest.mark.parametrize("target", [(-1.2, 3.0), (2.0, 6.0), (0.0, 1.0)])
def test_noiseless_fit_recovers_target(target, bounds):
    fit = fit_scan(_phase(target), ROT, LAM, radius_m=0.5, bounds=bounds)
    np.testing.assert_allclose(fit.target_xy, target, atol=1e-4)
    assert fit.distance_m == pytest.approx(np.hypot(*target), abs=1e-4)
    assert fit.bearing_deg == pytest.approx(bearing_deg(*target), abs=1e-3)
    assert fit.cost < 1e-6


def test_wrong_radius_keeps_bearing_and_moves_distance():
    target = (-2.0, 5.0)
    fit = fit_scan(_phase(target), ROT, LAM, radius_m=0.45)
    assert fit.bearing_deg == pytest.approx(bearing_deg(*target), abs=1.0)
    assert abs(fit.distance_m - np.hypot(*target)) > 0.1
    assert fit.cost > 1e-4


def test_channels_are_compared_within_their_run():
    target = np.array([1.5, 4.0])
    lam = np.where(np.arange(ROT.size) < 30, LAM, LAM * 1.01)
    run = (np.arange(ROT.size) >= 30).astype(int)
    phase = _phase(target, lam=lam) + np.where(run == 1, 1.7, 0.0)  # different offsets
    fit = fit_scan(phase, ROT, lam, run=run)
    np.testing.assert_allclose(fit.target_xy, target, atol=1e-4)


def test_too_few_reads():
    with pytest.raises(EstimationError, match="at least 3"):
        fit_scan(np.zeros(2), ROT[:2], LAM)


def test_locate_scans_on_a_session():
    syn = synthetic_handheld(target_xy=(-1.0, 3.0), turns_deg=(15.0,), steps_m=(1.0,), phase_sigma=0.05, seed=2)
    session = build_session(syn.reads, syn.yaw, syn.commands, epc=EPC)
    estimates, target = locate_scans(session)
    assert [e.scan for e in estimates] == [0, 1]
    assert estimates[0].t_ns == session.scans[0].t_end_ns
    assert estimates[0].sigma_bearing_deg is None
    assert estimates[0].bearing_deg == pytest.approx(bearing_deg(-1.0, 3.0), abs=2.0)
    assert target.frame == "first_scan" and np.hypot(target.x + 1.0, target.y - 3.0) < 0.3
