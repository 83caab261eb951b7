"""Simulators of handheld and fixed-antenna recordings, and the propagation they share.

- ``simulate_handheld`` / ``HandheldWorld``: a user finding a tag with SCAN / TURN / MOVE
  ([P1]), as whole scenarios or stepped command by command for a guide loop;
- ``simulate_fixed``: a tag moving in front of fixed antenna pairs ([P2]);
- ``simulate_museum``: visitors with tags in the rooms of several readers, sharing each
  reader's read rate as a Gen2 inventory does.

Both return the setup, the messages per topic and the ground truth, and write MCAP on request.
The same seed gives byte-identical messages.
"""

from fg_rfid._lazy import lazy_exports
from fg_rfid.errors import SimulationError as SimulationError

#: Where each public name lives; a submodule is imported when one of its names is first used
#: (``fg_rfid._lazy``: a command loads only what it needs).
_EXPORTS = {
    "catalogue": ("PATHS", "SCENARIOS"),
    "fixed": ("FixedOptions", "FixedSimulation", "FixedTruth", "simulate_fixed"),
    "museum": ("Gen2Link", "MuseumOptions", "MuseumSimulation", "MuseumTruth", "ReaderTruth", "simulate_museum"),
    "handheld": (
        "CommandTruth", "HandheldOptions", "HandheldSimulation", "HandheldTruth",
        "HandheldWorld", "handheld_world", "simulate_handheld",
    ),
}

__all__ = sorted([name for names in _EXPORTS.values() for name in names] + ["SimulationError"])
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
