"""Handheld localisation: sessions, single-scan least squares, the published particle filter,
the factor graph and the ``locate`` dispatch (paper: handheld reader + IMU).

Submodules are imported on use; ``from fg_rfid.handheld import locate`` is the entry point.
"""

from fg_rfid.handheld.locate import METHODS, locate, locate_session
from fg_rfid.handheld.session import Iteration, Move, Scan, Session, Turn, build_session, session_from_recording

__all__ = [
    "METHODS",
    "Iteration",
    "Move",
    "Scan",
    "Session",
    "Turn",
    "build_session",
    "locate",
    "locate_session",
    "session_from_recording",
]
