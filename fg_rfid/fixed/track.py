"""``track``: one entry point for every fixed-antenna tracker (``fg-rfid track``).

``method='fg'`` is the project's factor-graph tracker (``fg_rfid.fixed.factor_graph``),
``method='nn-kf'`` the published baseline (``fg_rfid.fixed.nn_kf``). Both get the open
recording, the resolved EPC and the hyperbola network (a file is loaded first). Without one,
``nn-kf`` takes the cached network for the recording's geometry (``nn_init.cache``, training
it first when there is none) and ``fg`` chooses its own default.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
from typing import Any

from fg_rfid.errors import EstimationError
from fg_rfid.estimate import TrackResult
from fg_rfid.recording import Recording, open_recording
from nn_init.geometry import Geometry, geometry_from_setup

METHODS = ("fg", "nn-kf")


def recording_geometry(recording: Recording) -> Geometry:
    """The installation of a fixed-mode recording, at the networks' default frequency.

    A hyperbola network maps distance differences to positions; its frequency only scales
    its phase inputs, and the pipelines hand it distance differences, so one network (and
    one cache entry) serves a geometry at every carrier frequency.

    Raises:
        GeometryError: the setup lacks antennas, pairs or area, or they are inconsistent.
    """
    return geometry_from_setup(recording.setup.to_metadata())


def resolve_model(model: Any, geometry: Geometry, progress: bool = True) -> Any:
    """The hyperbola network to use: a loaded one, one from a file, or the cached one.

    Args:
        model: ``None`` (the cache's network for ``geometry``, trained first when there is
            none, with progress on stderr), a path to a saved network, or a loaded network.
        geometry: the recording's installation.
        progress: show training progress on stderr.

    Raises:
        GeometryError: the file is not a network, or one for another geometry.
    """
    if model is None:
        from nn_init.cache import model_for

        return model_for(geometry, progress=progress)
    if isinstance(model, (str, os.PathLike)):
        from nn_init.model import HyperbolaModel

        model = HyperbolaModel.load(model)
    if hasattr(model, "check_geometry"):
        model.check_geometry(geometry)
    return model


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
        model: the hyperbola network: ``None`` for the cached one, a file, or a loaded one.
        **options: the method's own settings (for ``nn-kf`` see ``nn_kf.NnKfOptions``).

    Returns:
        Positions in the antennas' world frame, in time order.

    Raises:
        RecordingError: the file is not a usable fixed-mode recording, or the EPC is unknown.
        GeometryError: the setup's geometry or the network does not fit.
        EstimationError: unknown method or option, too few reads, or the method is missing.
    """
    if method not in METHODS:
        raise EstimationError(f"unknown tracking method {method!r}: use {' or '.join(METHODS)}")
    recording = open_recording(path)
    recording.require_mode("fixed")
    epc = recording.resolve_epc(epc)
    if model is not None:
        model = resolve_model(model, recording_geometry(recording))
    if method == "fg":
        if importlib.util.find_spec("fg_rfid.fixed.factor_graph") is None:
            raise EstimationError(
                "the factor-graph tracker (fg_rfid.fixed.factor_graph) is not installed; use --method nn-kf"
            )
        factor_graph = importlib.import_module("fg_rfid.fixed.factor_graph")
        # a file is loaded here; None leaves the choice of a default map to the tracker
        network = resolve_model(model, recording_geometry(recording)) if model is not None else None
        return factor_graph.track_factor_graph(recording, epc, model=network, **options)
    from fg_rfid.fixed.nn_kf import track_nn_kf

    geometry = recording_geometry(recording)
    network = resolve_model(model, geometry)
    return track_nn_kf(recording, epc, network, geometry, **options)
