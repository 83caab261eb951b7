"""The simulators' stress options (issue 13): each does what it says, and leaves the rest alone."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from fg_rfid.recording import READS, YAW
from fg_rfid.signal import wavelength_m, wrap_to_pi
from fg_rfid.sim import SimulationError, simulate_fixed, simulate_handheld
from fg_rfid.sim.installation import MAX_AXIS_CHORD_M, MIN_AXIS_CROSSING_DEG, axis_chord_m, random_installation, respaced
from fg_rfid.geometry import Area, arrangement, geometry_from_setup

#: An IMU that reports the true yaw (plus its zero and constant bias) and nothing else.
EXACT_IMU = {"imu_noise_deg": 0.0, "imu_wander_deg": 0.0, "imu_drift_deg_per_sqrt_s": 0.0}


def _phase(sim) -> np.ndarray:
    return np.array([m["phase_rad"] for m in sim.messages[READS]])


def _yaw_error(sim) -> np.ndarray:
    """IMU yaw minus (true device yaw + zero + bias), in (-pi, pi]."""
    measured = np.array([m["yaw_rad"] for m in sim.messages[YAW]])
    return wrap_to_pi(measured - sim.truth.imu["device_yaw_rad"] - sim.truth.imu_zero_rad - sim.truth.imu_bias_rad)


# -- handheld ---------------------------------------------------------------------------


def test_pi_slips_add_pi_to_the_reported_phase_after_each_slip():
    sim = simulate_handheld("exp2a", 4, phase_sigma_rad=0.0, pi_slips_per_min=20.0)
    slips = sim.truth.phase_slip_t_ns
    assert slips.size >= 3
    t = sim.truth.reads["t_ns"]
    offset = wrap_to_pi(_phase(sim) - sim.truth.reads["clean_phase_rad"])
    expected = np.where(np.searchsorted(slips, t, side="right") % 2 == 1, math.pi, 0.0)
    np.testing.assert_allclose(np.abs(offset), expected, atol=1e-6)
    assert simulate_handheld("exp2a", 4).truth.phase_slip_t_ns.size == 0


def test_new_imperfections_draw_from_their_own_streams():
    base = simulate_handheld("exp2c", 5)
    slipping = simulate_handheld("exp2c", 5, imu_steps_per_min=4.0, imu_bias_drift_deg_per_s=0.1)
    # The IMU changed, the reads did not.
    assert slipping.messages[READS] == base.messages[READS]
    assert slipping.messages[YAW] != base.messages[YAW]


def test_imu_bias_drift_grows_linearly():
    sim = simulate_handheld("exp1a", 2, imu_bias_drift_deg_per_s=0.1, **EXACT_IMU)
    t_s = (sim.truth.imu["t_ns"] - sim.truth.imu["t_ns"][0]) * 1e-9
    rate = sim.truth.imu_bias_drift_rad_per_s
    assert abs(rate) == pytest.approx(math.radians(0.1))
    np.testing.assert_allclose(_yaw_error(sim), rate * (t_s + 0.0), atol=math.radians(0.02))


def test_magnetic_steps_are_3_to_5_degrees_and_stay():
    sim = simulate_handheld("exp2a", 3, imu_steps_per_min=6.0, **EXACT_IMU)
    error = np.degrees(_yaw_error(sim))
    steps = np.abs(np.diff(error))
    jumps = steps[steps > 1e-6]
    assert jumps.size == sim.truth.imu_step_t_ns.size >= 2
    assert np.all((jumps >= 3.0 - 1e-6) & (jumps <= 5.0 + 1e-6))


def test_beam_cut_off_loses_every_read_beyond_the_half_width():
    sim = simulate_handheld("exp2a", 1, beam_half_width_deg=30.0)
    reads = sim.truth.reads
    target = reads["epc"] == sim.truth.target_epc
    v = reads["tag_xyz"][target, :2] - reads["device_xyz"][target, :2]
    off = np.degrees(np.abs(wrap_to_pi(np.arctan2(v[:, 1], v[:, 0]) - reads["device_yaw_rad"][target])))
    assert off.max() <= 30.0 + 1e-9
    wide = simulate_handheld("exp2a", 1).truth.reads
    v = wide["tag_xyz"][:, :2] - wide["device_xyz"][:, :2]
    assert np.degrees(np.abs(wrap_to_pi(np.arctan2(v[:, 1], v[:, 0]) - wide["device_yaw_rad"]))).max() > 45.0


def _sweep_radii(sim) -> list[np.ndarray]:
    """Per SCAN, the horizontal distance of the device from the user's position at each read."""
    reads = sim.truth.reads
    out = []
    for scan in sim.truth.scans:
        inside = (reads["t_ns"] >= scan.start_t_ns) & (reads["t_ns"] <= scan.end_t_ns)
        out.append(np.hypot(*(reads["device_xyz"][inside, :2] - np.asarray(scan.user_start[:2])).T))
    return out


