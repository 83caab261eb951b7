"""What every fixed-antenna tracker starts from: the recording, opened and validated once, its
tag, its installation and the hyperbola network that maps distance differences to positions."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import GeometryError
from fg_rfid.recording import Recording, open_recording
from fg_rfid.geometry import Geometry, geometry_from_setup


class HyperbolaMap(Protocol):
    """What the trackers need of a hyperbola network: distance differences -> positions."""

    def predict_distance_differences(self, dd: NDArray[np.float64]) -> NDArray[np.float64]:
        """Positions (n, 2) of the tag for distance differences (n, pairs) in metres."""
        ...


@dataclass(frozen=True)
class FixedRecording:
    """A fixed-mode recording ready for tracking (:func:`open_fixed`).

    Attributes:
        recording: the open recording (mode ``fixed``).
        epc: the tracked tag, resolved.
        geometry: the installation (:func:`recording_geometry`).
        model: the hyperbola network, checked against ``geometry``.
    """

    recording: Recording
    epc: str
    geometry: Geometry
    model: HyperbolaMap


def recording_geometry(recording: Recording) -> Geometry:
    """The installation of a fixed-mode recording, at the networks' default frequency.

    A hyperbola network maps distance differences to positions; its frequency only scales
    its phase inputs, and the pipelines hand it distance differences, so one network (and
    one cache entry) serves a geometry at every carrier frequency.

    Raises:
        GeometryError: the setup lacks antennas, pairs or area, or they are inconsistent.
    """
    return geometry_from_setup(recording.setup.to_metadata())


def check_model_geometry(model: Any, geometry: Geometry) -> None:
    """The network must be trained for the recording's antennas, pairs, area and tag plane.

    A trained ``HyperbolaModel`` checks its own geometry's fingerprint; any other map that
    names the ``geometry`` it serves is compared on those fields. The frequency may differ:
    the trackers hand the network distance differences.

    Raises:
        GeometryError: the network was trained for another installation.
    """
    if hasattr(model, "check_geometry"):
        model.check_geometry(geometry)
        return
    trained = getattr(model, "geometry", None)
    if trained is None:
        return
    same = (
        trained.pairs == geometry.pairs
        and trained.area == geometry.area
        and np.isclose(trained.tag_height_m, geometry.tag_height_m)
        and set(trained.antennas) == set(geometry.antennas)
        and all(np.allclose(trained.antennas[p], geometry.antennas[p]) for p in geometry.antennas)
    )
    if not same:
        raise GeometryError(
            f"the hyperbola network was trained for another installation ({getattr(trained, 'name', '?')}) "
            "than the recording's antennas, pairs, area and tag height; train one with `fg-rfid train-nn` "
            "or leave out --model to use the cached one"
        )


def resolve_model(model: Any, geometry: Geometry, progress: bool = True) -> HyperbolaMap:
    """The hyperbola network to use: a loaded one, one from a file, or the cached one.

    Args:
        model: ``None`` (the cache's network for ``geometry``, trained first when there is
            none, with progress on stderr), a path to a saved network, or a loaded network
            (anything with ``predict_distance_differences``).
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
    check_model_geometry(model, geometry)
    return model


def open_fixed(
    recording: Recording | str | os.PathLike[str], epc: str | None = None, model: Any = None,
    *, progress: bool = True,
) -> FixedRecording:
    """Opens and validates a fixed-mode recording and resolves its tag and network, once.

    Args:
        recording: a path (``.mcap``) or an open ``Recording``.
        epc: the tag; ``None`` takes the setup's ``target_epc``, else the only EPC read.
        model: the hyperbola network, as :func:`resolve_model` takes it.
        progress: show training progress on stderr when the cached network is trained first.

    Raises:
        RecordingError: not a fixed-mode recording, or the EPC is never read.
        GeometryError: the setup's geometry or the network does not fit.
    """
    rec = recording if isinstance(recording, Recording) else open_recording(recording)
    rec.require_mode("fixed")
    chosen = rec.resolve_epc(epc)
    geometry = recording_geometry(rec)
    return FixedRecording(rec, chosen, geometry, resolve_model(model, geometry, progress=progress))
