"""The known-trajectory estimator on simulated rail recordings, on real AdaRF data, and its errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

from fg_rfid.errors import EstimationError, RecordingError
from fg_rfid.known_trajectory import KnownTrajectoryOptions, fit_known_trajectory, locate_known_trajectory
from fg_rfid.recording import DEVICE_POSE, READS, DevicePoses, Setup, TagReads, open_recording, write_recording
from fg_rfid.signal import wavelength_m

FREQUENCIES_HZ = 920.625e6 + 1.0e6 * np.arange(4)
AREA = {"x_min": -0.5, "x_max": 1.5, "y_min": 0.1, "y_max": 1.5}
ADARF = Path(__file__).resolve().parents[2] / "data" / "adarf-d1-train"
STOP_NS = 1_000_000_000


def rail_recording(
    seed: int,
    tag: np.ndarray,
    noise_rad: float = 0.1,
    multipath_rad: float = 0.0,
    multipath_length_m: float = 0.4,
    stops_xyz: np.ndarray | None = None,
    reads_per_cell: int = 2,
    wrap_rad: float = 2 * np.pi,
) -> tuple[TagReads, DevicePoses]:
    """An antenna that stops at points along a rail and reads one tag on every frequency.

    ``phase = 4 pi d / lambda + offset_f + m(s) + noise (mod wrap)``, with a random offset per
    frequency and ``m`` an Ornstein-Uhlenbeck multipath process along the rail, shared by the
    frequencies. ``tag`` is ``(x, y)`` (height 0) or ``(x, y, z)``.
    """
    rng = np.random.default_rng(seed)
    if stops_xyz is None:
        x = np.linspace(0.02, 1.0, 40)
        stops_xyz = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    n = stops_xyz.shape[0]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(stops_xyz, axis=0), axis=1))])
    multipath = np.zeros(n)
    if multipath_rad > 0:
        decay = np.exp(-np.diff(s) / multipath_length_m)
        multipath[0] = rng.normal(0, multipath_rad)
        for j in range(1, n):
            multipath[j] = decay[j - 1] * multipath[j - 1] + rng.normal(0, multipath_rad * np.sqrt(1 - decay[j - 1] ** 2))
    offsets = rng.uniform(0, 2 * np.pi, FREQUENCIES_HZ.size)
    p = np.append(np.asarray(tag, dtype=float), 0.0)[:3]
    t, f, phase = [], [], []
    per_stop = FREQUENCIES_HZ.size * reads_per_cell
    for j in range(n):
        d = np.linalg.norm(p - stops_xyz[j])
        times = j * STOP_NS + 10_000_000 + np.arange(per_stop) * (900_000_000 // per_stop)
        freq = np.repeat(FREQUENCIES_HZ, reads_per_cell)
        t.append(times)
        f.append(freq)
        offset = np.repeat(offsets, reads_per_cell)
        phase.append(4 * np.pi * d / wavelength_m(freq) + offset + multipath[j] + rng.normal(0, noise_rad, per_stop))
    t_ns = np.concatenate(t).astype(np.int64)
    count = t_ns.size
    reads = TagReads(
        t_ns=t_ns,
        epc=np.full(count, "E200"),
        antenna=np.ones(count, dtype=np.int64),
        phase_rad=np.mod(np.concatenate(phase), wrap_rad),
        frequency_hz=np.concatenate(f),
        rssi_dbm=np.full(count, -55.0),
        doppler_hz=np.full(count, np.nan),
    )
    pose_t = np.ravel(np.column_stack([np.arange(n) * STOP_NS, np.arange(n) * STOP_NS + 990_000_000]))
    poses = DevicePoses(
        t_ns=pose_t.astype(np.int64),
        x=np.repeat(stops_xyz[:, 0], 2),
        y=np.repeat(stops_xyz[:, 1], 2),
        z=np.repeat(stops_xyz[:, 2], 2),
        yaw_rad=np.full(2 * n, np.nan),
    )
    return reads, poses


def write_rail(path: Path, reads: TagReads, poses: DevicePoses, target_epc: str | None = "E200") -> Path:
    pose_messages = [
        {"t_ns": int(t), "x": float(x), "y": float(y), "z": float(z)} for t, x, y, z in zip(poses.t_ns, poses.x, poses.y, poses.z)
    ]
    setup = Setup(mode="known_trajectory", area=AREA, target_epc=target_epc)
    write_recording(path, setup, {READS: reads.to_messages(), DEVICE_POSE: pose_messages})
    return path


def random_tag(seed: int) -> np.ndarray:
    rng = np.random.default_rng(10_000 + seed)
    return np.array([rng.uniform(0.1, 0.9), rng.uniform(0.3, 1.0)])


# -- simulated rails ----------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_a_tag_from_noisy_reads(seed: int) -> None:
    tag = random_tag(seed)
    reads, poses = rail_recording(seed, tag, noise_rad=0.2)
    fit = fit_known_trajectory(reads, poses, AREA)
    assert np.linalg.norm(fit.position - tag) < 0.01
    assert fit.covariance.shape == (2, 2)
    assert fit.noise.read_rad == pytest.approx(0.2, rel=0.15)


def test_area_picks_the_side_of_the_rail() -> None:
    tag = np.array([0.45, 0.6])
    reads, poses = rail_recording(3, tag)
    mirrored = {"x_min": -0.5, "x_max": 1.5, "y_min": -1.5, "y_max": -0.1}
    near = fit_known_trajectory(reads, poses, AREA).position
    far = fit_known_trajectory(reads, poses, mirrored).position
    np.testing.assert_allclose(near, tag, atol=0.01)
    np.testing.assert_allclose(far, [tag[0], -tag[1]], atol=0.01)


def test_pi_ambiguous_reader() -> None:
    tag = np.array([0.6, 0.5])
    reads, poses = rail_recording(4, tag, noise_rad=0.05, wrap_rad=np.pi)
    fit = fit_known_trajectory(reads, poses, AREA, phase_wrap_rad=np.pi)
    assert np.linalg.norm(fit.position - tag) < 0.01


def test_uncertainty_covers_the_error_under_multipath() -> None:
    """30 rails with correlated multipath (0.3 rad, 0.4 m) on top of read noise: the truth falls
    inside the 2-sigma ellipse about as often as it should (86 %), and errors stay small."""
    inside, errors = [], []
    for seed in range(30):
        tag = random_tag(seed)
        reads, poses = rail_recording(100 + seed, tag, noise_rad=0.1, multipath_rad=0.3)
        fit = fit_known_trajectory(reads, poses, AREA)
        e = fit.position - tag
        errors.append(np.linalg.norm(e))
        inside.append(e @ np.linalg.solve(fit.covariance, e) <= chi2.ppf(0.8647, 2))
    assert np.median(errors) < 0.05
    assert 0.7 <= np.mean(inside) <= 1.0


def test_known_tag_height_off_the_rail_plane() -> None:
    """A rail sees only the distance from its axis: a tag 0.3 m above it is found at the right y
    when its height is given, and too far out when it is not."""
    tag = np.array([0.5, 0.6, 0.3])
    reads, poses = rail_recording(5, tag, noise_rad=0.05)
    given = fit_known_trajectory(reads, poses, AREA, options=KnownTrajectoryOptions(tag_z_m=0.3))
    ignored = fit_known_trajectory(reads, poses, AREA)
    np.testing.assert_allclose(given.position, tag[:2], atol=0.01)
    assert ignored.position[1] == pytest.approx(np.hypot(0.6, 0.3), abs=0.01)


def test_free_height_from_a_trajectory_at_two_heights() -> None:
    """With passes at two heights the height is observable: a Point3 tag is recovered."""
    x = np.linspace(0.02, 1.0, 30)
    stops = np.vstack(
        [np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]), np.column_stack([x[::-1], np.zeros_like(x), np.full_like(x, 0.5)])]
    )
    tag = np.array([0.4, 0.7, 0.35])
    reads, poses = rail_recording(6, tag, noise_rad=0.05, stops_xyz=stops)
    options = KnownTrajectoryOptions(free_z=True, tag_z_m=0.25, z_prior_sigma_m=1.0)
    fit = fit_known_trajectory(reads, poses, AREA, options=options)
    assert fit.position.shape == (3,) and fit.covariance.shape == (3, 3)
    np.testing.assert_allclose(fit.position, tag, atol=0.02)


# -- the recording interface and errors -----------------------------------------------------------


def test_locate_known_trajectory_from_a_file(tmp_path: Path) -> None:
    tag = np.array([0.3, 0.8])
    path = write_rail(tmp_path / "rail.mcap", *rail_recording(7, tag))
    result = locate_known_trajectory(path)
    assert (result.method, result.mode, result.epc, result.estimates) == ("fg", "known_trajectory", "E200", [])
    target = result.target
    assert target is not None and target.frame == "world" and target.z is None
    assert np.hypot(target.x - tag[0], target.y - tag[1]) < 0.01
    assert target.covariance.shape == (2, 2)
    assert target.sigma_x == pytest.approx(np.sqrt(target.covariance[0, 0]))
    assert target.sigma_y == pytest.approx(np.sqrt(target.covariance[1, 1]))
    document = json.loads(json.dumps(result.to_json()))
    assert document["target"]["sigma_y"] > 0 and result.runtime_s > 0


def test_unknown_epc_is_a_recording_error(tmp_path: Path) -> None:
    path = write_rail(tmp_path / "rail.mcap", *rail_recording(8, np.array([0.5, 0.5])))
    with pytest.raises(RecordingError, match="never read"):
        locate_known_trajectory(path, "DEADBEEF")


def test_no_reads_is_an_estimation_error() -> None:
    _, poses = rail_recording(9, np.array([0.5, 0.5]))
    with pytest.raises(EstimationError, match="no reads"):
        fit_known_trajectory(TagReads.empty(), poses, AREA)


def test_reads_outside_the_trajectory_or_without_aperture_are_estimation_errors() -> None:
    reads, poses = rail_recording(10, np.array([0.5, 0.5]))
    late = reads.select(np.arange(len(reads)))
    late.t_ns = late.t_ns + poses.t_ns[-1] + 1
    with pytest.raises(EstimationError, match="time span"):
        fit_known_trajectory(late, poses, AREA)
    still = reads.select(reads.t_ns < STOP_NS)
    with pytest.raises(EstimationError, match="aperture"):
        fit_known_trajectory(still, poses, AREA)
    with pytest.raises(EstimationError, match="area"):
        fit_known_trajectory(reads, poses, None)


# -- real data ------------------------------------------------------------------------------------


def test_real_rail_recording() -> None:
    """AdaRF 181118-01 (tags at y = 0.45 m): median error over its 5 tags below 9 cm.

    Measured 3 cm here; the per-file medians of the other files are 4-7 cm, except the farthest
    line (181211-06, y = 0.85 m) at about 15 cm, so the bound is not claimed for every file.
    """
    file = ADARF / "181118-01-50-8.mcap"
    truth = json.loads((ADARF / "truth.json").read_text())[file.name]
    recording = open_recording(file)
    reads, poses = recording.reads(), recording.device_poses()
    errors = []
    for epc, (x, y) in truth.items():
        fit = fit_known_trajectory(reads.select(reads.epc == epc), poses, recording.setup.area)
        errors.append(np.hypot(fit.position[0] - x, fit.position[1] - y))
    assert np.median(errors) < 0.09
