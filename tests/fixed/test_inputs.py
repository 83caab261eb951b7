"""open_fixed: a fixed-mode recording opened and validated once, with its tag, geometry and network."""

import pytest

from fg_rfid.errors import GeometryError, RecordingError
from fg_rfid.fixed.inputs import check_model_geometry, open_fixed
from fg_rfid.geometry import arrangement
from tests.fixed.synthetic import GEOM, ExactSolver


def test_open_fixed_resolves_the_tag_geometry_and_network(recording_with_gap):
    path, _ = recording_with_gap
    network = ExactSolver(GEOM)
    fixed = open_fixed(path, model=network)
    assert fixed.epc == "E1" and fixed.model is network
    assert fixed.geometry.pairs == GEOM.pairs and fixed.geometry.area == GEOM.area
    assert open_fixed(fixed.recording, "e1", network).recording is fixed.recording


def test_a_network_of_another_installation_is_refused(recording_with_gap):
    path, _ = recording_with_gap
    with pytest.raises(GeometryError, match="another installation"):
        open_fixed(path, model=ExactSolver(arrangement("C")))
    with pytest.raises(GeometryError):
        check_model_geometry(ExactSolver(arrangement("C")), GEOM)
    # a map that names no geometry cannot be checked, and is taken as it is
    check_model_geometry(object(), GEOM)


def test_an_unknown_tag_is_a_recording_error(recording_with_gap):
    path, _ = recording_with_gap
    with pytest.raises(RecordingError, match="never read"):
        open_fixed(path, "E9", ExactSolver(GEOM))
