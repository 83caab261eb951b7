"""Alignment, phase differences, 2 pi jump correction and candidate sequences (fg_rfid.fixed.pairs)."""

import numpy as np
import pytest

from fg_rfid.errors import EstimationError
from fg_rfid.fixed import pairs
from fg_rfid.signal import TWO_PI, wavelength_m, wrap_phase
from tests.fixed.synthetic import F0, GEOM, cycling_reads, tag_reads

LAM = float(wavelength_m(F0))


def _walk(t):
    """A walk across the area at about 0.6 m/s."""
    return np.stack([0.5 + 0.35 * t, 1.0 + 0.5 * t], axis=1)


def test_wrapped_difference_lies_in_open_interval():
    rng = np.random.default_rng(1)
    a, b = rng.uniform(0, TWO_PI, 1000), rng.uniform(0, TWO_PI, 1000)
    w = pairs.wrapped_difference(a, b)
    assert np.all((w > -TWO_PI) & (w < TWO_PI))


def test_jump_correction_removes_whole_wrap_jumps():
    # the true difference sweeps most of its range while each phase wraps many times
    t = np.linspace(0, 10, 2001)
    true_dphi = 5.0 * np.sin(0.5 * t)
    theta = 40.0 * t
    a, b = wrap_phase(theta + true_dphi), wrap_phase(theta)
    w = pairs.wrapped_difference(a, b)
    assert np.max(np.abs(np.diff(w))) > 5.0  # the raw difference jumps (Fig. 2)
    dd, step = pairs.correct_jumps(w, np.full(t.size, F0), np.zeros(t.size, dtype=np.int64))
    assert np.max(np.abs(np.diff(dd))) < 0.1 * step[0]
    true_dd = true_dphi * LAM / (4 * np.pi)
    shift = np.round((true_dd - dd) / step)
    assert np.all(shift == shift[0])
    np.testing.assert_allclose(dd + shift[0] * step, true_dd, atol=1e-12)
    # the reading counted from has its median in [0, step)
    assert 0.0 <= np.median(dd) < step[0]


def test_two_candidates_one_of_them_true():
    t = np.linspace(0, 5, 500)
    true_dd = 0.08 + 0.03 * np.sin(t)  # well inside the bound 0.15 m, far from 0
    w = pairs.wrapped_difference(wrap_phase(4 * np.pi * true_dd / LAM + 3.0), wrap_phase(np.full(t.size, 3.0)))
    dd, step = pairs.correct_jumps(w, np.full(t.size, F0), np.zeros(t.size, dtype=np.int64))
    shifts = pairs.candidate_shifts(dd, step, bound_m=0.15)
    assert sorted(shifts) == [-1, 0]
    assert any(np.allclose(dd + j * step, true_dd) for j in shifts)


def test_sequence_beyond_the_bound_is_rejected_before_the_network():
    # near dd = 0 the other reading, dd -/+ lambda/2, exceeds the pair spacing
    t = np.linspace(0, 5, 500)
    true_dd = -0.01 + 0.02 * np.sin(t)
    w = pairs.wrapped_difference(wrap_phase(4 * np.pi * true_dd / LAM), np.zeros(t.size))
    dd, step = pairs.correct_jumps(w, np.full(t.size, F0), np.zeros(t.size, dtype=np.int64))
    shifts = pairs.candidate_shifts(dd, step, bound_m=0.15)
    assert len(shifts) == 1
    np.testing.assert_allclose(dd + shifts[0] * step, true_dd, atol=1e-12)


def test_candidate_shifts_keeps_least_exceeding_when_all_exceed():
    step = np.full(10, LAM / 2)
    seq = np.full(10, 0.16)  # both readings (0.16, 0.16 - 0.173) ... 0.16 exceeds 0.15
    seq[0] = 0.2
    shifts = pairs.candidate_shifts(seq, step, bound_m=0.15, margin_m=0.0)
    assert shifts == [-1]  # -0.013 .. 0.027 is inside; 0 exceeds
    seq2 = np.array([0.16, -0.16])  # every reading exceeds somewhere
    shifts2 = pairs.candidate_shifts(seq2, np.full(2, LAM / 2), bound_m=0.15, margin_m=0.0)
    assert shifts2 == [0]


def test_pi_wrap_gives_more_candidates_including_truth():
    t = np.linspace(0, 5, 500)
    true_dd = 0.07 + 0.02 * np.sin(t)
    w = pairs.wrapped_difference(wrap_phase(4 * np.pi * true_dd / LAM, np.pi), np.zeros(t.size))
    dd, step = pairs.correct_jumps(w, np.full(t.size, F0), np.zeros(t.size, dtype=np.int64), wrap_rad=np.pi)
    np.testing.assert_allclose(step, LAM / 4)
    shifts = pairs.candidate_shifts(dd, step, bound_m=0.15)
    assert len(shifts) >= 3
    assert any(np.allclose(dd + j * step, true_dd) for j in shifts)


