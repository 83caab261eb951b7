"""fg_rfid.geometry: installations by name or file, 3-D distance differences, phase differences."""

from pathlib import Path

import numpy as np
import pytest

from fg_rfid.errors import GeometryError
from fg_rfid.geometry import ARRANGEMENTS, Area, Geometry, arrangement, geometry_named, load_geometry
from fg_rfid.signal import TWO_PI
from tests.geometries import WIDE_3D, random_points

EXAMPLE = Path(__file__).resolve().parents[1] / "data" / "geometries" / "arrangement_D.toml"


def test_an_installation_is_named_by_its_arrangement_or_its_file():
    for name in ARRANGEMENTS:
        assert geometry_named(name.lower()).fingerprint() == arrangement(name).fingerprint()
    assert geometry_named(EXAMPLE).fingerprint() == load_geometry(EXAMPLE).fingerprint() == arrangement("D").fingerprint()
    with pytest.raises(GeometryError, match="cannot read geometry file"):
        geometry_named("E")


def test_pair_one_above_the_other_has_circular_loci():
    vertical = Geometry(
        {1: (0.5, 0.5, 0.5), 2: (0.5, 0.5, 1.5), 3: (0.0, 0.0, 1.0), 4: (0.15, 0.0, 1.0)},
        ((1, 2), (3, 4)),
        Area(0.0, 1.0, 0.0, 1.0),
        tag_height_m=0.8,
    )
    angles = np.linspace(0.0, TWO_PI, 36, endpoint=False)
    dphi = vertical.phase_differences(0.5 + 0.3 * np.cos(angles), 0.5 + 0.3 * np.sin(angles))
    assert np.ptp(dphi[:, 0]) < 1e-9
    assert np.ptp(dphi[:, 1]) > 1.0
    inner = vertical.phase_differences(np.array([0.6]), np.array([0.5]))
    assert abs(inner[0, 0] - dphi[0, 0]) > 0.1


def test_distance_differences_use_3d_distances():
    points = random_points(WIDE_3D, 50, seed=5)
    tag = np.column_stack([points, np.full(len(points), WIDE_3D.tag_height_m)])
    expected = np.stack(
        [
            np.linalg.norm(tag - WIDE_3D.antennas[a], axis=1) - np.linalg.norm(tag - WIDE_3D.antennas[b], axis=1)
            for a, b in WIDE_3D.pairs
        ],
        axis=1,
    )
    assert np.allclose(WIDE_3D.distance_differences(points[:, 0], points[:, 1]), expected, atol=1e-12)
    flat = Geometry({p: (x, y, 1.0) for p, (x, y, _) in WIDE_3D.antennas.items()}, WIDE_3D.pairs, WIDE_3D.area, 1.0)
    # The heights matter: projecting the antennas onto the tag plane changes the inputs a lot.
    assert np.abs(flat.phase_differences(points[:, 0], points[:, 1]) - WIDE_3D.phase_differences(points[:, 0], points[:, 1])).max() > 0.5
