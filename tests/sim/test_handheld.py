"""Tests of the handheld simulator (fg_rfid.sim.handheld): format, statistics, scenarios."""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from fg_rfid.recording import COMMAND, READS, TRUTH_TAG_POSITION, TRUTH_USER_POSE, YAW, open_recording
from fg_rfid.signal import phase_model, wrap_to_pi
from fg_rfid.sim import SCENARIOS, HandheldWorld, SimulationError, handheld_world, simulate_handheld


def _phase_residual(sim, wrap_rad: float) -> np.ndarray:
    """Reported phase minus the contract's phase model at the true positions, in [-wrap/2, wrap/2)."""
    reads = sim.messages[READS]
    phase = np.array([m["phase_rad"] for m in reads])
    freq = np.array([m["frequency_hz"] for m in reads])
    distance = np.linalg.norm(sim.truth.reads["device_xyz"] - sim.truth.reads["tag_xyz"], axis=1)
    offset = np.array([sim.truth.offsets_rad[f] for f in freq])
    model = phase_model(distance, freq, offset, wrap_rad)
    scale = 2.0 * math.pi / wrap_rad
    return wrap_to_pi((phase - model) * scale) / scale


@pytest.fixture(scope="module")
def exp2a():
    return simulate_handheld("exp2a", 1)


def test_round_trip_through_mcap(tmp_path, exp2a):
    path = tmp_path / "exp2a.mcap"
    counts = exp2a.write(path)
    rec = open_recording(path)
    rec.require_mode("handheld")
    assert rec.setup.mode == "handheld"
    assert rec.setup.target_epc == exp2a.truth.target_epc
    assert rec.setup.phase_wrap_rad == pytest.approx(2 * math.pi)
    assert counts == {topic: len(msgs) for topic, msgs in exp2a.messages.items()}
    for topic in (READS, YAW, COMMAND, TRUTH_USER_POSE, TRUTH_TAG_POSITION):
        assert [m for _, m in rec.messages([topic])] == exp2a.messages[topic]
    reads = rec.reads(exp2a.truth.target_epc)
    np.testing.assert_array_equal(reads.t_ns, exp2a.truth.reads["t_ns"])
    tag = rec.truth_tag_positions()
    assert (tag.x[0], tag.y[0], tag.z[0]) == exp2a.truth.tags[exp2a.truth.target_epc]


def test_all_topics_in_time_order_from_an_epoch_like_clock(exp2a):
    for topic, msgs in exp2a.messages.items():
        t = np.array([m["t_ns"] for m in msgs])
        assert np.all(np.diff(t) >= 0), topic
        assert all(isinstance(m["t_ns"], int) for m in msgs)
        assert t[0] > 1.6e18


def test_same_seed_gives_byte_identical_recordings(tmp_path):
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    simulate_handheld("exp1a", 7, a, channel_plan="fcc", scatterers=3)
    simulate_handheld("exp1a", 7, b, channel_plan="fcc", scatterers=3)
    simulate_handheld("exp1a", 8, c, channel_plan="fcc", scatterers=3)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_seeding_does_not_depend_on_python_hash_randomisation():
    code = (
        "import hashlib, json; from fg_rfid.sim import simulate_handheld; "
        "r = simulate_handheld('exp1c', 3); "
        "print(hashlib.sha256(json.dumps(r.messages, sort_keys=True).encode()).hexdigest())"
    )
    env = dict(os.environ, PYTHONHASHSEED="12345")
    other = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    here = hashlib.sha256(json.dumps(simulate_handheld("exp1c", 3).messages, sort_keys=True).encode()).hexdigest()
    assert other.stdout.strip() == here


@pytest.mark.parametrize("wrap_rad", [2 * math.pi, math.pi])
def test_noiseless_phase_without_multipath_is_the_contract_model(wrap_rad):
    sim = simulate_handheld(
        "exp2c", 2, phase_sigma_rad=0.0, scatterers=0, channel_plan="fcc", phase_wrap_rad=wrap_rad
    )
    assert len({m["frequency_hz"] for m in sim.messages[READS]}) > 20
    assert len(set(sim.truth.offsets_rad.values())) > 20  # random per-frequency offsets
    np.testing.assert_allclose(_phase_residual(sim, wrap_rad), 0.0, atol=1e-9)