def test_radius_wobble_alone():
    still = {"wobble_m": 0.0, "radius_walk_m": 0.0, "radius_m": 0.5}
    for radii in _sweep_radii(simulate_handheld("exp2a", 6, radius_wobble_m=0.0, **still)):
        np.testing.assert_allclose(radii, 0.5, atol=1e-9)
    wobbling = np.concatenate(_sweep_radii(simulate_handheld("exp2a", 6, radius_wobble_m=0.035, **still)))
    assert 0.02 < np.std(wobbling) < 0.06
    assert np.abs(wobbling - 0.5).max() < 0.2


def test_pass_by_walks_straight_past_the_tag():
    for seed in range(3):
        sim = simulate_handheld("passby", seed)
        scans = sim.truth.scans
        assert len(scans) == 7
        assert abs(scans[0].bearing_deg) < 35.0
        assert abs(scans[-1].bearing_deg) > 60.0
        assert {c.command for c in sim.truth.commands} == {"SCAN", "MOVE"}
        facings = [c.user_start[2] for c in sim.truth.commands]
        assert np.ptp(facings) < 1e-12


def test_handheld_option_checks():
    for bad in ({"pi_slips_per_min": -1.0}, {"beam_half_width_deg": 0.0}, {"radius_wobble_m": -0.1},
                {"imu_step_deg": (5.0, 3.0)}):
        with pytest.raises(SimulationError):
            simulate_handheld("exp1a", 1, **bad)


# -- fixed ------------------------------------------------------------------------------


def test_random_installation_is_drawn_per_seed_and_written_to_the_setup():
    a = simulate_fixed("straight", 11, arrangement="random", duration_s=3.0)
    b = simulate_fixed("random", 11, arrangement="random", duration_s=3.0)
    c = simulate_fixed("straight", 12, arrangement="random", duration_s=3.0)
    assert a.truth.geometry == b.truth.geometry  # the installation belongs to the seed, not the path
    assert a.truth.geometry != c.truth.geometry
    geometry = geometry_from_setup(a.setup.to_metadata())
    assert geometry == a.truth.geometry
    assert geometry != arrangement("D")
    assert json.loads(a.setup.to_metadata()["area"]) == a.truth.geometry.area.to_dict()


def test_random_installations_keep_to_the_constraints():
    rng = np.random.default_rng(0)
    for _ in range(30):
        geometry, boresight = random_installation(rng, margin_m=0.35)
        a = geometry.area
        walked = Area(a.x_min + 0.35, a.x_max - 0.35, a.y_min + 0.35, a.y_max - 0.35)
        axes = []
        for pair in geometry.pairs:
            assert 0.10 - 1e-9 <= geometry.pair_spacing_m(pair) <= 0.17 + 1e-9
            p, q = (geometry.antenna_position(k) for k in pair)
            axis = math.atan2(q[1] - p[1], q[0] - p[0])
            axes.append(axis)
            assert axis_chord_m(0.5 * (p + q)[:2], axis, walked) <= MAX_AXIS_CHORD_M + 1e-9
            for port in pair:
                centre = np.array([(a.x_min + a.x_max) / 2, (a.y_min + a.y_max) / 2])
                aim = math.atan2(*(centre - geometry.antenna_position(port)[:2])[::-1])
                assert abs(math.degrees(wrap_to_pi(boresight[port] - aim))) <= 20.0 + 1e-9
        crossing = abs(math.degrees(wrap_to_pi(2 * (axes[0] - axes[1])))) / 2
        assert crossing >= MIN_AXIS_CROSSING_DEG - 1e-9


