"""``track``: one entry point for every fixed-antenna tracker (``fg-rfid track``).

``method='fg'`` is the project's factor-graph tracker (``fg_rfid.fixed.factor_graph``),
``method='nn-kf'`` the published baseline (``fg_rfid.fixed.nn_kf``). The recording is opened
and validated, the EPC and the hyperbola network resolved, once (``fg_rfid.fixed.inputs``);
without a network both take the shipped or cached one for the recording's geometry
(``nn_init.cache``). When the geometry has none yet, ``fg`` starts at once from the exact
hyperbola solver and ``nn-kf`` trains the network first (see ``track``).
"""

from __future__ import annotations

import os
from typing import Any

from fg_rfid.errors import EstimationError
from fg_rfid.estimate import TrackResult
from fg_rfid.fixed.inputs import open_fixed

METHODS = ("fg", "nn-kf")


def track(
    path: str | os.PathLike[str],
    method: str = "fg",
    epc: str | None = None,
    model: Any = None,
    **options: Any,
) -> TrackResult:
    """Tracks a moving tag in a fixed-mode recording.

    Args:
        path: the recording (``.mcap``).
        method: ``fg`` (factor graph, the default) or ``nn-kf`` (the published pipeline).
        epc: the tag; default the setup's ``target_epc``, else the only EPC read.
        model: the hyperbola network: ``None`` for the shipped or cached one (``fg`` without
            one: the exact hyperbola solver; ``nn-kf``: trained first), a file, or a loaded one.
        **options: the method's own settings (``factor_graph.TrackerOptions``,
            ``nn_kf.NnKfOptions``).

    Returns:
        Positions in the antennas' world frame, in time order.

    Raises:
        RecordingError: the file is not a usable fixed-mode recording, or the EPC is unknown.
        GeometryError: the setup's geometry or the network does not fit.
        TrainingUnavailableError: ``nn-kf`` needs a network trained and torch is not installed.
        EstimationError: unknown method or option, or too few reads.
    """
    if method not in METHODS:
        raise EstimationError(f"unknown tracking method {method!r}: use {' or '.join(METHODS)}")
    # A new geometry: fg only seeds its hypotheses from the map and then fits the reads
    # themselves, so the exact solution of the hyperbolas (what the network approximates) serves
    # it as well, without the wait. nn-kf is [P2]'s pipeline as published, whose positions ARE
    # the network's outputs (eq. 11) and carry its error; run on the exact solver it would be
    # another, better method, and the baseline's figures would not be [P2]'s. So it trains first.
    recording = open_fixed(path, epc, model, train_missing=method == "nn-kf")
    # Each method's modules load when it is chosen: the factor graph's GTSAM and compiled
    # kernels, the baseline's scipy.signal (for its Savitzky-Golay filter), each over a second.
    if method == "fg":
        from fg_rfid.fixed.factor_graph import track_factor_graph

        return track_factor_graph(recording, **options)
    from fg_rfid.fixed.nn_kf import track_nn_kf

    return track_nn_kf(recording, **options)
