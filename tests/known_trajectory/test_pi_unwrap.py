"""pi-ambiguous phase on a moving antenna: the known motion unwraps it."""

from __future__ import annotations

import numpy as np

from fg_rfid.known_trajectory import fit_known_trajectory
from fg_rfid.signal import unwrap_per_channel, wavelength_m
from tests.known_trajectory.simulated import FREQUENCY_HZ, LANE_AREA, straight_pass


def test_reads_farther_apart_than_the_pi_ambiguity_still_locate_the_tag() -> None:
    """Reads 6 cm apart along the path: towards the ends of the pass the range changes by more
    than lambda / 8 between reads, so the doubled phase moves by more than pi and unwrapping the
    reads on their own slips whole turns; the residual against the known motion does not."""
    tag = np.array([2.0, -0.8])
    reads, poses = straight_pass(4, tag, boresight_rad=-np.pi / 2, step_m=0.06, noise_rad=0.15)
    xyz = poses.position_at(reads.t_ns)
    d = np.linalg.norm(xyz - np.array([*tag, 1.0])[None, :], axis=1)
    naive, _ = unwrap_per_channel(reads.t_ns, 2 * reads.phase_rad, reads.antenna, reads.frequency_hz)
    truth = 2 * 4 * np.pi * d / wavelength_m(FREQUENCY_HZ)
    # The reads' own unwrap drifts away from the true phase history by whole turns.
    assert np.ptp(np.round((naive - truth - (naive - truth)[0]) / (2 * np.pi))) >= 1
    fit = fit_known_trajectory(reads, poses, LANE_AREA, phase_wrap_rad=np.pi)
    assert np.linalg.norm(fit.position[:2] - tag) < 0.03
