"""The robot comparison's phase-at-truth diagnostic on a simulated pass."""

from __future__ import annotations

import numpy as np

from comparisons.known_trajectory_robot import CANDIDATES, phase_at_truth
from fg_rfid.recording import Setup
from fg_rfid.signal import wrap_to_pi
from tests.known_trajectory.simulated import LANE_AREA, straight_pass


def test_the_phase_at_the_true_position_is_coherent_and_gives_the_offset() -> None:
    tag = np.array([2.0, -1.0, 1.0])
    reads, poses = straight_pass(7, tag[:2], boresight_rad=-np.pi / 2, noise_rad=0.05)
    setup = Setup(mode="known_trajectory", phase_wrap_rad=np.pi, area=LANE_AREA)
    options = CANDIDATES["beam 50 deg"]
    at_truth = phase_at_truth(reads, poses, setup, tag.tolist(), options)
    assert set(at_truth) == {1}
    # Doubled phase: the simulated offset 1.3 rad becomes 2.6 rad, the noise 0.1 rad.
    assert abs(at_truth[1]) > 0.95
    assert abs(wrap_to_pi(np.angle(at_truth[1]) - 2.6)) < 0.05
    # 5 cm off along the pass, the reads no longer agree.
    assert abs(phase_at_truth(reads, poses, setup, (tag + [0.05, 0.0, 0.0]).tolist(), options)[1]) < 0.8
