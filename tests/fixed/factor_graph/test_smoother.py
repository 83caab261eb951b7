"""Smoother: the fixed lag keeps the solver and its bookkeeping bounded on a long stream."""

import numpy as np

from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver, FactorGraphTracker
from fg_rfid.recording import READS
from fg_rfid.recording.types import TagReads
from fg_rfid.sim.fixed import simulate_fixed


def test_fixed_lag_keeps_the_solver_bounded():
    sim = simulate_fixed("human", 6, duration_s=45.0)
    reads = TagReads.from_messages(sim.messages[READS])
    tracker = FactorGraphTracker(sim.setup, sim.truth.target_epc, model=ExactHyperbolaSolver(sim.truth.geometry),
                                 lag_s=10.0, keep_history=False, compute_covariance=False)
    sizes = []
    step = int(1e9)
    t0 = int(reads.t_ns[0])
    for lo in range(t0, int(reads.t_ns[-1]), step):
        tracker.push(reads.select((reads.t_ns >= lo) & (reads.t_ns < lo + step)))
        sizes.append(tracker.num_variables)
    assert tracker.tracking
    # after one lag the window holds about a lag's states, segments and nothing more
    late = np.array(sizes[15:])
    assert late.max() < 1.5 * np.median(late)
    assert late.max() < 600