def test_respaced_pairs_keep_their_centres():
    d = arrangement("D")
    narrow = respaced(d, 0.10)
    for pair in d.pairs:
        assert narrow.pair_spacing_m(pair) == pytest.approx(0.10)
        centre = lambda g: 0.5 * (g.antenna_position(pair[0]) + g.antenna_position(pair[1]))  # noqa: E731
        np.testing.assert_allclose(centre(narrow), centre(d), atol=1e-12)
    sim = simulate_fixed("straight", 1, duration_s=2.0, pair_spacing_m=0.17)
    assert all(sim.truth.geometry.pair_spacing_m(p) == pytest.approx(0.17) for p in sim.truth.geometry.pairs)
    with pytest.raises(SimulationError):
        respaced(arrangement("A"), 0.12)
    with pytest.raises(SimulationError):
        simulate_fixed("straight", 1, arrangement=d, duration_s=2.0, pair_spacing_m=0.12)


def test_pair_dropouts_of_the_chosen_length_hide_the_tag_from_that_pair_only():
    sim = simulate_fixed("random", 3, duration_s=60.0, dropouts_per_min=10.0, dropout_scope="pair",
                         dropout_length_s=(1.0, 5.0))
    pairs = {tuple(p) for p in sim.truth.geometry.pairs}
    assert len(sim.truth.dropouts) >= 4
    reads = sim.truth.reads
    target = reads["epc"] == sim.truth.target_epc
    for start, end, ports in sim.truth.dropouts:
        assert tuple(ports) in pairs
        assert 1.0 - 1e-6 <= (end - start) * 1e-9 <= 5.0 + 1e-6
        inside = target & (reads["t_ns"] >= start) & (reads["t_ns"] < end)
        assert not np.isin(reads["antenna"][inside], ports).any()
        assert inside.any()  # the other pair still reads


def test_reference_multipath_puts_scatterers_near_each_reference_tag():
    sim = simulate_fixed("straight", 2, duration_s=2.0, reference_tags=3, reference_multipath=2, scatterers=1)
    positions = sim.truth.scatterers.positions
    assert positions.shape == (1 + 3 * 2, 3)
    for k, xyz in enumerate(sim.truth.reference_tags.values()):
        near = positions[1 + 2 * k : 3 + 2 * k]
        distance = np.linalg.norm(near[:, :2] - np.asarray(xyz)[:2], axis=1)
        assert np.all((distance >= 0.2 - 1e-9) & (distance <= 0.6 + 1e-9))
    alone = simulate_fixed("straight", 2, duration_s=2.0, reference_tags=0, reference_multipath=2)
    assert alone.truth.scatterers.positions.shape[0] == 0


def test_offsets_drift_at_each_ports_own_rate():
    sim = simulate_fixed("straight", 4, duration_s=30.0, random_offsets=True, offset_drift_rad_per_min=0.1)
    rates = sim.truth.offset_drift_rad_per_s
    assert all(0.05 / 60 - 1e-12 <= abs(r) <= 0.1 / 60 + 1e-12 for r in rates.values())
    reads = sim.truth.reads
    t_s = (reads["t_ns"] - sim.truth.tracks[sim.truth.target_epc]["t_ns"][0]) * 1e-9
    ants = np.array([sim.truth.geometry.antenna_position(int(p)) for p in reads["antenna"]])
    freq = np.array([m["frequency_hz"] for m in sim.messages[READS]])
    distance = np.linalg.norm(reads["tag_xyz"] - ants, axis=1)
    start = np.array([sim.truth.offsets_rad[(int(p), float(f))] for p, f in zip(reads["antenna"], freq)])
    drift = reads["clean_phase_rad"] - 4.0 * math.pi * distance / wavelength_m(freq) - start
    expected = np.array([rates[int(p)] for p in reads["antenna"]]) * t_s
    np.testing.assert_allclose(drift, expected, atol=1e-6)


def test_tag_height_wanders_while_the_setup_keeps_the_plane():
    sim = simulate_fixed("human", 5, duration_s=60.0, tag_height_wander_m=0.1)
    z = sim.truth.tracks[sim.truth.target_epc]["z"]
    assert 0.05 < np.std(z - 1.0) < 0.15
    assert float(sim.setup.to_metadata()["tag_height_m"]) == pytest.approx(1.0)
    reads = sim.truth.reads
    np.testing.assert_allclose(reads["tag_xyz"][:, 2], sim.truth.position_at(reads["t_ns"])[:, 2], atol=0.01)


def test_fixed_option_checks():
    for bad in ({"dropout_scope": "some"}, {"dropout_length_s": (0.0, 1.0)}, {"offset_drift_rad_per_min": -0.1},
                {"reference_multipath": -1}, {"tag_height_wander_m": -0.2}):
        with pytest.raises(SimulationError):
            simulate_fixed("straight", 1, duration_s=1.0, **bad)
