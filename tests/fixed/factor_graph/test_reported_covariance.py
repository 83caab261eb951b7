"""The tracker's reported sigma: within the 55-85 % band under multipath, still small without it."""

from dataclasses import dataclass

import numpy as np
import pytest

from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver, track_factor_graph
from fg_rfid.fixed.inputs import open_fixed
from fg_rfid.sim.fixed import simulate_fixed

#: The stress matrix's fixed base (comparisons/stress.py): offsets from one reference tag,
#: ETSI hopping, two scatterers.
MULTIPATH = {"random_offsets": True, "reference_tags": 1, "channel_plan": "etsi", "scatterers": 2}
IDEAL = {"random_offsets": False, "reference_tags": 0, "channel_plan": "fixed", "scatterers": 0}


@dataclass
class Sigmas:
    coverage: float  # share of coordinates within 1 sigma of the truth
    median_sigma_m: float


def _sigmas(path, sim, **options) -> Sigmas:
    result = track_factor_graph(open_fixed(path, model=ExactHyperbolaSolver(sim.truth.geometry)), **options)
    t, xy = result.as_arrays()
    sigma = np.array([[p.sigma_x, p.sigma_y] for p in result.positions], dtype=float)
    error = np.abs(xy - sim.truth.position_at(t)[:, :2])
    return Sigmas(float(np.mean(error <= sigma)), float(np.median(sigma)))


@pytest.fixture(scope="module")
def multipath(tmp_path_factory):
    path = tmp_path_factory.mktemp("cov") / "multipath.mcap"
    return path, simulate_fixed("random", 1, path, duration_s=20.0, **MULTIPATH)


@pytest.fixture(scope="module")
def ideal(tmp_path_factory):
    path = tmp_path_factory.mktemp("cov") / "ideal.mcap"
    return path, simulate_fixed("random", 1, path, duration_s=20.0, **IDEAL)


def test_multipath_coverage_within_the_band(multipath):
    model = _sigmas(*multipath, scale_covariance=False)
    reported = _sigmas(*multipath)
    # the marginal of independent reads is overconfident under multipath
    assert model.coverage < 0.55
    assert 0.55 <= reported.coverage <= 0.85
    assert reported.median_sigma_m > 2.0 * model.median_sigma_m


def test_ideal_keeps_its_small_sigma(ideal):
    model = _sigmas(*ideal, scale_covariance=False)
    reported = _sigmas(*ideal)
    assert reported.coverage >= 0.55
    # white read noise: the residuals add little to the model's centimetre
    assert reported.median_sigma_m <= 2.0 * model.median_sigma_m
    assert reported.median_sigma_m < 0.04
