"""Estimates out of fg_rfid in the formats other tools read: MCAP for Foxglove, TUM trajectories."""

#: Rate of the resampled truth of ``fg-rfid export --tum``: every estimate is within 5 ms of a
#: truth pose. Here, not in :mod:`.tum`, so that the command line's parser needs no numpy.
TRUTH_RATE_HZ = 100.0
