"""Session splitting (fg_rfid.handheld.session): markers, unwrapping, rotations, turns, moves."""

from __future__ import annotations

import numpy as np
import pytest

from fg_rfid.errors import RecordingError, SessionError
from fg_rfid.handheld.session import (
    MIN_SCAN_READS,
    Move,
    Scan,
    Turn,
    build_session,
    session_from_messages,
    session_from_recording,
)
from fg_rfid.recording.types import Commands
from fg_rfid.signal import TWO_PI
from tests.handheld.synthetic import EPC, LAM, Synthetic, synthetic_handheld, synthetic_messages, write_synthetic


def _session(syn: Synthetic, wrap=TWO_PI, **kw):
    return build_session(syn.reads, syn.yaw, syn.commands, phase_wrap_rad=wrap, epc=EPC, **kw)


def _commands(*markers):
    return Commands(
        t_ns=np.array([int(m[0] * 1e9) for m in markers], dtype=np.int64),
        command=np.array([m[1] for m in markers]), event=np.array([m[2] for m in markers]),
    )


def test_segments_and_iterations():
    syn = synthetic_handheld(turns_deg=(20.0, -10.0), steps_m=(1.0, 0.5))
    s = _session(syn)
    assert [type(seg).__name__ for seg in s.segments] == ["Scan", "Turn", "Move"] * 2 + ["Scan"]
    assert len(s.iterations) == 3 and s.iterations[-1].turn is None and s.iterations[-1].move is None
    assert [sc.index for sc in s.scans] == [0, 1, 2]
    assert isinstance(s.iterations[0].turn, Turn) and isinstance(s.iterations[1].move, Move)
    # Reads during TURN and MOVE stay available for later estimators.
    assert len(s.turns[0]) > 0 and len(s.moves[0]) > 0
    assert len(s.reads) == len(syn.reads)


def test_rotation_turn_and_move_phase():
    syn = synthetic_handheld(target_xy=(0.0, 5.0), turns_deg=(30.0,), steps_m=(1.2,))
    s = _session(syn)
    scan = s.scans[0]
    # eq. (8): rot relative to the SCAN's start, despite the IMU's offset and wrapping.
    assert scan.rot_rad[0] == pytest.approx(0.0, abs=1e-9)
    assert scan.rot_rad.max() == pytest.approx(np.radians(45), abs=np.radians(1.0))
    assert scan.rot_rad.min() == pytest.approx(-np.radians(45), abs=np.radians(1.0))
    assert s.turns[0].turn_rad == pytest.approx(np.radians(30), abs=np.radians(0.5))
    # MOVE: phase change = 4 pi / lambda (|CB| - |CA|) with the device 0.5 m ahead of the user.
    mv = s.moves[0]
    v = np.array([np.cos(np.pi / 2 + np.radians(30)), np.sin(np.pi / 2 + np.radians(30))])
    ca = np.linalg.norm(0.5 * v - syn.target_xy)
    cb = np.linalg.norm(1.7 * v - syn.target_xy)
    assert mv.delta_phase_rad == pytest.approx(4 * np.pi / LAM * (cb - ca), abs=1e-6)
    assert mv.delta_range_m == pytest.approx(cb - ca, abs=1e-6)
    assert mv.coverage == pytest.approx(1.0, abs=0.02)
    assert mv.heading_change_rad == pytest.approx(0.0, abs=1e-9)
    # The second SCAN's facing direction is the first's plus the turn.
    assert s.scans[1].yaw_start_rad - s.scans[0].yaw_start_rad == pytest.approx(np.radians(30), abs=1e-6)


@pytest.mark.parametrize("wrap", [TWO_PI, np.pi])
def test_unwrap_mod_pi_and_2pi(wrap):
    syn = synthetic_handheld(target_xy=(1.0, 3.0), wrap=wrap, seed=3)
    s = _session(syn, wrap=wrap)
    scan = s.scans[0]
    dev = syn.user_xy[0] + 0.5 * np.stack([np.cos(np.pi / 2 + scan.rot_rad), np.sin(np.pi / 2 + scan.rot_rad)], axis=1)
    true = 4 * np.pi / LAM * np.linalg.norm(dev - syn.target_xy, axis=1)
    diff = scan.phase_rad - true
    assert np.ptp(diff) < 1e-6  # unwrapped up to one constant


def test_multiple_channels_have_own_runs():
    freqs = (865.7e6, 866.3e6, 866.9e6, 867.5e6)
    syn = synthetic_handheld(target_xy=(-1.0, 4.0), frequencies_hz=freqs, turns_deg=(0.0,), steps_m=(1.0,))
    s = _session(syn)
    scan = s.scans[0]
    assert np.unique(scan.run).size == 4
    for r in np.unique(scan.run):
        idx = scan.run == r
        assert np.unique(scan.frequency_hz[idx]).size == 1
        dev = 0.5 * np.stack([np.cos(np.pi / 2 + scan.rot_rad[idx]), np.sin(np.pi / 2 + scan.rot_rad[idx])], axis=1)
        true = 4 * np.pi / scan.wavelength_m[idx] * np.linalg.norm(dev - syn.target_xy, axis=1)
        assert np.ptp(scan.phase_rad[idx] - true) < 1e-6
    # MOVE range change stitched over the hops, within the hop-bridging approximation.
    mv = s.moves[0]
    cb = np.linalg.norm(np.array([0, 1.5]) - syn.target_xy)
    ca = np.linalg.norm(np.array([0, 0.5]) - syn.target_xy)
    assert mv.coverage == pytest.approx(0.25, abs=0.05)
    assert mv.delta_range_m == pytest.approx(cb - ca, abs=0.03)


