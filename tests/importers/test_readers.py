"""Several readers' logs merged by ``import``: antenna ids, reader names, one clock."""

from __future__ import annotations

import json
import re
from collections import Counter

import numpy as np
import pytest

from fg_rfid.cli import main
from fg_rfid.errors import ClockAlignmentError, RecordingError, UnknownReaderError
from fg_rfid.importers import import_logs
from fg_rfid.importers.sllurp import read_sllurp
from fg_rfid.recording import READS, Setup, open_recording
from fg_rfid.sim import simulate_museum

READERS = ["reader-1", "reader-2"]


def _session(tmp_path, seconds: float, visitors: int, seed: int, *, host_times: bool, reference_tags: int = 1):
    """A two-reader museum: the one-clock simulation, its setup as JSON, and the raw logs
    (with or without the hosts' timestamps)."""
    sim = simulate_museum(
        visitors, seed, readers=2, duration_s=seconds, reference_tags=reference_tags, channel_plan="etsi",
        reader_logs=tmp_path / "logs", keep_messages=True,
    )
    setup = tmp_path / "setup.json"
    setup.write_text(json.dumps(sim.setup.to_metadata()))
    logs = [sim.reader_logs[name] for name in READERS]
    if not host_times:
        for log in logs:
            log.write_text(re.sub(r"(?m)^\S+ \S+ INFO sllurp\.\S+ ", "", log.read_text()))
    return sim, setup, [str(p) for p in logs]


def _errors_ms(sim, out) -> dict[str, np.ndarray]:
    """Per reader: imported minus true time of every read, in ms (both sorted in time; the
    import keeps every read and its order within a reader)."""
    imported = [m for _, m in open_recording(out).messages([READS])]
    errors = {}
    for name in READERS:
        truth = np.sort([m["t_ns"] for m in sim.messages[READS] if m["reader"] == name])
        got = np.sort([m["t_ns"] for m in imported if m["reader"] == name])
        assert got.size == truth.size
        errors[name] = (got - truth) / 1e6
    return errors


@pytest.fixture(scope="module")
def hosted(tmp_path_factory):
    return _session(tmp_path_factory.mktemp("hosted"), 40.0, 6, 21, host_times=True)


def test_host_timestamps_put_both_readers_on_the_installation_clock(hosted, tmp_path):
    sim, setup, logs = hosted
    out = tmp_path / "merged.mcap"
    report = import_logs("sllurp", logs, out, setup=setup, readers=READERS)
    assert not report.rejected
    imported = [m for _, m in open_recording(out).messages([READS])]
    key = lambda m: (m["reader"], m["antenna"], m["epc"], m["frequency_hz"])  # noqa: E731
    assert Counter(map(key, imported)) == Counter(map(key, sim.messages[READS]))
    errors = _errors_ms(sim, out)
    for name, err in errors.items():
        print(f"{name}: host-timestamp alignment error {np.median(err):+.3f} ms (max |{np.abs(err).max():.3f}|)")
        # The hosts' NTP error and the least network latency, about a millisecond.
        assert np.abs(err).max() < 3.0
    flag = report.flag("clocks_aligned")
    assert flag is not None and flag.details["method"] == "host timestamps"
    for fit, reader in zip(flag.details["readers"], sim.truth.readers):
        true_drift_ppm = -reader.clock_drift / (1 + reader.clock_drift) * 1e6
        # Host times have 1 ms steps: over a 40 s log the drift is known to a few tens of ppm,
        # which is less than 1 ms over the log.
        assert fit["reader"] == reader.name and abs(fit["drift_ppm"] - true_drift_ppm) * 1e-6 * 40.0 < 1e-3
        assert abs(fit["offset_ns"] + reader.clock_offset_ns) < 5e6
    assert "host timestamps" in report.to_text()


def test_reference_tag_aligns_readers_without_host_timestamps(tmp_path):
    sim, setup, logs = _session(tmp_path, 180.0, 10, 22, host_times=False)
    out = tmp_path / "merged.mcap"
    report = import_logs("sllurp", logs, out, setup=setup, readers=READERS)
    flag = report.flag("clocks_aligned")
    assert flag is not None and flag.details["method"] == "reference tag"
    errors = _errors_ms(sim, out)
    # The installation's clock is reader-1's: reader-2 must follow it, whatever reader-1's own offset.
    base = np.median(errors["reader-1"])
    relative = errors["reader-2"] - base
    spread = np.abs(errors["reader-1"] - base).max()
    print(f"reference-tag alignment: reader-2 against reader-1 {np.median(relative):+.1f} ms "
          f"(max |{np.abs(relative).max():.1f}|; reader-1's own drift spans {spread:.1f} ms)")
    assert abs(np.median(relative)) < 50.0 and np.abs(relative).max() < 50.0 + spread
    assert abs(base - sim.truth.readers[0].clock_offset_ns / 1e6) < 50.0  # kept reader-1's clock


