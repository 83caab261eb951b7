"""The fixed-antenna factor-graph tracker on short simulated recordings."""

from dataclasses import replace

import numpy as np
import pytest

from fg_rfid.errors import EstimationError, RecordingError
from fg_rfid.fixed.factor_graph import (
    ExactHyperbolaSolver,
    FactorGraphTracker,
    PhaseOffsetCalibration,
    track_factor_graph,
)
from fg_rfid.fixed.streaming import track_live
from fg_rfid.recording import READS, RecordingWriter
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import wrap_to_pi
from fg_rfid.sim.fixed import simulate_fixed


def _errors(result, truth):
    t, xy = result.as_arrays()
    return np.linalg.norm(xy - truth.position_at(t)[:, :2], axis=1)


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    path = tmp_path_factory.mktemp("fg") / "straight.mcap"
    sim = simulate_fixed("straight", 2, out=path, duration_s=15.0)
    return path, sim


def test_straight_path_is_tracked_to_centimetres(straight):
    path, sim = straight
    result = track_factor_graph(path, model=ExactHyperbolaSolver(sim.truth.geometry))
    assert result.method == "fg" and result.epc == sim.truth.target_epc
    t, _ = result.as_arrays()
    assert np.all(np.diff(t) > 0)
    # at least one position per second of reads (CONTRACT.md, track --json)
    assert np.all(np.diff(t) <= 1e9)
    errors = _errors(result, sim.truth)
    assert errors.mean() < 0.03
    sigmas = np.array([[p.sigma_x, p.sigma_y] for p in result.positions], dtype=float)
    assert np.all(sigmas > 0) and np.all(np.isfinite(sigmas))
    assert np.median(sigmas) < 0.1
    doc = result.to_json()
    assert set(doc["positions"][0]) == {"t_ns", "x", "y", "sigma_x", "sigma_y"}


def test_reference_tags_recover_injected_offsets():
    sim = simulate_fixed("straight", 4, duration_s=8.0, random_offsets=True, reference_tags=2, channel_plan="etsi")
    reads = TagReads.from_messages(sim.messages[READS])
    calibration = PhaseOffsetCalibration(sim.setup.reference_tags, sim.truth.geometry.antennas)
    calibration.add(reads)
    found = calibration.offsets()
    assert found, "the reference tags were read on no channel"
    for (port, f), offset in found.items():
        assert abs(wrap_to_pi(offset - sim.truth.offsets_rad[(port, f)])) < 0.1
    # without reference tags the offsets are taken as calibrated
    assert PhaseOffsetCalibration(None, sim.truth.geometry.antennas).offset(1, 866.9e6) == 0.0


def test_tracking_with_random_offsets_needs_the_reference_tags(tmp_path):
    path = tmp_path / "offsets.mcap"
    sim = simulate_fixed("straight", 5, out=path, duration_s=12.0, random_offsets=True, reference_tags=1)
    result = track_factor_graph(path, model=ExactHyperbolaSolver(sim.truth.geometry))
    assert _errors(result, sim.truth).mean() < 0.05


def test_streaming_estimate_matches_the_offline_solution(straight):
    path, sim = straight
    model = ExactHyperbolaSolver(sim.truth.geometry)
    offline = track_factor_graph(path, model=model)
    reads = TagReads.from_messages(sim.messages[READS])
    tracker = FactorGraphTracker(sim.setup, sim.truth.target_epc, model=model)
    seen = []
    for lo in range(0, len(reads), 37):  # odd chunks: intervals must not depend on them
        seen.extend(tracker.push(reads.select(slice(lo, lo + 37))))
    seen.extend(tracker.flush())
    assert tracker.tracking and seen
    now = tracker.estimate()
    assert now.covariance.shape == (2, 2) and np.all(np.linalg.eigvalsh(now.covariance) > 0)
    last = offline.positions[-1]
    assert now.t_ns == last.t_ns
    assert np.hypot(now.x - last.x, now.y - last.y) < 1e-3
    smoothed = tracker.smoothed()
    assert len(smoothed) == len(offline.positions)
    assert np.allclose([p.x for p in smoothed], [p.x for p in offline.positions], atol=1e-3)


