"""Finding, or else training and keeping, the hyperbola model of a geometry.

Models are files named ``<fingerprint>.npz`` (``nn_init.model.geometry_fingerprint``). They
are looked up, in this order, in the models shipped inside the package (``fg_rfid/data/models/``,
package data of the wheel) and in the user's cache directory, ``$FG_RFID_CACHE`` or else
``~/.cache/fg_rfid/models``. A geometry with no model gets one trained (``nn_init.train``,
which needs torch, the ``train`` extra) and written to the user's cache, so the next run finds it.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import fg_rfid
from fg_rfid.errors import GeometryError, TrainingUnavailableError
from fg_rfid.geometry import Geometry
from nn_init.model import HyperbolaModel, geometry_fingerprint

SHIPPED_MODELS_DIR = Path(fg_rfid.__file__).resolve().parent / "data" / "models"
TRAIN_EXTRA_HINT = "pip install 'fg-rfid[train]'"


def trainer() -> Callable[..., Any]:
    """``nn_init.train.train_model``, which needs torch.

    Raises:
        TrainingUnavailableError: torch is not installed (it comes with the ``train`` extra).
    """
    try:
        from nn_init.train import train_model
    except ModuleNotFoundError as exc:
        if exc.name != "torch":
            raise
        raise TrainingUnavailableError(
            f"training a hyperbola network needs torch, which is not installed: {TRAIN_EXTRA_HINT}"
        ) from None
    return train_model


def user_cache_dir() -> Path:
    """``$FG_RFID_CACHE`` if set, else ``~/.cache/fg_rfid/models``."""
    env = os.environ.get("FG_RFID_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "fg_rfid" / "models"


def model_path(geometry: Geometry) -> Path | None:
    """The first model file named after the geometry's fingerprint, or ``None``."""
    name = f"{geometry_fingerprint(geometry)}.npz"
    for directory in (SHIPPED_MODELS_DIR, user_cache_dir()):
        if (directory / name).is_file():
            return directory / name
    return None


def model_for(geometry: Geometry, progress: bool = True) -> HyperbolaModel:
    """The trained hyperbola model of ``geometry``; trains and caches one when there is none.

    A file in the user's cache that does not load (corrupt, or for another geometry) is
    reported on stderr and replaced by a freshly trained model; a bad shipped file raises.

    Args:
        geometry: the installation.
        progress: show training progress on stderr.

    Raises:
        GeometryError: the shipped model of the geometry does not load.
        TrainingUnavailableError: a model must be trained and torch is not installed.
    """
    path = model_path(geometry)
    if path is not None:
        try:
            model = HyperbolaModel.load(path)
            model.check_geometry(geometry)
            return model
        except GeometryError as exc:  # ModelFileError included
            if path.parent == SHIPPED_MODELS_DIR:
                raise
            print(f"fg_rfid: ignoring the cached model: {exc}", file=sys.stderr)
    out = user_cache_dir() / f"{geometry_fingerprint(geometry)}.npz"
    try:
        train_model = trainer()
    except TrainingUnavailableError:
        raise TrainingUnavailableError(
            f"no hyperbola network ships for geometry {geometry.name!r} ({geometry_fingerprint(geometry)}), and training "
            f"one needs torch: {TRAIN_EXTRA_HINT}, or pass a trained network with --model"
        ) from None
    if progress:
        print(f"fg_rfid: no hyperbola model for geometry {geometry.name!r} yet; training one into {out}", file=sys.stderr)
    train_model(geometry, out, progress=progress)
    return HyperbolaModel.load(out)
