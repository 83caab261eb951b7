"""The fixed-antenna factor-graph tracker on short simulated recordings."""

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
    with pytest.raises(EstimationError, match="speed"):
        next(track_live(path, model=ExactHyperbolaSolver(sim.truth.geometry), realtime=True, speed=0.0))
