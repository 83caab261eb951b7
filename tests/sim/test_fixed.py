"""Tests of the fixed-antenna simulator (fg_rfid.sim.fixed): format, statistics, paths, reader."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fg_rfid.recording import READS, TRUTH_TAG_POSITION, open_recording, summarize
from fg_rfid.signal import phase_model, wrap_to_pi
from fg_rfid.sim import PATHS, SimulationError, simulate_fixed
from fg_rfid.geometry import arrangement, geometry_from_setup


def _columns(sim, epc=None):
    reads = [m for m in sim.messages[READS] if epc is None or m["epc"] == epc]
    return {k: np.array([m[k] for m in reads]) for k in ("t_ns", "epc", "antenna", "phase_rad", "frequency_hz")}


def _phase_residual(sim, wrap_rad: float) -> np.ndarray:
    """Reported phase minus the contract's phase model at the true positions, in [-wrap/2, wrap/2)."""
    c = _columns(sim)
    antenna_xyz = np.array([sim.truth.geometry.antenna_position(p) for p in c["antenna"]])
    distance = np.linalg.norm(sim.truth.reads["tag_xyz"] - antenna_xyz, axis=1)
    offset = np.array([sim.truth.offsets_rad[(int(p), float(f))] for p, f in zip(c["antenna"], c["frequency_hz"])])
    scale = 2.0 * math.pi / wrap_rad
    return wrap_to_pi((c["phase_rad"] - phase_model(distance, c["frequency_hz"], offset, wrap_rad)) * scale) / scale


@pytest.fixture(scope="module")
def human():
    return simulate_fixed("human", 1)


def test_round_trip_through_mcap(tmp_path, human):
    path = tmp_path / "human.mcap"
    counts = human.write(path)
    assert counts == human.counts == {t: len(m) for t, m in human.messages.items()}
    rec = open_recording(path)
    rec.require_mode("fixed")
    assert rec.setup.target_epc == human.truth.target_epc
    for topic in (READS, TRUTH_TAG_POSITION):
        assert [m for _, m in rec.messages([topic])] == human.messages[topic]
    geometry = geometry_from_setup(rec.setup.to_metadata())
    assert geometry.fingerprint() == arrangement("D").fingerprint()
    assert geometry.name == "arrangement-D"
    assert rec.setup.area == {"x_min": 0.0, "x_max": 3.0, "y_min": 0.0, "y_max": 6.0}


def test_streamed_file_equals_the_kept_messages(tmp_path):
    streamed, written = tmp_path / "streamed.mcap", tmp_path / "written.mcap"
    sim = simulate_fixed("triangle", 3, streamed, reference_tags=1)
    sim.write(written)
    assert streamed.read_bytes() == written.read_bytes()


def test_same_seed_gives_byte_identical_recordings(tmp_path):
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    options = dict(channel_plan="fcc", scatterers=4, random_offsets=True, second_tag=True, dropouts_per_min=3.0)
    simulate_fixed("random", 5, a, **options)
    simulate_fixed("random", 5, b, **options)
    simulate_fixed("random", 6, c, **options)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def test_all_messages_in_time_order(human):
    for topic, msgs in human.messages.items():
        t = np.array([m["t_ns"] for m in msgs])
        assert np.all(np.diff(t) >= 0), topic
        assert t[0] > 1.6e18


def test_reader_cycles_through_antennas_one_at_a_time(human):
    c = _columns(human)
    t, antenna = c["t_ns"], c["antenna"]
    assert set(antenna) == {1, 2, 3, 4}
    # Never two reads at one time on different antennas.
    for a in range(1, 5):
        for b in range(a + 1, 5):
            assert not set(t[antenna == a]) & set(t[antenna == b])
    # Reads come in dwells on one antenna of 25-50 ms, the antennas in turn.
    run = np.concatenate([[0], np.cumsum(np.diff(antenna) != 0)])
    starts = np.flatnonzero(np.diff(run, prepend=-1))
    spans_s = np.array([np.ptp(t[run == k]) for k in range(run[-1] + 1)]) * 1e-9
    # (A run can span several dwells only when the dwells between read nothing: rare.)
    assert np.mean(spans_s < 0.05) > 0.999
    step = (antenna[starts[1:]] - antenna[starts[:-1]]) % 4
    assert np.mean(step == 1) > 0.95  # the next antenna, unless a dwell happened to read nothing
    per_antenna_hz = np.bincount(antenna)[1:] / (np.ptp(t) * 1e-9)
    assert np.all((20.0 < per_antenna_hz) & (per_antenna_hz < 35.0))


@pytest.mark.parametrize("wrap_rad", [2 * math.pi, math.pi])
def test_noiseless_phase_without_multipath_is_the_contract_model(wrap_rad):
    sim = simulate_fixed(
        "random", 2, phase_sigma_rad=0.0, random_offsets=True, channel_plan="etsi", phase_wrap_rad=wrap_rad, duration_s=20
    )
    assert len({m["frequency_hz"] for m in sim.messages[READS]}) >= 4
    assert len(set(sim.truth.offsets_rad.values())) == 16  # per antenna and per frequency
    np.testing.assert_allclose(_phase_residual(sim, wrap_rad), 0.0, atol=1e-9)


def test_default_offsets_are_zero_a_calibrated_installation(human):
    assert set(human.truth.offsets_rad.values()) == {0.0}
    assert {m["frequency_hz"] for m in human.messages[READS]} == {866.9e6}


def test_phase_noise_level_is_recovered(human):
    assert np.std(_phase_residual(human, 2 * math.pi)) == pytest.approx(0.1, abs=0.005)


