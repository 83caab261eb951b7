"""``comparisons.stress``: the stress matrix's document, report, and that a hard cell is worse."""

from __future__ import annotations

import json

import numpy as np
import pytest

from comparisons import stress


def _cell(cells: tuple[stress.Cell, ...], label: str) -> stress.Cell:
    return next(c for c in cells if c.label == label)


#: The base and everything-at-once rows of both modes, one walk and one short track each.
SMALL = stress.StressPlan(
    handheld_cells=(_cell(stress.HANDHELD_CELLS, "base"), _cell(stress.HANDHELD_CELLS, "everything at once")),
    handheld_scenarios=("exp2a",),
    fixed_cells=(_cell(stress.FIXED_CELLS, "base"), _cell(stress.FIXED_CELLS, "everything at once")),
    fixed_paths=("random",),
    seeds=(1001,),
    fixed_duration_s=15.0,
)


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("stress")
    return stress.run(SMALL, out, workers=2), out


def test_the_document_has_every_cell_and_method(small_run):
    doc, out = small_run
    assert json.loads((out / "results.json").read_text())["seeds"] == doc["seeds"]
    assert doc["seeds"] == {"run": [1001], "kind": "report", "tuning": [1, 20], "report_from": 1001}
    assert [c["label"] for c in doc["handheld"]] == ["base", "everything at once"]
    assert [c["label"] for c in doc["fixed"]] == ["base", "everything at once"]
    for cell in doc["handheld"]:
        assert set(cell["summary"]) == set(stress.HANDHELD_METHODS)
        for s in cell["summary"].values():
            assert s["walks"] == 1
            assert {"median_distance_m", "p90_distance_m", "median_bearing_deg", "coverage_distance",
                    "coverage_bearing", "failed", "median_update_ms", "meets_targets"} <= set(s)
    for cell in doc["fixed"]:
        assert set(cell["summary"]) == set(stress.FIXED_METHODS)
        assert {"mean_error_m", "p90_error_m", "coverage", "failed", "lost", "tracked_share"} <= set(cell["summary"]["fg"])
    # nn-kf has the shipped network of arrangement D, none for a random installation.
    assert doc["fixed"][0]["summary"]["nn-kf"]["tracks"] == 1
    skipped = doc["fixed"][1]["summary"]["nn-kf"]
    assert (skipped["tracks"], skipped["skipped"]) == (0, 1)
    readme = (out / "README.md").read_text()
    assert "## Stress figures (report seeds)" in readme
    assert "tuned on seeds 1-20" in readme
    for mode, methods in (("handheld", stress.HANDHELD_METHODS), ("fixed", ("fg", "nn-kf"))):
        for method in methods:
            assert (out / f"{mode}_{method}.png").stat().st_size > 5000


def test_everything_at_once_is_worse_than_the_base(small_run):
    doc, _ = small_run
    base, hard = (c["summary"]["fg"] for c in doc["handheld"])
    assert hard["median_distance_m"] > 2.0 * base["median_distance_m"]
    base, hard = (c["summary"]["fg"] for c in doc["fixed"])
    assert hard["failed"] == 1 or hard["mean_error_m"] > base["mean_error_m"]


def test_a_lost_stretch_is_timed_over_consecutive_samples():
    t = np.arange(10.0)
    off = np.array([0, 1, 1, 1, 0, 1, 1, 1, 1, 1], dtype=bool)
    assert stress.longest_stretch_s(t, off) == 4.0
    assert stress.longest_stretch_s(t, np.zeros(10, dtype=bool)) == 0.0
    assert stress.longest_stretch_s(t, np.ones(10, dtype=bool)) == 9.0


