"""``fg-rfid bench --quick``: runs every method on the same recordings and writes its outputs."""

import json

from comparisons import bench


def test_quick_bench_writes_tables_json_and_plots(tmp_path):
    doc = bench.run(bench.QUICK, tmp_path, workers=2)
    written = {p.name for p in tmp_path.iterdir()}
    assert {"README.md", "results.json", "handheld_distance_error.png", "handheld_bearing_error.png",
            "handheld_per_iteration.png", "handheld_error_vs_bound.png", "fixed_tracks.png"} <= written
    back = json.loads((tmp_path / "results.json").read_text())
    assert back["machine"]["cpu_count"] >= 1 and back["wall_time_s"] > 0
    hh = doc["summary"]["handheld"]
    for method in bench.HANDHELD_METHODS:
        assert hh[method]["failed_runs"] == 0, [r for r in doc["records"]["handheld"] if "failed" in r]
    # The factor graph beats the published filter on the same walks, and no method beats the bound.
    assert hh["fg"]["final_median_distance_error_m"] < hh["pf"]["final_median_distance_error_m"]
    assert hh["fg"]["final_median_distance_error_m"] > hh["fg"]["final_median_bound_distance_m"]
    fixed = doc["summary"]["fixed"]
    for method in bench.FIXED_METHODS:
        for path, s in fixed[method].items():
            assert s["failed_runs"] == 0 and s["mean_error_m"] is not None, (method, path)
    assert fixed["fg"]["straight"]["mean_error_m"] < fixed["nn-kf"]["straight"]["mean_error_m"]
    guide = doc["summary"]["guide"]
    assert guide["fg"]["failed_runs"] == 0 and guide["fg"]["success_rate"] is not None
    readme = (tmp_path / "README.md").read_text()
    assert "| fg |" in readme
    # The guided walks are drawn (the paper's Fig. 19), one per scenario and method.
    for method in bench.GUIDE_METHODS:
        png = f"guide_{bench.QUICK.guide_scenarios[0]}_seed{bench.QUICK.guide_seeds[0]}_{method}.png"
        assert png in written and f"]({png})" in readme


_TIMING_KEYS = {"update_s", "wall_s", "runtime_s", "speed_factor"}


def _without_timing(records):
    return [{k: v for k, v in r.items() if k not in _TIMING_KEYS and k != "track"} for r in records]


def test_bench_jobs_are_deterministic_for_their_seeds():
    """The same job twice gives the same figures (only the timings may differ)."""
    job = ("exp2c", 3, {"scatterers": 6, "channel_plan": "etsi"})
    assert _without_timing(bench.handheld_job(job)) == _without_timing(bench.handheld_job(job))
    walk = ("random", 2, "fg", {}, None)
    assert _without_timing([bench.guide_job(walk)]) == _without_timing([bench.guide_job(walk)])
    fixed = ("straight", 2, {}, True)
    assert _without_timing(bench.fixed_job(fixed)) == _without_timing(bench.fixed_job(fixed))