def test_multipath_bends_the_phase():
    sim = simulate_fixed("straight", 2, phase_sigma_rad=0.0, scatterers=8, duration_s=20)
    assert 0.02 < np.std(_phase_residual(sim, 2 * math.pi)) < 1.0


def test_pi_wrap_reports_phase_in_zero_to_pi():
    sim = simulate_fixed("straight", 4, phase_wrap_rad=math.pi, random_pi=True, duration_s=10)
    phase = _columns(sim)["phase_rad"]
    assert phase.min() >= 0.0 and phase.max() < math.pi
    assert sim.setup.phase_wrap_rad == pytest.approx(math.pi)


@pytest.mark.parametrize("path", PATHS)
def test_paths_stay_in_the_area_at_walking_speed(path):
    sim = simulate_fixed(path, 7)
    track = sim.truth.tracks[sim.truth.target_epc]
    x, y, z = track["x"], track["y"], track["z"]
    assert x.min() >= 0.0 and x.max() <= 3.0 and y.min() >= 0.0 and y.max() <= 6.0
    np.testing.assert_allclose(z, 1.0)
    duration_s = np.ptp(track["t_ns"]) * 1e-9
    assert 30.0 <= duration_s <= 180.0
    speed = np.hypot(np.diff(x), np.diff(y)) / np.diff(track["t_ns"] * 1e-9)
    walking = speed[speed > 0.2]
    assert 0.45 <= np.median(walking) <= 1.05 and speed.max() < 1.5
    assert np.hypot(np.ptp(x), np.ptp(y)) > 2.0  # a few metres
    assert np.median(np.diff(track["t_ns"])) == pytest.approx(5e7, rel=1e-3)  # 20 Hz


def test_straight_path_goes_back_and_forth_on_a_line():
    track = simulate_fixed("straight", 3).truth.tracks
    (xy,) = [np.column_stack([t["x"], t["y"]]) for t in track.values()]
    centred = xy - xy.mean(axis=0)
    singular = np.linalg.svd(centred, compute_uv=False)
    assert singular[1] / singular[0] < 1e-6


def test_human_path_stops_at_exhibits():
    sim = simulate_fixed("human", 2)
    track = sim.truth.tracks[sim.truth.target_epc]
    speed = np.hypot(np.diff(track["x"]), np.diff(track["y"])) * 20.0
    assert np.mean(speed < 0.15) > 0.25  # standing a good part of the time
    exhibits = np.asarray(sim.truth.exhibits)
    assert exhibits.shape == (4, 2)
    stops = np.column_stack([track["x"][1:], track["y"][1:]])[speed < 0.15]
    nearest = np.min(np.linalg.norm(stops[:, None, :] - exhibits[None], axis=2), axis=1)
    assert np.mean(nearest < 0.6) > 0.5


def test_reference_tags_are_listed_and_read():
    sim = simulate_fixed("random", 1, reference_tags=3, duration_s=10)
    listed = sim.setup.reference_tags
    assert len(listed) == 3
    read = {m["epc"] for m in sim.messages[READS]}
    assert {r["epc"] for r in listed} <= read
    static = [m for m in sim.messages[TRUTH_TAG_POSITION] if m["epc"] == listed[0]["epc"]]
    assert len(static) == 1 and (static[0]["x"], static[0]["y"]) == (listed[0]["x"], listed[0]["y"])


def test_second_tag_is_tracked_too():
    sim = simulate_fixed("random", 1, second_tag=True, duration_s=10)
    assert len(sim.truth.tracks) == 2
    assert len({m["epc"] for m in sim.messages[READS]}) == 2
    assert sim.setup.target_epc == sim.truth.target_epc


def test_dropouts_leave_gaps_without_target_reads():
    sim = simulate_fixed("human", 3, dropouts_per_min=6.0)
    assert len(sim.truth.dropouts) >= 3
    c = _columns(sim, sim.truth.target_epc)
    for start, end, ports in sim.truth.dropouts:
        during = (c["t_ns"] >= start) & (c["t_ns"] < end)
        assert not np.any(during & np.isin(c["antenna"], ports))


def test_long_streams_are_written_without_keeping_messages(tmp_path):
    path = tmp_path / "long.mcap"
    sim = simulate_fixed("human", 1, path, duration_s=300.0, keep_messages=False)
    assert sim.messages == {TRUTH_TAG_POSITION: [], READS: []}
    assert sim.counts[READS] > 300 * 100
    summary = summarize(path)
    assert summary.topics == sim.counts
    assert summary.duration_s == pytest.approx(300.0, abs=0.1)
    assert sim.truth.tracks[sim.truth.target_epc]["t_ns"].size in (6000, 6001)


def test_other_arrangements_and_beam_off():
    sim = simulate_fixed("triangle", 1, arrangement="A", beam=False, duration_s=5)
    assert sorted(a["port"] for a in sim.setup.antennas) == [1, 2, 3]
    assert sim.setup.antenna_pairs == [[1, 2], [2, 3]]
    assert set(_columns(sim)["antenna"]) == {1, 2, 3}


def test_bad_requests_raise_simulation_errors():
    with pytest.raises(SimulationError, match="unknown fixed path"):
        simulate_fixed("zigzag", 1)
    with pytest.raises(SimulationError, match="unknown fixed option"):
        simulate_fixed("human", 1, speed=1.0)
    with pytest.raises(SimulationError, match="channel plan"):
        simulate_fixed("human", 1, channel_plan="china")