def test_live_replay_keeps_time_order_and_pace(straight):
    path, sim = straight
    clock = [0.0]
    waits = []

    def sleep(seconds):
        waits.append(seconds)
        clock[0] += seconds

    points = list(track_live(path, model=ExactHyperbolaSolver(sim.truth.geometry), realtime=True, speed=4.0,
                             clock=lambda: clock[0], sleep=sleep))
    t = np.array([p.t_ns for p in points])
    assert np.all(np.diff(t) > 0) and len(points) > 100
    assert waits and min(waits) > 0
    # the replay took the recording's duration over the speed factor (the tracker's own time is
    # not on this fake clock)
    assert clock[0] == pytest.approx((t[-1] - t[0]) * 1e-9 / 4.0, rel=0.1)
    assert points[-1].sigma_x is not None


def test_point3_states_estimate_a_tag_above_the_antennas(tmp_path):
    # the antennas at 1 m, the tag carried at 1.3 m (the setup's tag plane)
    path = tmp_path / "above.mcap"
    sim = simulate_fixed("straight", 2, out=path, duration_s=15.0, antenna_height_m=1.0, tag_height_m=1.3)
    model = ExactHyperbolaSolver(sim.truth.geometry)
    flat = track_factor_graph(path, model=model)
    result = track_factor_graph(path, model=model, state_dim=3)
    assert len(result.positions) == len(flat.positions)
    assert _errors(result, sim.truth).mean() < min(0.03, _errors(flat, sim.truth).mean() + 0.005)
    t, _ = result.as_arrays()
    z = np.array([p.z for p in result.positions])
    sigma_z = np.array([p.sigma_z for p in result.positions])
    assert np.all(sigma_z > 0)
    assert np.all(np.abs(z - sim.truth.position_at(t)[:, 2]) < 3.0 * sigma_z)
    assert result.positions[0].covariance.shape == (2, 2)
    doc = result.to_json()["positions"][0]
    assert set(doc) == {"t_ns", "x", "y", "sigma_x", "sigma_y", "z", "sigma_z"} and doc["z"] == pytest.approx(z[0])


def test_point3_height_is_unobservable_at_the_antennas_height(straight):
    # every antenna and the tag at 1 m: the range is flat in z there, only the height prior
    # holds it (pooled over neighbouring states), and x, y come out as with Point2 states
    path, sim = straight
    model = ExactHyperbolaSolver(sim.truth.geometry)
    flat = track_factor_graph(path, model=model)
    result = track_factor_graph(path, model=model, state_dim=3, height_sigma_m=0.5)
    _, xy = result.as_arrays()
    assert np.allclose(xy, flat.as_arrays()[1], atol=1e-3)
    sigma_xy = np.array([[p.sigma_x, p.sigma_y] for p in result.positions])
    sigma_z = np.array([p.sigma_z for p in result.positions])
    assert np.all(sigma_z > 0.1) and np.all(sigma_z > 5.0 * sigma_xy.max(axis=1))
    assert np.allclose([p.z for p in result.positions], sim.truth.geometry.tag_height_m, atol=0.05)


def _reference_dwells(interval, wrap, phase_sigma):
    """Dwell velocities one dwell at a time: each antenna's reads, cut at carrier changes and
    gaps of 15 ms, unwrapped, and the slope of phase over time."""
    alpha, rate, sigma = [], [], []
    for port in np.unique(interval.port):
        index = np.flatnonzero(interval.port == port)
        cuts = np.flatnonzero((np.diff(interval.t_ns[index]) > 15e6) | (np.diff(interval.freq_key[index]) != 0)) + 1
        for dwell in np.split(index, cuts):
            t = (interval.t_ns[dwell] - interval.t_ns[dwell[0]]) * 1e-9
            if dwell.size < 2 or t[-1] < 0.008:
                continue
            phase = np.unwrap(interval.phase_rad[dwell], period=wrap)
            spread = np.sum((t - t.mean()) ** 2)
            kappa = interval.kappa[dwell[0]]
            alpha.append(interval.alpha[dwell].mean())
            rate.append(np.sum((t - t.mean()) * (phase - phase.mean())) / spread / kappa)
            sigma.append(1.5 * phase_sigma / (kappa * np.sqrt(spread)))
    return np.array(alpha), np.array(rate), np.array(sigma)


