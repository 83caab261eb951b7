"""Acquisition: a track's first intervals, its hypotheses and the decision among them."""

import numpy as np

from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver, PhaseOffsetCalibration, TrackerOptions
from fg_rfid.fixed.factor_graph.acquisition import Acquisition
from fg_rfid.fixed.factor_graph.intervals import IntervalReads, StateClock
from fg_rfid.fixed.factor_graph.runs import ChannelRuns
from fg_rfid.fixed.factor_graph.track_factors import StatePlane, TrackFactors
from fg_rfid.fixed.factor_graph.windows import Windows
from fg_rfid.recording import READS
from fg_rfid.recording.types import TagReads


def test_hypotheses_wait_for_the_window_then_the_data_choose_the_true_one(straight):
    _, sim = straight
    every = TagReads.from_messages(sim.messages[READS])
    reads = every.select(every.epc == sim.truth.target_epc)
    geometry, options = sim.truth.geometry, TrackerOptions()
    wrap = sim.setup.phase_wrap_rad
    clock = StateClock(options.state_rate_hz, origin_ns=int(reads.t_ns[0]))
    plane = StatePlane(2, geometry.tag_height_m)
    cutter = IntervalReads(clock, {p: geometry.antenna_position(p) for p in geometry.antennas}, wrap,
                           options.phase_sigma_rad)
    calibration = PhaseOffsetCalibration(sim.setup.reference_tags, geometry.antennas, wrap)
    runs = ChannelRuns(geometry.pairs, calibration, options.run_gap_s, options.max_run_s)
    windows = Windows(TrackFactors(plane, clock, options, wrap))
    acquisition = Acquisition(sim.truth.target_epc, geometry, calibration, ExactHyperbolaSolver(geometry),
                              windows, clock, plane, options, wrap)
    step = clock.steps(reads.t_ns)
    decision, k = None, 0
    while decision is None or decision.start is None:
        interval = cutter.interval(k, reads.select(step == k))
        runs.assign(interval)
        acquisition.add(interval)
        decision = acquisition.attempt(track=1)
        span_s = (k + 1) * clock.dt_s
        if span_s < options.acquisition_s - 1e-9:
            assert decision.start is None and not decision.give_up
        assert not decision.give_up
        k += 1
        assert span_s <= options.max_acquisition_s + 1e-9
    acquired = decision.start
    assert acquisition.buffer == [] and len(acquired.intervals) == k
    positions, _ = acquired.batch.window.states(acquired.solution)
    times = np.array([clock.t(iv.k) for iv in acquired.intervals] + [clock.t(k)])
    error = np.linalg.norm(positions - sim.truth.position_at(times)[:, :2], axis=1)
    assert error.mean() < 0.03
