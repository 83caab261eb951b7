"""The published NN + Kalman pipeline (fg_rfid.fixed.nn_kf) and the track() dispatch.

The network is stood in for by an exact solver of eqs. (9)-(10), so these tests check the
pipeline, not a trained model.
"""

import importlib.util
import sys

import numpy as np
import pytest

from fg_rfid.errors import EstimationError, GeometryError
from fg_rfid.fixed import nn_kf
from fg_rfid.fixed.track import track
from fg_rfid.recording import READS, RecordingWriter, Setup
from nn_init.geometry import Area, arrangement
from tests.test_pairs import GEOM, _cycling_reads

NS = 1_000_000_000
T0_NS = 1_700_000_000_300_000_000


class ExactSolver:
    """Stand-in for the network: eqs. (9)-(10) solved by Gauss-Newton from a grid of starts.

    Like the network, it returns a position for any input: of several intersections the one
    inside the area, and for inputs that no point of the area explains wherever the
    iterations end (often outside the area).
    """

    def __init__(self, geometry, iterations=25):
        self.geometry = geometry
        a = geometry.area
        gx, gy = np.meshgrid(np.linspace(a.x_min, a.x_max, 5)[1:-1], np.linspace(a.y_min, a.y_max, 7)[1:-1])
        self.starts = np.stack([gx.ravel(), gy.ravel()], axis=1)
        self.iterations = iterations
        self.calls = 0

    def predict_distance_differences(self, dd):
        self.calls += 1
        g, dd = self.geometry, np.atleast_2d(dd)
        n, s = dd.shape[0], self.starts.shape[0]
        goal = np.repeat(dd, s, axis=0)
        q = np.tile(self.starts, (n, 1))
        h = 1e-6
        for _ in range(self.iterations):
            r = g.distance_differences(q[:, 0], q[:, 1]) - goal
            jx = (g.distance_differences(q[:, 0] + h, q[:, 1]) - g.distance_differences(q[:, 0] - h, q[:, 1])) / (2 * h)
            jy = (g.distance_differences(q[:, 0], q[:, 1] + h) - g.distance_differences(q[:, 0], q[:, 1] - h)) / (2 * h)
            J = np.stack([jx, jy], axis=2)
            jtj = np.einsum("nki,nkj->nij", J, J)
            # Levenberg-Marquardt damping: near a pair's axis J is nearly singular
            mu = 1e-6 + 1e-3 * np.trace(jtj, axis1=1, axis2=2)[:, None, None]
            step = np.linalg.solve(jtj + mu * np.eye(2), -np.einsum("nki,nk->ni", J, r)[..., None])[..., 0]
            q = q + np.clip(step, -1.0, 1.0)
        cost = np.sum((g.distance_differences(q[:, 0], q[:, 1]) - goal) ** 2, axis=1).reshape(n, s)
        q = q.reshape(n, s, 2)
        # the network knows only the area: of two exact intersections, the one inside it
        cost = cost + 1.0 * ~g.area.contains(q[..., 0], q[..., 1])
        return q[np.arange(n), np.argmin(cost, axis=1)]


def _far_walk(t):
    """Back and forth in the far half of the area (no twin points there), about 0.2 m/s."""
    y = 3.0 + 2.0 * np.abs(((t / 10.0) % 2.0) - 1.0)
    return np.stack([0.8 + 0.05 * t, y], axis=1)


# -- Kalman filter ------------------------------------------------------------------------