def test_phase_noise_level_is_recovered():
    sim = simulate_handheld("exp2a", 3, scatterers=0)
    assert np.std(_phase_residual(sim, 2 * math.pi)) == pytest.approx(0.1, abs=0.01)
    noisy = simulate_handheld("exp2a", 3, scatterers=0, phase_sigma_rad=0.3)
    assert np.std(_phase_residual(noisy, 2 * math.pi)) == pytest.approx(0.3, abs=0.03)


def test_multipath_bends_the_phase_away_from_the_model():
    sim = simulate_handheld("exp2a", 3, phase_sigma_rad=0.0)  # exp2 defaults to a multipath-rich room
    assert sim.truth.scatterers.positions.shape[0] == 6
    residual = _phase_residual(sim, 2 * math.pi)
    assert 0.02 < np.std(residual) < 1.0


def test_pi_wrap_reports_phase_in_zero_to_pi():
    sim = simulate_handheld("exp1b", 4, phase_wrap_rad=math.pi, random_pi=True)
    phase = np.array([m["phase_rad"] for m in sim.messages[READS]])
    assert phase.min() >= 0.0 and phase.max() < math.pi
    assert sim.setup.phase_wrap_rad == pytest.approx(math.pi)


def test_random_pi_jumps_add_pi_to_about_half_the_reads():
    sim = simulate_handheld("exp1c", 4, random_pi=True, phase_sigma_rad=0.0, scatterers=0)
    jumped = np.abs(_phase_residual(sim, 2 * math.pi)) > 1.0
    assert 0.4 < jumped.mean() < 0.6
    np.testing.assert_allclose(_phase_residual(sim, math.pi), 0.0, atol=1e-9)


def test_imu_error_statistics_match_the_paper():
    errors = []
    for seed in range(8):
        sim = simulate_handheld("exp2a", seed, imu_drift_deg_per_sqrt_s=0.0)
        yaw = np.array([m["yaw_rad"] for m in sim.messages[YAW]])
        assert yaw.min() >= 0.0 and yaw.max() < 2 * math.pi
        errors.append(np.degrees(wrap_to_pi(yaw - sim.truth.imu_zero_rad - sim.truth.imu["device_yaw_rad"])))
    error = np.concatenate(errors)
    # Paper 1: mean error 0.2 deg, standard deviation 2 deg (mostly slow, as a filter's output is).
    assert error.mean() == pytest.approx(0.2, abs=0.3)
    assert error.std() == pytest.approx(2.0, abs=0.25)
    jitter = np.concatenate([np.diff(e) for e in errors])
    assert np.std(jitter) / np.sqrt(2) == pytest.approx(0.3, abs=0.05)
    t = np.array([m["t_ns"] for m in sim.messages[YAW]])
    assert np.median(np.diff(t)) == pytest.approx(1e7, rel=1e-3)  # 100 Hz


def test_imu_drifts_slowly_by_default():
    sim = simulate_handheld("exp2a", 5, imu_noise_deg=0.0, imu_bias_deg=0.0, imu_wander_deg=0.0)
    yaw = np.array([m["yaw_rad"] for m in sim.messages[YAW]])
    drift = np.degrees(wrap_to_pi(yaw - sim.truth.imu_zero_rad - sim.truth.imu["device_yaw_rad"]))
    assert 0.0 < np.abs(drift).max() < 3.0
    assert np.abs(np.diff(drift)).max() < 0.05


