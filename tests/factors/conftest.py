"""Fixtures of the fixed-antenna factor tests."""

import numpy as np
import pytest


@pytest.fixture
def reads():
    """Reads of an interval: fractions, antennas, wavenumbers, phases and their run offsets."""
    rng = np.random.default_rng(7)
    n, m = 11, 3
    return dict(
        alpha=rng.uniform(-0.2, 1.0, n),  # dwells straddling the state are extrapolated a little
        antenna_xyz=rng.uniform(-0.3, 0.3, (n, 3)) + np.array([1.5, 0.0, 1.0]),
        kappa=np.full(n, 4 * np.pi / 0.3458),
        phase=rng.uniform(0.0, 2 * np.pi, n),
        index=rng.integers(0, m, n),
        offsets=rng.uniform(0.0, 2 * np.pi, m),
    )