def _constant_velocity(n=200, dt=0.1, noise=0.1, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    truth = np.stack([0.5 + 0.4 * t, 1.0 + 0.2 * t], axis=1)
    return (t * NS).astype(np.int64), truth, truth + noise * rng.standard_normal(truth.shape)


def test_kalman_tracks_constant_velocity_better_than_its_measurements():
    t_ns, truth, z = _constant_velocity()
    times, xy, cov = nn_kf.kalman_track(t_ns, z, position_sigma_m=0.1, accel_sigma_m_s2=0.05)
    np.testing.assert_array_equal(times, t_ns)
    half = slice(100, None)
    measured = np.sqrt(np.mean(np.sum((z - truth)[half] ** 2, axis=1)))
    filtered = np.sqrt(np.mean(np.sum((xy - truth)[half] ** 2, axis=1)))
    assert filtered < 0.5 * measured
    # the reported sigma is consistent with the actual error
    assert 0.3 < filtered / np.sqrt(np.mean(cov[half, 0, 0] + cov[half, 1, 1])) < 3.0
    _, smoothed, cov_s = nn_kf.kalman_track(t_ns, z, position_sigma_m=0.1, accel_sigma_m_s2=0.05, rts=True)
    rts = np.sqrt(np.mean(np.sum((smoothed - truth) ** 2, axis=1)))
    kf_all = np.sqrt(np.mean(np.sum((xy - truth) ** 2, axis=1)))
    assert rts < kf_all
    assert np.all(cov_s[:, 0, 0] <= cov[:, 0, 0] + 1e-12)


def test_kalman_converges_on_exact_measurements_and_estimates_velocity():
    t_ns, truth, _ = _constant_velocity(n=100)
    kf = nn_kf.ConstantVelocityKalman(0.05, 0.1, 1.0)
    kf.initialize(truth[0])
    for k in range(1, 100):
        kf.predict((t_ns[k] - t_ns[k - 1]) * 1e-9)
        kf.update(truth[k])
    np.testing.assert_allclose(kf.x[:2], truth[-1], atol=1e-3)
    np.testing.assert_allclose(kf.x[2:], [0.4, 0.2], atol=1e-2)


def test_kalman_predicts_between_sparse_measurements_and_holds_before_the_first():
    t_ns, truth, _ = _constant_velocity(n=11, dt=5.0)
    extra = np.arange(-2, 52, 1) * NS
    times, xy, cov = nn_kf.kalman_track(t_ns, truth, extra, position_sigma_m=0.05, accel_sigma_m_s2=0.05)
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


# -- rejection ------------------------------------------------------------------------------


AREA = Area(0.0, 3.0, 0.0, 6.0)


def test_trajectory_leaving_the_area_is_rejected():
    t = np.arange(20) * NS // 10
    inside = np.stack([np.linspace(1, 2, 20), np.linspace(2, 3, 20)], axis=1)
    leaving = inside + np.array([0.0, 3.5])
    good = nn_kf.score_trajectory(t, inside, AREA, 2.0, 0.1, (0, 0))
    bad = nn_kf.score_trajectory(t, leaving, AREA, 2.0, 0.1, (0, -1))
    assert not good.rejected and bad.rejected and bad.outside > 0 and bad.impossible_steps == 0
    assert nn_kf.select_trajectory([bad, good]) == 1


def test_impossible_step_is_rejected():
    t = np.arange(20) * NS // 10
    xy = np.stack([np.full(20, 1.5), np.linspace(2, 3, 20)], axis=1)
    xy[10:, 0] += 0.5  # 0.5 m in 0.1 s: 5 m/s
    jump = nn_kf.score_trajectory(t, xy, AREA, 2.0, 0.1)
    assert jump.rejected and jump.impossible_steps == 1 and jump.outside == 0
    nan = xy.copy()
    nan[3] = np.nan
    assert nn_kf.score_trajectory(t, nan, AREA, 2.0, 0.1).outside == 1


def test_non_logical_positions_reject_a_trajectory():
    # a wrong reading that the network maps to a quiet spot inside the area: inside, no
    # fast step, but its positions do not produce the distance differences it came from
    t = np.arange(20) * NS // 10
    xy = np.stack([np.linspace(1, 1.5, 20), np.linspace(3, 4, 20)], axis=1)
    true_dd = GEOM.distance_differences(xy[:, 0], xy[:, 1])
    wrong_dd = true_dd - np.array([0.1729, 0.0])
    blob = np.tile([[1.4, 2.0]], (20, 1))
    good = nn_kf.score_trajectory(
        t, xy, AREA, 2.0, 0.1, (0, 0), 0.15, nn_kf.hyperbola_mismatch(GEOM, xy, true_dd), 0.005
    )
    bad = nn_kf.score_trajectory(
        t, blob, AREA, 2.0, 0.1, (-1, 0), 0.15, nn_kf.hyperbola_mismatch(GEOM, blob, wrong_dd), 0.005
    )
    assert not good.rejected and good.mismatch_m < 1e-12
    assert bad.rejected and bad.non_logical == 20 and bad.outside == 0 and bad.impossible_steps == 0
    assert nn_kf.select_trajectory([bad, good]) == 1
    assert np.isinf(nn_kf.hyperbola_mismatch(GEOM, np.full((1, 2), np.nan), true_dd[:1])[0])


def test_selection_prefers_fewest_violations_then_smallest_mismatch():
    t = np.arange(5) * NS
    xy = np.stack([np.full(5, 1.0), np.linspace(3, 4, 5)], axis=1)
    a = nn_kf.score_trajectory(t, xy, AREA, 2.0, 0.1, mismatch_m=np.full(5, 0.003), consistency_tolerance_m=0.005)
    b = nn_kf.score_trajectory(t, xy, AREA, 2.0, 0.1, mismatch_m=np.full(5, 0.001), consistency_tolerance_m=0.005)
    c = nn_kf.score_trajectory(t, xy + [0, 3], AREA, 2.0, 0.1, mismatch_m=np.zeros(5), consistency_tolerance_m=0.005)
    assert not a.rejected and not b.rejected and c.rejected
    assert nn_kf.select_trajectory([a, c, b]) == 2
    with pytest.raises(EstimationError):
        nn_kf.select_trajectory([])


# -- the pipeline on synthetic reads --------------------------------------------------------


def test_pipeline_keeps_the_true_candidates_and_tracks_accurately():
    reads = _cycling_reads(_far_walk, 20.0, rate_hz=120.0, noise=0.05, dwell_s=0.03, seed=4)
    model = ExactSolver(GEOM)
    result = nn_kf.run_nn_kf(reads, GEOM, model, nn_kf.NnKfOptions(smoothing="savgol"))
    assert len(result.segments) == 1
    seg = result.segments[0]
    # four combinations of the two readings per pair, where both readings are in bound
    truth_dd = GEOM.distance_differences(*_far_walk(seg.t_ns * 1e-9).T)
    assert len(seg.candidates) == 4
    chosen = seg.candidates[seg.chosen]
    assert not chosen.rejected
    assert sum(not c.rejected for c in seg.candidates) == 1
    err = np.linalg.norm(result.xy - _far_walk(result.t_ns * 1e-9), axis=1)
    assert np.mean(err) < 0.05
    kf_err = np.linalg.norm(result.kf_xy - _far_walk(result.kf_t_ns * 1e-9), axis=1)
    assert np.mean(kf_err) < 0.06
    assert truth_dd.shape == (len(seg.t_ns), 2)


def test_pipeline_with_averaging_reports_every_second():
    reads = _cycling_reads(_far_walk, 21.0, rate_hz=120.0, noise=0.05, dwell_s=0.03, seed=5)
    result = nn_kf.run_nn_kf(reads, GEOM, ExactSolver(GEOM), nn_kf.NnKfOptions(smoothing="average"))
    # one network position per 5 s window
    assert len(result.t_ns) == 5
    seconds = set(((result.kf_t_ns - reads.t_ns[0]) // NS).tolist())
    assert seconds >= set(range(21))
    assert np.all(np.diff(result.kf_t_ns) > 0)


def test_block_average_and_savgol():
    t = np.arange(0, 12 * NS, NS // 10, dtype=np.int64)
    values = np.stack([np.ones(t.size), t * 1e-9], axis=1)
    t_out, v_out = nn_kf.block_average(t, values, 5.0, 0)
    assert len(t_out) == 3
    np.testing.assert_allclose(v_out[:, 0], 1.0)
    np.testing.assert_allclose(v_out[:2, 1], [2.45, 7.45])
    np.testing.assert_allclose(t_out * 1e-9, v_out[:, 1], atol=1e-9)
    quadratic = (t * 1e-9) ** 2
    np.testing.assert_allclose(nn_kf.savgol_smooth(quadratic[:, None], 21)[:, 0], quadratic, atol=1e-9)
    assert nn_kf.savgol_smooth(np.ones((2, 1)), 21).shape == (2, 1)


def test_unknown_options_are_refused():
    with pytest.raises(EstimationError, match="unknown nn-kf option"):
        nn_kf.NnKfOptions.from_options({"smoothin": "savgol"})
    with pytest.raises(EstimationError, match="smoothing"):
        nn_kf.NnKfOptions(smoothing="kalman")
    with pytest.raises(EstimationError, match="positive"):
        nn_kf.NnKfOptions(max_speed_m_s=0.0)


# -- track() --------------------------------------------------------------------------------


def _write_recording(path, reads, simulated, reference=None):
    """A fixed-mode recording of ``reads`` (EPC E1); ``reference``: ``(xyz, reads)`` of a
    static reference tag E2, listed in the setup."""
    g = GEOM.to_dict()
    setup = Setup(
        mode="fixed",
        target_epc="E1",
        antennas=g["antennas"],
        antenna_pairs=g["pairs"],
        area=g["area"],
        tag_height_m=GEOM.tag_height_m,
        reference_tags=None if reference is None else [dict(zip(("epc", "x", "y", "z"), ("E2", *reference[0])))],
        extra={"simulator": "tests"} if simulated else {},
    )
    messages = []
    for epc, tag_reads in [("E1", reads)] + ([] if reference is None else [("E2", reference[1])]):
        for m in tag_reads.to_messages():
            m["t_ns"] += T0_NS
            m["epc"] = epc
            messages.append(m)
    messages.sort(key=lambda m: m["t_ns"])
    with RecordingWriter(path, setup) as out:
        out.declare(READS)
        for m in messages:
            out.write(READS, m)


@pytest.fixture(scope="module")
def recording_with_gap(tmp_path_factory):
    reads = _cycling_reads(_far_walk, 16.0, rate_hz=120.0, noise=0.05, dwell_s=0.03, seed=6)
    # antenna 3 misses the tag for 3 s: no alignment there, the filter predicts
    silent = (reads.antenna == 3) & (reads.t_s > 6.0) & (reads.t_s < 9.0)
    reads = reads.select(~silent)
    path = tmp_path_factory.mktemp("nnkf") / "gap.mcap"
    _write_recording(path, reads, simulated=True)
    return path, reads


@pytest.mark.parametrize("smoothing", [None, "average"])
def test_track_positions_in_time_order_and_at_least_one_per_second(recording_with_gap, smoothing):
    path, reads = recording_with_gap
    options = {} if smoothing is None else {"smoothing": smoothing}
    result = track(path, method="nn-kf", model=ExactSolver(GEOM), **options)
    assert result.method == "nn-kf" and result.epc == "E1" and result.runtime_s > 0
    t, xy = result.as_arrays()
    assert np.all(np.diff(t) > 0)
    read_t = reads.t_ns + T0_NS
    for origin in (int(read_t[0]), 0):
        assert set(((read_t - origin) // NS).tolist()) <= set(((t - origin) // NS).tolist())
    assert np.all(np.isfinite(xy))
    doc = result.to_json()
    assert doc["positions"][0]["sigma_x"] > 0
    truth = _far_walk((t - T0_NS) * 1e-9)
    assert np.mean(np.linalg.norm(xy - truth, axis=1)) < (0.1 if smoothing is None else 0.8)


def test_default_smoothing_follows_the_paper():
    assert nn_kf.default_smoothing(Setup(mode="fixed", extra={"simulator": "fg_rfid.sim.fixed"})) == "savgol"
    assert nn_kf.default_smoothing(Setup(mode="fixed")) == "average"


def test_track_refuses_a_network_of_another_geometry(recording_with_gap):
    path, _ = recording_with_gap
    with pytest.raises(GeometryError):
        track(path, method="nn-kf", model=ExactSolver(arrangement("C")))


def test_track_dispatch_errors(recording_with_gap, monkeypatch):
    path, _ = recording_with_gap
    with pytest.raises(EstimationError, match="unknown tracking method"):
        track(path, method="pf")
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        sys.modules["fg_rfid.fixed.track"].importlib.util,
        "find_spec",
        lambda name, *a: None if name == "fg_rfid.fixed.factor_graph" else real_find_spec(name, *a),
    )
    with pytest.raises(EstimationError, match="factor-graph tracker"):
        track(path, method="fg")


def test_track_calibrates_offsets_from_reference_tags(tmp_path):
    rng = np.random.default_rng(8)
    offsets = {(a, 866.9e6): float(rng.uniform(0, 2 * np.pi)) for a in (1, 2, 3, 4)}
    target = _cycling_reads(_far_walk, 12.0, rate_hz=120.0, noise=0.05, dwell_s=0.03, seed=9, offsets=offsets)
    xyz = (2.0, 2.5, GEOM.tag_height_m)
    def standing(t):
        return np.tile(xyz[:2], (t.size, 1))

    still = _cycling_reads(standing, 12.0, rate_hz=40.0, noise=0.05, dwell_s=0.03, seed=10, offsets=offsets)
    errors = {}
    for name, reference in (("calibrated", (xyz, still)), ("uncalibrated", None)):
        path = tmp_path / f"{name}.mcap"
        _write_recording(path, target, simulated=True, reference=reference)
        t, xy = track(path, method="nn-kf", model=ExactSolver(GEOM)).as_arrays()
        errors[name] = np.mean(np.linalg.norm(xy - _far_walk((t - T0_NS) * 1e-9), axis=1))
    assert errors["calibrated"] < 0.1
    assert errors["uncalibrated"] > 0.3
