"""FactorGraphTracker and track_factor_graph on short simulated recordings."""

import numpy as np
import pytest

from fg_rfid.errors import EstimationError, RecordingError
from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver, FactorGraphTracker, track_factor_graph
from fg_rfid.fixed.inputs import open_fixed
from fg_rfid.recording import READS, RecordingWriter
from fg_rfid.recording.types import TagReads
from fg_rfid.sim.fixed import simulate_fixed


def _track(path, model, epc=None, **options):
    return track_factor_graph(open_fixed(path, epc, model), **options)


def _errors(result, truth):
    t, xy = result.as_arrays()
    return np.linalg.norm(xy - truth.position_at(t)[:, :2], axis=1)


def test_straight_path_is_tracked_to_centimetres(straight):
    path, sim = straight
    result = _track(path, model=ExactHyperbolaSolver(sim.truth.geometry))
    assert result.method == "fg" and result.epc == sim.truth.target_epc
    t, _ = result.as_arrays()
    assert np.all(np.diff(t) > 0)
    # at least one position per second of reads (docs/contract.md, track --json)
    assert np.all(np.diff(t) <= 1e9)
    errors = _errors(result, sim.truth)
    assert errors.mean() < 0.03
    sigmas = np.array([[p.sigma_x, p.sigma_y] for p in result.positions], dtype=float)
    assert np.all(sigmas > 0) and np.all(np.isfinite(sigmas))
    assert np.median(sigmas) < 0.1
    doc = result.to_json()
    assert set(doc["positions"][0]) == {"t_ns", "x", "y", "sigma_x", "sigma_y"}


def test_tracking_with_random_offsets_needs_the_reference_tags(tmp_path):
    path = tmp_path / "offsets.mcap"
    sim = simulate_fixed("straight", 5, out=path, duration_s=12.0, random_offsets=True, reference_tags=1)
    result = _track(path, model=ExactHyperbolaSolver(sim.truth.geometry))
    assert _errors(result, sim.truth).mean() < 0.05


def test_streaming_estimate_matches_the_offline_solution(straight):
    path, sim = straight
    model = ExactHyperbolaSolver(sim.truth.geometry)
    offline = _track(path, model=model)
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


def test_point3_states_estimate_a_tag_above_the_antennas(tmp_path):
    # the antennas at 1 m, the tag carried at 1.3 m (the setup's tag plane)
    path = tmp_path / "above.mcap"
    sim = simulate_fixed("straight", 2, out=path, duration_s=15.0, antenna_height_m=1.0, tag_height_m=1.3)
    model = ExactHyperbolaSolver(sim.truth.geometry)
    flat = _track(path, model=model)
    result = _track(path, model=model, state_dim=3)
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
    flat = _track(path, model=model)
    result = _track(path, model=model, state_dim=3, height_sigma_m=0.5)
    _, xy = result.as_arrays()
    assert np.allclose(xy, flat.as_arrays()[1], atol=1e-3)
    sigma_xy = np.array([[p.sigma_x, p.sigma_y] for p in result.positions])
    sigma_z = np.array([p.sigma_z for p in result.positions])
    assert np.all(sigma_z > 0.1) and np.all(sigma_z > 5.0 * sigma_xy.max(axis=1))
    assert np.allclose([p.z for p in result.positions], sim.truth.geometry.tag_height_m, atol=0.05)


def test_unknown_epc_and_empty_recordings_are_recording_errors(tmp_path, straight):
    path, sim = straight
    with pytest.raises(RecordingError, match="never read"):
        _track(path, epc="ABCDEF", model=ExactHyperbolaSolver(sim.truth.geometry))
    empty = tmp_path / "empty.mcap"
    with RecordingWriter(empty, sim.setup) as writer:
        writer.declare(READS)
    with pytest.raises(RecordingError, match="rfid/reads"):
        _track(empty, model=ExactHyperbolaSolver(sim.truth.geometry))


def test_reads_that_never_make_a_track_are_an_estimation_error(tmp_path, straight):
    _, sim = straight
    one_antenna = [m for m in sim.messages[READS] if m["antenna"] == 1]
    path = tmp_path / "one-antenna.mcap"
    with RecordingWriter(path, sim.setup) as writer:
        writer.declare(READS)
        for message in one_antenna:
            writer.write(READS, message)
    with pytest.raises(EstimationError, match="never supported a track"):
        _track(path, model=ExactHyperbolaSolver(sim.truth.geometry))


def test_bad_options_are_estimation_errors(straight):
    path, sim = straight
    with pytest.raises(EstimationError, match="unknown factor-graph option"):
        _track(path, model=ExactHyperbolaSolver(sim.truth.geometry), state_rate=10)
    with pytest.raises(EstimationError, match="lag_s"):
        _track(path, model=ExactHyperbolaSolver(sim.truth.geometry), lag_s=1.0)
    with pytest.raises(EstimationError, match="state_dim"):
        _track(path, model=ExactHyperbolaSolver(sim.truth.geometry), state_dim=4)
