"""ChannelRuns: each channel's reads cut into runs, and the pair links between overlapping runs."""

import numpy as np

from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.fixed.factor_graph.intervals import Interval
from fg_rfid.fixed.factor_graph.options import COUPLE_S
from fg_rfid.fixed.factor_graph.runs import ChannelRuns, ReadPattern
from fg_rfid.recording.types import TagReads

ANTENNAS = {1: (0.0, 0.0, 1.0), 2: (0.15, 0.0, 1.0)}
F = 866_900_000


def _interval(k, t_s, ports, freq=F):
    n = len(t_s)
    return Interval(k, (np.asarray(t_s) * 1e9).astype(np.int64), np.asarray(ports, dtype=np.int64),
                    np.full(n, freq, dtype=np.int64), np.zeros(n), np.zeros((n, 3)), np.ones(n), np.zeros(n))


def test_runs_end_at_gaps_and_after_their_longest_time():
    runs = ChannelRuns([(1, 2)], PhaseOffsetCalibration(None, ANTENNAS), gap_s=0.5, max_s=2.0)
    first = _interval(0, [0.0, 0.1, 0.2], [1, 1, 1])
    runs.assign(first)
    assert first.run.tolist() == [0, 0, 0] and first.new_runs == [0]
    # 0.6 s without a read of antenna 1: a new run; then 2 s after its start: another
    later = _interval(1, [0.8, 1.0, 2.9], [1, 1, 1])
    runs.assign(later)
    assert later.run.tolist() == [1, 1, 2] and later.new_runs == [1, 2]
    runs.reset()
    again = _interval(2, [3.0], [1])
    runs.assign(again)
    assert again.new_runs == [3]


def test_overlapping_runs_of_a_pair_are_linked_once_both_offsets_are_known():
    reference = [{"epc": "R1", "x": 1.0, "y": 1.0, "z": 1.0}]
    calibration = PhaseOffsetCalibration(reference, ANTENNAS)
    runs = ChannelRuns([(1, 2)], calibration, gap_s=0.5, max_s=5.0)
    interval = _interval(0, [0.0, 0.05], [1, 2])
    runs.assign(interval)
    # antenna 2 opened its run while antenna 1's was open: a link, waiting for the offsets
    assert interval.run.tolist() == [0, 1] and interval.links == []
    calibration.add(TagReads(
        t_ns=np.array([10, 20], dtype=np.int64), epc=np.array(["R1", "R1"]), antenna=np.array([1, 2]),
        phase_rad=np.array([1.0, 2.5]), frequency_hz=np.full(2, float(F)), rssi_dbm=np.full(2, -60.0),
        doppler_hz=np.zeros(2),
    ))
    following = _interval(1, [0.1], [1])
    runs.assign(following)
    ((run_a, run_b, difference),) = following.links
    assert (run_a, run_b) == (0, 1)
    assert difference == calibration.offset(1, F) - calibration.offset(2, F)
    without = ChannelRuns([(1, 2)], PhaseOffsetCalibration(None, ANTENNAS), gap_s=0.5, max_s=5.0)
    calibrated = _interval(0, [0.0, 0.05], [1, 2])
    without.assign(calibrated)
    assert calibrated.links == [(0, 1, 0.0)]


def test_read_pattern_measures_whether_dwells_hold_several_reads():
    dense, sparse = ReadPattern(), ReadPattern()
    # four antennas, 40 ms dwells: five reads per dwell, or one read every other dwell
    for cycle in range(20):
        start = cycle * 0.16
        dense.observe(_interval(cycle, [start + 0.04 * a + 0.008 * i for a in range(4) for i in range(5)],
                                [1 + a for a in range(4) for _ in range(5)]))
        sparse.observe(_interval(cycle, [start + 0.04 * a + 0.02 for a in range(4) if (a + cycle) % 2],
                                 [1 + a for a in range(4) if (a + cycle) % 2]))
    assert dense.several_per_dwell and dense.coherent_share > 0.7
    assert not sparse.several_per_dwell and sparse.coherent_share < 0.1


def test_sparse_reads_make_one_run_per_read_and_one_link_per_run():
    pattern = ReadPattern()
    pattern.observe(_interval(0, [0.0, 0.3, 0.6, 0.9], [1, 1, 1, 1]))  # one read per dwell
    assert not pattern.several_per_dwell
    runs = ChannelRuns([(1, 2)], PhaseOffsetCalibration(None, ANTENNAS), gap_s=0.5, max_s=5.0, pattern=pattern)
    # 1 then 2 within a reader cycle: a couple; 1 again 0.15 s later would chain the two reads
    # of antenna 1 through the run of 2, so it takes no link; 2 then closes a couple with it
    interval = _interval(0, [1.0, 1.05, 1.2, 1.3], [1, 2, 1, 2])
    runs.assign(interval)
    assert interval.run.tolist() == [0, 1, 2, 3] and interval.new_runs == [0, 1, 2, 3]
    assert [link[:2] for link in interval.links] == [(0, 1), (2, 3)]
    # a couple needs its reads within COUPLE_S; two reads of a dwell stay in one run
    later = _interval(1, [2.0, 2.01, 2.0 + COUPLE_S + 0.05], [1, 1, 2])
    runs.assign(later)
    assert later.run.tolist() == [4, 4, 5] and later.links == []