def test_fixed_cell_summary_pools_positions_and_counts_lost_and_skipped_tracks():
    track = {"method": "fg", "mean_error_m": 0.2, "errors_m": np.array([0.1, 0.3]), "within_sigma": np.array([True, False]),
             "longest_lost_s": 0.0, "lost": False, "tracked_share": 1.0, "update_s": 0.01, "bound_m": 0.001}
    lost = {**track, "mean_error_m": 2.0, "errors_m": np.array([2.0, 2.0]), "within_sigma": np.array([False, False]),
            "longest_lost_s": 5.0, "lost": True, "tracked_share": 0.5}
    records = [track, lost, {"method": "fg", "failed": "EstimationError: no track"}, {"method": "nn-kf", "skipped": "no network"}]
    s = stress.summarize_fixed_cell(records, "fg")
    assert (s["tracks"], s["failed"], s["lost"], s["longest_lost_s"]) == (3, 1, 1, 5.0)
    assert s["mean_error_m"] == pytest.approx(1.1)
    assert s["median_error_m"] == pytest.approx(1.15)
    assert s["coverage"] == pytest.approx(0.25)
    assert s["tracked_share"] == pytest.approx(0.75)
    assert not stress.fixed_meets_targets(s, "base")
    assert stress.summarize_fixed_cell(records, "nn-kf")["tracks"] == 0


def test_handheld_targets_need_every_figure_and_no_failed_walk():
    good = {"median_distance_m": 0.05, "p90_distance_m": 0.3, "median_bearing_deg": 1.0, "coverage_distance": 0.7,
            "coverage_bearing": 0.6, "failed": 0}
    assert stress.handheld_meets_targets(good)
    assert not stress.handheld_meets_targets({**good, "failed": 1})
    assert not stress.handheld_meets_targets({**good, "coverage_bearing": 0.95})
    assert not stress.handheld_meets_targets({**good, "coverage_distance": None})
    assert stress.seed_kind([1001, 1005]) == "report"
    assert stress.seed_kind([1, 20]) == "tuning"
    assert stress.seed_kind([3, 1001]) == "mixed"


def test_the_plans_change_one_condition_per_row_and_quick_is_a_subset():
    for cells in (stress.HANDHELD_CELLS, stress.FIXED_CELLS):
        assert cells[0].axis == "base" and not cells[0].options
        assert cells[-1].axis == "all"
        assert len({c.label for c in cells}) == len(cells)
    assert all(c in stress.FULL.handheld_cells for c in stress.QUICK.handheld_cells)
    assert all(c in stress.FULL.fixed_cells for c in stress.QUICK.fixed_cells)
    assert all(s >= stress.REPORT_SEEDS_FROM for s in stress.FULL.seeds + stress.QUICK.seeds)


def test_fg_rfid_bench_stress_runs_the_checkouts_stress_matrix(monkeypatch):
    from fg_rfid import bench as fg_bench
    from fg_rfid import cli

    calls = []
    monkeypatch.setattr(fg_bench, "_run", lambda root, module, argv: calls.append((module, list(argv))) or 0)
    args = cli.build_parser().parse_args(["bench", "--stress", "--quick", "--workers", "1"])
    assert args.func(args) == 0
    assert calls == [("comparisons.stress", ["--quick", "--workers", "1"])]


def test_a_filtered_plan_keeps_one_mode_some_methods_and_the_matching_cells():
    part = stress.filtered(stress.FULL, seeds=[3], mode="fixed", methods=["fg"], cells=["dwell", "base"])
    assert part.handheld_cells == ()
    assert [c.label for c in part.fixed_cells] == ["base", "dwell 5 ms", "dwell 50 ms"]
    assert (part.seeds, part.fixed_methods, part.handheld_methods) == ((3,), ("fg",), ())
    assert stress.filtered(stress.FULL) == stress.FULL


def test_a_part_of_the_matrix_runs_and_reports_only_what_it_ran(tmp_path):
    part = stress.filtered(SMALL, mode="handheld", methods=["scan"], cells=["everything"])
    doc = stress.run(part, tmp_path, workers=1)
    assert doc["methods"] == {"handheld": ["scan"], "fixed": []}
    assert [c["label"] for c in doc["handheld"]] == ["everything at once"] and doc["fixed"] == []
    assert set(doc["handheld"][0]["summary"]) == {"scan"}
    readme = (tmp_path / "README.md").read_text()
    assert "## handheld: scan" in readme and "## handheld: fg" not in readme and "## fixed" not in readme
    with pytest.raises(SystemExit):
        stress.main(["--cells", "no such cell", "--out", str(tmp_path)])
