"""``fg-rfid train-nn RECORDING``: the network of a recording's installation, into the model cache."""

import json
import time

from fg_rfid.sim.fixed import simulate_fixed
from nn_init import background, cache
from nn_init.model import HyperbolaModel
from tests.cli_helpers import run_cli
from tests.geometries import WIDE_3D

QUICK = ("--max-epochs", "2", "--grid-step", "0.1", "--target-error", "0.5")


def test_train_nn_of_a_recording_writes_the_cache_that_track_uses(tmp_path, monkeypatch):
    monkeypatch.setenv("FG_RFID_CACHE", str(tmp_path / "cache"))
    recording = tmp_path / "room.mcap"
    simulate_fixed("straight", 1, recording, arrangement=WIDE_3D, duration_s=3.0)

    before = run_cli("track", recording, "--json")
    assert before.returncode == 0, before.stderr
    assert "no hyperbola network" in before.stderr

    proc = run_cli("train-nn", recording, "--cold", *QUICK, "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["out"] == str(cache.cache_path(WIDE_3D)) and doc["warm_start"] is None
    HyperbolaModel.load(doc["out"]).check_geometry(WIDE_3D)

    after = run_cli("track", recording, "--json")
    assert after.returncode == 0, after.stderr
    assert "no hyperbola network" not in after.stderr


def test_train_nn_background_returns_at_once(tmp_path, monkeypatch):
    monkeypatch.setenv("FG_RFID_CACHE", str(tmp_path / "cache"))
    geometry = tmp_path / "room.json"
    geometry.write_text(json.dumps(WIDE_3D.to_dict()))
    proc = run_cli("train-nn", geometry, "--background", *QUICK, "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    out = cache.cache_path(WIDE_3D)
    assert doc["out"] == str(out) and doc["pid"] > 0 and not doc["already_running"]
    deadline = time.monotonic() + 300
    while background.running_training(out) is not None and time.monotonic() < deadline:
        time.sleep(0.5)
    model = HyperbolaModel.load(out)
    # warm-started from the nearest known network: the shipped one of arrangement D
    assert model.report.epochs == 2 and model.report.warm_start is not None
