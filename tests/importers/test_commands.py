"""fg_rfid.importers.commands: handheld command markers."""

from __future__ import annotations

from pathlib import Path

from fg_rfid.importers import import_logs
from fg_rfid.recording import COMMAND
from tests.importers.logs import DATA, HANDHELD_MAP, rejected_lines


def test_commands_unterminated_start_is_kept_and_flagged(tmp_path: Path) -> None:
    commands = tmp_path / "cmd.csv"
    commands.write_text("t_ms,Command,Event\n100,SCAN,start\n200,SCAN,start\n900,MOVE,start\n")
    report = import_logs("csv", [DATA / "handheld_reads.csv"], tmp_path / "c.mcap", commands=commands, mapping=HANDHELD_MAP)
    assert report.rows_out[COMMAND] == 2
    assert rejected_lines(report)[3] == "start while the command is running"
    flag = report.flag("unterminated_commands")
    assert flag.count == 2 and flag.rows == [(str(commands), 2), (str(commands), 4)]
