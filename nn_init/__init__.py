"""The hyperbola network of [P2]: tag position from the phase differences of two antenna pairs.

A network trained for one fixed installation maps the unwrapped phase difference of every
antenna pair to the tag's position ([P2] eq. 11); the fixed-antenna tracker uses it as
the initial guess of the factor graph, and the ``nn-kf`` method as its measurement.

The installation it is trained for (antennas, pairs, area, tag plane, frequency) is a
``fg_rfid.geometry.Geometry``.

- ``nn_init.model``: ``HyperbolaModel``, numpy-only inference, saving and loading.
- ``nn_init.train``: training (imports torch; nothing here imports it).
- ``nn_init.cache``: ``cached_model(geometry)``, a shipped or cached model or none;
  ``model_for(geometry)``, the same, trained on demand; ``nearest_network``, a warm start.
- ``nn_init.background``: training into the cache in a detached process.
- ``nn_init.ambiguity``: where a geometry's phase differences do not fix the position.
"""

from nn_init.cache import model_for
from nn_init.model import CandidatePositions, HyperbolaModel, TrainingReport

__all__ = [
    "CandidatePositions",
    "HyperbolaModel",
    "TrainingReport",
    "model_for",
]
