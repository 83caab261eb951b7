"""fg_rfid.geometry: installations by name or file, 3-D distance differences, phase differences."""

from pathlib import Path

import numpy as np
import pytest

from fg_rfid.errors import GeometryError
from fg_rfid.geometry import ARRANGEMENTS, Area, Geometry, arrangement, geometry_named, load_geometry
from fg_rfid.signal import TWO_PI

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
