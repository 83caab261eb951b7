"""A long recording is tracked as accurately at its end as at its start: nothing in the fixed-lag
tracker (marginalised windows, run ids, the calibration's running sums) drifts with time."""

import numpy as np

from fg_rfid.recording import READS
from fg_rfid.sim.fixed import simulate_fixed
from tests.fixed.synthetic import track_simulation

DURATION_S = 120.0
BLOCK_S = 30.0


def test_a_long_recording_stays_on_track():
    # a visitor's walk for two minutes (tuning seed 4), with what the realistic recordings
    # have but multipath: offsets learnt from one reference tag, ETSI hopping, a pair
    # dropping out for 1-3 s twice a minute
    sim = simulate_fixed("human", 4, duration_s=DURATION_S, random_offsets=True, reference_tags=1,
                         channel_plan="etsi", dropouts_per_min=2.0, dropout_scope="pair",
                         dropout_length_s=(1.0, 3.0))
    tracker, t, errors = track_simulation(sim)
    assert tracker.losses == 0
    since_s = (t - int(sim.messages[READS][0]["t_ns"])) * 1e-9
    blocks = [errors[(since_s >= a) & (since_s < a + BLOCK_S)] for a in np.arange(0.0, DURATION_S, BLOCK_S)]
    assert all(b.size > 0.9 * BLOCK_S * tracker.options.state_rate_hz for b in blocks)
    means = np.array([b.mean() for b in blocks])
    # centimetres everywhere (2 cm on the first half minute), the last half minute no worse than the first
    assert means.max() < 0.05
    assert means[-1] < means[0] + 0.02
