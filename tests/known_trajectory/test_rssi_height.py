"""The tag's height from RSSI: calibrating a platform's RSSI against elevation, and the fusion
of the phase's height with it, on simulated three-antenna drives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fg_rfid.errors import EstimationError
from fg_rfid.known_trajectory import KnownTrajectoryOptions, fit_known_trajectory
from fg_rfid.known_trajectory.looks import usable_reads
from fg_rfid.known_trajectory.platform import merge_platform
from fg_rfid.known_trajectory.rssi_height import RssiHeightModel, calibrate, fuse_height, height_log_likelihood
from fg_rfid.known_trajectory.track import AntennaTrack
from fg_rfid.recording import DevicePoses, Setup, TagReads, open_recording
from tests.known_trajectory.simulated import straight_pass, write_pass

HEIGHTS_M = (1.5, 1.0, 0.5)
PORT_GAIN_DB = (0.0, 1.5, -2.0)
CURVATURE_DB = 12.0
TRUE_MODEL = RssiHeightModel(((1, 0.0), (2, 1.5), (3, -2.0)), CURVATURE_DB, 0.0, 0.5)


def platform_drive(tmp_path: Path, tag: np.ndarray, seed: int, tag_level_db: float = -45.0) -> tuple[TagReads, DevicePoses, Setup]:
    """One drive past ``tag`` (x, y, z) by three antennas at three heights, merged into one
    platform recording; RSSI with each port's gain and a two-way elevation pattern."""
    paths = []
    for i, (z, gain) in enumerate(zip(HEIGHTS_M, PORT_GAIN_DB)):
        reads, poses = straight_pass(
            seed + i, tag, boresight_rad=-np.pi / 2, antenna_z_m=z, rssi_level_db=tag_level_db + gain,
            elevation_curvature_db=CURVATURE_DB,
        )
        paths.append(write_pass(tmp_path / f"seed{seed}_antenna{i + 1}.mcap", reads, poses))
    out = tmp_path / f"seed{seed}_drive.mcap"
    merge_platform(paths, out)
    recording = open_recording(out)
    return recording.reads(), recording.device_poses(), recording.setup


def tracked(tmp_path: Path, tag: np.ndarray, seed: int, tag_level_db: float = -45.0) -> tuple[TagReads, AntennaTrack]:
    reads, poses, setup = platform_drive(tmp_path, tag, seed, tag_level_db)
    return usable_reads(reads, poses, setup.antennas)


