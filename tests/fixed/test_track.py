"""track(): one entry point for the fixed-antenna trackers; the recording is opened once."""

import pytest

from fg_rfid.errors import EstimationError, GeometryError
from fg_rfid.fixed import inputs
from fg_rfid.fixed.track import METHODS, track
from fg_rfid.geometry import arrangement
from tests.fixed.synthetic import GEOM, ExactSolver


def test_unknown_methods_are_estimation_errors(recording_with_gap):
    path, _ = recording_with_gap
    with pytest.raises(EstimationError, match="unknown tracking method"):
        track(path, method="pf")


@pytest.mark.parametrize("method", METHODS)
def test_each_method_opens_the_recording_and_checks_the_network_once(recording_with_gap, monkeypatch, method):
    path, _ = recording_with_gap
    calls = {"open": 0, "check": 0}
    real_open, real_check = inputs.open_recording, inputs.check_model_geometry

    def counted_open(p):
        calls["open"] += 1
        return real_open(p)

    def counted_check(model, geometry):
        calls["check"] += 1
        return real_check(model, geometry)

    monkeypatch.setattr(inputs, "open_recording", counted_open)
    monkeypatch.setattr(inputs, "check_model_geometry", counted_check)
    result = track(path, method=method, model=ExactSolver(GEOM))
    assert result.method == method and result.epc == "E1" and result.positions
    assert calls == {"open": 1, "check": 1}


@pytest.mark.parametrize("method", METHODS)
def test_both_methods_refuse_a_network_of_another_geometry(recording_with_gap, method):
    path, _ = recording_with_gap
    with pytest.raises(GeometryError):
        track(path, method=method, model=ExactSolver(arrangement("C")))