def test_read_rate_is_realistic_and_falls_off_boresight():
    rates = [simulate_handheld("exp1c", seed).truth.read_rate_hz for seed in range(5)]
    assert all(30.0 <= r <= 80.0 for r in rates)
    sim = simulate_handheld("exp2a", 6, read_rate_hz=60.0)
    t = sim.truth.reads["t_ns"]
    duration_s = (sim.messages[YAW][-1]["t_ns"] - sim.messages[YAW][0]["t_ns"]) * 1e-9
    assert 20.0 < len(t) / duration_s <= 62.0
    # Off-boresight angle of every read, and of the device over time (the IMU samples).
    tag = np.asarray(sim.truth.tags[sim.truth.target_epc])

    def off_boresight(xyz, yaw):
        return np.abs(np.degrees(wrap_to_pi(np.arctan2(tag[1] - xyz[:, 1], tag[0] - xyz[:, 0]) - yaw)))

    read_off = off_boresight(sim.truth.reads["device_xyz"], sim.truth.reads["device_yaw_rad"])
    poses = sim.messages[TRUTH_USER_POSE]
    user = np.array([[p["x"], p["y"]] for p in poses])
    yaw_at_pose = np.interp([p["t_ns"] for p in poses], sim.truth.imu["t_ns"], sim.truth.imu["device_yaw_rad"])
    device = user + sim.truth.radius_m * np.column_stack([np.cos(yaw_at_pose), np.sin(yaw_at_pose)])
    time_off = off_boresight(device, yaw_at_pose)
    pose_rate_hz = 50.0
    on = np.sum(read_off < 20) / (np.sum(time_off < 20) / pose_rate_hz)
    far = np.sum(read_off > 60) / max(np.sum(time_off > 60) / pose_rate_hz, 1e-9)
    assert on > 40.0 and far < 0.5 * on


def test_beam_off_reads_in_every_direction():
    sim = simulate_handheld("exp2a", 6, beam=False, read_rate_hz=50.0)
    duration_s = (sim.messages[YAW][-1]["t_ns"] - sim.messages[YAW][0]["t_ns"]) * 1e-9
    assert len(sim.messages[READS]) / duration_s > 40.0


@pytest.mark.parametrize(("scenario", "angle_deg", "distance_m"), [("exp1a", 15.9, 3.19), ("exp1b", 8.1, 3.10), ("exp1c", 0.0, 3.07)])
def test_exp1_walks_straight_past_the_tag(scenario, angle_deg, distance_m):
    sim = simulate_handheld(scenario, 1)
    scans = sim.truth.scans
    assert len(scans) == 6
    assert scans[0].bearing_deg == pytest.approx(-angle_deg, abs=0.05)  # the tag is to the right
    assert scans[0].distance_m == pytest.approx(distance_m, abs=0.01)
    assert all(s.instructed == 45.0 for s in scans)
    commands = [c.command for c in sim.truth.commands]
    assert "TURN" not in commands
    moves = [c for c in sim.truth.commands if c.command == "MOVE"]
    assert len(moves) == 5
    steps = [c.actual for c in moves]
    assert np.mean(steps) == pytest.approx(0.41, abs=0.05)
    facing = [s.user_start[2] for s in scans]
    np.testing.assert_allclose(facing, math.pi / 2, atol=1e-12)  # never turns
    y = [s.user_start[1] for s in scans]
    np.testing.assert_allclose(y, 0.41 * np.arange(6), atol=0.12)


@pytest.mark.parametrize(("scenario", "distances"), [("exp2a", (6, 5, 4, 3, 2, 1)), ("exp2c", (6, 4.5, 3, 1.5, 0.5))])
def test_exp2_starts_6m_away_not_facing_and_walks_towards_the_tag(scenario, distances):
    for seed in (1, 2):
        sim = simulate_handheld(scenario, seed)
        scans = sim.truth.scans
        assert [round(s.distance_m, 6) for s in scans][0] == 6.0
        assert 20.0 <= abs(scans[0].bearing_deg) <= 40.0
        assert scans[0].instructed == 80.0 and all(s.instructed == 45.0 for s in scans[1:])
        np.testing.assert_allclose([s.distance_m for s in scans], distances, atol=0.3)
        assert all(abs(s.bearing_deg) < 15.0 for s in scans[1:])
        turns = [c for c in sim.truth.commands if c.command == "TURN"]
        assert math.degrees(turns[0].instructed) == pytest.approx(scans[0].bearing_deg, abs=1e-9)
        assert math.degrees(turns[0].actual) == pytest.approx(scans[0].bearing_deg, abs=10.0)


