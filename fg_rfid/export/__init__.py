"""Estimates out of fg_rfid in the formats other tools read: MCAP for Foxglove, TUM trajectories."""
