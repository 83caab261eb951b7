"""track_live, and ``fg-rfid track --live``: the streaming tracker's positions, one line each, as
they come (and ``--3d``)."""

import json
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fg_rfid.errors import EstimationError
from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver
from fg_rfid.fixed.inputs import open_fixed
from fg_rfid.fixed.streaming import track_live
from fg_rfid.recording import open_recording
from fg_rfid.sim.fixed import simulate_fixed
from tests.cli_helpers import assert_clean_error, run_cli

DURATION_S = 6.0
LINE = re.compile(r"^ *-?\d+\.\d{2}( +-?\d+\.\d{3}){4}$")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("live") / "straight.mcap"
    simulate_fixed("straight", 3, out=path, duration_s=DURATION_S)
    return path


#: Long enough that a replay at its own pace is still running when a test interrupts it after
#: the first position, however slowly a busy machine gets there.
LONG_S = 40.0


@pytest.fixture(scope="module")
def long_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("live") / "straight-long.mcap"
    simulate_fixed("straight", 3, out=path, duration_s=LONG_S)
    return path


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    """15 s of the straight path (seed 2): ``(path, simulation)``."""
    path = tmp_path_factory.mktemp("live") / "straight-15s.mcap"
    return path, simulate_fixed("straight", 2, out=path, duration_s=15.0)


@pytest.fixture(scope="module")
def streamed(recording):
    """What the streaming API yields for the recording, with the CLI's default network."""
    return list(track_live(open_fixed(recording)))


def test_live_replay_keeps_time_order_and_pace(straight):
    path, sim = straight
    clock = [0.0]
    waits = []

    def sleep(seconds):
        waits.append(seconds)
        clock[0] += seconds

    points = list(track_live(open_fixed(path, model=ExactHyperbolaSolver(sim.truth.geometry)), realtime=True,
                             speed=4.0, clock=lambda: clock[0], sleep=sleep))
    t = np.array([p.t_ns for p in points])
    assert np.all(np.diff(t) > 0) and len(points) > 100
    assert waits and min(waits) > 0
    # the replay took the recording's duration over the speed factor (the tracker's own time is
    # not on this fake clock)
    assert clock[0] == pytest.approx((t[-1] - t[0]) * 1e-9 / 4.0, rel=0.1)
    assert points[-1].sigma_x is not None


def test_a_replay_speed_must_be_positive(recording):
    with pytest.raises(EstimationError, match="speed"):
        next(track_live(open_fixed(recording), realtime=True, speed=0.0))


def _first_read_ns(path):
    return int(next(open_recording(path).read_chunks(chunk_size=1)).t_ns[0])


def test_live_prints_every_streamed_position_as_one_line(recording, streamed):
    proc = run_cli("track", recording, "--live", "--speed", "1000")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == len(streamed) > 30
    assert all(LINE.match(line) for line in lines), lines[:3]
    got = np.array([[float(v) for v in line.split()] for line in lines])
    t0 = _first_read_ns(recording)
    want = np.array([[(p.t_ns - t0) * 1e-9, p.x, p.y, p.sigma_x, p.sigma_y] for p in streamed])
    assert np.all(np.diff(got[:, 0]) > 0) and 0.0 <= got[0, 0] < 1.0
    assert np.allclose(got[:, 0], want[:, 0], atol=0.006)
    assert np.allclose(got[:, 1:], want[:, 1:], atol=6e-4)


def test_live_json_is_one_document_of_the_streamed_positions(recording, streamed, tmp_path):
    png = tmp_path / "live.png"
    proc = run_cli("track", recording, "--live", "--speed", "1000", "--json", "--plot", png)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert set(doc) == {"method", "epc", "runtime_s", "positions"}
    assert doc["method"] == "fg" and doc["runtime_s"] > 0
    positions = doc["positions"]
    assert [p["t_ns"] for p in positions] == [p.t_ns for p in streamed]
    assert np.allclose([[p["x"], p["y"], p["sigma_x"], p["sigma_y"]] for p in positions],
                       [[p.x, p.y, p.sigma_x, p.sigma_y] for p in streamed], atol=1e-9)
    # the live lines went to stderr
    assert len(proc.stderr.splitlines()) == len(positions)
    assert png.stat().st_size > 0


def test_live_replay_takes_the_recording_time_over_the_speed(recording):
    speed = 12.0
    tic = time.monotonic()
    proc = run_cli("track", recording, "--live", "--speed", speed)
    assert proc.returncode == 0, proc.stderr
    assert time.monotonic() - tic > 0.9 * DURATION_S / speed


def test_live_3d_adds_the_height_columns(recording):
    proc = run_cli("track", recording, "--live", "--speed", "1000", "--3d")
    assert proc.returncode == 0, proc.stderr
    rows = np.array([[float(v) for v in line.split()] for line in proc.stdout.splitlines()])
    assert rows.shape[1] == 7
    # antennas and tag at 1 m: z stays on the plane, its sigma the height prior's
    assert np.allclose(rows[:, 5], 1.0, atol=0.05) and np.all(rows[:, 6] > rows[:, 3:5].max(axis=1))


@pytest.mark.parametrize("as_json", [False, True])
def test_ctrl_c_stops_the_replay_cleanly(long_recording, as_json):
    args = [sys.executable, "-m", "fg_rfid", "track", str(long_recording), "--live"] + (["--json"] if as_json else [])
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = (proc.stderr if as_json else proc.stdout).readline()
        assert LINE.match(first.rstrip("\n")), first
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130
    assert "Traceback" not in err
    assert err.splitlines()[-1].startswith("fg-rfid track: interrupted after")
    if as_json:
        doc = json.loads(out)
        assert 1 <= len(doc["positions"]) < 10 * DURATION_S  # a few seconds of the replay, not all of it


def test_live_needs_the_factor_graph_and_a_positive_speed(recording):
    line = assert_clean_error(run_cli("track", recording, "--live", "--method", "nn-kf"))
    assert "--live" in line and "fg" in line
    line = assert_clean_error(run_cli("track", recording, "--live", "--speed", "0"))
    assert "--speed" in line
    line = assert_clean_error(run_cli("track", recording, "--speed", "2"))
    assert "--live" in line
    line = assert_clean_error(run_cli("track", recording, "--3d", "--method", "nn-kf"))
    assert "--3d" in line