def test_random_scenario_starts_2_to_8m_away_and_ends_near_the_tag():
    for seed in range(6):
        scans = simulate_handheld("random", seed).truth.scans
        assert 2.0 <= scans[0].distance_m <= 8.0
        assert scans[-1].distance_m < 1.3
        assert 2 <= len(scans) <= 13


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_command_markers_are_well_formed(scenario):
    sim = simulate_handheld(scenario, 2)
    markers = sim.messages[COMMAND]
    assert len(markers) % 2 == 0
    starts, ends = markers[0::2], markers[1::2]
    assert all(s["event"] == "start" and e["event"] == "end" for s, e in zip(starts, ends))
    assert all(s["command"] == e["command"] for s, e in zip(starts, ends))
    assert all(s["t_ns"] < e["t_ns"] for s, e in zip(starts, ends))
    order = [s["command"] for s in starts]
    assert order[0] == "SCAN" and order[-1] == "SCAN"
    expected = ["SCAN", "TURN", "MOVE"] if scenario.startswith(("exp2", "random")) else ["SCAN", "MOVE"]
    assert order == (expected * len(order))[: len(order)]
    # Scan durations of 2-4 s (wide first scans up to about 4.2 s), TURN about 1 s, MOVE about 1 s per metre.
    for s, e, truth in zip(starts, ends, sim.truth.commands):
        length_s = (e["t_ns"] - s["t_ns"]) * 1e-9
        if truth.command == "SCAN":
            assert 2.0 <= length_s <= 4.3
        elif truth.command == "TURN":
            assert 0.6 <= length_s <= 1.4
        else:
            assert 0.5 <= length_s <= 2.5 * max(truth.actual, 0.3)
    # The reader keeps reading outside SCANs.
    t = np.array([m["t_ns"] for m in sim.messages[READS]])
    outside = np.ones(t.size, dtype=bool)
    for s, e in zip(starts, ends):
        if s["command"] == "SCAN":
            outside &= ~((t >= s["t_ns"]) & (t <= e["t_ns"]))
    assert outside.sum() > 0


def test_scan_starts_straight_ahead_around_the_user_position():
    sim = simulate_handheld("exp2a", 3, wobble_m=0.0, radius_walk_m=0.0, imu_noise_deg=0.0, imu_bias_deg=0.0,
                            imu_drift_deg_per_sqrt_s=0.0, imu_wander_deg=0.0)
    yaw = sim.messages[YAW]
    yaw_t = np.array([m["t_ns"] for m in yaw])
    for scan in sim.truth.scans:
        k = np.searchsorted(yaw_t, scan.start_t_ns)
        measured = yaw[k]["yaw_rad"] - sim.truth.imu_zero_rad
        assert wrap_to_pi(measured - scan.user_start[2]) == pytest.approx(0.0, abs=math.radians(3.0))
        inside = (sim.truth.reads["t_ns"] >= scan.start_t_ns) & (sim.truth.reads["t_ns"] <= scan.end_t_ns)
        device = sim.truth.reads["device_xyz"][inside, :2]
        radius = np.linalg.norm(device - np.asarray(scan.user_start[:2]), axis=1)
        np.testing.assert_allclose(radius, sim.truth.radius_m, atol=1e-9)
        imu_t = sim.truth.imu["t_ns"]
        during = (imu_t >= scan.start_t_ns) & (imu_t <= scan.end_t_ns)
        rot = np.degrees(wrap_to_pi(sim.truth.imu["device_yaw_rad"][during] - scan.user_start[2]))
        assert rot.max() > 0.7 * scan.instructed and rot.min() < -0.7 * scan.instructed


def test_human_wobble_moves_radius_and_centre_a_few_cm():
    sim = simulate_handheld("exp1c", 3)
    assert 0.35 <= sim.truth.radius_m <= 0.6
    scan = sim.truth.scans[2]
    inside = (sim.truth.reads["t_ns"] >= scan.start_t_ns) & (sim.truth.reads["t_ns"] <= scan.end_t_ns)
    radius = np.linalg.norm(sim.truth.reads["device_xyz"][inside, :2] - np.asarray(scan.user_start[:2]), axis=1)
    assert 0.005 < np.std(radius) < 0.06
    radii = [s.radius_m for s in sim.truth.scans]
    assert 0.0 < np.std(radii) < 0.1


