"""comparisons.compare_results: what differs between two comparison results."""

import json

from comparisons.compare_results import differences, main


DOC = {"records": {"handheld": [{"distance_m": 3.0, "update_s": 0.01, "method": "fg"}]}, "wall_time_s": 10.0}


def test_identical_documents_and_timings_do_not_count():
    other = json.loads(json.dumps(DOC))
    other["records"]["handheld"][0]["update_s"] = 2.0
    other["wall_time_s"] = 99.0
    assert differences(DOC, other) == []


def test_a_figure_that_moves_beyond_the_tolerance_is_reported():
    other = json.loads(json.dumps(DOC))
    other["records"]["handheld"][0]["distance_m"] = 3.0 + 1e-6
    assert differences(DOC, other) == [("/records/handheld[0]/distance_m", 3.0, 3.0 + 1e-6)]
    assert differences(DOC, other, rel_tol=1e-3) == []


def test_missing_records_and_changed_strings_are_reported(tmp_path):
    other = {"records": {"handheld": []}, "wall_time_s": 10.0}
    assert differences(DOC, other) == [("/records/handheld", "1 items", "0 items")]
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(DOC))
    b.write_text(json.dumps({"records": {"handheld": [{"distance_m": 3.0, "update_s": 0.01, "method": "pf"}]}}))
    assert main([str(a), str(b)]) == 1
    assert main([str(a), str(a)]) == 0
