"""The constant-velocity Kalman filter and its smoother (fg_rfid.fixed.kalman)."""

import numpy as np

from fg_rfid.fixed.kalman import ConstantVelocityKalman, kalman_track
from tests.fixed.synthetic import NS


def _constant_velocity(n=200, dt=0.1, noise=0.1, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    truth = np.stack([0.5 + 0.4 * t, 1.0 + 0.2 * t], axis=1)
    return (t * NS).astype(np.int64), truth, truth + noise * rng.standard_normal(truth.shape)


def test_kalman_tracks_constant_velocity_better_than_its_measurements():
    t_ns, truth, z = _constant_velocity()
    times, xy, cov = kalman_track(t_ns, z, position_sigma_m=0.1, accel_sigma_m_s2=0.05)
    np.testing.assert_array_equal(times, t_ns)
    half = slice(100, None)
    measured = np.sqrt(np.mean(np.sum((z - truth)[half] ** 2, axis=1)))
    filtered = np.sqrt(np.mean(np.sum((xy - truth)[half] ** 2, axis=1)))
    assert filtered < 0.5 * measured
    # the reported sigma is consistent with the actual error
    assert 0.3 < filtered / np.sqrt(np.mean(cov[half, 0, 0] + cov[half, 1, 1])) < 3.0
    _, smoothed, cov_s = kalman_track(t_ns, z, position_sigma_m=0.1, accel_sigma_m_s2=0.05, rts=True)
    rts = np.sqrt(np.mean(np.sum((smoothed - truth) ** 2, axis=1)))
    kf_all = np.sqrt(np.mean(np.sum((xy - truth) ** 2, axis=1)))
    assert rts < kf_all
    assert np.all(cov_s[:, 0, 0] <= cov[:, 0, 0] + 1e-12)


def test_kalman_converges_on_exact_measurements_and_estimates_velocity():
    t_ns, truth, _ = _constant_velocity(n=100)
    kf = ConstantVelocityKalman(0.05, 0.1, 1.0)
    kf.initialize(truth[0])
    for k in range(1, 100):
        kf.predict((t_ns[k] - t_ns[k - 1]) * 1e-9)
        kf.update(truth[k])
    np.testing.assert_allclose(kf.x[:2], truth[-1], atol=1e-3)
    np.testing.assert_allclose(kf.x[2:], [0.4, 0.2], atol=1e-2)


def test_kalman_predicts_between_sparse_measurements_and_holds_before_the_first():
    t_ns, truth, _ = _constant_velocity(n=11, dt=5.0)
    extra = np.arange(-2, 52, 1) * NS
    times, xy, cov = kalman_track(t_ns, truth, extra, position_sigma_m=0.05, accel_sigma_m_s2=0.05)
    assert np.all(np.diff(times) > 0)
    assert set(t_ns) <= set(times) and set(extra) <= set(times)
    before = times < t_ns[0]
    np.testing.assert_allclose(xy[before], np.repeat(xy[~before][:1], before.sum(), axis=0))
    # between measurements the prediction follows the line (the filter learned the velocity)
    mid = (times > 30 * NS) & (times < 50 * NS)
    line = np.stack([0.5 + 0.4 * times[mid] * 1e-9, 1.0 + 0.2 * times[mid] * 1e-9], axis=1)
    assert np.max(np.linalg.norm(xy[mid] - line, axis=1)) < 0.15
    # uncertainty grows away from the measurements
    k_meas = int(np.flatnonzero(times == t_ns[8])[0])
    assert cov[k_meas + 3, 0, 0] > cov[k_meas, 0, 0]
