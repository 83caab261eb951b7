"""Seeds: the exact hyperbola solver, and a new state's initial velocity from the dwells."""

from dataclasses import replace

import numpy as np

from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver, TrackerOptions
from fg_rfid.fixed.factor_graph.intervals import IntervalReads, StateClock
from fg_rfid.fixed.factor_graph.seeding import turned_velocity
from fg_rfid.recording import READS
from fg_rfid.recording.types import TagReads
from fg_rfid.sim.fixed import simulate_fixed


def test_the_exact_solver_finds_the_hyperbolas_intersection():
    sim = simulate_fixed("straight", 1, duration_s=1.0)
    geometry = sim.truth.geometry
    xy = np.array([[1.0, 2.0], [2.2, 4.5]])
    dd = geometry.distance_differences(xy[:, 0], xy[:, 1])
    assert np.allclose(ExactHyperbolaSolver(geometry).predict_distance_differences(dd), xy, atol=1e-6)


def test_turned_velocity_is_the_kalman_update():
    """The compiled update of a state's initial velocity against its numpy form, with the dwells
    of one interval or two, and the speed limit."""
    sim = simulate_fixed("straight", 2, duration_s=3.0)
    reads = TagReads.from_messages(sim.messages[READS])
    reads = reads.select(reads.epc == sim.truth.target_epc)
    geometry, options = sim.truth.geometry, TrackerOptions()
    clock = StateClock(options.state_rate_hz, origin_ns=int(reads.t_ns[0]))
    cutter = IntervalReads(clock, {p: geometry.antenna_position(p) for p in geometry.antennas},
                           sim.setup.phase_wrap_rad, options.phase_sigma_rad)
    plane_z = geometry.tag_height_m
    step = clock.steps(reads.t_ns)
    intervals = [cutter.interval(k, reads.select(step == k)) for k in range(int(step[-1]))]
    a, b = next((a, b) for a, b in zip(intervals, intervals[1:]) if a.dwell_alpha.size > 1 and b.dwell_alpha.size)
    p, v = np.array([1.0, 2.0]), np.array([0.3, -0.2])

    def reference(intervals):
        t_state = clock.t(intervals[0].k + 1)
        los = np.append(p, plane_z) - np.concatenate([iv.dwell_xyz for iv in intervals])
        u = los[:, :2] / np.linalg.norm(los, axis=1)[:, None]
        away = np.concatenate([(clock.t(iv.k) + iv.dwell_alpha * clock.dt_ns - t_state) * 1e-9
                               for iv in intervals])
        var = np.concatenate([iv.dwell_sigma for iv in intervals]) ** 2 + (5.0 * away) ** 2
        rate = np.concatenate([iv.dwell_rate for iv in intervals])
        pu = 1.0 * u
        turned = v + pu.T @ np.linalg.solve(pu @ u.T + np.diag(var), rate - u @ v)
        return turned if turned @ turned <= 4.0 else v

    for intervals in ([a], [a, b]):
        assert np.allclose(turned_velocity(intervals, p, v, clock, plane_z), reference(intervals),
                           rtol=1e-12, atol=1e-14)
    fast = replace(a, dwell_rate=a.dwell_rate + 50.0)
    assert np.array_equal(turned_velocity([fast], p, v, clock, plane_z), v)
