"""``fg-rfid train-nn``: a geometry file in, a model file out that ``track --model`` accepts."""

import json

from nn_init.model import HyperbolaModel
from tests.cli_helpers import assert_clean_error, run_cli

GEOMETRY = """
frequency_hz = 866.9e6
tag_height_m = 1.0
pairs = [[1, 2], [3, 4]]
[area]
x_min = 0.0
x_max = 1.0
y_min = 0.5
y_max = 1.5
[[antennas]]
port = 1
x = 0.0
y = 0.0
z = 1.0
[[antennas]]
port = 2
x = 0.15
y = 0.0
z = 1.0
[[antennas]]
port = 3
x = 0.85
y = 0.0
z = 1.0
[[antennas]]
port = 4
x = 1.0
y = 0.0
z = 1.0
"""


def test_train_nn_writes_a_model_for_the_geometry(tmp_path):
    geometry = tmp_path / "room.toml"
    geometry.write_text(GEOMETRY)
    out = tmp_path / "room.npz"
    proc = run_cli("train-nn", geometry, "--out", out, "--max-epochs", "3", "--target-error", "0.5", "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["epochs"] >= 1 and doc["mean_error_m"] > 0
    model = HyperbolaModel.load(out)
    assert model.fingerprint == doc["geometry_fingerprint"]
    assert model.predict([[0.0, 0.0]]).shape == (1, 2)


def test_train_nn_bad_geometry_is_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("pairs = [[1, 2]]\n")
    line = assert_clean_error(run_cli("train-nn", bad, "--out", tmp_path / "m.npz"))
    assert "geometry" in line
