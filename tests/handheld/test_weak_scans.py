"""Weak SCANs (issue 13, section 2): a SCAN with fewer than MIN_SCAN_READS reads gives every
handheld method an estimate flagged weak, not a failed walk; a walk fails only when no SCAN has
a read of the target."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from fg_rfid.errors import SessionError
from fg_rfid.handheld.locate import locate_session
from fg_rfid.handheld.session import MIN_SCAN_READS, build_session
from fg_rfid.recording.schemas import COMMAND, READS, YAW
from fg_rfid.recording.types import Commands, TagReads, YawSamples
from fg_rfid.signal import wrap_deg
from fg_rfid.sim.handheld import simulate_handheld
from tests.cli_helpers import assert_clean_error, run_cli
from tests.handheld.synthetic import EPC, Synthetic, synthetic_handheld, write_synthetic

METHODS = ("fg", "pf", "scan")


def _walk() -> Synthetic:
    return synthetic_handheld(target_xy=(0.6, 5.0), turns_deg=(-7.0, 0.0, 0.0, 0.0), steps_m=(1.0, 1.0, 1.0, 1.0),
                              phase_sigma=0.1, yaw_sigma_deg=1.0, seed=0)


def _thinned(reads: TagReads, commands: Commands, keep: dict[int, int], every: int = 12) -> TagReads:
    """``reads`` with SCAN ``k`` left with ``keep[k]`` reads, every ``every``-th from its start
    (for the 60 Hz synthetic walk, one each 0.2 s: closer than ``MAX_GAP_S``, so one run)."""
    starts = commands.t_ns[(commands.command == "SCAN") & (commands.event == "start")]
    ends = commands.t_ns[(commands.command == "SCAN") & (commands.event == "end")]
    mask = np.ones(len(reads), dtype=bool)
    for k, n in keep.items():
        inside = np.flatnonzero((reads.t_ns >= starts[k]) & (reads.t_ns <= ends[k]))
        mask[inside] = False
        mask[inside[::every][:n]] = True
    return reads.select(mask)


def _thin(syn: Synthetic, keep: dict[int, int]) -> TagReads:
    return _thinned(syn.reads, syn.commands, keep)


def _session(syn: Synthetic, reads: TagReads):
    return build_session(reads, syn.yaw, syn.commands, epc=EPC)


def _locate(syn: Synthetic, reads: TagReads, method: str):
    return locate_session(_session(syn, reads), method, **({"seed": 3} if method == "pf" else {}))


@pytest.mark.parametrize("method", METHODS)
def test_weak_and_empty_scans_give_flagged_estimates(method: str) -> None:
    syn = _walk()
    thin_reads = _thin(syn, {2: 6, 3: 0})
    assert [len(s) for s in _session(syn, thin_reads).scans][2:4] == [6, 0]
    full, thin = _locate(syn, syn.reads, method), _locate(syn, thin_reads, method)
    assert [e.scan for e in thin.estimates] == [0, 1, 2, 3, 4]
    assert [e.weak for e in thin.estimates] == [False, False, True, True, False]
    assert not any(e.weak for e in full.estimates) and full.warnings == []
    # Six reads in one run: every method fits them.
    assert thin.estimates[2].located
    # No read: the single-scan method has nothing to say; the others carry their state on.
    assert thin.estimates[3].located == (method != "scan")
    what = "no estimate" if method == "scan" else "a weak estimate"
    assert thin.warnings == [f"SCAN 2: 6 reads of the target, fewer than {MIN_SCAN_READS}: a weak estimate",
                             f"SCAN 3: 0 reads of the target, fewer than {MIN_SCAN_READS}: {what}"]
    doc = json.loads(json.dumps(thin.to_json()))
    assert [e.get("weak", False) for e in doc["estimates"]] == [False, False, True, True, False]
    assert (doc["estimates"][3]["distance_m"] is None) == (method == "scan")
    # Estimates that cannot depend on the thinned SCANs are unchanged (same seed): the ones
    # before them, and every other SCAN of the single-scan method, which carries nothing over.
    unchanged = [0, 1, 4] if method == "scan" else [0, 1]
    for k in unchanged:
        assert thin.estimates[k].to_json() == full.estimates[k].to_json()


@pytest.mark.parametrize("keep", [{2: 6, 3: 0}, {0: 0}])
def test_fg_weak_scans_carry_the_graphs_uncertainty(keep: dict[int, int]) -> None:
    # A simulated walk with multipath and FCC hopping (tests/handheld/factor_graph's), where the
    # graph ends within 0.3 m with every SCAN; thinned, it still does, and the weak SCANs'
    # estimates hold the truth within their own (larger) uncertainty.
    sim = simulate_handheld("exp2c", 2, channel_plan="fcc", scatterers=6)
    reads = TagReads.from_messages(sim.messages[READS])
    commands = Commands.from_messages(sim.messages[COMMAND])
    session = build_session(_thinned(reads, commands, keep, every=3), YawSamples.from_messages(sim.messages[YAW]),
                            commands, phase_wrap_rad=sim.setup.phase_wrap_rad, epc=sim.setup.target_epc)
    result = locate_session(session, "fg")
    assert [e.weak for e in result.estimates] == [k in keep for k in range(len(session.scans))]
    for k in keep:
        e, truth = result.estimates[k], sim.truth.scans[k]
        if not e.located:  # only an empty first SCAN, before anything could be fitted
            assert k == 0 and len(session.scans[0]) == 0
            continue
        assert e.sigma_distance_m > 0 and e.sigma_bearing_deg > 0
        assert abs(e.distance_m - truth.distance_m) < 3 * e.sigma_distance_m
        assert abs(wrap_deg(e.bearing_deg - truth.bearing_deg)) < 3 * e.sigma_bearing_deg
    final, truth = result.estimates[-1], sim.truth.scans[-1]
    assert abs(final.distance_m - truth.distance_m) < 0.3
    assert abs(wrap_deg(final.bearing_deg - truth.bearing_deg)) < 8.0
    assert result.target is not None


@pytest.mark.parametrize("method", METHODS)
def test_an_empty_first_scan_starts_the_estimate_at_the_next(method: str) -> None:
    syn = _walk()
    result = _locate(syn, _thin(syn, {0: 0}), method)
    first, rest = result.estimates[0], result.estimates[1:]
    # Nothing is known at the first SCAN yet: a weak estimate without distance or bearing.
    assert first.weak and not first.located
    assert result.warnings == [f"SCAN 0: 0 reads of the target, fewer than {MIN_SCAN_READS}: no estimate"]
    assert all(e.located and not e.weak for e in rest)
    # The target is in the first SCAN's frame: the single-scan method, which does not link
    # SCANs, has none; the others place it through the walk.
    assert (result.target is None) == (method == "scan")


def test_a_walk_without_a_read_in_any_scan_is_a_session_error() -> None:
    syn = _walk()
    with pytest.raises(SessionError, match="no SCAN has a read of the target"):
        _session(syn, _thin(syn, {k: 0 for k in range(5)}))


def test_locate_cli_warns_once_per_weak_scan(tmp_path) -> None:
    syn = _walk()
    path = write_synthetic(tmp_path / "weak.mcap", replace(syn, reads=_thin(syn, {2: 6, 3: 0})))
    proc = run_cli("locate", path, "--method", "scan", "--json")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines() == [
        f"fg-rfid locate: warning: SCAN 2: 6 reads of the target, fewer than {MIN_SCAN_READS}: a weak estimate",
        f"fg-rfid locate: warning: SCAN 3: 0 reads of the target, fewer than {MIN_SCAN_READS}: no estimate",
    ]
    doc = json.loads(proc.stdout)
    assert [e.get("weak", False) for e in doc["estimates"]] == [False, False, True, True, False]
    assert doc["estimates"][3]["distance_m"] is None and doc["estimates"][3]["bearing_deg"] is None
    text = run_cli("locate", path, "--method", "scan", "--quiet")
    assert text.returncode == 0 and text.stderr == ""
    lines = text.stdout.splitlines()
    assert lines[3].endswith("deg (weak)") and lines[4] == "  scan 3: no estimate (weak)"
    empty = write_synthetic(tmp_path / "empty.mcap", replace(syn, reads=_thin(syn, {k: 0 for k in range(5)})))
    proc = run_cli("locate", empty, "--method", "scan")
    assert proc.returncode == 2
    assert "no SCAN has a read of the target" in assert_clean_error(proc)


def test_estimates_written_back_skip_a_scan_without_an_estimate(tmp_path) -> None:
    from fg_rfid.export.foxglove import USER, locate_messages
    from fg_rfid.handheld.locate import locate
    from fg_rfid.recording import open_recording

    syn = _walk()
    path = write_synthetic(tmp_path / "first-empty.mcap", replace(syn, reads=_thin(syn, {0: 0})))
    result = locate(path, method="pf", seed=3)
    assert not result.estimates[0].located and result.target is not None
    users = [m for m in locate_messages(open_recording(path), result) if m.topic == USER]
    assert [m.t_ns for m in users] == [e.t_ns for e in result.estimates[1:]]
