"""``fg-rfid info`` and the command line's error behaviour."""

import json

from fg_rfid.recording import READS, Setup, write_recording
from tests.cli_helpers import assert_clean_error, run_cli


def _recording(tmp_path):
    path = tmp_path / "r.mcap"
    reads = [
        {"t_ns": i * 1_000_000, "epc": "aa" if i % 3 else "bb", "antenna": 1 + i % 2, "phase_rad": 1.0,
         "frequency_hz": 865.7e6 if i % 2 else 866.3e6, "rssi_dbm": None, "doppler_hz": None}
        for i in range(30)
    ]
    write_recording(path, Setup(mode="fixed"), {READS: reads})
    return path


def test_info_json(tmp_path):
    proc = run_cli("info", _recording(tmp_path), "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["mode"] == "fixed"
    assert doc["topics"] == {READS: 30}
    assert doc["epcs"] == {"aa": 20, "bb": 10}
    assert doc["frequencies_hz"] == [865.7e6, 866.3e6]
    assert doc["antennas"] == [1, 2]
    assert abs(doc["duration_s"] - 0.029) < 1e-9


def test_info_text(tmp_path):
    proc = run_cli("info", _recording(tmp_path))
    assert proc.returncode == 0
    assert "fixed" in proc.stdout and "aa" in proc.stdout and "865.700" in proc.stdout


def test_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89PNG not a recording")
    assert "not an MCAP file" in assert_clean_error(run_cli("info", bad))
    assert "no such file" in assert_clean_error(run_cli("info", tmp_path / "missing.mcap"))
    good = _recording(tmp_path)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good.read_bytes()[:300])
    assert "truncated" in assert_clean_error(run_cli("info", cut))


def test_help_for_every_subcommand():
    proc = run_cli("--help")
    assert proc.returncode == 0
    for name in ("info",):
        assert run_cli(name, "--help").returncode == 0
