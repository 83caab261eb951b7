"""The published particle filter (fg_rfid.handheld.particle_filter), eqs. (18)-(43)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fg_rfid.errors import EstimationError
from fg_rfid.handheld.particle_filter import (
    ParticleFilter,
    ParticleFilterOptions,
    device_positions,
    move_step,
    normalised_weights,
    particle_cost,
    resample_indices,
    run_particle_filter,
    subsample_scan,
)
from fg_rfid.handheld.session import build_session
from tests.handheld.synthetic import EPC, LAM, synthetic_handheld

K_PHASE = 4 * np.pi / LAM


def _set_particles(pf, k_xy, heading, radius=None, h=None):
    pf.k_xy = np.asarray(k_xy, dtype=float)
    pf.heading = np.asarray(heading, dtype=float)
    m = pf.heading.size
    pf.radius = np.full(m, 0.5) if radius is None else np.asarray(radius, dtype=float)
    pf.w = np.ones(m)
    pf.h = None if h is None else np.asarray(h, dtype=float)


def test_device_positions_eq19():
    q = device_positions(np.array([[1.0, 2.0]]), np.array([np.pi / 2]), np.array([0.5]), np.radians([0.0, 90.0]))
    np.testing.assert_allclose(q[0], [[1.0, 2.5], [0.5, 2.0]], atol=1e-12)


def test_cost_eq21_matches_double_sum():
    rng = np.random.default_rng(0)
    q = rng.uniform(-3, 3, (4, 9, 2))
    phase = rng.uniform(0, 50, 9)
    got = particle_cost(q, phase, np.full(9, LAM))
    for m in range(4):
        d = np.linalg.norm(q[m], axis=1)
        naive = sum(((phase[i] - phase[j]) - K_PHASE * (d[i] - d[j])) ** 2 for i in range(9) for j in range(i + 1, 9))
        assert got[m] == pytest.approx(naive, rel=1e-10)


def test_weights_eq20_24():
    h = normalised_weights(np.array([1.0, 2.0, 1.0]), np.array([1.0, 1.0, 2.0]))
    np.testing.assert_allclose(h, np.array([1.0, 2.0, 0.5]) / 3.5)
    assert h.sum() == pytest.approx(1.0)
    # A perfect particle (cost 0) takes all the weight instead of dividing by zero.
    h = normalised_weights(np.ones(3), np.array([0.0, 1.0, 2.0]))
    assert h[0] == pytest.approx(1.0)


def test_estimate_eq25_27_sign_convention():
    pf = ParticleFilter(ParticleFilterOptions(n_particles=3), seed=0)
    # Particle 1 is the heaviest: 3 m south of the target, facing +x; the target (+y) is to its
    # left, so the bearing is +90 deg.
    _set_particles(pf, [[5.0, 5.0], [0.0, -3.0], [1.0, 1.0]], [0.0, 0.0, 0.0], h=[0.2, 0.7, 0.1])
    est = pf.estimate(scan_index=4, t_ns=7)
    assert (est.scan, est.t_ns) == (4, 7)
    assert est.distance_m == pytest.approx(3.0)
    assert est.bearing_deg == pytest.approx(90.0)
    _set_particles(pf, [[0.0, -3.0]], [np.pi], h=[1.0])  # facing -x: the target is to the right
    assert pf.estimate().bearing_deg == pytest.approx(-90.0)
    _set_particles(pf, [[0.0, -3.0]], [-np.pi / 2], h=[1.0])  # facing away: 180, not -180
    assert pf.estimate().bearing_deg == pytest.approx(180.0)
    _set_particles(pf, [[-2.0, -2.0]], [np.pi / 2 + 0.1], h=[1.0])
    assert pf.estimate().bearing_deg == pytest.approx(-45.0 - np.degrees(0.1))
    assert pf.estimate().sigma_bearing_deg == pytest.approx(0.0)


def _dphi(ca, cb):
    return K_PHASE * (cb - ca)  # measured phi_end - phi_start (eq. 30, phase grows with distance)


def test_move_straight_at_the_tag_recovers_the_step():
    # User 5 m south of the tag facing it, device 0.5 m ahead: |CA| = 4.5; a 1 m step: |CB| = 3.5.
    step = move_step(np.array([[0.0, -5.0]]), np.array([np.pi / 2]), np.array([0.5]), _dphi(4.5, 3.5), LAM)
    assert step[0] == pytest.approx(1.0, abs=1e-9)
    # Walking away from it: |CA| = 5.5, |CB| = 6.5.
    step = move_step(np.array([[0.0, -5.0]]), np.array([-np.pi / 2]), np.array([0.5]), _dphi(5.5, 6.5), LAM)
    assert step[0] == pytest.approx(1.0, abs=1e-9)


def test_move_quadratic_roots():
    k, a = np.array([[3.0, -4.0]]), np.array([0.0])
    # |CA| = 5, cos(CAB) = 0.8; to (3, -2): |CB| = sqrt(13); roots 2 and 6 -> the smaller.
    assert move_step(k, np.array([np.pi / 2]), a, _dphi(5.0, np.sqrt(13.0)), LAM)[0] == pytest.approx(2.0, abs=1e-9)
    # |CB| = 2 is nearer than the closest approach (3): negative discriminant -> closest approach, 4.
    assert move_step(k, np.array([np.pi / 2]), a, _dphi(5.0, 2.0), LAM)[0] == pytest.approx(4.0, abs=1e-9)
    # Walking away while the phase says nearer: both roots negative -> 0.
    away = move_step(np.array([[0.0, -5.0]]), np.array([-np.pi / 2]), a, _dphi(5.0, 4.0), LAM)
    assert away[0] == 0.0
    # Perpendicular to the tag with |CB| < |CA|: closest approach is the start, step 0.
    perp = move_step(np.array([[3.0, 0.0]]), np.array([np.pi / 2]), a, _dphi(3.0, 2.0), LAM)
    assert perp[0] == 0.0
    # Moving away obliquely, |CB| > |CA|: one positive root. From (3,-4) heading -y 2 m: |CB| = sqrt(45).
    obl = move_step(k, np.array([-np.pi / 2]), a, _dphi(5.0, np.sqrt(45.0)), LAM)
    assert obl[0] == pytest.approx(2.0, abs=1e-9)


def test_resampling_eq36_37_like_fig12():
    h = np.array([0.1, 0.2, 0.05, 0.25, 0.4])  # C_df = 0.1, 0.3, 0.35, 0.6, 1.0
    r = np.array([0.05, 0.32, 0.7, 0.95, 0.3])
    np.testing.assert_array_equal(resample_indices(h, r), [0, 2, 4, 4, 1])
    # Rounding: C_df(M) slightly below 1 still maps r = 1 to the last particle.
    assert resample_indices(np.array([0.3, 0.3, 0.4 - 1e-12]), np.array([1.0]))[0] == 2


def test_jitter_statistics_eq38_43():
    p = ParticleFilterOptions(n_particles=20000)
    pf = ParticleFilter(p, seed=5)
    m = p.n_particles
    h = np.full(m, 1e-12)
    h[7] = 1.0
    h /= h.sum()
    _set_particles(pf, np.tile([1.0, 2.0], (m, 1)) + np.arange(m)[:, None], np.arange(m) * 0.001, np.full(m, 0.5), h=h)
    pf.resample()
    assert np.mean(pf.k_xy[:, 0] == 0) == 0.0
    np.testing.assert_allclose(pf.k_xy.mean(axis=0), [8.0, 9.0], atol=0.005)
    np.testing.assert_allclose(pf.k_xy.std(axis=0), [0.05, 0.05], rtol=0.03)
    np.testing.assert_allclose(pf.heading, 0.007)  # eq. (40): no heading jitter at resampling
    assert pf.radius.mean() == pytest.approx(0.5, abs=0.002) and pf.radius.std() == pytest.approx(0.05, rel=0.03)
    np.testing.assert_allclose(pf.w, h[7])  # eq. (43): w = h of the parent
    heading = pf.heading.copy()
    pf.turn(np.radians(30.0))  # eqs. (28)-(29)
    d = pf.heading - heading
    assert np.mean(d) == pytest.approx(np.radians(30.0), abs=0.002)
    assert np.std(d) == pytest.approx(np.radians(3.0), rel=0.03)


def test_prior_targets_in_front_box():
    pf = ParticleFilter(ParticleFilterOptions(n_particles=5000), seed=1)
    # The target in each particle's user frame lies in [-10, 10] x [0, 20].
    rel = -pf.k_xy
    ang = pf.heading - np.pi / 2
    x = np.cos(-ang) * rel[:, 0] - np.sin(-ang) * rel[:, 1]
    y = np.sin(-ang) * rel[:, 0] + np.cos(-ang) * rel[:, 1]
    assert x.min() >= -10 - 1e-9 and x.max() <= 10 + 1e-9 and y.min() >= -1e-9 and y.max() <= 20 + 1e-9
    assert 0.3 <= pf.radius.min() and pf.radius.max() <= 0.7


def test_subsample_takes_n_reads_of_largest_run():
    syn = synthetic_handheld(frequencies_hz=(866.3e6, 866.9e6, 867.5e6))
    scan = build_session(syn.reads, syn.yaw, syn.commands, epc=EPC).scans[0]
    phase, rot, lam = subsample_scan(scan, 20)
    assert phase.size == 20 and np.unique(lam).size == 1
    big = scan.largest_run()
    assert rot[0] == scan.rot_rad[big[0]] and rot[-1] == scan.rot_rad[big[-1]]


def _walk_session(seed=0):
    syn = synthetic_handheld(target_xy=(0.6, 5.0), turns_deg=(-7.0, 0.0, 0.0, 0.0), steps_m=(1.0, 1.0, 1.0, 1.0),
                             phase_sigma=0.1, yaw_sigma_deg=1.0, seed=seed)
    return syn, build_session(syn.reads, syn.yaw, syn.commands, epc=EPC)


def test_deterministic_for_a_seed():
    _, session = _walk_session()
    a, ta = run_particle_filter(session, seed=3)
    b, tb = run_particle_filter(session, seed=3)
    c, _ = run_particle_filter(session, seed=4)
    assert [e.to_json() for e in a] == [e.to_json() for e in b] and ta.to_json() == tb.to_json()
    assert [e.to_json() for e in a] != [e.to_json() for e in c]


def _final_errors(syn, session, params, seeds):
    errors_b, errors_d = [], []
    for seed in seeds:
        estimates, target = run_particle_filter(session, params, seed=seed)
        assert len(estimates) == 5 and target.frame == "first_scan"
        truth = syn.target_xy - syn.user_xy[-1]
        true_bearing = np.degrees(np.arctan2(truth[1], truth[0]) - syn.user_heading[-1])
        errors_b.append(abs(estimates[-1].bearing_deg - true_bearing))
        errors_d.append(abs(estimates[-1].distance_m - np.linalg.norm(truth)))
    return np.median(errors_b), np.median(errors_d)


def test_bearing_converges_when_walking_at_the_tag():
    syn, session = _walk_session(seed=1)
    bearing_error, _ = _final_errors(syn, session, ParticleFilterOptions(), range(6))
    assert bearing_error < 5.0


def test_distance_converges_when_the_radius_is_known():
    # With the radius fixed at the truth (no radius ambiguity) and a dense prior, the SCAN
    # weights resolve the distance as the user approaches.
    syn, session = _walk_session(seed=1)
    params = ParticleFilterOptions(n_particles=10000, radius_prior_m=(0.5, 0.5), s_a_m=0.0)
    _, distance_error = _final_errors(syn, session, params, range(4))
    assert distance_error < 0.6


def test_move_at_the_tag_carries_no_range_information():
    # Particles on the bearing line at any distance get the true step: why the published PF's
    # distance does not improve while the user walks straight at the tag.
    distances = np.array([2.0, 5.0, 9.0, 15.0])
    k = np.stack([np.zeros(4), -distances], axis=1)
    step = move_step(k, np.full(4, np.pi / 2), np.full(4, 0.5), _dphi(4.5, 3.5), LAM)
    np.testing.assert_allclose(step, 1.0, atol=1e-9)


def test_streaming_api_matches_batch():
    _, session = _walk_session()
    pf = ParticleFilter(ParticleFilterOptions(), seed=9)
    streamed = []
    for it in session:
        streamed.append(pf.scan(it.scan))
        if it.turn is not None:
            pf.turn(it.turn.turn_rad)
        if it.move is not None:
            pf.move(it.move)
    batch, _ = run_particle_filter(session, seed=9)
    assert [e.to_json() for e in streamed] == [e.to_json() for e in batch]
    assert pf.finished(streamed[-1]) is False


def test_resampling_needs_a_scan_first():
    with pytest.raises(EstimationError, match="no SCAN yet"):
        ParticleFilter(ParticleFilterOptions(n_particles=10)).resample()


def test_a_scan_without_a_fittable_run_is_prediction_only():
    # Issue 13: the paper says nothing of weak SCANs; one without a run of MIN_FIT_READS reads
    # weighs nothing (no measurement update) and reports from the weights the last update left.
    syn = synthetic_handheld(turns_deg=(10.0,), steps_m=(1.0,))
    scans = build_session(syn.reads, syn.yaw, syn.commands, epc=EPC).scans
    two = np.arange(2)
    sparse = replace(scans[1], reads=scans[1].reads.select(two), phase_rad=scans[1].phase_rad[two],
                     run=scans[1].run[two], rot_rad=scans[1].rot_rad[two], weak=True)
    pf = ParticleFilter(ParticleFilterOptions(n_particles=300), seed=1)
    first = pf.scan(replace(sparse, index=0))
    assert first.weak and not first.located and pf.h is None and pf.k_first is not None
    updated = pf.scan(scans[0])
    assert not updated.weak and updated.located
    pf.resample()
    k_xy, w = pf.k_xy.copy(), pf.w.copy()
    weak = pf.scan(sparse)
    assert weak.weak and weak.located
    np.testing.assert_array_equal(pf.k_xy, k_xy)  # no update, no resampling
    np.testing.assert_allclose(pf.h, w / w.sum())
    assert weak.to_json() == {**pf.estimate(1, int(sparse.t_end_ns)).to_json(), "weak": True}
