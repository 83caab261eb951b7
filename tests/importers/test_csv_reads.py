"""fg_rfid.importers.csv_reads: any CSV through a column mapping."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from fg_rfid.errors import ImportFormatError
from fg_rfid.importers import MappedColumn, import_logs, parse_mapping
from fg_rfid.recording import COMMAND, READS, YAW, open_recording, summarize
from tests.importers.logs import DATA, ETSI_HZ, FIXED, HANDHELD_MAP, assert_accounted, rejected_lines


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
