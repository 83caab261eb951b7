"""The closed loop (fg_rfid.handheld.guide): the device guides a simulated user to the tag."""

from __future__ import annotations

import json

import pytest

from fg_rfid.errors import EstimationError
from fg_rfid.handheld.guide import guide, guide_summary
from fg_rfid.plots import plot_guide
from tests.cli_helpers import run_cli


def test_guide_reaches_the_tag_and_draws_the_walk(tmp_path) -> None:
    png = tmp_path / "walk.png"
    result = guide("random", 3, "fg", channel_plan="fcc", scatterers=6)
    plot_guide(result, png)
    assert result.success and result.stopped
    assert result.final_true_distance_m < 0.75
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    first, last = result.iterations[0], result.iterations[-1]
    assert last.true_distance_m < first.true_distance_m
    assert last.estimate.distance_m < 0.6 + 0.15  # stop threshold, or under half a step above it
    assert abs(last.distance_error_m) < 0.3
    doc = result.to_json()
    json.dumps(doc, allow_nan=False)
    assert doc["method"] == "fg" and len(doc["iterations"]) == len(result.iterations)
    assert {"distance_error_m", "bearing_error_deg", "sigma_distance_m", "instructed_step_m"} <= set(doc["iterations"][0])
    assert guide_summary([result])["success_rate"] == 1.0


def test_guide_runs_the_particle_filter_too() -> None:
    result = guide("exp2a", 1, "pf", max_iterations=3)
    assert result.method == "pf" and 1 <= len(result.iterations) <= 3


def test_guide_rejects_unknown_method_and_option() -> None:
    with pytest.raises(EstimationError, match="unknown guide method"):
        guide("random", 0, "kalman")
    with pytest.raises(EstimationError, match="unknown guide option"):
        guide("random", 0, "fg", warp_speed=9)


def test_the_guide_command_draws_the_walk_it_prints(tmp_path) -> None:
    png = tmp_path / "out" / "walk.png"
    proc = run_cli("guide", "--scenario", "exp2a", "--seed", "1", "--method", "pf", "--plot", png, "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert doc["method"] == "pf" and doc["png"] == str(png) and doc["iterations"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