@pytest.mark.parametrize("wrap", [2 * np.pi, np.pi])
def test_dwell_velocities_match_one_dwell_at_a_time(straight, wrap):
    _, sim = straight
    reads = TagReads.from_messages(sim.messages[READS])
    reads = reads.select(reads.epc == sim.truth.target_epc)
    tracker = FactorGraphTracker(sim.setup, sim.truth.target_epc, model=ExactHyperbolaSolver(sim.truth.geometry))
    tracker.wrap_rad = wrap
    tracker._origin_ns = int(reads.t_ns[0])
    step = (reads.t_ns - reads.t_ns[0]) // tracker._dt_ns
    dwells = 0
    for k in range(0, int(step[-1]), 3):
        part = reads.select(step == k)
        part.phase_rad = np.mod(part.phase_rad, wrap)
        interval = tracker._interval(k, part)
        alpha, rate, sigma = _reference_dwells(interval, wrap, tracker.options.phase_sigma_rad)
        assert np.allclose(interval.burst_alpha, alpha) and np.allclose(interval.burst_rate, rate, atol=1e-9)
        assert np.allclose(interval.burst_sigma, sigma)
        dwells += alpha.size
    assert dwells > 50


def test_fixed_lag_keeps_the_solver_bounded():
    sim = simulate_fixed("human", 6, duration_s=45.0)
    reads = TagReads.from_messages(sim.messages[READS])
    tracker = FactorGraphTracker(sim.setup, sim.truth.target_epc, model=ExactHyperbolaSolver(sim.truth.geometry),
                                 lag_s=10.0, keep_history=False, compute_covariance=False)
    sizes = []
    step = int(1e9)
    t0 = int(reads.t_ns[0])
    for lo in range(t0, int(reads.t_ns[-1]), step):
        tracker.push(reads.select((reads.t_ns >= lo) & (reads.t_ns < lo + step)))
        sizes.append(tracker.num_variables)
    assert tracker.tracking
    # after one lag the window holds about a lag's states, segments and nothing more
    late = np.array(sizes[15:])
    assert late.max() < 1.5 * np.median(late)
    assert late.max() < 600


def test_unknown_epc_and_empty_recordings_are_recording_errors(tmp_path, straight):
    path, sim = straight
    with pytest.raises(RecordingError, match="never read"):
        track_factor_graph(path, epc="ABCDEF", model=ExactHyperbolaSolver(sim.truth.geometry))
    empty = tmp_path / "empty.mcap"
    with RecordingWriter(empty, sim.setup) as writer:
        writer.declare(READS)
    with pytest.raises(RecordingError, match="rfid/reads"):
        track_factor_graph(empty, model=ExactHyperbolaSolver(sim.truth.geometry))


def test_reads_that_never_make_a_track_are_an_estimation_error(tmp_path, straight):
    _, sim = straight
    one_antenna = [m for m in sim.messages[READS] if m["antenna"] == 1]
    path = tmp_path / "one-antenna.mcap"
    with RecordingWriter(path, sim.setup) as writer:
        writer.declare(READS)
        for message in one_antenna:
            writer.write(READS, message)
    with pytest.raises(EstimationError, match="never supported a track"):
        track_factor_graph(path, model=ExactHyperbolaSolver(sim.truth.geometry))


def test_bad_options_are_estimation_errors(straight):
    path, sim = straight
    with pytest.raises(EstimationError, match="unknown factor-graph option"):
        track_factor_graph(path, model=ExactHyperbolaSolver(sim.truth.geometry), state_rate=10)
    with pytest.raises(EstimationError, match="lag_s"):
        track_factor_graph(path, model=ExactHyperbolaSolver(sim.truth.geometry), lag_s=1.0)
    with pytest.raises(EstimationError, match="state_dim"):
        track_factor_graph(path, model=ExactHyperbolaSolver(sim.truth.geometry), state_dim=4)
    with pytest.raises(EstimationError, match="speed"):
        next(track_live(path, model=ExactHyperbolaSolver(sim.truth.geometry), realtime=True, speed=0.0))


