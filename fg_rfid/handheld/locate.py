"""``fg-rfid locate``: finds a static tag from a handheld or known-trajectory recording.

Methods on handheld recordings:

- ``fg``: the factor graph (``fg_rfid.handheld.factor_graph``);
- ``pf``: the published particle filter (``particle_filter.py``), a baseline;
- ``scan``: independent single-scan least squares (``scan_ls.py``), with an assumed radius.

Known-trajectory recordings are handed to ``fg_rfid.known_trajectory``.
``runtime_s`` is the estimator's own time, without opening the file or splitting the session.
"""

from __future__ import annotations

import os
import time
from typing import Any

from fg_rfid.errors import EstimationError
from fg_rfid.estimate import LocateResult, ScanEstimate
from fg_rfid.handheld.session import MIN_FIT_READS, Session, session_from_recording

METHODS = ("fg", "pf", "scan")


def locate_session(session: Session, method: str = "fg", **options: Any) -> LocateResult:
    """Runs one estimator on an in-memory handheld :class:`Session`.

    Args:
        session: the split session.
        method: ``fg``, ``pf`` or ``scan``.
        **options: passed to the estimator: ``pf`` takes ``params`` (:class:`ParticleFilterOptions`) and
            ``seed``; ``scan`` takes ``radius_m`` and ``bounds``; ``fg`` its own.

    Raises:
        EstimationError: unknown method, or the estimator cannot work.
    """
    if method not in METHODS:
        raise EstimationError(f"unknown locate method {method!r}: use one of {', '.join(METHODS)}")
    # The estimators are imported when used: each pulls in its solver (GTSAM and the compiled
    # kernels, casadi), seconds of start-up that the other methods do not need.
    if method == "fg":
        from fg_rfid.handheld.factor_graph import locate_factor_graph

        result = locate_factor_graph(session, **options)  # reports its own runtime_s
    else:
        start = time.perf_counter()
        if method == "pf":
            from fg_rfid.handheld.particle_filter import run_particle_filter

            estimates, target = run_particle_filter(session, **options)
        else:
            from fg_rfid.handheld.scan_ls import locate_scans

            estimates, target = locate_scans(session, **options)
        runtime = time.perf_counter() - start
        result = LocateResult(method=method, mode="handheld", epc=session.epc, runtime_s=runtime,
                              estimates=estimates, target=target)
    result.warnings = weak_scan_warnings(session, result.estimates)
    return result


def weak_scan_warnings(session: Session, estimates: list[ScanEstimate]) -> list[str]:
    """One line per weak estimate: the SCAN, its reads of the target and why it is weak."""
    scans = {scan.index: scan for scan in session.scans}
    lines = []
    for estimate in estimates:
        if not estimate.weak:
            continue
        scan = scans[estimate.scan]
        why = (f"fewer than {session.min_scan_reads}" if scan.weak
               else f"too few in one channel run ({MIN_FIT_READS} needed) to fit")
        what = "a weak estimate" if estimate.located else "no estimate"
        lines.append(f"SCAN {scan.index}: {len(scan)} reads of the target, {why}: {what}")
    return lines


def locate(path: str | os.PathLike[str], method: str = "fg", epc: str | None = None, **options: Any) -> LocateResult:
    """Finds the static tag ``epc`` of the recording at ``path``.

    Args:
        path: a handheld or known_trajectory recording.
        method: ``fg`` (default), ``pf`` or ``scan``; known_trajectory recordings take ``fg`` only.
        epc: the tag; default the setup's ``target_epc``, or the only EPC read.
        **options: estimator options (see :func:`locate_session`).

    Raises:
        RecordingError: the file is unreadable, of fixed mode, or never reads the EPC.
        SessionError: the handheld markers cannot be split into segments.
        EstimationError: unknown method, or the estimator cannot work.
    """
    from fg_rfid.recording import open_recording

    if method not in METHODS:
        raise EstimationError(f"unknown locate method {method!r}: use one of {', '.join(METHODS)}")
    recording = open_recording(path)
    recording.require_mode("handheld", "known_trajectory")
    if recording.setup.mode == "known_trajectory":
        if method != "fg":
            raise EstimationError(f"locate method {method!r} needs a handheld recording; known_trajectory takes fg")
        from fg_rfid.known_trajectory import locate_known_trajectory

        return locate_known_trajectory(recording, epc, **options)
    session = session_from_recording(recording, epc)
    return locate_session(session, method, **options)
