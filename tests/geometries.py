"""Geometries the tests share."""

from pathlib import Path

import numpy as np

from fg_rfid.geometry import Area, Geometry

#: The repository's root.
REPO = Path(__file__).resolve().parents[1]

#: 1 x 1 m area; pair 1 is 0.5 m wide (> lambda / 2 = 0.173 m) and 0.5 m below the tag plane,
#: pair 2 is 0.15 m wide and 0.5 m above it. Both pair axes lie on y = 0, outside the area.
WIDE_3D = Geometry(
    antennas={1: (-0.5, 0.0, 0.5), 2: (0.0, 0.0, 0.5), 3: (1.1, 0.0, 1.5), 4: (1.25, 0.0, 1.5)},
    pairs=((1, 2), (3, 4)),
    area=Area(0.0, 1.0, 0.5, 1.5),
    tag_height_m=1.0,
    name="test-wide-3d",
)


def random_points(geometry: Geometry, n: int, seed: int = 1) -> np.ndarray:
    """``n`` points (x, y) drawn uniformly in the geometry's area."""
    rng = np.random.default_rng(seed)
    a = geometry.area
    return np.column_stack([rng.uniform(a.x_min, a.x_max, n), rng.uniform(a.y_min, a.y_max, n)])
