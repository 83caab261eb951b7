"""What every fixed-antenna tracker starts from: the recording, opened and validated once, its
tag, its installation and the hyperbola network that maps distance differences to positions.

A geometry with no network yet (a new installation) need not wait for one to be trained: with
``train_missing=False`` the map is ``ExactHyperbolaSolver``, which solves the pairs' hyperbola
equations ([P2] eq. 9-10) by Gauss-Newton instead of looking the answer up in a network. It is
what the network approximates, to the network's own error (1.4 cm mean for arrangement D,
``comparisons/results/nn``); a tracker that only starts from the map (``fg``) gives the same
tracks without multipath and, with it, tracks whose mean errors differ from the network-seeded
ones by a few centimetres, either way (``comparisons/results/nn/fast.md``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from fg_rfid.progress import note
from fg_rfid.errors import GeometryError
from fg_rfid.recording import Recording, open_recording
from fg_rfid.geometry import Geometry, geometry_from_setup

#: Geometries whose exact-solver stand-in this process has announced (the note is said once).
_ANNOUNCED: set[str] = set()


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


def resolve_model(model: Any, geometry: Geometry, progress: bool = True, *, train_missing: bool = True) -> HyperbolaMap:
    """The hyperbola network to use: a loaded one, one from a file, or the cached one.

    Args:
        model: ``None`` (the shipped or cached network for ``geometry``), a path to a saved
            network, or a loaded network (anything with ``predict_distance_differences``).
        geometry: the recording's installation.
        progress: show training progress on stderr.
        train_missing: with ``model=None`` and no network for ``geometry``: train one first
            (``nn_init.cache.model_for``, minutes, with progress on stderr), or, when false,
            return the exact hyperbola solver at once, with a note on stderr once per process
            and geometry (at the command line's normal verbosity).

    Raises:
        GeometryError: the file is not a network, or one for another geometry.
        TrainingUnavailableError: a network must be trained and torch is not installed.
    """
    if model is None:
        from nn_init.cache import cached_model, model_for

        if train_missing:
            return model_for(geometry, progress=progress)
        found = cached_model(geometry)
        if found is not None:
            return found
        return _exact_stand_in(geometry)
    if isinstance(model, (str, os.PathLike)):
        from nn_init.model import HyperbolaModel

        model = HyperbolaModel.load(model)
    check_model_geometry(model, geometry)
    return model


def _exact_stand_in(geometry: Geometry) -> HyperbolaMap:
    """``ExactHyperbolaSolver`` for a geometry without a network, announced once."""
    from fg_rfid.fixed.factor_graph.seeding import ExactHyperbolaSolver

    fingerprint = geometry.fingerprint()
    if fingerprint not in _ANNOUNCED:
        _ANNOUNCED.add(fingerprint)
        note(
            f"fg-rfid: no hyperbola network for geometry {geometry.name!r} ({fingerprint}) yet: the tracker starts "
            "from the exact hyperbola solution instead (docs/cli.md); `fg-rfid train-nn RECORDING` "
            "trains the network into the cache (add --background to return at once)"
        )
    return ExactHyperbolaSolver(geometry)


def open_fixed(
    recording: Recording | str | os.PathLike[str], epc: str | None = None, model: Any = None,
    *, progress: bool = True, train_missing: bool = True,
) -> FixedRecording:
    """Opens and validates a fixed-mode recording and resolves its tag and network, once.

    Args:
        recording: a path (``.mcap``) or an open ``Recording``.
        epc: the tag; ``None`` takes the setup's ``target_epc``, else the only EPC read.
        model: the hyperbola network, as :func:`resolve_model` takes it.
        progress: show training progress on stderr when the cached network is trained first.
        train_missing: without a network for the geometry, train one first (true) or use the
            exact hyperbola solver (:func:`resolve_model`).

    Raises:
        RecordingError: not a fixed-mode recording, or the EPC is never read.
        GeometryError: the setup's geometry or the network does not fit.
    """
    rec = recording if isinstance(recording, Recording) else open_recording(recording)
    rec.require_mode("fixed")
    chosen = rec.resolve_epc(epc)
    geometry = recording_geometry(rec)
    return FixedRecording(
        rec, chosen, geometry, resolve_model(model, geometry, progress=progress, train_missing=train_missing)
    )
