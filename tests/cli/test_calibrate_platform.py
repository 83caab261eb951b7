"""``fg-rfid calibrate-platform`` and ``fg-rfid locate --platform`` on simulated three-height
drives, the calibration's JSON, and the error lines."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fg_rfid.cli import main
from fg_rfid.errors import CalibrationFileError
from fg_rfid.known_trajectory.calibration import (
    CALIBRATION_VERSION,
    SETTINGS,
    PlatformCalibration,
    calibrate_platform,
    known_positions,
    load_known_positions,
)
from fg_rfid.known_trajectory.platform import merge_platform
from fg_rfid.recording import TagReads, open_recording
from tests.known_trajectory.simulated import straight_pass, write_pass

HEIGHTS_M = (1.5, 1.0, 0.5)
PORT_GAIN_DB = (0.0, 1.5, -2.0)
CURVATURE_DB = 12.0
#: Phase noise of the simulated reader: the phase's height is then a few centimetres off, as
#: on the robot's drives it is 18-20 cm, so the RSSI has something to add.
PHASE_NOISE_RAD = 0.4


def drive(tmp_path: Path, name: str, tags: dict[str, np.ndarray], seed: int) -> Path:
    """One drive of three antennas at three heights past ``tags``, merged into one platform
    recording (each tag at its own level: chip and orientation)."""
    rng = np.random.default_rng(seed)
    levels = {epc: rng.uniform(-50.0, -40.0) for epc in tags}
    paths = []
    for i, (z, gain) in enumerate(zip(HEIGHTS_M, PORT_GAIN_DB)):
        parts, poses = [], None
        for j, (epc, xyz) in enumerate(sorted(tags.items())):
            reads, poses = straight_pass(
                seed * 100 + 10 * j + i, xyz, boresight_rad=-np.pi / 2, antenna_z_m=z, rssi_level_db=levels[epc] + gain,
                elevation_curvature_db=CURVATURE_DB, noise_rad=PHASE_NOISE_RAD,
            )
            parts.append(replace(reads, epc=np.full(len(reads), epc)))
        reads = TagReads.concatenate(parts)
        reads = reads.select(np.argsort(reads.t_ns, kind="stable"))
        paths.append(write_pass(tmp_path / f"{name}_antenna{i + 1}.mcap", reads, poses))
    out = tmp_path / f"{name}.mcap"
    merge_platform(paths, out)
    return out


def shelf(seed: int, n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        f"E2{seed:02d}{k:04d}": np.array([0.8 + 2.4 * k / max(n - 1, 1), -rng.uniform(0.8, 1.3), rng.uniform(0.4, 1.6)])
        for k in range(n)
    }


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    tmp = tmp_path_factory.mktemp("platform")
    calibration_tags, test_tags = shelf(1, 8), shelf(2, 6)
    known = tmp / "known.json"
    known.write_text(json.dumps({epc: xyz.tolist() for epc, xyz in calibration_tags.items()}))
    return {
        "calibration": drive(tmp, "calibration", calibration_tags, 1),
        "test": drive(tmp, "test", test_tags, 2),
        "test_tags": test_tags,
        "known": known,
        "tmp": tmp,
    }


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def height_errors(document: dict, truth: dict[str, np.ndarray]) -> np.ndarray:
    return np.array([abs(t["z"] - truth[t["epc"]][2]) for t in document["targets"] if t["x"] is not None])


@pytest.fixture(scope="module")
def platform_file(drives: dict[str, object]) -> Path:
    out = Path(str(drives["tmp"])) / "platform.json"
    assert main(["calibrate-platform", str(drives["calibration"]), "--known", str(drives["known"]), "--out", str(out), "-q"]) == 0
    return out


def test_the_platform_calibration_places_the_height_and_the_phase_alone_does_worse(
    drives: dict[str, object], platform_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    calibration = PlatformCalibration.load(platform_file)
    assert calibration.ports == (1, 2, 3)
    assert calibration.known_tags == 8
    # The simulated platform's own constants come back (the tilt trades a little with the gains).
    np.testing.assert_allclose([g for _, g in calibration.rssi_height.port_gain_db], PORT_GAIN_DB, atol=1.0)
    assert calibration.rssi_height.elevation_curvature_db == pytest.approx(CURVATURE_DB, abs=3.0)
    assert calibration.rssi_height.window_deg in calibration.window_medians_m
    truth = drives["test_tags"]
    code, out, err = run(capsys, "locate", str(drives["test"]), "--all-tags", "--platform", str(platform_file), "--json")
    assert code == 0, err
    with_platform = height_errors(json.loads(out), truth)
    code, out, err = run(capsys, "locate", str(drives["test"]), "--all-tags", "--json")
    assert code == 0, err
    phase_alone = height_errors(json.loads(out), truth)
    assert len(with_platform) == len(phase_alone) == len(truth)
    # Measured: 0.8 cm with the platform, 5.9 cm with the phase alone (the package defaults).
    assert np.median(with_platform) < 0.03
    assert np.median(with_platform) <= np.median(phase_alone)


def test_the_reference_tags_calibrate_as_a_known_file_does(drives: dict[str, object], platform_file: Path) -> None:
    from_file = PlatformCalibration.load(platform_file)
    recording = open_recording(drives["calibration"])
    known = json.loads(Path(str(drives["known"])).read_text())
    # The setup's reference tags, one EPC in lower case (EPCs are hex, either case).
    references = [{"epc": epc.lower() if i == 0 else epc, "x": x, "y": y, "z": z} for i, (epc, (x, y, z)) in enumerate(known.items())]
    recording.setup = replace(recording.setup, reference_tags=references)
    calibration = calibrate_platform(recording, settings={from_file.setting: SETTINGS[from_file.setting]})
    assert calibration.known_tags == from_file.known_tags == len(known)
    assert calibration.rssi_height == from_file.rssi_height
    assert calibration.systematic_sigma_m == from_file.systematic_sigma_m
    assert calibration.height_systematic_sigma_m == from_file.height_systematic_sigma_m


def test_one_tag_with_the_platform(drives: dict[str, object], platform_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    epc, xyz = sorted(drives["test_tags"].items())[2]
    code, out, err = run(capsys, "locate", str(drives["test"]), "--epc", epc, "--platform", str(platform_file), "--json")
    assert code == 0, err
    target = json.loads(out)["target"]
    assert abs(target["z"] - xyz[2]) < 0.15
    assert np.hypot(target["x"] - xyz[0], target["y"] - xyz[1]) < 0.1


def test_the_calibration_json_round_trips(platform_file: Path, tmp_path: Path) -> None:
    calibration = PlatformCalibration.load(platform_file)
    again = tmp_path / "again.json"
    calibration.save(again)
    assert PlatformCalibration.load(again) == calibration
    assert calibration.options() == PlatformCalibration.load(again).options()
    # The options are the chosen setting's with the calibration's sigmas and RSSI model.
    options = calibration.options()
    assert options.rssi_height == calibration.rssi_height
    assert options.height_systematic_sigma_m == calibration.height_systematic_sigma_m
    assert replace(options, systematic_sigma_m=0.0, height_systematic_sigma_m=None, rssi_height=None) == SETTINGS[calibration.setting]


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(version=CALIBRATION_VERSION + 1), "version"),
        (lambda d: d.pop("rssi_height"), "damaged or incomplete"),
        (lambda d: d["rssi_height"].update(sigma_db=-1.0), "damaged or incomplete"),
        (lambda d: d.update(kind="something else"), "not a platform calibration"),
        (lambda d: d["estimator"].update(no_such_option=1), "unknown known-trajectory option"),
        (lambda d: d["estimator"].update(knot_spacing_m="fine"), "damaged or incomplete"),
        (lambda d: d.update(ports=[1, 2]), "ports"),
    ],
)
def test_a_bad_calibration_file_is_refused(platform_file: Path, tmp_path: Path, edit, message: str) -> None:  # type: ignore[no-untyped-def]
    document = json.loads(platform_file.read_text())
    edit(document)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(document))
    with pytest.raises(CalibrationFileError, match=message):
        PlatformCalibration.load(bad)


def test_known_positions_in_every_form(tmp_path: Path) -> None:
    expected = {"E1": [1.0, 2.0, 0.5], "E2": [3.0, -1.0, 1.5]}
    as_list = [{"epc": e, "x": x, "y": y, "z": z} for e, (x, y, z) in expected.items()]
    for document in (expected, as_list, {"a_first.mcap": expected, "a_second.mcap": expected}):
        got = known_positions(document, "test")
        assert {e: v.tolist() for e, v in got.items()} == expected
    # A truth.json with several drives: the recording's own entry is taken.
    other = {"E1": [9.0, 9.0, 9.0]}
    path = tmp_path / "truth.json"
    path.write_text(json.dumps({"a.mcap": expected, "b.mcap": other}))
    assert load_known_positions(path, "b.mcap")["E1"].tolist() == other["E1"]
    with pytest.raises(CalibrationFileError, match="give the positions of this drive alone"):
        load_known_positions(path, "c.mcap")
    for bad in ({"E1": [1.0, 2.0]}, [{"x": 1.0}], {"E1": ["a", 1, 2]}, 3):
        with pytest.raises(CalibrationFileError):
            known_positions(bad, "test")


def test_the_error_lines(drives: dict[str, object], platform_file: Path, tmp_path: Path,
                         capsys: pytest.CaptureFixture[str]) -> None:
    test, calibration = str(drives["test"]), str(drives["calibration"])
    not_json = tmp_path / "not.json"
    not_json.write_text("{ this is not json")
    one_port = tmp_path / "two_ports.json"
    document = json.loads(platform_file.read_text())
    document["ports"] = [1, 2, 7]
    document["rssi_height"]["port_gain_db"] = {"1": 0.0, "2": 1.5, "7": -2.0}
    one_port.write_text(json.dumps(document))
    handheld = Path(__file__).resolve().parents[2] / "data" / "handheld-exp2a-seed1.mcap"
    cases = [
        (("locate", test, "--all-tags", "--platform", str(tmp_path / "missing.json")), "not found"),
        (("locate", test, "--all-tags", "--platform", str(not_json)), "is not JSON"),
        (("locate", test, "--all-tags", "--platform", str(one_port)), "no port 7"),
        (("locate", str(handheld), "--platform", str(platform_file)), "handheld recording"),
        (("calibrate-platform", calibration, "--known", str(not_json), "--out", str(tmp_path / "p.json")), "is not JSON"),
        (("calibrate-platform", calibration, "--out", str(tmp_path / "p.json")), "no reference_tags"),
        (("calibrate-platform", str(handheld), "--out", str(tmp_path / "p.json")), "handheld recording"),
        (("calibrate-platform", calibration, "--out", calibration), "the recording itself"),
        (("calibrate-platform", str(drives["tmp"] / "calibration_antenna1.mcap"), "--known", str(drives["known"]),
          "--out", str(tmp_path / "p.json")), "several antennas"),
    ]
    for argv, message in cases:
        code, out, err = run(capsys, *argv)
        assert code == 2, (argv, err)
        assert err.count("\n") == 1 and message in err and "Traceback" not in err, (argv, err)
    assert not (tmp_path / "p.json").exists()

