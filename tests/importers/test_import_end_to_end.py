"""A reader's logs, imported, run through info, locate and track like a native recording.

The simulators' recordings are exported as a real reader and IMU would log them (sllurp tag
reports in Impinj units with a ChannelIndex and a hop table; Octane CSV; IMU and command CSVs),
imported with ``fg-rfid import``, and the estimators must give the same answer as on the
original (up to the readers' quantisation of phase to 4096 steps).
"""

import json

import numpy as np
import pytest

from fg_rfid.fixed.track import track
from fg_rfid.handheld.locate import locate
from fg_rfid.recording import COMMAND, READS, YAW, open_recording
from fg_rfid.sim import simulate_fixed, simulate_handheld
from tests.cli_helpers import run_cli


def _export_handheld(sim, folder):
    """sllurp JSON lines (ChannelIndex into the hop table), IMU yaw CSV, command CSV."""
    freqs = sorted({m["frequency_hz"] for m in sim.messages[READS]})
    lines = []
    for m in sim.messages[READS]:
        us = m["t_ns"] // 1000
        lines.append(json.dumps({
            "EPC-96": m["epc"], "AntennaID": [m["antenna"]], "ChannelIndex": [freqs.index(m["frequency_hz"]) + 1],
            "ImpinjRFPhaseAngle": [int(m["phase_rad"] / (2 * np.pi) * 4096) % 4096],
            "ImpinjPeakRSSI": [int(round((m["rssi_dbm"] or -60) * 100))],
            "FirstSeenTimestampUTC": [us], "LastSeenTimestampUTC": [us], "TagSeenCount": [1],
        }))
    (folder / "reads.jsonl").write_text("\n".join(lines) + "\n")
    imu = ["t,yaw_rad"] + [f"{m['t_ns'] / 1e9:.6f},{m['yaw_rad']:.6f}" for m in sim.messages[YAW]]
    (folder / "imu.csv").write_text("\n".join(imu) + "\n")
    cmds = ["t,command,event"] + [f"{m['t_ns'] / 1e9:.6f},{m['command']},{m['event']}" for m in sim.messages[COMMAND]]
    (folder / "commands.csv").write_text("\n".join(cmds) + "\n")
    setup = {"mode": "handheld", "target_epc": sim.truth.target_epc, "phase_wrap_rad": sim.setup.phase_wrap_rad,
             "hop_table_hz": freqs}
    (folder / "setup.json").write_text(json.dumps(setup))


def test_handheld_sllurp_import_locates_like_the_original(tmp_path):
    sim = simulate_handheld("exp2a", 3, tmp_path / "original.mcap", channel_plan="etsi")
    _export_handheld(sim, tmp_path)
    proc = run_cli(
        "import", "sllurp", tmp_path / "reads.jsonl", "--setup", tmp_path / "setup.json",
        "--imu", tmp_path / "imu.csv", "--commands", tmp_path / "commands.csv",
        "--out", tmp_path / "imported.mcap", "--json",
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["rejected"]["total"] == 0
    assert report["out"][READS] == len(sim.messages[READS])
    info = run_cli("info", tmp_path / "imported.mcap", "--json")
    assert json.loads(info.stdout)["topics"][READS] == len(sim.messages[READS])
    # 4096-step phase quantisation (1.5 mrad) is far below the 0.1 rad noise: the factor graph
    # gives the same answer. The particle filter's resampling amplifies any change of its
    # weights, so only its bearing (which it gets right) is compared, loosely.
    for method, bearing_tol, check_distance in (("fg", 1.0, True), ("pf", 10.0, False)):
        a = locate(tmp_path / "original.mcap", method=method)
        b = locate(tmp_path / "imported.mcap", method=method)
        assert len(a.estimates) == len(b.estimates) == len(sim.truth.scans)
        assert b.estimates[-1].bearing_deg == pytest.approx(a.estimates[-1].bearing_deg, abs=bearing_tol)
        if check_distance:
            assert b.estimates[-1].distance_m == pytest.approx(a.estimates[-1].distance_m, rel=0.05, abs=0.02)


def test_fixed_octane_import_tracks_like_the_original(tmp_path):
    sim = simulate_fixed("straight", 2, tmp_path / "original.mcap")
    rows = ["Epc,AntennaPortNumber,ChannelInMhz,FirstSeenTime,LastSeenTime,PeakRssiInDbm,PhaseAngleInRadians,TagSeenCount"]
    for m in sim.messages[READS]:
        us = m["t_ns"] // 1000
        rows.append(f"{m['epc']},{m['antenna']},{m['frequency_hz'] / 1e6:.3f},{us},{us},{m['rssi_dbm'] or -60:.1f},{m['phase_rad']:.6f},1")
    (tmp_path / "octane.csv").write_text("\n".join(rows) + "\n")
    setup = {k: v for k, v in sim.setup.to_metadata().items()}
    setup = {k: (json.loads(v) if k in ("antennas", "antenna_pairs", "area", "reference_tags") else v) for k, v in setup.items()}
    (tmp_path / "setup.json").write_text(json.dumps(setup))
    proc = run_cli("import", "octane-csv", tmp_path / "octane.csv", "--setup", tmp_path / "setup.json",
                   "--out", tmp_path / "imported.mcap", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["rejected"]["total"] == 0
    rec = open_recording(tmp_path / "imported.mcap")
    assert rec.setup.mode == "fixed" and len(rec.reads()) == len(sim.messages[READS])
    for method in ("nn-kf", "fg"):
        a = track(tmp_path / "original.mcap", method=method)
        b = track(tmp_path / "imported.mcap", method=method)
        ta, xa = a.as_arrays()
        tb, xb = b.as_arrays()
        truth_b = sim.truth.position_at(tb)[:, :2]
        err_a = np.linalg.norm(xa - sim.truth.position_at(ta)[:, :2], axis=1).mean()
        err_b = np.linalg.norm(xb - truth_b, axis=1).mean()
        assert err_b == pytest.approx(err_a, abs=0.02)