def test_alignment_interpolates_non_simultaneous_reads():
    reads = cycling_reads(_walk, 4.0, rate_hz=100.0)
    aligned = pairs.align_reads(reads, GEOM.pairs, dt_s=0.05)
    assert len(aligned) > 60
    assert np.all(np.diff(aligned.t_ns) > 0)
    # interpolated phase matches the true phase at the common times (in circular distance)
    t = aligned.t_ns * 1e-9
    xy = _walk(t)
    for port in (1, 2, 3, 4):
        pos = np.stack([xy[:, 0], xy[:, 1], np.full(t.size, 1.0)], axis=1)
        d = np.linalg.norm(pos - np.array(GEOM.antennas[port]), axis=1)
        true = 4 * np.pi * d / LAM
        err = np.angle(np.exp(1j * (aligned.phase_rad[port] - true)))
        assert np.max(np.abs(err)) < 0.02
        assert np.all((aligned.phase_rad[port] >= 0) & (aligned.phase_rad[port] < TWO_PI))
    # and the pair differences are the true distance differences, up to a whole step
    diffs = pairs.pair_differences(aligned, GEOM.pairs, GEOM.antennas)
    true_dd = GEOM.distance_differences(xy[:, 0], xy[:, 1])
    for k, diff in enumerate(diffs):
        assert diff.bound_m == pytest.approx(0.15)
        shift = np.round((true_dd[:, k] - diff.dd_m) / diff.step_m)
        assert np.all(shift == shift[0]) and shift[0] in (0, -1)
        np.testing.assert_allclose(diff.candidate(int(shift[0])), true_dd[:, k], atol=2e-3)


def test_alignment_drops_windows_with_too_few_reads_and_splits_trust_intervals():
    reads = cycling_reads(_walk, 6.0, rate_hz=100.0)
    # antenna 3 is silent between 2 s and 3.5 s
    silent = (reads.antenna == 3) & (reads.t_s > 2.0) & (reads.t_s < 3.5)
    reads = reads.select(~silent)
    aligned = pairs.align_reads(reads, GEOM.pairs, dt_s=0.05, window_s=0.5, min_reads_per_window=2)
    t = aligned.t_ns * 1e-9
    assert not np.any((t > 2.0) & (t < 3.5))
    assert np.any(t < 2.0) and np.any(t > 3.5)
    assert set(np.unique(aligned.trust_interval)) == {0, 1}
    assert np.all(aligned.trust_interval[t < 2.0] == 0) and np.all(aligned.trust_interval[t > 3.5] == 1)


def test_alignment_needs_every_antenna():
    reads = cycling_reads(_walk, 2.0)
    with pytest.raises(EstimationError, match="antenna"):
        pairs.align_reads(reads.select(reads.antenna != 4), GEOM.pairs)
    sparse = reads.select(np.arange(len(reads)) % 37 == 0)
    with pytest.raises(EstimationError, match="often enough"):
        pairs.align_reads(sparse, GEOM.pairs)


