"""Importers of real reader logs: one test per format on the files in tests/data/import/."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fg_rfid.errors import ImportFormatError
from fg_rfid.importers import CLOCK_SET_AFTER_NS, ImportReport, MappedColumn, import_logs, parse_mapping
from fg_rfid.importers.imu import madgwick_yaw
from fg_rfid.recording import COMMAND, READS, YAW, open_recording, summarize

DATA = Path(__file__).parents[1] / "data" / "import"
ETSI_HZ = [865.7e6, 866.3e6, 866.9e6, 867.5e6]
HANDHELD_MAP = "t=time_s:s,epc=tag,antenna=ant,phase=phase_deg:deg,frequency=freq_mhz:mhz,rssi=rssi"
FIXED = {"mode": "fixed", "antennas": [{"port": 1, "x": 0.0, "y": 0.0, "z": 1.0}]}


def assert_accounted(report: ImportReport) -> None:
    """Every input row is either written or rejected."""
    assert sum(report.rows_in.values()) == sum(report.rows_out.values()) + len(report.rejected)


def rejected_lines(report: ImportReport) -> dict[int | None, str]:
    return {r.line: r.reason for r in report.rejected}


def read_messages(path: Path, topic: str) -> list[dict]:
    return [m for _, m in open_recording(path).messages([topic])]


# -- sllurp -----------------------------------------------------------------------------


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


# -- Octane / ItemTest CSV ----------------------------------------------------------------


def test_octane_csv(tmp_path: Path) -> None:
    src = DATA / "octane.csv"
    out = tmp_path / "octane.mcap"
    report = import_logs("octane-csv", [src], out, setup=FIXED)
    assert report.rows_in == {str(src): 7} and report.rows_out == {READS: 4}
    assert rejected_lines(report) == {
        4: "phase not a finite number",
        5: "no EPC",
        6: "frequency outside 840-960 MHz",
    }
    assert_accounted(report)
    messages = read_messages(out, READS)
    assert messages[0]["frequency_hz"] == pytest.approx(902.75e6)
    assert messages[0]["phase_rad"] == pytest.approx(1.5708)
    assert messages[1]["doppler_hz"] == pytest.approx(-1.25)
    folded = next(m for m in messages if "seen_count" in m)
    assert folded["seen_count"] == 2 and folded["t_ns"] == 1_716_200_000_080_000_000
    assert 0.0 <= folded["phase_rad"] < 1e-4  # 6.2832 (2 pi, rounded) wraps to 0
    assert len(open_recording(out).reads()) == 4


def test_itemtest_csv_with_preamble_iso_times_and_loose_header(tmp_path: Path) -> None:
    src = DATA / "itemtest.csv"
    out = tmp_path / "itemtest.mcap"
    report = import_logs("octane-csv", [src], out, setup=FIXED)
    assert report.rows_in == {str(src): 4} and report.rows_out == {READS: 3}
    assert rejected_lines(report) == {7: "time is neither a number nor an ISO 8601 datetime"}
    messages = read_messages(out, READS)
    start = 1_716_200_130 * 10**9  # 2024-05-20T10:15:30Z
    assert [m["t_ns"] for m in messages] == [start, start + 20_000_000, start + 40_000_000]
    assert messages[0]["epc"] == "E2801160600002054E8B3C1A"
    assert messages[0]["rssi_dbm"] == pytest.approx(-49.0)


def test_octane_csv_without_a_header_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "noheader.csv"
    src.write_text("1,2,3\n4,5,6\n")
    with pytest.raises(ImportFormatError, match="no header"):
        import_logs("octane-csv", [src], tmp_path / "x.mcap", setup=FIXED)


def test_octane_csv_missing_a_needed_column_is_refused(tmp_path: Path) -> None:
    src = tmp_path / "nophase.csv"
    src.write_text("Epc,AntennaPortNumber,ChannelInMhz,FirstSeenTime\nAB,1,866.9,1716200000000000\n")
    with pytest.raises(ImportFormatError, match="PhaseAngleInRadians"):
        import_logs("octane-csv", [src], tmp_path / "x.mcap", setup=FIXED)


# -- generic CSV, IMU, commands: one handheld session ---------------------------------------


def test_generic_csv_with_imu_yaw_and_commands(tmp_path: Path) -> None:
    reads, imu, commands = DATA / "handheld_reads.csv", DATA / "imu_yaw.csv", DATA / "commands.csv"
    out = tmp_path / "walk.mcap"
    lines: list[str] = []
    report = import_logs("csv", [reads], out, imu=imu, commands=commands, mapping=HANDHELD_MAP, progress=lines.append)

    assert report.mode == "handheld"
    assert report.rows_in == {str(reads): 12, str(imu): 32, str(commands): 8}
    assert report.rows_out == {READS: 10, YAW: 31, COMMAND: 6}
    assert [(r.input, r.line, r.reason) for r in report.rejected] == [
        (str(reads), 7, "phase not a number"),
        (str(reads), 9, "frequency outside 840-960 MHz"),
        (str(imu), 11, "IMU value missing"),
        (str(commands), 8, "end without a start"),
        (str(commands), 9, "command not one of SCAN, TURN, MOVE"),
    ]
    assert_accounted(report)
    assert report.flag("clock_unset") is not None and report.time_offset_ns == 0
    assert lines and all(isinstance(line, str) for line in lines)

    rec = open_recording(out)
    rec.require_mode("handheld")
    r = rec.reads()
    assert r.phase_rad[0] == pytest.approx(math.radians(12.3))
    assert r.frequency_hz[0] == pytest.approx(866.9e6) and r.antenna[0] == 1
    assert r.t_ns[0] == 600_000_000
    yaw = rec.yaw()
    assert yaw.yaw_rad[-1] == pytest.approx(math.radians(100.0))
    cmds = rec.commands()
    assert list(zip(cmds.command, cmds.event))[:4] == [
        ("SCAN", "start"),
        ("SCAN", "end"),
        ("TURN", "start"),
        ("TURN", "end"),
    ]
    assert summarize(out).topics == {COMMAND: 6, YAW: 31, READS: 10}


def test_imu_nine_axis_log_gives_yaw_from_madgwick(tmp_path: Path) -> None:
    imu = DATA / "imu_marg.csv"  # flat, turning counter-clockwise at 0.5 rad/s for 2 s
    out = tmp_path / "marg.mcap"
    report = import_logs("csv", [DATA / "handheld_reads.csv"], out, imu=imu, mapping=HANDHELD_MAP)
    assert report.rows_in[str(imu)] == 102 and report.rows_out[YAW] == 101
    assert rejected_lines(report)[52] == "IMU value not a finite number"
    assert report.flag("missing_topics").details["topics"] == [COMMAND]
    yaw = open_recording(out).yaw()
    assert yaw.yaw_rad[0] == pytest.approx(0.3, abs=1e-3)  # the magnetometer fixes the start
    assert np.unwrap(yaw.yaw_rad)[-1] - yaw.yaw_rad[0] == pytest.approx(1.0, abs=0.03)


@pytest.mark.parametrize("with_magnetometer", [True, False])
def test_madgwick_constant_rate_rotation(with_magnetometer: bool) -> None:
    rate, duration, psi0 = -0.8, 4.0, 1.0
    t = np.arange(0.0, duration + 1e-9, 0.01)
    psi = psi0 + rate * t
    field = np.array([0.2, 0.0, -0.45])
    mag = np.stack([np.cos(psi) * field[0], -np.sin(psi) * field[0], np.full(t.size, field[2])], axis=1)
    samples = np.hstack([np.tile([0.0, 0.0, rate], (t.size, 1)), np.tile([0.0, 0.0, 9.81], (t.size, 1))])
    if with_magnetometer:
        samples = np.hstack([samples, mag])
    yaw = madgwick_yaw(np.round(t * 1e9).astype(np.int64), samples)
    assert np.unwrap(yaw)[-1] - yaw[0] == pytest.approx(rate * duration, abs=0.03)


def test_parse_mapping() -> None:
    mapping = parse_mapping("t=time_s:s, epc=tag ,phase=phase_deg:DEG,frequency=freq_mhz:mhz,antenna=ant")
    assert mapping == {
        "t": MappedColumn("time_s", "s"),
        "epc": MappedColumn("tag", ""),
        "phase": MappedColumn("phase_deg", "deg"),
        "frequency": MappedColumn("freq_mhz", "mhz"),
        "antenna": MappedColumn("ant", ""),
    }
    assert parse_mapping("t=a,epc=b,phase=c,channel=d")["phase"] == MappedColumn("c", "rad")


@pytest.mark.parametrize(
    "text, message",
    [
        ("t=a,epc=b,phase", "is not FIELD=COLUMN"),
        ("t=a,epc=b,phase=c,frequency=d,speed=e", "field 'speed' is unknown"),
        ("t=a:hours,epc=b,phase=c,frequency=d", "the unit of t is one of s, ms, us, ns"),
        ("t=a,epc=b,frequency=d", "lacks the field"),
        ("t=a,epc=b,phase=c", "exactly one of frequency"),
        ("t=a,epc=b,phase=c,frequency=d,channel=e", "exactly one of frequency"),
        ("t=a,t=b,epc=b,phase=c,frequency=d", "twice"),
    ],
)
def test_parse_mapping_errors(text: str, message: str) -> None:
    with pytest.raises(ImportFormatError, match=message):
        parse_mapping(text)


def test_generic_csv_mapped_column_missing_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ImportFormatError, match="'phase_rad' .mapped to phase. is not in the header"):
        import_logs(
            "csv",
            [DATA / "handheld_reads.csv"],
            tmp_path / "x.mcap",
            setup=FIXED,
            mapping={"t": "time_s", "epc": "tag", "phase": "phase_rad", "frequency": ("freq_mhz", "mhz")},
        )


def test_generic_csv_channel_index_and_no_antenna(tmp_path: Path) -> None:
    src = tmp_path / "chan.csv"
    src.write_text("t_ms,epc,phase_raw,chan\n0,ab12,0,1\n25,ab12,2048,4\n50,ab12,100,5\n")
    out = tmp_path / "chan.mcap"
    report = import_logs(
        "csv", [src], out, setup=FIXED, mapping="t=t_ms:ms,epc=epc,phase=phase_raw:impinj,channel=chan", hop_table=ETSI_HZ
    )
    assert report.rows_out == {READS: 2}
    assert rejected_lines(report) == {4: "ChannelIndex outside the hop table (1..4)"}
    assert report.flag("antenna_assumed").count == 2
    r = open_recording(out).reads()
    assert list(r.frequency_hz) == [ETSI_HZ[0], ETSI_HZ[3]]
    assert list(r.t_ns) == [0, 25_000_000] and list(r.antenna) == [1, 1]
    assert r.phase_rad[1] == pytest.approx(math.pi)


def test_commands_unterminated_start_is_kept_and_flagged(tmp_path: Path) -> None:
    commands = tmp_path / "cmd.csv"
    commands.write_text("t_ms,Command,Event\n100,SCAN,start\n200,SCAN,start\n900,MOVE,start\n")
    report = import_logs("csv", [DATA / "handheld_reads.csv"], tmp_path / "c.mcap", commands=commands, mapping=HANDHELD_MAP)
    assert report.rows_out[COMMAND] == 2
    assert rejected_lines(report)[3] == "start while the command is running"
    flag = report.flag("unterminated_commands")
    assert flag.count == 2 and flag.rows == [(str(commands), 2), (str(commands), 4)]


# -- time base, setup, options -------------------------------------------------------------


def test_inputs_on_different_clocks_are_refused(tmp_path: Path) -> None:
    imu = tmp_path / "imu.csv"
    imu.write_text("t,yaw_rad\n0.0,0.1\n0.1,0.2\n")
    with pytest.raises(ImportFormatError, match="not on one clock"):
        import_logs("octane-csv", [DATA / "octane.csv"], tmp_path / "x.mcap", imu=imu)


def test_imu_on_the_reader_clock_is_kept_absolute(tmp_path: Path) -> None:
    imu = tmp_path / "imu.csv"
    imu.write_text("t_us,yaw_rad\n1716200000000000,0.1\n1716200000050000,0.2\n")
    report = import_logs("octane-csv", [DATA / "octane.csv"], tmp_path / "x.mcap", imu=imu)
    assert report.rows_out[YAW] == 2 and report.time_offset_ns == 0
    assert open_recording(tmp_path / "x.mcap").yaw().t_ns[0] == 1_716_200_000_000_000_000


def test_one_unset_clock_row_in_a_set_clock_log_is_rejected(tmp_path: Path) -> None:
    src = tmp_path / "outlier.csv"
    lines = (DATA / "octane.csv").read_text().splitlines()
    lines.append("E2801160600002054E8B3C1A,1,903.75,5,5,-51.5,0.1,0,1")
    src.write_text("\n".join(lines) + "\n")
    report = import_logs("octane-csv", [src], tmp_path / "x.mcap", setup=FIXED)
    assert rejected_lines(report)[9] == "time before 2010 in a log whose clock is set"
    assert report.rows_out == {READS: 4}
    assert CLOCK_SET_AFTER_NS == 1_262_304_000 * 10**9


def test_mode_rule(tmp_path: Path) -> None:
    with pytest.raises(ImportFormatError, match="cannot tell the recording's mode"):
        import_logs("octane-csv", [DATA / "octane.csv"], tmp_path / "x.mcap")
    report = import_logs("octane-csv", [DATA / "octane.csv"], tmp_path / "x.mcap", setup={"antennas": FIXED["antennas"]})
    assert report.mode == "fixed"
    report = import_logs(
        "octane-csv", [DATA / "octane.csv"], tmp_path / "x.mcap", setup={"mode": "known_trajectory", "target_epc": "E2"}
    )
    assert report.mode == "known_trajectory" and report.flag("missing_topics").details["topics"] == ["/device/pose"]
    assert open_recording(tmp_path / "x.mcap").setup.target_epc == "E2"


def test_bad_setups_are_refused(tmp_path: Path) -> None:
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{mode: fixed")
    for setup, message in [
        (bad_json, "not valid JSON"),
        (tmp_path / "missing.json", "no such file"),
        ({"mode": "walking"}, "setup mode 'walking'"),
        ({"mode": "fixed", "phase_wrap_rad": 1.0}, "phase_wrap_rad"),
        ({"mode": "fixed", "antennas": [{"x": 1}]}, "antennas"),
    ]:
        with pytest.raises(ImportFormatError, match=message):
            import_logs("octane-csv", [DATA / "octane.csv"], tmp_path / "x.mcap", setup=setup)


def test_pi_wrap_folds_phase(tmp_path: Path) -> None:
    out = tmp_path / "pi.mcap"
    report = import_logs("octane-csv", [DATA / "octane.csv"], out, setup={**FIXED, "phase_wrap_rad": math.pi})
    phase = open_recording(out).reads().phase_rad
    assert np.all((phase >= 0) & (phase < math.pi))
    assert phase[1] == pytest.approx(3.1416 - math.pi, abs=1e-6)
    assert report.flag("phase_folded").count == 1


def test_hop_table_forms(tmp_path: Path) -> None:
    src = DATA / "sllurp_tuples.log"
    as_json = tmp_path / "hop.json"
    as_json.write_text(json.dumps({"hop_table_hz": ETSI_HZ}))
    for table in (ETSI_HZ, [865.7, 866.3, 866.9, 867.5], as_json, DATA / "hop_table_etsi.txt"):
        report = import_logs("sllurp", [src], tmp_path / "x.mcap", setup=FIXED, hop_table=table)
        assert report.rows_out == {READS: 5}
    report = import_logs(
        "sllurp", [src], tmp_path / "x.mcap", setup={**FIXED, "hop_table_hz": ETSI_HZ[::-1]}, hop_table=ETSI_HZ
    )
    assert report.flag("hop_table_overrides_setup") is not None
    assert open_recording(tmp_path / "x.mcap").setup.hop_table_hz == ETSI_HZ
    with pytest.raises(ImportFormatError, match="outside 840-960 MHz"):
        import_logs("sllurp", [src], tmp_path / "x.mcap", setup=FIXED, hop_table=[2.4e9])


def test_no_surviving_read_is_an_error_with_the_report(tmp_path: Path) -> None:
    src = tmp_path / "all_bad.csv"
    src.write_text("Epc,AntennaPortNumber,ChannelInMhz,FirstSeenTime,PhaseAngleInRadians\nAB,1,866.9,1716200000000000,NaN\n")
    with pytest.raises(ImportFormatError, match="all 1 rows rejected .1x phase not a finite number") as info:
        import_logs("octane-csv", [src], tmp_path / "x.mcap", setup=FIXED)
    assert info.value.report.rejected[0].line == 2
    assert not (tmp_path / "x.mcap").exists()


def test_option_errors(tmp_path: Path) -> None:
    octane = [DATA / "octane.csv"]
    with pytest.raises(ImportFormatError, match="unknown import format"):
        import_logs("rfid-magic", octane, tmp_path / "x.mcap", setup=FIXED)
    with pytest.raises(ImportFormatError, match="csv format only"):
        import_logs("octane-csv", octane, tmp_path / "x.mcap", setup=FIXED, mapping=HANDHELD_MAP)
    with pytest.raises(ImportFormatError, match="needs a column mapping"):
        import_logs("csv", octane, tmp_path / "x.mcap", setup=FIXED)
    with pytest.raises(ImportFormatError, match="also an input"):
        import_logs("octane-csv", octane, DATA / "octane.csv", setup=FIXED)
    with pytest.raises(ImportFormatError, match="no such"):
        import_logs("octane-csv", [tmp_path / "nothing.csv"], tmp_path / "x.mcap", setup=FIXED)
    with pytest.raises(ImportFormatError, match="directory"):
        import_logs("octane-csv", [tmp_path], tmp_path / "x.mcap", setup=FIXED)
    binary = tmp_path / "blob.csv"
    binary.write_bytes(b"\x00\x01\x02MCAP")
    with pytest.raises(ImportFormatError, match="binary"):
        import_logs("octane-csv", [binary], tmp_path / "x.mcap", setup=FIXED)


def test_several_inputs_are_merged_in_time_order(tmp_path: Path) -> None:
    out = tmp_path / "two.mcap"
    report = import_logs("octane-csv", [DATA / "octane.csv", DATA / "itemtest.csv"], out, setup=FIXED)
    assert report.rows_out == {READS: 7}
    assert_accounted(report)
    t = open_recording(out).reads().t_ns
    assert np.all(np.diff(t) >= 0)


def test_report_json_is_one_document(tmp_path: Path) -> None:
    report = import_logs("sllurp", [DATA / "sllurp_reads.jsonl"], tmp_path / "x.mcap", setup=DATA / "setup_fixed.json")
    doc = json.loads(json.dumps(report.to_json(), allow_nan=False))
    assert doc["in"] == {str(DATA / "sllurp_reads.jsonl"): 10}
    assert doc["out"] == {READS: 6}
    assert doc["rejected"]["total"] == 4
    assert sum(r["count"] for r in doc["rejected"]["reasons"]) == 4
    assert {r["reason"] for r in doc["rejected"]["reasons"]} >= {"no EPC"}
    assert doc["flagged"][0]["kind"] == "folded_reads" and doc["flagged"][0]["rows"][0]["line"] == 6
    assert report.to_json(max_lines_per_reason=0)["rejected"]["reasons"][0]["rows"] == []
    assert "rejected         4 rows" in report.to_text()


def test_utf16_csv_from_windows(tmp_path: Path) -> None:
    src = tmp_path / "utf16.csv"
    src.write_text((DATA / "octane.csv").read_text(), encoding="utf-16")
    report = import_logs("octane-csv", [src], tmp_path / "x.mcap", setup=FIXED)
    assert report.rows_out == {READS: 4} and len(report.rejected) == 3
