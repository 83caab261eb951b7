"""The network the nn_init tests share: trained once, on ``WIDE_3D``."""

import pytest

from nn_init.model import HyperbolaModel
from tests.geometries import WIDE_3D


@pytest.fixture(scope="session")
def trained() -> HyperbolaModel:
    """A network trained for ``WIDE_3D`` (one pair wider than lambda / 2, 3-D antennas)."""
    from nn_init.train import fit

    return fit(WIDE_3D, seed=0, target_mean_error_m=0.02, grid_step_m=0.02, progress=False)
