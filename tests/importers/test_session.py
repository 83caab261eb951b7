"""fg_rfid.importers.session (import_logs): modes, setups, options, merging, the report."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from fg_rfid.errors import ImportFormatError
from fg_rfid.importers import import_logs
from fg_rfid.recording import READS, open_recording
from tests.importers.logs import DATA, ETSI_HZ, FIXED, HANDHELD_MAP, assert_accounted


def test_mode_rule(tmp_path: Path) -> None:
    with pytest.raises(ImportFormatError, match="cannot tell the recording's mode"):
        import_logs("octane-csv", [DATA / "octane.csv"], tmp_path / "x.mcap")
    report = import_logs("octane-csv", [DATA / "octane.csv"], tmp_path / "x.mcap", setup={"antennas": FIXED["antennas"]})
    assert report.mode == "fixed"
    report = import_logs(
        "octane-csv", [DATA / "octane.csv"], tmp_path / "x.mcap", setup={"mode": "known_trajectory", "target_epc": "E2"}
    )
    assert report.mode == "known_trajectory" and report.flag("missing_topics").details["topics"] == ["/device/pose"]
    assert open_recording(tmp_path / "x.mcap").setup.target_epc == "E2"


def test_bad_setups_are_refused(tmp_path: Path) -> None:
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{mode: fixed")
    for setup, message in [
        (bad_json, "not valid JSON"),
        (tmp_path / "missing.json", "no such file"),
        ({"mode": "walking"}, "setup mode 'walking'"),
        ({"mode": "fixed", "phase_wrap_rad": 1.0}, "phase_wrap_rad"),
        ({"mode": "fixed", "antennas": [{"x": 1}]}, "antennas"),
    ]:
        with pytest.raises(ImportFormatError, match=message):
            import_logs("octane-csv", [DATA / "octane.csv"], tmp_path / "x.mcap", setup=setup)


def test_pi_wrap_folds_phase(tmp_path: Path) -> None:
    out = tmp_path / "pi.mcap"
    report = import_logs("octane-csv", [DATA / "octane.csv"], out, setup={**FIXED, "phase_wrap_rad": math.pi})
    phase = open_recording(out).reads().phase_rad
    assert np.all((phase >= 0) & (phase < math.pi))
    assert phase[1] == pytest.approx(3.1416 - math.pi, abs=1e-6)
    assert report.flag("phase_folded").count == 1


def test_hop_table_forms(tmp_path: Path) -> None:
    src = DATA / "sllurp_tuples.log"
    as_json = tmp_path / "hop.json"
    as_json.write_text(json.dumps({"hop_table_hz": ETSI_HZ}))
    for table in (ETSI_HZ, [865.7, 866.3, 866.9, 867.5], as_json, DATA / "hop_table_etsi.txt"):
        report = import_logs("sllurp", [src], tmp_path / "x.mcap", setup=FIXED, hop_table=table)
        assert report.rows_out == {READS: 5}
    report = import_logs(
        "sllurp", [src], tmp_path / "x.mcap", setup={**FIXED, "hop_table_hz": ETSI_HZ[::-1]}, hop_table=ETSI_HZ
    )
    assert report.flag("hop_table_overrides_setup") is not None
    assert open_recording(tmp_path / "x.mcap").setup.hop_table_hz == ETSI_HZ
    with pytest.raises(ImportFormatError, match="outside 840-960 MHz"):
        import_logs("sllurp", [src], tmp_path / "x.mcap", setup=FIXED, hop_table=[2.4e9])


def test_no_surviving_read_is_an_error_with_the_report(tmp_path: Path) -> None:
    src = tmp_path / "all_bad.csv"
    src.write_text("Epc,AntennaPortNumber,ChannelInMhz,FirstSeenTime,PhaseAngleInRadians\nAB,1,866.9,1716200000000000,NaN\n")
    with pytest.raises(ImportFormatError, match="all 1 rows rejected .1x phase not a finite number") as info:
        import_logs("octane-csv", [src], tmp_path / "x.mcap", setup=FIXED)
    assert info.value.report.rejected[0].line == 2
    assert not (tmp_path / "x.mcap").exists()


def test_option_errors(tmp_path: Path) -> None:
    octane = [DATA / "octane.csv"]
    with pytest.raises(ImportFormatError, match="unknown import format"):
        import_logs("rfid-magic", octane, tmp_path / "x.mcap", setup=FIXED)
    with pytest.raises(ImportFormatError, match="csv format only"):
        import_logs("octane-csv", octane, tmp_path / "x.mcap", setup=FIXED, mapping=HANDHELD_MAP)
    with pytest.raises(ImportFormatError, match="needs a column mapping"):
        import_logs("csv", octane, tmp_path / "x.mcap", setup=FIXED)
    with pytest.raises(ImportFormatError, match="also an input"):
        import_logs("octane-csv", octane, DATA / "octane.csv", setup=FIXED)
    with pytest.raises(ImportFormatError, match="no such"):
        import_logs("octane-csv", [tmp_path / "nothing.csv"], tmp_path / "x.mcap", setup=FIXED)
    with pytest.raises(ImportFormatError, match="directory"):
        import_logs("octane-csv", [tmp_path], tmp_path / "x.mcap", setup=FIXED)
    binary = tmp_path / "blob.csv"
    binary.write_bytes(b"\x00\x01\x02MCAP")
    with pytest.raises(ImportFormatError, match="binary"):
        import_logs("octane-csv", [binary], tmp_path / "x.mcap", setup=FIXED)


def test_several_inputs_are_merged_in_time_order(tmp_path: Path) -> None:
    out = tmp_path / "two.mcap"
    report = import_logs("octane-csv", [DATA / "octane.csv", DATA / "itemtest.csv"], out, setup=FIXED)
    assert report.rows_out == {READS: 7}
    assert_accounted(report)
    t = open_recording(out).reads().t_ns
    assert np.all(np.diff(t) >= 0)


def test_report_json_is_one_document(tmp_path: Path) -> None:
    report = import_logs("sllurp", [DATA / "sllurp_reads.jsonl"], tmp_path / "x.mcap", setup=DATA / "setup_fixed.json")
    doc = json.loads(json.dumps(report.to_json(), allow_nan=False))
    assert doc["in"] == {str(DATA / "sllurp_reads.jsonl"): 10}
    assert doc["out"] == {READS: 6}
    assert doc["rejected"]["total"] == 4
    assert sum(r["count"] for r in doc["rejected"]["reasons"]) == 4
    assert {r["reason"] for r in doc["rejected"]["reasons"]} >= {"no EPC"}
    assert doc["flagged"][0]["kind"] == "folded_reads" and doc["flagged"][0]["rows"][0]["line"] == 6
    assert report.to_json(max_lines_per_reason=0)["rejected"]["reasons"][0]["rows"] == []
    assert "rejected         4 rows" in report.to_text()
