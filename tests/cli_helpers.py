"""Runs the command line as a user would: a separate process, stdout and stderr captured."""

import subprocess
import sys


def run_cli(*args, timeout=600):
    """Runs ``fg-rfid ARGS`` and returns the completed process (text output)."""
    return subprocess.run(
        [sys.executable, "-m", "fg_rfid", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def assert_clean_error(proc):
    """A user error: non-zero exit, exactly one line on stderr, no traceback."""
    assert proc.returncode != 0, proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert lines[0].startswith("fg-rfid"), lines[0]
    return lines[0]