def _window_problem(state_dim, seed=3, **sim_options):
    """A tracker's batch problem over 1.2 s of simulated reads, seeded off the truth."""
    sim = simulate_fixed("straight", seed, duration_s=4.0, **sim_options)
    reads = TagReads.from_messages(sim.messages[READS])
    reads = reads.select(reads.epc == sim.truth.target_epc)
    tracker = FactorGraphTracker(sim.setup, sim.truth.target_epc, model=ExactHyperbolaSolver(sim.truth.geometry),
                                 state_dim=state_dim)
    tracker.calibration.add(TagReads.from_messages(sim.messages[READS]))
    tracker._origin_ns = int(reads.t_ns[0])
    step = (reads.t_ns - reads.t_ns[0]) // tracker._dt_ns
    intervals = []
    for k in range(5, 17):
        interval = tracker._interval(k, reads.select(step == k))
        tracker._segmenter.assign(interval)
        intervals.append(interval)
    window = tracker._window(1, intervals)
    rng = np.random.default_rng(seed)
    times = np.array([tracker._t(k) for k in range(5, 18)])
    positions = sim.truth.position_at(times)[:, :state_dim] + rng.normal(0.0, 0.01, (times.size, state_dim))
    velocities = np.full((times.size, state_dim), 0.3) * (np.arange(state_dim) < 2)
    return tracker, window, tracker._window_graph(window, positions, velocities)


@pytest.mark.parametrize("state_dim", [2, 3])
@pytest.mark.parametrize("iterations", [0, 5])
@pytest.mark.parametrize("sim_options", [{}, {"scatterers": 3, "random_offsets": True, "reference_tags": 1}])
def test_window_solution_is_gtsam_levenberg_marquardt(state_dim, iterations, sim_options):
    """The dense window solver takes GTSAM's Levenberg-Marquardt steps: the same solution and
    cost, to rounding, as GTSAM's optimizer on the same factors (with their Python callbacks)."""
    from fg_rfid.fixed import factor_graph as fg

    import gtsam

    _, window, batch = _window_problem(state_dim, **sim_options)
    assert any(iv.links for iv in window.intervals) or sim_options
    x, cost = fg._optimize(batch, iterations)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations or fg._WINDOW_ITERATIONS)
    params.setRelativeErrorTol(fg._WINDOW_RELATIVE_TOL)
    optimizer = gtsam.LevenbergMarquardtOptimizer(batch.factor_graph(), window.values(batch.x0), params)
    result = optimizer.optimize()
    expected = np.concatenate([
        np.atleast_1d(result.atDouble(key) if chr(gtsam.Symbol(key).chr()) == "c" else result.atVector(key))
        for key in window.keys
    ])
    assert cost == pytest.approx(optimizer.error(), rel=1e-9)
    assert np.allclose(x, expected, atol=1e-8)
    assert not np.allclose(x, batch.x0, atol=1e-6)


def test_turned_velocity_is_the_kalman_update():
    """The compiled update of a state's initial velocity against its numpy form, with the dwells
    of one interval or two, and the speed limit."""
    sim = simulate_fixed("straight", 2, duration_s=3.0)
    reads = TagReads.from_messages(sim.messages[READS])
    reads = reads.select(reads.epc == sim.truth.target_epc)
    tracker = FactorGraphTracker(sim.setup, sim.truth.target_epc, model=ExactHyperbolaSolver(sim.truth.geometry))
    tracker._origin_ns = int(reads.t_ns[0])
    step = (reads.t_ns - reads.t_ns[0]) // tracker._dt_ns
    intervals = [tracker._interval(k, reads.select(step == k)) for k in range(int(step[-1]))]
    a, b = next((a, b) for a, b in zip(intervals, intervals[1:]) if a.burst_alpha.size > 1 and b.burst_alpha.size)
    p, v = np.array([1.0, 2.0]), np.array([0.3, -0.2])

    def reference(intervals):
        t_state = tracker._t(intervals[0].k + 1)
        los = np.append(p, tracker._plane_z) - np.concatenate([iv.burst_xyz for iv in intervals])
        u = los[:, :2] / np.linalg.norm(los, axis=1)[:, None]
        away = np.concatenate([(tracker._t(iv.k) + iv.burst_alpha * tracker._dt_ns - t_state) * 1e-9
                               for iv in intervals])
        var = np.concatenate([iv.burst_sigma for iv in intervals]) ** 2 + (5.0 * away) ** 2
        rate = np.concatenate([iv.burst_rate for iv in intervals])
        pu = 1.0 * u
        turned = v + pu.T @ np.linalg.solve(pu @ u.T + np.diag(var), rate - u @ v)
        return turned if turned @ turned <= 4.0 else v

    for intervals in ([a], [a, b]):
        assert np.allclose(tracker._turned_velocity(intervals, p, v), reference(intervals), rtol=1e-12, atol=1e-14)
    fast = replace(a, burst_rate=a.burst_rate + 50.0)
    assert np.array_equal(tracker._turned_velocity([fast], p, v), v)
