"""``--version``, ``--quiet`` / ``--verbose``, progress bars only on a terminal, ``import --strict``,
and training without torch."""

import fcntl
import importlib.metadata
import json
import os
import pty
import struct
import subprocess
import sys
import termios

import pytest

from fg_rfid.cli import build_parser
from tests.cli_helpers import assert_clean_error, run_cli

HANDHELD = "data/handheld-exp2a-seed1.mcap"
IMPORT_DATA = "tests/data/import"


def test_version_is_the_installed_distribution():
    proc = run_cli("--version")
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"fg-rfid {importlib.metadata.version('fg_rfid')}"


def _leaf_commands(parser):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, command in action.choices.items():
                inner = list(_leaf_commands(command))
                yield from inner or [(name, command)]


def test_every_command_takes_quiet_and_verbose():
    leaves = list(_leaf_commands(build_parser()))
    assert {name for name, _ in leaves} >= {"info", "import", "locate", "track", "export", "guide", "train-nn", "bench", "handheld", "fixed"}
    for name, command in leaves:
        flags = {flag for a in command._actions for flag in a.option_strings}
        assert {"--quiet", "--verbose"} <= flags, name


def test_piped_stderr_has_no_progress_and_verbose_has_stage_lines(tmp_path):
    plain = run_cli("locate", HANDHELD, "--method", "scan", "--out", tmp_path / "a.mcap", "--json")
    assert plain.returncode == 0 and plain.stderr == ""
    quiet = run_cli("locate", HANDHELD, "--method", "scan", "--quiet")
    assert quiet.returncode == 0 and quiet.stderr == "" and "target" in quiet.stdout
    loud = run_cli("locate", HANDHELD, "--method", "scan", "--out", tmp_path / "b.mcap", "--json", "--verbose")
    assert loud.returncode == 0
    json.loads(loud.stdout)  # stage lines never go to stdout
    stages = loud.stderr.splitlines()
    assert any("locating (scan)" in line for line in stages) and any("writing" in line for line in stages)
    assert stages[-1].endswith(" s") and "done in" in stages[-1]


def test_a_terminal_gets_a_progress_bar(tmp_path):
    """stderr on a pseudo-terminal: tqdm draws the stages (carriage returns, the stage names)."""
    leader, follower = pty.openpty()
    # a terminal of 24 rows and 120 columns: a pty is created 0 columns wide, too narrow to draw in
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
    try:
        proc = subprocess.run([sys.executable, "-m", "fg_rfid", "locate", HANDHELD, "--method", "scan",
                               "--out", str(tmp_path / "c.mcap"), "--json"],
                              stdout=subprocess.PIPE, stderr=follower, timeout=300)
        os.close(follower)
        follower = None
        drawn = b""
        while True:
            try:
                chunk = os.read(leader, 65536)
            except OSError:
                break
            if not chunk:
                break
            drawn += chunk
    finally:
        if follower is not None:
            os.close(follower)
        os.close(leader)
    assert proc.returncode == 0
    json.loads(proc.stdout)
    text = drawn.decode(errors="replace")
    assert "\r" in text and "locating (scan)" in text and "/2" in text


MAP = "t=time_s:s,epc=tag,antenna=ant,phase=phase_deg:deg,frequency=freq_mhz:mhz"


def test_import_strict_fails_on_a_rejected_row(tmp_path):
    """The sample log holds rows a reader really writes and that cannot be reads (5 of them)."""
    args = ("import", "csv", f"{IMPORT_DATA}/handheld_reads.csv", "--map", MAP + ",rssi=rssi",
            "--imu", f"{IMPORT_DATA}/imu_yaw.csv", "--commands", f"{IMPORT_DATA}/commands.csv", "--json")
    lenient = run_cli(*args, "--out", tmp_path / "lenient.mcap")
    assert lenient.returncode == 0, lenient.stderr
    rejected = json.loads(lenient.stdout)["rejected"]["total"]
    assert rejected > 0 and (tmp_path / "lenient.mcap").exists()
    strict = run_cli(*args, "--out", tmp_path / "strict.mcap", "--strict")
    line = assert_clean_error(strict)
    assert f"{rejected} row(s) rejected (--strict)" in line
    assert json.loads(strict.stdout)["rejected"]["total"] == rejected  # the report says which rows
    assert not (tmp_path / "strict.mcap").exists()


def test_import_strict_passes_a_clean_log(tmp_path):
    log = tmp_path / "reads.csv"
    log.write_text("time_s,tag,ant,phase_deg,freq_mhz\n" + "".join(f"{0.1 * k:.1f},E2801,{1 + k % 4},{10.0 * k},866.9\n" for k in range(8)))
    proc = run_cli("import", "csv", log, "--map", MAP, "--setup", f"{IMPORT_DATA}/setup_fixed.json",
                   "--out", tmp_path / "clean.mcap", "--strict", "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["rejected"]["total"] == 0 and (tmp_path / "clean.mcap").exists()


def test_training_without_torch_says_how_to_get_it(tmp_path):
    """torch hidden from the interpreter, as in an install without the ``train`` extra."""
    code = ("import sys; sys.modules['torch'] = None; from fg_rfid.cli import main; "
            f"sys.exit(main(['train-nn', 'D', '--out', {str(tmp_path / 'm.npz')!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    line = assert_clean_error(proc)
    assert "needs torch" in line and "pip install 'fg-rfid[train]'" in line


@pytest.mark.parametrize("args", [("track", HANDHELD, "--speed", "2"), ("track", HANDHELD, "--serve")])
def test_live_only_flags_need_live(args):
    assert "goes with --live" in assert_clean_error(run_cli(*args))