def test_reads_carry_installation_wide_antennas(hosted, tmp_path):
    sim, setup, logs = hosted
    out = tmp_path / "merged.mcap"
    import_logs("sllurp", logs, out, setup=setup, readers=READERS)
    pairs = {(m["reader"], m["antenna"]) for _, m in open_recording(out).messages([READS])}
    assert {a for r, a in pairs if r == "reader-1"} <= {1, 2, 3, 4}
    assert {a for r, a in pairs if r == "reader-2"} <= {5, 6, 7, 8}
    raw_ports = {r.antenna for r in read_sllurp(logs[1], sim.setup.hop_table_hz).rows}
    assert raw_ports <= {1, 2, 3, 4}


def test_a_port_the_setup_lacks_rejects_its_row(hosted, tmp_path):
    sim, setup, logs = hosted
    bad = tmp_path / "reader-2.log"
    lines = open(logs[1]).read().splitlines()
    lines[3] = lines[3].replace('"AntennaID": ', '"AntennaID": 1', 1)  # port 11..14: not reader-2's
    bad.write_text("\n".join(lines) + "\n")
    report = import_logs("sllurp", [logs[0], str(bad)], tmp_path / "m.mcap", setup=setup, readers=READERS)
    reasons = report.rejected_by_reason()
    assert list(reasons) == ["antenna port not in the setup for reader-2"]
    assert {r.line for r in reasons["antenna port not in the setup for reader-2"]} == {4}
    assert sum(report.rows_in.values()) == sum(report.rows_out.values()) + len(report.rejected)


def test_unknown_or_unnamed_readers_are_typed_errors(hosted, tmp_path):
    _, setup, logs = hosted
    out = tmp_path / "m.mcap"
    with pytest.raises(UnknownReaderError, match="reader-9"):
        import_logs("sllurp", logs, out, setup=setup, readers=["reader-1", "reader-9"])
    with pytest.raises(UnknownReaderError, match="one per input"):
        import_logs("sllurp", logs, out, setup=setup, readers=["reader-1"])
    with pytest.raises(UnknownReaderError, match="--readers reader-1,reader-2"):
        import_logs("sllurp", logs, out, setup=setup)
    assert not out.exists()


def test_logs_that_cannot_be_aligned_are_refused(tmp_path):
    _, setup, logs = _session(tmp_path, 20.0, 3, 23, host_times=False, reference_tags=0)
    with pytest.raises(ClockAlignmentError, match="no reference_tags"):
        import_logs("sllurp", logs, tmp_path / "m.mcap", setup=setup, readers=READERS)
    data = json.loads(setup.read_text())
    data["reference_tags"] = json.dumps([{"epc": "E2800000000000000000ABCD", "x": 1.0, "y": 1.0, "z": 1.0}])
    setup.write_text(json.dumps(data))
    with pytest.raises(ClockAlignmentError, match="reference tag"):
        import_logs("sllurp", logs, tmp_path / "m.mcap", setup=setup, readers=READERS)


def test_cli_merges_and_reports_errors_on_one_line(hosted, tmp_path, capsys):
    _, setup, logs = hosted
    out = tmp_path / "m.mcap"
    assert main(["import", "sllurp", *logs, "--setup", str(setup), "--out", str(out), "--readers", "reader-1,reader-2", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [f["kind"] for f in report["flagged"]] == ["clocks_aligned"]
    assert main(["import", "sllurp", *logs, "--setup", str(setup), "--out", str(out), "--readers", "reader-1,reader-3"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "reader-3" in err[0]


def test_setup_maps_reader_ports_to_antenna_ids():
    setup = Setup(mode="fixed", antennas=[
        {"port": 1, "x": 0, "y": 0}, {"port": 5, "x": 1, "y": 0, "reader": "reader-2", "reader_port": 1},
    ])
    assert setup.reader_antennas() == {("reader-1", 1): 1, ("reader-2", 1): 5}
    clash = Setup(mode="fixed", antennas=[
        {"port": 1, "x": 0, "y": 0, "reader": "r", "reader_port": 2}, {"port": 2, "x": 1, "y": 0, "reader": "r"},
    ])
    with pytest.raises(RecordingError, match="both port 2 of r"):
        clash.reader_antennas()


def test_sllurp_lines_give_the_host_time(tmp_path):
    log = tmp_path / "r.log"
    report = '{"EPC-96": "E2801", "AntennaID": 2, "LastSeenTimestampUTC": 5000000, "ImpinjRFPhaseAngle": 10, "frequency_hz": 866.9e6}'
    log.write_text(f"2023-11-14 22:13:20,123 INFO sllurp: saw tag(s): [{report}]\n{report}\n")
    rows = read_sllurp(log, None).rows
    assert [r.host_t_ns for r in rows] == [1_700_000_000_123_000_000, None]
