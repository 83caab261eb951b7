"""Several antennas on one platform: merging their recordings, and one graph with the height."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fg_rfid.cli import main
from fg_rfid.errors import RecordingError
from fg_rfid.known_trajectory import fit_known_trajectory, locate_all_tags
from fg_rfid.known_trajectory.looks import NO_READ_IN_SPAN
from fg_rfid.known_trajectory.platform import merge_platform
from fg_rfid.known_trajectory.track import antenna_track
from fg_rfid.recording import TagReads, open_recording
from tests.known_trajectory.simulated import straight_pass, write_pass

HEIGHTS_M = (1.5, 1.0, 0.5)


def three_antennas(tmp_path: Path, tag: np.ndarray) -> list[Path]:
    """One drive past ``tag`` (x, y, z) read by three antennas at three heights, one file each."""
    paths = []
    for i, z in enumerate(HEIGHTS_M):
        reads, poses = straight_pass(20 + i, tag, boresight_rad=-np.pi / 2, antenna_z_m=z)
        paths.append(write_pass(tmp_path / f"antenna{i + 1}.mcap", reads, poses))
    return paths


def test_merge_measures_the_offsets_from_the_poses(tmp_path: Path) -> None:
    out = tmp_path / "drive.mcap"
    antennas, counts = merge_platform(three_antennas(tmp_path, np.array([2.0, -1.0, 0.8])), out)
    assert [a.port for a in antennas] == [1, 2, 3]
    np.testing.assert_allclose([a.z for a in antennas], [0.0, -0.5, -1.0], atol=1e-9)
    np.testing.assert_allclose([[a.x, a.y, a.yaw_rad] for a in antennas], 0.0, atol=1e-9)
    recording = open_recording(out)
    setup = recording.setup
    assert all(a["frame"] == "device" for a in setup.antennas or [])
    reads, poses = recording.reads(), recording.device_poses()
    assert counts["/rfid/reads"] == len(reads) and sorted(np.unique(reads.antenna)) == [1, 2, 3]
    # Each port's world position is the platform pose composed with its offset.
    track = antenna_track(reads, poses, setup.antennas)
    for port, z in zip((1, 2, 3), HEIGHTS_M):
        np.testing.assert_allclose(track.xyz[reads.antenna == port, 2], z, atol=1e-9)


def test_one_graph_for_three_heights_observes_the_tag_height(tmp_path: Path) -> None:
    tag = np.array([2.0, -1.0, 0.8])
    out = tmp_path / "drive.mcap"
    merge_platform(three_antennas(tmp_path, tag), out)
    recording = open_recording(out)
    setup = recording.setup
    fit = fit_known_trajectory(
        recording.reads(), recording.device_poses(), setup.area, phase_wrap_rad=setup.phase_wrap_rad, antennas=setup.antennas
    )
    assert fit.position.shape == (3,) and fit.covariance.shape == (3, 3)
    assert np.linalg.norm(fit.position[:2] - tag[:2]) < 0.05
    assert abs(fit.position[2] - tag[2]) < 0.1
    assert len({port for port, _ in fit.offsets_rad}) == 3  # one offset per antenna


def test_merge_rejects_a_single_input_and_mixed_wraps(tmp_path: Path) -> None:
    paths = three_antennas(tmp_path, np.array([2.0, -1.0, 0.8]))
    with pytest.raises(RecordingError, match="at least two"):
        merge_platform(paths[:1], tmp_path / "x.mcap")
    reads, poses = straight_pass(30, np.array([2.0, -1.0]), boresight_rad=-np.pi / 2)
    other = write_pass(tmp_path / "two_pi.mcap", reads, poses, wrap_rad=2 * np.pi)
    with pytest.raises(RecordingError, match="wraps"):
        merge_platform([paths[0], other], tmp_path / "x.mcap")


def test_all_tags_json_and_merge_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    paths = three_antennas(tmp_path, np.array([2.0, -1.0, 0.8]))
    out = tmp_path / "drive.mcap"
    assert main(["merge-platform", *map(str, paths), "--out", str(out), "--json"]) == 0
    merged = json.loads(capsys.readouterr().out)
    assert [a["port"] for a in merged["antennas"]] == [1, 2, 3]
    assert main(["locate", str(out), "--all-tags", "--json"]) == 0
    document = json.loads(capsys.readouterr().out)
    assert set(document) == {"method", "mode", "runtime_s", "targets"}
    assert document["mode"] == "known_trajectory" and len(document["targets"]) == 1
    target = document["targets"][0]
    for key in ("epc", "x", "y", "z", "sigma_x", "sigma_y", "sigma_z", "frame"):
        assert key in target
    assert target["frame"] == "world" and target["epc"] == "E200" and target["sigma_z"] > 0
    assert main(["locate", str(out), "--all-tags", "--epc", "E200"]) != 0
    assert "leave out --epc" in capsys.readouterr().err


def test_all_tags_lists_a_tag_it_cannot_locate(tmp_path: Path) -> None:
    reads, poses = straight_pass(31, np.array([2.0, -1.0]), boresight_rad=-np.pi / 2)
    few = reads.select(np.arange(2))
    path = write_pass(tmp_path / "few.mcap", few, poses)
    result = locate_all_tags(path)
    assert len(result.targets) == 1 and result.targets[0].fit is None
    assert result.to_json()["targets"][0]["x"] is None and "aperture" in result.targets[0].error


def test_all_tags_interpolates_once_and_fits_each_tag_as_alone(tmp_path: Path) -> None:
    near, poses = straight_pass(41, np.array([2.0, -1.0]), boresight_rad=-np.pi / 2)
    far, _ = straight_pass(42, np.array([3.0, -1.4]), boresight_rad=-np.pi / 2)
    late, _ = straight_pass(43, np.array([1.0, -1.0]), boresight_rad=-np.pi / 2)
    far.epc[:] = "E201"
    late.epc[:] = "E202"
    late.t_ns[:] += int(poses.t_ns[-1]) + 1  # read after the trajectory ends: no antenna position
    reads = TagReads.concatenate([near, far, late])
    path = write_pass(tmp_path / "three.mcap", reads.select(np.argsort(reads.t_ns, kind="stable")), poses)
    result = locate_all_tags(path)
    assert [t.epc for t in result.targets] == ["E200", "E201", "E202"]
    recording = open_recording(path)
    setup = recording.setup
    for target in result.targets[:2]:
        alone = fit_known_trajectory(
            recording.reads(target.epc), recording.device_poses(), setup.area, phase_wrap_rad=setup.phase_wrap_rad
        )
        assert target.fit is not None
        np.testing.assert_allclose(target.fit.position, alone.position, atol=1e-9)
    assert result.targets[2].fit is None and result.targets[2].error == NO_READ_IN_SPAN


def test_all_tags_out_writes_every_tag_for_foxglove(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tests.export.test_foxglove import _check_estimates_validate, _read

    drive = tmp_path / "drive.mcap"
    merge_platform(three_antennas(tmp_path, np.array([2.0, -1.0, 0.8])), drive)
    est = tmp_path / "est.mcap"
    assert main(["locate", str(drive), "--all-tags", "--out", str(est), "--json"]) == 0
    target = json.loads(capsys.readouterr().out)["targets"][0]
    topics, metadata = _read(est)
    assert "fg_rfid.setup" in metadata and "/rfid/reads" in topics and "/device/pose" in topics
    assert _check_estimates_validate(topics) > 0
    (pose,) = [json.loads(m[-1]) for m in topics["/estimate/tag"]]
    position = pose["pose"]["position"]
    np.testing.assert_allclose([position["x"], position["y"], position["z"]], [target["x"], target["y"], target["z"]])
    (ellipse,) = [json.loads(m[-1]) for m in topics["/estimate/uncertainty"]]
    assert [e["id"] for e in ellipse["entities"]] == [target["epc"]]
    assert len(topics["/setup/antennas"]) == 1
