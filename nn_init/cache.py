"""Finding, or else training and keeping, the hyperbola model of a geometry.

Models are files named ``<fingerprint>.npz`` (``nn_init.model.geometry_fingerprint``). They
are looked up, in this order, in the models shipped inside the package (``fg_rfid/data/models/``,
package data of the wheel) and in the user's cache directory, ``$FG_RFID_CACHE`` or else
``~/.cache/fg_rfid/models``. ``cached_model`` only looks; ``model_for`` trains a model when there
is none (``nn_init.train``, which needs torch, the ``train`` extra) and writes it to the user's
cache, so the next run finds it; ``nn_init.background`` does the same in a detached process.

Every write is atomic (``HyperbolaModel.save``: a temporary file, then a rename), so a
crash or Ctrl-C during training or saving leaves the previous file, or none, never half a file.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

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


def cache_path(geometry: Geometry) -> Path:
    """Where the user's cache keeps (or will keep) the model of ``geometry``."""
    return user_cache_dir() / f"{geometry_fingerprint(geometry)}.npz"


def cached_model(geometry: Geometry) -> HyperbolaModel | None:
    """The shipped or cached model of ``geometry``, or ``None`` when there is none; trains nothing.

    A file in the user's cache that does not load (corrupt, or for another geometry) is
    reported on stderr and counts as none; a bad shipped file raises.

    Raises:
        GeometryError: the shipped model of the geometry does not load.
    """
    path = model_path(geometry)
    if path is None:
        return None
    try:
        model = HyperbolaModel.load(path)
        model.check_geometry(geometry)
        return model
    except GeometryError as exc:  # ModelFileError included
        if path.parent == SHIPPED_MODELS_DIR:
            raise
        print(f"fg_rfid: ignoring the cached model: {exc}", file=sys.stderr)
        return None


def known_models() -> list[HyperbolaModel]:
    """Every shipped and cached network that loads, shipped first."""
    models = []
    for directory in (SHIPPED_MODELS_DIR, user_cache_dir()):
        for path in sorted(directory.glob("*.npz")) if directory.is_dir() else ():
            try:
                models.append(HyperbolaModel.load(path))
            except GeometryError:  # ModelFileError included: not ours to judge here
                continue
    return models


def nearest_network(geometry: Geometry, step_m: float = 0.1) -> tuple[HyperbolaModel, float] | None:
    """The known network that fits ``geometry`` best as it is, to warm-start its training.

    Every shipped or cached network with as many pairs gets ``geometry``'s normalisation
    (``HyperbolaModel.renormalised``) and is scored by its mean error on a grid ``step_m``
    apart; a network of ``geometry`` itself is left out (it would need no training).

    Returns:
        ``(network, mean error in m)``, or ``None`` when no network has as many pairs.
    """
    best: tuple[HyperbolaModel, float] | None = None
    fingerprint = geometry_fingerprint(geometry)
    for model in known_models():
        if len(model.geometry.pairs) != len(geometry.pairs) or model.fingerprint == fingerprint:
            continue
        _, errors = model.renormalised(geometry, step_m).grid_errors(step_m)
        error = float(np.mean(errors))
        if best is None or error < best[1]:
            best = (model, error)
    return best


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
    model = cached_model(geometry)
    if model is not None:
        return model
    out = cache_path(geometry)
    try:
        train_model = trainer()
    except TrainingUnavailableError:
        raise TrainingUnavailableError(
            f"no hyperbola network ships for geometry {geometry.name!r} ({geometry_fingerprint(geometry)}), and training "
            f"one needs torch: {TRAIN_EXTRA_HINT}, or pass a trained network with --model"
        ) from None
    if progress:
        print(f"fg_rfid: no hyperbola model for geometry {geometry.name!r} yet; training one into {out}", file=sys.stderr)
    train_model(geometry, out, progress=progress, warm_start=warm_start_for(geometry))
    return HyperbolaModel.load(out)


def warm_start_for(geometry: Geometry) -> HyperbolaModel | None:
    """The network a new training of ``geometry`` starts from: the nearest known one, if any.

    Starting from a trained network, even of another installation, reaches the target in
    fewer steps than random weights (``comparisons/results/nn/fast.md``). Which networks are
    known depends on the cache, so the report names the one used (``TrainingReport.warm_start``).
    """
    nearest = nearest_network(geometry)
    return None if nearest is None else nearest[0]