def test_gap_starts_a_new_run():
    syn = synthetic_handheld()
    keep = ~((syn.reads.t_s > 1.0) & (syn.reads.t_s < 1.5))
    s = build_session(syn.reads.select(keep), syn.yaw, syn.commands, epc=EPC)
    assert np.unique(s.scans[0].run).size == 2
    assert s.scans[0].largest_run().size == np.bincount(s.scans[0].run).max()


def _syn_arrays():
    syn = synthetic_handheld()
    return syn.reads, syn.yaw


@pytest.mark.parametrize(
    "markers, message",
    [
        ([(0, "SCAN", "start")], "no end marker"),
        ([(0, "SCAN", "end")], "no matching start"),
        ([(0, "SCAN", "start"), (1, "TURN", "start"), (2, "TURN", "end")], "cannot nest"),
        ([(0, "SCAN", "start"), (1, "TURN", "end")], "does not match"),
        ([(0, "JUMP", "start"), (1, "JUMP", "end")], "unknown handheld command"),
        ([(0, "SCAN", "begin"), (1, "SCAN", "end")], "unknown command event"),
        ([], "no command markers"),
        ([(0, "TURN", "start"), (0.5, "TURN", "end"), (1, "SCAN", "start"), (4, "SCAN", "end")], "before the first SCAN"),
        ([(0, "SCAN", "start"), (4, "SCAN", "end"), (4.1, "MOVE", "start"), (4.2, "MOVE", "end"),
          (4.3, "TURN", "start"), (4.4, "TURN", "end")], "SCAN, TURN, MOVE order"),
    ],
)
def test_marker_errors(markers, message):
    reads, yaw = _syn_arrays()
    with pytest.raises(SessionError, match=message):
        build_session(reads, yaw, _commands(*markers), epc=EPC)


def test_weak_and_empty_scans_are_kept_and_marked():
    # Issue 13: a SCAN with fewer than MIN_SCAN_READS reads is kept, marked weak; it used to be
    # a SessionError.
    reads, yaw = _syn_arrays()
    few = _commands((0, "SCAN", "start"), (0.09, "SCAN", "end"))  # 6 reads at 60 Hz
    scan = build_session(reads, yaw, few, epc=EPC).scans[0]
    assert len(scan) == 6 and scan.weak
    assert not build_session(reads, yaw, few, epc=EPC, min_scan_reads=5).scans[0].weak
    full = _commands((0, "SCAN", "start"), (4, "SCAN", "end"))
    assert len(build_session(reads, yaw, full, epc=EPC).scans[0]) >= MIN_SCAN_READS
    assert not build_session(reads, yaw, full, epc=EPC).scans[0].weak
    walk = build_session(reads, yaw, _commands((0, "SCAN", "start"), (4, "SCAN", "end"),
                                               (100, "SCAN", "start"), (101, "SCAN", "end")), epc=EPC)
    assert [len(s) for s in walk.scans][1] == 0
    assert [s.weak for s in walk.scans] == [False, True]


def test_no_read_in_any_scan_is_a_session_error():
    reads, yaw = _syn_arrays()
    with pytest.raises(SessionError, match="no SCAN has a read of the target"):
        build_session(reads, yaw, _commands((100, "SCAN", "start"), (101, "SCAN", "end")), epc=EPC)


def test_no_target_reads_and_no_yaw():
    reads, yaw = _syn_arrays()
    cmds = _commands((0, "SCAN", "start"), (4, "SCAN", "end"))
    with pytest.raises(SessionError, match="no read of the target"):
        build_session(reads, yaw, cmds, epc="abcd")
    with pytest.raises(SessionError, match="no IMU yaw"):
        build_session(reads, yaw.select(np.zeros(len(yaw), dtype=bool)), cmds, epc=EPC)


def test_from_recording_and_unknown_epc(tmp_path):
    from fg_rfid.recording import open_recording

    rec = open_recording(write_synthetic(tmp_path / "h.mcap", synthetic_handheld(turns_deg=(10.0,), steps_m=(0.5,))))
    s = session_from_recording(rec)
    assert s.epc == EPC and len(s.scans) == 2 and isinstance(s.scans[0], Scan)
    with pytest.raises(RecordingError, match="never read"):
        session_from_recording(rec, epc="abcdef")


def test_from_messages_is_the_session_of_the_arrays():
    syn = synthetic_handheld(turns_deg=(10.0,), steps_m=(0.5,))
    s = session_from_messages(synthetic_messages(syn), TWO_PI, epc=EPC)
    expected = _session(syn)
    assert [type(seg) for seg in s.segments] == [type(seg) for seg in expected.segments]
    for got, want in zip(s.segments, expected.segments):
        np.testing.assert_array_equal(got.phase_rad, want.phase_rad)
        np.testing.assert_array_equal(got.run, want.run)
