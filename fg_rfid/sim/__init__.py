"""Simulators of handheld and fixed-antenna recordings, and the propagation they share.

- ``simulate_handheld`` / ``HandheldWorld``: a user finding a tag with SCAN / TURN / MOVE
  ([P1]), as whole scenarios or stepped command by command for a guide loop;
- ``simulate_fixed``: a tag moving in front of fixed antenna pairs ([P2]).

Both return the setup, the messages per topic and the ground truth, and write MCAP on request.
The same seed gives byte-identical messages.
"""

from fg_rfid.errors import SimulationError
from fg_rfid.sim.fixed import PATHS, FixedOptions, FixedSimulation, FixedTruth, simulate_fixed
from fg_rfid.sim.handheld import (
    SCENARIOS,
    CommandTruth,
    HandheldOptions,
    HandheldSimulation,
    HandheldTruth,
    HandheldWorld,
    handheld_world,
    simulate_handheld,
)

__all__ = [
    "PATHS",
    "SCENARIOS",
    "CommandTruth",
    "FixedOptions",
    "FixedSimulation",
    "FixedTruth",
    "HandheldOptions",
    "HandheldSimulation",
    "HandheldTruth",
    "HandheldWorld",
    "SimulationError",
    "handheld_world",
    "simulate_fixed",
    "simulate_handheld",
]