def test_calibration_recovers_the_port_gains_and_the_elevation_pattern(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    tags = []
    for seed, z in enumerate((0.4, 0.5, 0.6, 0.8, 0.9, 1.1, 1.2, 1.4, 1.5, 1.6)):
        tag = np.array([2.0, -rng.uniform(0.8, 1.3), z])
        # Every tag its own level (chip, orientation): the calibration must not need it.
        reads, track = tracked(tmp_path, tag, 10 * seed, tag_level_db=rng.uniform(-50.0, -40.0))
        tags.append((reads, track, tag))
    model = calibrate(tags)
    assert model.ports == [1, 2, 3]
    # The tilt trades a little with the gains (its linear term in elevation has the sign of
    # each port's height against the tags'), so those two come within a fraction of a dB;
    # a swapped port or a sign error would be off by several.
    np.testing.assert_allclose([g for _, g in model.port_gain_db], PORT_GAIN_DB, atol=0.8)
    assert model.elevation_curvature_db == pytest.approx(CURVATURE_DB, abs=1.5)
    assert abs(model.tilt_rad) < np.radians(4.0)
    # Read fading averages out over a port's reads: what is left is far below the 1 dB per read.
    assert model.sigma_db < 0.5
    # What matters: the calibrated model places new tags' heights.
    heights = np.arange(0.0, 2.0, 0.01)
    for seed, z in ((101, 0.55), (111, 1.25)):
        tag = np.array([2.5, -1.05, z])
        reads, track = tracked(tmp_path, tag, seed, tag_level_db=-47.0)
        points = np.column_stack([np.full_like(heights, tag[0]), np.full_like(heights, tag[1]), heights])
        assert abs(heights[np.argmax(height_log_likelihood(model, reads, track, points, tag))] - z) < 0.05


def test_calibration_needs_two_ports(tmp_path: Path) -> None:
    reads, track = tracked(tmp_path, np.array([2.0, -1.0, 0.8]), 1)
    one_port = reads.antenna == 1
    with pytest.raises(EstimationError, match="two antenna ports"):
        calibrate([(reads.select(one_port), track.select(one_port), np.array([2.0, -1.0, 0.8]))] * 5)


@pytest.mark.parametrize("z", [0.45, 1.05, 1.55])
def test_the_rssi_profile_peaks_at_the_true_height(tmp_path: Path, z: float) -> None:
    tag = np.array([2.0, -1.1, z])
    reads, track = tracked(tmp_path, tag, 5, tag_level_db=-48.0)
    heights = np.arange(0.0, 2.0, 0.01)
    points = np.column_stack([np.full_like(heights, tag[0]), np.full_like(heights, tag[1]), heights])
    log_likelihood = height_log_likelihood(TRUE_MODEL, reads, track, points, tag)
    assert abs(heights[np.argmax(log_likelihood)] - z) < 0.05


def test_fusion_pulls_a_wrong_phase_height_to_the_rssi_one(tmp_path: Path) -> None:
    tag = np.array([2.0, -1.0, 0.6])
    reads, track = tracked(tmp_path, tag, 7)
    # A phase solution 0.35 m too high with an honest 0.3 m sigma, its horizontal part correlated with z.
    covariance = np.array([[0.01**2, 0.0, 0.0], [0.0, 0.02**2, 0.5 * 0.02 * 0.3], [0.0, 0.5 * 0.02 * 0.3, 0.3**2]])
    phase = tag + np.array([0.0, 0.5 * 0.02 / 0.3 * 0.35, 0.35])
    position, fused = fuse_height(TRUE_MODEL, reads, track, phase, covariance)
    assert abs(position[2] - tag[2]) < 0.06
    assert np.sqrt(fused[2, 2]) < 0.5 * np.sqrt(covariance[2, 2])
    # The horizontal part follows its regression on z back towards the truth.
    assert abs(position[1] - tag[1]) < abs(phase[1] - tag[1])
    assert np.all(np.linalg.eigvalsh(fused) > 0)


def test_without_a_second_port_near_boresight_the_phase_stands(tmp_path: Path) -> None:
    tag = np.array([2.0, -1.0, 0.6])
    reads, track = tracked(tmp_path, tag, 9)
    one_port = reads.antenna == 2
    covariance = np.diag([0.01, 0.01, 0.09])
    phase = tag + np.array([0.0, 0.0, 0.3])
    position, fused = fuse_height(TRUE_MODEL, reads.select(one_port), track.select(one_port), phase, covariance)
    np.testing.assert_array_equal(position, phase)
    np.testing.assert_array_equal(fused, covariance)


def test_the_estimator_reports_the_fused_height_and_the_phase_alone(tmp_path: Path) -> None:
    tag = np.array([2.0, -1.0, 1.3])
    reads, poses, setup = platform_drive(tmp_path, tag, 11)
    fit = fit_known_trajectory(
        reads, poses, setup.area, phase_wrap_rad=setup.phase_wrap_rad, antennas=setup.antennas,
        options=KnownTrajectoryOptions(rssi_height=TRUE_MODEL, height_systematic_sigma_m=0.3),
    )
    assert fit.phase_position is not None and fit.phase_covariance is not None
    # The height systematic sigma widens the phase's height, not its horizontal position.
    assert np.sqrt(fit.phase_covariance[2, 2]) >= 0.3 > np.sqrt(fit.phase_covariance[0, 0])
    assert abs(fit.position[2] - tag[2]) < 0.06
    assert np.sqrt(fit.covariance[2, 2]) < 0.2
    assert np.linalg.norm(fit.position[:2] - tag[:2]) < 0.05
    plain = fit_known_trajectory(reads, poses, setup.area, phase_wrap_rad=setup.phase_wrap_rad, antennas=setup.antennas)
    assert plain.phase_position is None and plain.phase_covariance is None
