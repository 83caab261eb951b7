"""Simulated recordings shared by the factor-graph tracker's tests."""

import pytest

from fg_rfid.sim.fixed import simulate_fixed


@pytest.fixture(scope="package")
def straight(tmp_path_factory):
    """15 s of the straight path (seed 2), written to a recording: ``(path, simulation)``."""
    path = tmp_path_factory.mktemp("fg") / "straight.mcap"
    sim = simulate_fixed("straight", 2, out=path, duration_s=15.0)
    return path, sim
