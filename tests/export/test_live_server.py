"""``track --live --serve PORT``: a Foxglove WebSocket client receives the positions.

The client offers both names of Foxglove's WebSocket protocol: ``foxglove.websocket.v1`` and
``foxglove.sdk.v1``, which is what foxglove-sdk 0.30 servers accept (the same messages and
binary framing under a new name).
"""

import json
import re
import signal
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from websockets.sync.client import connect

from fg_rfid.sim.fixed import simulate_fixed

SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
MESSAGE_DATA = 0x01  # binary opcode of a message on a subscribed channel
URL = re.compile(r"serving positions on (ws://127\.0\.0\.1:\d+)")
#: Long enough that a client connects well before the replay (at its own pace) ends.
DURATION_S = 30.0
WANTED = 8
DEADLINE_S = 120.0


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("serve") / "straight.mcap"
    simulate_fixed("straight", 4, out=path, duration_s=DURATION_S)
    return path


def _wait_for_url(proc, deadline):
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        match = URL.search(line)
        if match:
            return match.group(1)
    raise AssertionError(f"the server never said where it listens (exit {proc.poll()})")


def test_a_websocket_client_receives_the_positions(recording, tmp_path):
    printed = tmp_path / "lines.txt"
    deadline = time.monotonic() + DEADLINE_S
    with open(printed, "w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "fg_rfid", "track", str(recording), "--live", "--serve", "0"],
                                stdout=out, stderr=subprocess.PIPE, text=True)
    try:
        url = _wait_for_url(proc, deadline)
        assert url.startswith("ws://127.0.0.1:")  # loopback only
        poses = []
        with connect(url, subprotocols=SUBPROTOCOLS, open_timeout=30, max_size=None) as ws:
            assert ws.subprotocol in SUBPROTOCOLS
            channels = {}
            subscribed = {}
            while len(poses) < WANTED:
                frame = ws.recv(timeout=max(deadline - time.monotonic(), 0.1))
                if isinstance(frame, str):
                    doc = json.loads(frame)
                    if doc["op"] == "advertise":
                        channels.update({c["id"]: c for c in doc["channels"]})
                        subs = [{"id": len(subscribed) + k, "channelId": cid} for k, cid in enumerate(channels) if cid not in subscribed.values()]
                        subscribed.update({s["id"]: s["channelId"] for s in subs})
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    continue
                assert frame[0] == MESSAGE_DATA
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                channel = channels[subscribed[sub_id]]
                if channel["topic"] == "/estimate/tag":
                    assert channel["encoding"] == "json" and channel["schemaName"] == "foxglove.PoseInFrame"
                    poses.append((log_time, json.loads(frame[13:])))
        assert {c["topic"] for c in channels.values()} == {"/estimate/tag", "/estimate/uncertainty", "/setup/antennas"}
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    times = [t for t, _ in poses]
    assert times == sorted(times) and all(p["frame_id"] == "world" for _, p in poses)
    for t, p in poses:
        assert p["timestamp"]["sec"] * 10**9 + p["timestamp"]["nsec"] == t
    # what the client got is what the command printed, position for position
    lines = [line.split() for line in printed.read_text().splitlines()]
    served = np.array([[p["pose"]["position"]["x"], p["pose"]["position"]["y"]] for _, p in poses])
    printed_xy = np.array([[float(x), float(y)] for _, x, y, *_ in lines])
    start = int(np.argmin(np.abs(printed_xy - served[0]).max(axis=1)))
    assert np.allclose(printed_xy[start:start + len(served)], served, atol=6e-4)


def test_serve_needs_live(recording):
    from tests.cli_helpers import assert_clean_error, run_cli

    line = assert_clean_error(run_cli("track", recording, "--serve", "0"))
    assert "--serve goes with --live" in line
