"""A running track that has lost the tag notices it and comes back within three seconds."""

import numpy as np

from fg_rfid.sim.fixed import simulate_fixed
from tests.fixed.synthetic import track_simulation

#: The tracker's loss criterion of the stress matrix: more than 1 m off.
LOST_M = 1.0


def _longest_off_s(t_ns: np.ndarray, errors: np.ndarray) -> float:
    """The longest stretch of consecutive estimates more than ``LOST_M`` off, seconds."""
    longest, since = 0.0, None
    for t, off in zip(t_ns.tolist(), (errors > LOST_M).tolist()):
        if off and since is None:
            since = t
        if not off:
            since = None
        if since is not None:
            longest = max(longest, (t - since) * 1e-9)
    return longest


def test_a_track_on_a_wrong_wrap_comes_back_within_three_seconds():
    # a visitor stops for eight seconds 1.4 m from a pair; the room's two scatterers and the
    # one reference tag's multipath bend the pairs' differences by one to two radians, so that
    # the acquisition, and the phase alone, take another wrap's hyperbolas 2.4 m away (tuning
    # seed 3 of the stress matrix's "dwell 50 ms" cell): the signal strength fits only near
    # the visitor, and the running track's check moves it there
    sim = simulate_fixed("human", 3, duration_s=20.0, random_offsets=True, reference_tags=1, channel_plan="etsi",
                         scatterers=2, antenna_dwell_s=(0.05, 0.05))
    tracker, t, errors = track_simulation(sim)
    assert tracker.reseeds >= 1
    assert _longest_off_s(t, errors) <= 3.0
    assert np.percentile(errors, 90) < 1.0
