"""fg_rfid.importers.sllurp: sllurp logs (JSON lines, Python dicts, JSON arrays)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from fg_rfid.errors import ImportFormatError
from fg_rfid.importers import import_logs
from fg_rfid.recording import READS, open_recording, summarize
from tests.importers.logs import DATA, ETSI_HZ, FIXED, assert_accounted, read_messages, rejected_lines


def test_sllurp_json_lines(tmp_path: Path) -> None:
    src = DATA / "sllurp_reads.jsonl"
    out = tmp_path / "reads.mcap"
    report = import_logs("sllurp", [src], out, setup=DATA / "setup_fixed.json")

    assert report.rows_in == {str(src): 10}
    assert report.skipped_lines == {str(src): 2}  # a log line and a blank line
    assert report.rows_out == {READS: 6}
    assert rejected_lines(report) == {
        4: "phase not a finite number",
        5: "phase outside 0..4095 (Impinj units)",
        7: "ChannelIndex outside the hop table (1..4)",
        8: "no EPC",
    }
    assert_accounted(report)
    folded = report.flag("folded_reads")
    assert folded is not None and folded.count == 1 and folded.rows == [(str(src), 6)]
    assert folded.details["reads_folded"] == 3
    assert report.flag("clock_unset") is None and report.time_offset_ns == 0

    messages = read_messages(out, READS)
    t = [m["t_ns"] for m in messages]
    assert t == sorted(t)  # lines 9 and 10 are out of order in the log
    assert t[0] == 1_700_000_000_000_000 * 1000  # a set clock is kept as Unix time
    first = messages[0]
    assert first["epc"] == "300833B2DDD9014000000000"
    assert first["phase_rad"] == pytest.approx(1024 * 2 * math.pi / 4096)
    assert first["frequency_hz"] == ETSI_HZ[0]
    assert first["rssi_dbm"] == pytest.approx(-51.5)
    assert first["doppler_hz"] == pytest.approx(2.0)
    assert [m.get("seen_count") for m in messages].count(3) == 1
    phase_4095 = next(m for m in messages if m["t_ns"] == 1_700_000_000_075_000_000)
    assert phase_4095["phase_rad"] == pytest.approx(4095 * 2 * math.pi / 4096)
    # a folded report is timed at LastSeen
    assert next(m for m in messages if "seen_count" in m)["t_ns"] == 1_700_000_000_090_000_000

    summary = summarize(out)
    assert summary.mode == "fixed" and summary.topics == {READS: 6}
    assert summary.frequencies_hz == ETSI_HZ
    assert len(open_recording(out).reads()) == 6
    assert open_recording(out).setup.hop_table_hz == ETSI_HZ


def test_sllurp_python_dicts_with_one_tuples_and_unset_clock(tmp_path: Path) -> None:
    src = DATA / "sllurp_tuples.log"
    out = tmp_path / "tuples.mcap"
    report = import_logs("sllurp", [src], out, setup=FIXED, hop_table=DATA / "hop_table_etsi.txt")

    # one report on line 2, two on line 3, one pretty-printed over lines 4-11, lines 12, 13, 14
    assert report.rows_in == {str(src): 7}
    assert report.rows_out == {READS: 5}
    assert rejected_lines(report) == {
        12: "ChannelIndex outside the hop table (1..4)",
        13: "not a tag report (unparsable dict)",
    }
    assert_accounted(report)
    clock = report.flag("clock_unset")
    assert clock is not None and clock.details["offset_ns"] == 12_345_678_000
    assert report.time_offset_ns == 12_345_678_000

    messages = read_messages(out, READS)
    assert [m["t_ns"] for m in messages] == [0, 50_000_000, 51_322_000, 100_000_000, 250_000_000]
    assert {m["epc"] for m in messages} == {"E2801160600002054E8B3C1A", "300833B2DDD9014000000000"}
    assert messages[0]["rssi_dbm"] == pytest.approx(-48.0)  # ImpinjPeakRSSI wins over PeakRSSI
    assert messages[2]["seen_count"] == 4
    assert messages[3]["frequency_hz"] == ETSI_HZ[2]  # the pretty-printed report, ChannelIndex 3
    assert report.flag("folded_reads").count == 1


def test_sllurp_json_array_keeps_line_numbers(tmp_path: Path) -> None:
    reports = [
        {"EPC": "AABB", "AntennaID": 1, "frequency_hz": 866.9e6, "ImpinjRFPhaseAngle": k * 100, "FirstSeenTimestampUTC": k}
        for k in range(3)
    ]
    reports[1]["AntennaID"] = 0
    src = tmp_path / "array.json"
    src.write_text(json.dumps(reports, indent=2))
    report = import_logs("sllurp", [src], tmp_path / "a.mcap", setup=FIXED)
    assert report.rows_in == {str(src): 3} and report.rows_out == {READS: 2}
    (rejection,) = report.rejected
    assert rejection.reason == "antenna port not an integer in 1..65535"
    assert src.read_text().splitlines()[rejection.line - 1].strip() == "{"


def test_sllurp_channel_index_needs_a_hop_table(tmp_path: Path) -> None:
    with pytest.raises(ImportFormatError, match="--hop-table"):
        import_logs("sllurp", [DATA / "sllurp_tuples.log"], tmp_path / "x.mcap", setup=FIXED)
    assert not (tmp_path / "x.mcap").exists()


def test_sllurp_refuses_a_file_of_another_format(tmp_path: Path) -> None:
    with pytest.raises(ImportFormatError, match="no sllurp tag report"):
        import_logs("sllurp", [DATA / "octane.csv"], tmp_path / "x.mcap", setup=FIXED)
