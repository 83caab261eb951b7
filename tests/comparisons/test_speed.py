"""``comparisons.speed``: the measurements on a tiny run, and the goals table judged right."""

import numpy as np

from comparisons import speed


def test_handheld_times_both_methods_on_every_scan():
    (run,) = speed.handheld((("exp2a", 1001),))
    assert len(run["fg_ms"]) == len(run["pf_ms"]) == len(run["fg_cpu_ms"]) == len(run["pf_cpu_ms"]) >= 3
    assert min(run["fg_ms"]) > 0 and min(run["pf_ms"]) > 0
    assert min(run["fg_cpu_ms"]) > 0 and min(run["pf_cpu_ms"]) > 0


def _doc(rtf, update_ms, fg_ms, pf_ms, info_s, overhead_s, training_s, training_error_m):
    return {
        "machine": {"cpu": "test CPU", "cpu_count": 2, "platform": "test", "versions": {"python": "3"}},
        "quick": True, "load_before": (0.0, 0.0, 0.0), "load_after": (0.0, 0.0, 0.0), "wall_time_s": 1.0,
        "startup": {"commands": {"python -c pass": 0.05, "fg-rfid info (handheld walk)": info_s},
                    "estimators": {"track": {"command_s": 1.0 + overhead_s, "estimator_s": 1.0, "overhead_s": overhead_s}}},
        "tracker": [{"recording": "human-1001.mcap", "duration_s": 90.0, "reads": 100, "wall_s": 90.0 / rtf,
                     "real_time_factor": rtf, "states": 900, "update_median_ms": update_ms, "update_p90_ms": update_ms,
                     "mean_error_m": 0.1, "updates_ms": [update_ms] * 5}],
        "handheld": [{"scenario": "exp2a", "seed": 1001, "fg_ms": fg_ms, "pf_ms": pf_ms, "fg_cpu_ms": fg_ms,
                      "pf_cpu_ms": pf_ms}],
        "new_installation": {"first_track_s": 2.0, "first_track_positions": 10, "training_s": training_s,
                             "training_error_m": training_error_m},
    }


def test_the_goals_are_judged_against_the_issue(tmp_path):
    fast = speed._summary(_doc(400.0, 0.5, [3.0, 4.0, 4.5], [5.0, 5.0, 5.0], 0.3, 0.2, 60.0, 0.019))
    assert all(row[3] for row in fast), [row for row in fast if not row[3]]
    slow = speed._summary(_doc(10.0, 5.0, [30.0, 40.0, 45.0], [5.0, 5.0, 5.0], 0.9, 2.0, 300.0, 0.03))
    assert not any(row[3] for row in slow if "unseen geometry" not in row[0]), slow
    speed.write_report(_doc(10.0, 5.0, list(np.linspace(1, 50, 9)), [5.0] * 9, 0.9, 2.0, 300.0, 0.03), tmp_path)
    assert (tmp_path / "speed.png").stat().st_size > 0
    assert "| tracker: update per state, median | <= 1 ms | 5.00 ms | False |" in (tmp_path / "README.md").read_text()


def test_the_import_profile_sums_a_command_s_imports_by_package():
    imports = speed._import_profile(["info", str(speed.REPO / "data" / "handheld-exp2a-seed1.mcap")])
    # info reads the recording with numpy and mcap, and never loads an estimator
    assert imports["numpy"] > 0 and imports["mcap"] > 0 and imports["fg_rfid"] > 0
    assert "gtsam" not in imports and "numba" not in imports and "torch" not in imports
    assert list(imports.values())[:-1] == sorted(list(imports.values())[:-1], reverse=True)
    doc = {"estimators": {"info": {"command_s": 1.0, "estimator_s": 0.2, "overhead_s": 0.8, "imports_s": imports}}}
    ((name, added, total, largest, rest),) = speed._import_rows(doc)
    assert name == "fg-rfid info" and added == 0.8 and largest.startswith(next(iter(imports)))
    assert abs(total - sum(imports.values())) < 1e-12 and rest == max(0.8 - total, 0.0)
