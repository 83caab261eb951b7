"""Windows: a window's batch problem, and its dense solver against GTSAM's Levenberg-Marquardt."""

import gtsam
import numpy as np
import pytest

from fg_rfid.fixed.factor_graph import PhaseOffsetCalibration, TrackerOptions
from fg_rfid.fixed.factor_graph.intervals import IntervalReads, StateClock
from fg_rfid.fixed.factor_graph.options import WINDOW_ITERATIONS, WINDOW_RELATIVE_TOL
from fg_rfid.fixed.factor_graph.runs import ChannelRuns
from fg_rfid.fixed.factor_graph.track_factors import StatePlane, TrackFactors
from fg_rfid.fixed.factor_graph.windows import Windows, optimize
from fg_rfid.recording import READS
from fg_rfid.recording.types import TagReads
from fg_rfid.sim.fixed import simulate_fixed


def _window_problem(state_dim, seed=3, **sim_options):
    """A batch problem over 1.2 s of simulated reads, seeded off the truth."""
    sim = simulate_fixed("straight", seed, duration_s=4.0, **sim_options)
    every = TagReads.from_messages(sim.messages[READS])
    reads = every.select(every.epc == sim.truth.target_epc)
    geometry, options = sim.truth.geometry, TrackerOptions(state_dim=state_dim)
    wrap = sim.setup.phase_wrap_rad
    clock = StateClock(options.state_rate_hz, origin_ns=int(reads.t_ns[0]))
    cutter = IntervalReads(clock, {p: geometry.antenna_position(p) for p in geometry.antennas}, wrap,
                           options.phase_sigma_rad)
    calibration = PhaseOffsetCalibration(sim.setup.reference_tags, geometry.antennas, wrap)
    calibration.add(every)
    runs = ChannelRuns(geometry.pairs, calibration, options.run_gap_s, options.max_run_s)
    step = clock.steps(reads.t_ns)
    intervals = []
    for k in range(5, 17):
        interval = cutter.interval(k, reads.select(step == k))
        runs.assign(interval)
        intervals.append(interval)
    windows = Windows(TrackFactors(StatePlane(state_dim, geometry.tag_height_m), clock, options, wrap))
    window = windows.window(1, intervals)
    rng = np.random.default_rng(seed)
    times = np.array([clock.t(k) for k in range(5, 18)])
    positions = sim.truth.position_at(times)[:, :state_dim] + rng.normal(0.0, 0.01, (times.size, state_dim))
    velocities = np.full((times.size, state_dim), 0.3) * (np.arange(state_dim) < 2)
    return window, windows.batch(window, positions, velocities)


@pytest.mark.parametrize("state_dim", [2, 3])
@pytest.mark.parametrize("iterations", [0, 5])
@pytest.mark.parametrize("sim_options", [{}, {"scatterers": 3, "random_offsets": True, "reference_tags": 1}])
def test_window_solution_is_gtsam_levenberg_marquardt(state_dim, iterations, sim_options):
    """The dense window solver takes GTSAM's Levenberg-Marquardt steps: the same solution and
    cost, to rounding, as GTSAM's optimizer on the same factors (with their Python callbacks)."""
    window, batch = _window_problem(state_dim, **sim_options)
    assert any(iv.links for iv in window.intervals) or sim_options
    x, cost = optimize(batch, iterations)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(iterations or WINDOW_ITERATIONS)
    params.setRelativeErrorTol(WINDOW_RELATIVE_TOL)
    optimizer = gtsam.LevenbergMarquardtOptimizer(batch.factor_graph(), window.values(batch.x0), params)
    result = optimizer.optimize()
    expected = np.concatenate([
        np.atleast_1d(result.atDouble(key) if chr(gtsam.Symbol(key).chr()) == "c" else result.atVector(key))
        for key in window.keys
    ])
    assert cost == pytest.approx(optimizer.error(), rel=1e-9)
    assert np.allclose(x, expected, atol=1e-8)
    assert not np.allclose(x, batch.x0, atol=1e-6)

