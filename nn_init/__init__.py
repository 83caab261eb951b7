"""The hyperbola network of [P2]: tag position from the phase differences of two antenna pairs.

A network trained for one fixed installation maps the unwrapped phase difference of every
antenna pair to the tag's position ([P2] eq. 11); the fixed-antenna tracker uses it as
the initial guess of the factor graph, and the ``nn-kf`` method as its measurement.

- ``nn_init.geometry``: the installation (antennas, pairs, area, tag plane, frequency).
- ``nn_init.model``: ``HyperbolaModel``, numpy-only inference, saving and loading.
- ``nn_init.train``: training (imports torch; nothing here imports it).
- ``nn_init.cache``: ``model_for(geometry)``, a shipped or cached model, trained on demand.
- ``nn_init.ambiguity``: where a geometry's phase differences do not fix the position.
"""

from nn_init.cache import model_for
from nn_init.geometry import Area, Geometry, arrangement, geometry_from_setup, load_geometry
from fg_rfid.errors import ModelFileError
from nn_init.model import CandidatePositions, HyperbolaModel, TrainingReport

__all__ = [
    "Area",
    "CandidatePositions",
    "Geometry",
    "HyperbolaModel",
    "ModelFileError",
    "TrainingReport",
    "arrangement",
    "geometry_from_setup",
    "load_geometry",
    "model_for",
]
