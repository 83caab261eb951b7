"""The handheld factor graph (fg_rfid.handheld.factor_graph.HandheldGraph) on simulated sessions."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from fg_rfid.errors import EstimationError, SessionError
from fg_rfid.handheld.factor_graph import HandheldGraph, HandheldGraphOptions, locate_factor_graph, run_session
from fg_rfid.handheld.locate import locate_session
from fg_rfid.handheld.session import Iteration, session_from_messages
from fg_rfid.sim.handheld import HandheldWorld, simulate_handheld


@lru_cache(maxsize=4)
def _walk(scenario: str = "exp2c", seed: int = 2):
    """A simulated walk with multipath and frequency hopping, and its session."""
    sim = simulate_handheld(scenario, seed, channel_plan="fcc", scatterers=6)
    return sim, session_from_messages(sim.messages, sim.setup.phase_wrap_rad, sim.setup.target_epc)


@lru_cache(maxsize=2)
def _streamed(window: int | None):
    _, session = _walk()
    return run_session(session, HandheldGraphOptions(window_scans=window))


def test_simple_walk_ends_close_with_positive_sigma() -> None:
    sim, session = _walk()
    result = locate_factor_graph(session)
    assert result.method == "fg" and result.mode == "handheld"
    assert len(result.estimates) == len(session.scans)
    final, truth = result.estimates[-1], sim.truth.scans[-1]
    assert abs(final.distance_m - truth.distance_m) < 0.3
    assert abs(final.bearing_deg - truth.bearing_deg) < 8.0
    for est in result.estimates:
        assert est.sigma_distance_m > 0 and est.sigma_bearing_deg > 0
        assert est.covariance.shape == (2, 2) and np.all(np.linalg.eigvalsh(est.covariance) > 0)
    tx, ty = sim.truth.target_in_first_scan_frame()
    assert result.target.frame == "first_scan"
    assert math.hypot(result.target.x - tx, result.target.y - ty) < 1.0
    assert result.target.sigma_x > 0 and result.target.sigma_y > 0
    assert result.runtime_s > 0
    json.dumps(result.to_json(), allow_nan=False)


def test_locate_dispatch_and_recording_path(tmp_path) -> None:
    sim, session = _walk()
    path = tmp_path / "walk.mcap"
    sim.write(path)
    from_file = locate_factor_graph(path)
    dispatched = locate_session(session, "fg")
    assert [e.scan for e in from_file.estimates] == [e.scan for e in dispatched.estimates]
    assert from_file.estimates[-1].distance_m == pytest.approx(dispatched.estimates[-1].distance_m, abs=1e-6)


def test_target_to_the_left_has_a_positive_bearing() -> None:
    for tag_x, sign in ((-1.6, 1.0), (1.6, -1.0)):
        world = HandheldWorld(5, tag_xy=(tag_x, 2.6), options=None, name="sign")
        world.wait(0.5)
        world.scan(45.0)
        session = session_from_messages(world.messages, world.options.phase_wrap_rad, world.target_epc)
        estimate = HandheldGraph().add_scan(session.scans[0], session.yaw)
        true_bearing = world.commands[-1].bearing_deg
        assert math.copysign(1.0, true_bearing) == sign
        assert math.copysign(1.0, estimate.bearing_deg) == sign
        assert abs(estimate.bearing_deg - true_bearing) < 6.0


def test_incremental_estimate_matches_batch_on_the_first_scans() -> None:
    """After SCAN k the streaming graph (old factors summarised by their marginal) gives about
    what a batch solve of the first k SCANs with every factor live gives."""
    _, session = _walk()
    streamed = _streamed(2)
    for k in (2, len(session.scans) - 1):
        batch = run_session(replace(session, iterations=session.iterations[:k] + [Iteration(session.iterations[k].scan)]),
                            HandheldGraphOptions(window_scans=None))
        a, b = streamed.estimates[k], batch.estimates[-1]
        assert a.scan == b.scan == k
        assert a.distance_m == pytest.approx(b.distance_m, rel=0.05, abs=0.05)
        assert abs(a.bearing_deg - b.bearing_deg) < 1.0
        assert a.sigma_distance_m == pytest.approx(b.sigma_distance_m, rel=0.3)


def test_robust_loss_resists_a_stretch_of_outliers() -> None:
    _, session = _walk()
    k = 3
    clean = run_session(replace(session, iterations=session.iterations[:k] + [Iteration(session.iterations[k].scan)]))
    scan = session.iterations[k].scan
    rng = np.random.default_rng(0)
    phase = scan.reads.phase_rad.copy()
    outliers = slice(len(phase) // 3, len(phase) // 3 + 15)
    phase[outliers] = np.mod(phase[outliers] + rng.uniform(0.5 * np.pi, 1.5 * np.pi, 15), 2 * np.pi)
    corrupted = replace(scan, reads=replace(scan.reads, phase_rad=phase))
    dirty = run_session(replace(session, iterations=session.iterations[:k] + [Iteration(corrupted)]))
    a, b = clean.estimates[-1], dirty.estimates[-1]
    assert abs(a.distance_m - b.distance_m) < max(0.1, 0.5 * a.sigma_distance_m)
    assert abs(a.bearing_deg - b.bearing_deg) < max(1.0, 0.5 * a.sigma_bearing_deg)


def test_no_scan_is_a_clear_error_and_an_empty_scan_has_no_estimate() -> None:
    _, session = _walk()
    with pytest.raises(SessionError, match="no SCAN"):
        run_session(replace(session, iterations=[]))
    scan = session.scans[0]
    empty = replace(scan, reads=scan.reads.select(np.zeros(len(scan), dtype=bool)),
                    phase_rad=np.zeros(0), run=np.zeros(0, dtype=np.int64), rot_rad=np.zeros(0))
    # Issue 13: an empty first SCAN used to raise; it is a weak SCAN with no estimate yet.
    graph = HandheldGraph()
    estimate = graph.add_scan(empty, session.yaw)
    assert estimate.weak and not estimate.located and estimate.to_json()["distance_m"] is None
    with pytest.raises(EstimationError, match="no SCAN could be fitted"):
        graph.target()
    with pytest.raises(SessionError, match="before the first SCAN"):
        HandheldGraph().add_turn(session.turns[0], session.yaw)
    with pytest.raises(EstimationError, match="unknown factor-graph option"):
        locate_factor_graph(session, no_such_option=1)


def test_a_tag_below_the_device_gives_its_horizontal_distance() -> None:
    """Issue 13: with the tag 0.4 m below the antenna, the default graph (the height estimated,
    as its square) reports the horizontal distance; a plane model reads the extra range as
    distance and ends too far."""
    sim = simulate_handheld("exp2c", 20, channel_plan="etsi", scatterers=6, tag_height_offset_m=-0.4)
    session = session_from_messages(sim.messages, sim.setup.phase_wrap_rad, sim.setup.target_epc)
    truth = sim.truth.scans[-1].distance_m
    with_height = locate_factor_graph(session)
    assert abs(with_height.estimates[-1].distance_m - truth) < 0.1
    assert with_height.target.z is not None and 0.0 <= with_height.target.z < 0.8
    plane = locate_factor_graph(session, estimate_height=False)
    assert plane.estimates[-1].distance_m - truth > 0.3
