"""The offline solution of a recording: its reads streamed through the tracker, then smoothed."""

from __future__ import annotations

import time
from typing import Any

from fg_rfid.errors import EstimationError
from fg_rfid.estimate import TrackResult
from fg_rfid.fixed.factor_graph.options import tracker_options
from fg_rfid.fixed.factor_graph.tracker import FactorGraphTracker
from fg_rfid.fixed.inputs import FixedRecording

METHOD = "fg"


def track_factor_graph(recording: FixedRecording, **options: Any) -> TrackResult:
    """Tracks the tag of an opened fixed-mode recording with the factor graph: the offline solution.

    The reads are streamed through :class:`FactorGraphTracker`; the result is every state's
    smoothed estimate (with ``lag_s``, as it left the fixed-lag window, i.e. smoothed with
    ``lag_s`` of later reads; with ``lag_s=None``, given all reads).

    Args:
        recording: the recording, its tag and the hyperbola map for the acquisition seeds
            (``fg_rfid.fixed.inputs.open_fixed``).
        **options: fields of :class:`TrackerOptions`.

    Returns:
        One position per state (``state_rate_hz``) of every track, in the antennas' world frame,
        with 1-sigma uncertainties (the solver's marginals made honest by what the residuals show,
        :mod:`.residual_scale`); ``runtime_s`` is the tracking time without file reading.

    Raises:
        EstimationError: a bad option, or reads that never support a track.
    """
    rec = recording.recording
    rec.reads()  # every EPC's (reference tags too): decoded before the clock starts, then kept
    tic = time.perf_counter()
    tracker = tracker_over(recording, **options)
    positions = tracker.smoothed()
    runtime = time.perf_counter() - tic
    if not positions:
        raise EstimationError(
            f"{rec.path}: the reads of EPC {recording.epc} never supported a track: too few reads per antenna, "
            "or no position in the area explains their phase differences"
        )
    return TrackResult(method=METHOD, epc=recording.epc, runtime_s=runtime, positions=positions)


def tracker_over(recording: FixedRecording, **options: Any) -> FactorGraphTracker:
    """The tracker after every read of the recording (every EPC's, reference tags too), pushed
    at once and flushed; its ``smoothed()`` is the offline solution, its ``update_times_s`` the
    time of each update.

    Raises:
        EstimationError: a bad option.
    """
    rec = recording.recording
    tracker = FactorGraphTracker(rec.setup, recording.epc, model=recording.model, options=tracker_options(**options))
    tracker.push(rec.reads())
    tracker.flush()
    return tracker