def test_tag_height_offset_and_second_tag():
    sim = simulate_handheld("exp1a", 1, tag_height_offset_m=-0.4, second_tag=True)
    truth = sim.truth
    assert truth.tags[truth.target_epc][2] == pytest.approx(1.2 - 0.4)
    np.testing.assert_allclose(truth.reads["device_xyz"][:, 2], 1.2)
    epcs = {m["epc"] for m in sim.messages[READS]}
    assert len(epcs) == 2 and truth.target_epc in epcs
    assert sim.setup.target_epc == truth.target_epc
    assert len(sim.messages[TRUTH_TAG_POSITION]) == 2


def test_channel_plans_hop_with_their_dwell():
    sim = simulate_handheld("exp2a", 1, channel_plan="etsi")
    freq = np.array([m["frequency_hz"] for m in sim.messages[READS]])
    t = np.array([m["t_ns"] for m in sim.messages[READS]]) * 1e-9
    assert set(freq) == {865.7e6, 866.3e6, 866.9e6, 867.5e6}
    # Runs of reads on one frequency last at most one 4 s dwell (two when a new round of
    # hops happens to start on the channel the last one ended on).
    run = np.concatenate([[0], np.cumsum(np.diff(freq) != 0)])
    spans = np.array([np.ptp(t[run == k]) for k in range(run[-1] + 1)])
    assert spans.max() <= 8.0 and np.max(spans[spans <= 4.0]) > 3.0
    assert run[-1] + 1 >= np.ptp(t) / 8.0
    fixed = simulate_handheld("exp2a", 1)
    assert {m["frequency_hz"] for m in fixed.messages[READS]} == {866.9e6}


def test_world_is_stepped_command_by_command():
    world = handheld_world("exp2a", 4)
    assert isinstance(world, HandheldWorld)
    assert world.target_distance_m() == pytest.approx(6.0)
    chunk = world.scan(80.0)
    assert [m["command"] for m in chunk[COMMAND]] == ["SCAN", "SCAN"]
    assert chunk[READS] and chunk[YAW]
    bearing = world.target_bearing_rad()
    facing_before = world.user_pose()[2]
    world.turn(bearing)
    turned = wrap_to_pi(world.user_pose()[2] - facing_before)
    assert turned == pytest.approx(bearing, abs=math.radians(8.0))
    before = world.target_distance_m()
    world.move(1.0)
    assert before - world.target_distance_m() == pytest.approx(1.0, abs=0.25)
    world.scan()
    result = world.result()
    assert [c.command for c in result.truth.commands] == ["SCAN", "TURN", "MOVE", "SCAN"]
    assert len(result.messages[READS]) == len(result.truth.reads["t_ns"])
    assert world.t_ns == result.messages[COMMAND][-1]["t_ns"]


def test_user_turn_error_is_human_sized():
    errors = []
    for seed in range(40):
        world = HandheldWorld(seed, tag_xy=(0.0, 3.0), name="turn-test")
        before = world.user_pose()[2]
        world.turn(math.radians(30.0))
        errors.append(math.degrees(wrap_to_pi(world.user_pose()[2] - before)) - 30.0)
    expected = math.hypot(0.05 * 30.0, 2.0)
    assert np.std(errors) == pytest.approx(expected, rel=0.35)


def test_bad_requests_raise_simulation_errors():
    with pytest.raises(SimulationError, match="unknown handheld scenario"):
        simulate_handheld("exp9", 1)
    with pytest.raises(SimulationError, match="unknown handheld option"):
        simulate_handheld("exp1a", 1, phase_noise=0.1)
    with pytest.raises(SimulationError, match="phase_wrap_rad"):
        simulate_handheld("exp1a", 1, phase_wrap_rad=1.0)
    with pytest.raises(SimulationError):
        handheld_world("exp1a", 1).move(-1.0)