def test_hopping_differences_within_one_frequency_and_continuous():
    freqs = np.array([865.7e6, 866.3e6, 866.9e6, 867.5e6])
    t = np.arange(0.0, 8.0, 0.01)
    f = freqs[(t // 1.0).astype(int) % 4]  # 1 s dwells
    offsets = {(a, fi): 0.0 for a in (1, 2, 3, 4) for fi in freqs}
    reads = cycling_reads(_walk, 8.0, rate_hz=100.0, freq=f, offsets=offsets)
    aligned = pairs.align_reads(reads, GEOM.pairs, dt_s=0.05)
    # no kept time interpolates across a hop: every kept time's frequency is its dwell's
    kept_f = freqs[((aligned.t_ns * 1e-9) // 1.0).astype(int) % 4]
    np.testing.assert_array_equal(aligned.frequency_hz, kept_f)
    assert len(np.unique(aligned.trust_interval)) == 1
    diffs = pairs.pair_differences(aligned, GEOM.pairs, GEOM.antennas)
    xy = _walk(aligned.t_ns * 1e-9)
    true_dd = GEOM.distance_differences(xy[:, 0], xy[:, 1])
    for k, diff in enumerate(diffs):
        shift = np.round((true_dd[:, k] - diff.dd_m) / diff.step_m)
        assert np.all(shift == shift[0])
        np.testing.assert_allclose(diff.candidate(int(shift[0])), true_dd[:, k], atol=2e-3)


def test_reference_offsets_calibrate_the_phases():
    rng = np.random.default_rng(3)
    offsets = {(a, F0): float(rng.uniform(0, TWO_PI)) for a in (1, 2, 3, 4)}
    ref_xyz = (1.5, 2.0, 1.0)
    t = np.arange(0.0, 2.0, 0.01)
    ant = 1 + (np.arange(t.size) % 4)
    d = np.linalg.norm(np.array(ref_xyz) - np.array([GEOM.antennas[a] for a in ant]), axis=1)
    offset = np.array([offsets[(a, F0)] for a in ant])
    phase = wrap_phase(4 * np.pi * d / LAM + offset + 0.05 * rng.standard_normal(t.size))
    ref = tag_reads(t, ant, phase, F0)
    tags = [{"epc": "E1", "x": ref_xyz[0], "y": ref_xyz[1], "z": ref_xyz[2]}]
    est = pairs.reference_offsets(ref, tags, GEOM.antennas)
    assert set(est) == set(offsets)
    for key, value in offsets.items():
        assert abs(np.angle(np.exp(1j * (est[key] - value)))) < 0.02
    # calibrated differences of a moving tag then match the truth
    tag = cycling_reads(_walk, 4.0, offsets=offsets)
    aligned = pairs.align_reads(tag, GEOM.pairs)
    diffs = pairs.pair_differences(aligned, GEOM.pairs, GEOM.antennas, offsets_rad=est)
    xy = _walk(aligned.t_ns * 1e-9)
    true_dd = GEOM.distance_differences(xy[:, 0], xy[:, 1])
    for k, diff in enumerate(diffs):
        shift = np.round((true_dd[:, k] - diff.dd_m) / diff.step_m)
        np.testing.assert_allclose(diff.candidate(int(shift[0])), true_dd[:, k], atol=3e-3)


def test_jump_correction_with_one_reference_is_np_unwrap():
    rng = np.random.default_rng(5)
    true_dphi = np.cumsum(rng.normal(0, 0.3, 400))
    w = pairs.wrapped_difference(wrap_phase(true_dphi + 1.0), wrap_phase(np.full(400, 1.0)))
    dd, step = pairs.correct_jumps(w, np.full(400, F0), np.zeros(400, dtype=np.int64), reference_samples=1)
    expected = np.unwrap(w) * LAM / (4 * np.pi)
    diff = (dd - expected) / step
    np.testing.assert_allclose(diff, np.round(diff[0]), atol=1e-9)


def test_jump_correction_survives_a_short_glitch():
    # an interpolation glitch ramps one sample's error past pi (a wrong wrap count across a
    # gap): plain unwrapping then shifts the rest of the sequence by a whole wrap
    t = np.linspace(0, 4, 81)
    true_dphi = 4.0 + 0.5 * np.sin(t)
    glitch = np.zeros(t.size)
    glitch[40:42] = [1.3, 3.6]
    w = wrap_phase(true_dphi + glitch)
    seg, f = np.zeros(t.size, dtype=np.int64), np.full(t.size, F0)
    plain, step = pairs.correct_jumps(w, f, seg, reference_samples=1)
    robust, _ = pairs.correct_jumps(w, f, seg)
    true_dd = true_dphi * LAM / (4 * np.pi)
    assert np.abs(plain[-1] - plain[0] - (true_dd[-1] - true_dd[0])) > 0.5 * step[0]
    ok = np.ones(t.size, dtype=bool)
    ok[40:42] = False
    shift = np.round((true_dd - robust) / step)[ok]
    assert np.all(shift == shift[0])


def test_rate_interpolation_bridges_dwell_gaps_where_shortest_way_fails():
    # 1 m/s straight at the antennas, four 35 ms dwells: 140 ms between an antenna's dwells,
    # in which its phase turns by up to 5 rad
    def fast(t):
        return np.stack([1.5 + 0.0 * t, 5.5 - 1.0 * t], axis=1)

    reads = cycling_reads(fast, 4.0, rate_hz=150.0, noise=0.05, dwell_s=0.035, seed=2)
    errors = {}
    for method in ("rate", "shortest"):
        aligned = pairs.align_reads(reads, GEOM.pairs, phase_interpolation=method)
        xy = fast(aligned.t_ns * 1e-9)
        pos = np.stack([xy[:, 0], xy[:, 1], np.full(len(aligned), 1.0)], axis=1)
        worst = []
        for port in (1, 2, 3, 4):
            d = np.linalg.norm(pos - np.array(GEOM.antennas[port]), axis=1)
            error = np.angle(np.exp(1j * (aligned.phase_rad[port] - 4 * np.pi * d / LAM)))
            worst.append(np.percentile(np.abs(error), 95))
        errors[method] = max(worst)
    assert errors["rate"] < 0.3
    assert errors["shortest"] > 1.0
    with pytest.raises(EstimationError, match="phase_interpolation"):
        pairs.align_reads(reads, GEOM.pairs, phase_interpolation="cubic")


def test_unwrap_dwells_flags_gaps_it_cannot_bridge():
    # two dwells whose phase rate says nothing about the jump between them
    t = np.array([0.0, 0.01, 0.02, 0.2, 0.21, 0.22])
    phase = np.array([0.0, 0.0, 0.0, 3.0, 3.0, 3.0])
    unwrapped, unreliable = pairs.unwrap_dwells((t * 1e9).astype(np.int64), phase, TWO_PI)
    assert unreliable.tolist() == [False, False, False, True, False, False]
    steady = np.array([0.0, 0.1, 0.2, 2.0, 2.1, 2.2])  # 10 rad/s throughout
    t2 = np.array([0.0, 0.01, 0.02, 0.2, 0.21, 0.22])
    unwrapped, unreliable = pairs.unwrap_dwells((t2 * 1e9).astype(np.int64), wrap_phase(steady), TWO_PI)
    assert not unreliable.any()
    np.testing.assert_allclose(unwrapped - unwrapped[0], steady - steady[0], atol=1e-12)
