"""fg_rfid._kernels' single-scan least squares (scan_ls): the grid's costs and the local solve's
gradient and Hessian against scan_ls.scan_cost, and the solve's minima."""

from __future__ import annotations

import numpy as np
import pytest

from fg_rfid import _kernels
from fg_rfid.handheld.scan_ls import device_positions, scan_cost
from tests.factors.numerical import numeric_vector


def _scan(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    n = 90
    rot = np.linspace(-1.2, 1.2, n)
    wavelength = rng.uniform(0.32, 0.35, n)
    run = np.sort(rng.integers(0, 3, n))
    target = np.array([rng.uniform(-3.0, 3.0), rng.uniform(1.0, 6.0)])
    p_dev = device_positions(rot, 0.45)
    phase = 4 * np.pi / wavelength * np.linalg.norm(target - p_dev, axis=1) + rng.uniform(-3, 3, 3)[run]
    phase += rng.normal(0.0, 0.1, n)
    return {"phase": phase, "rot": rot, "wavelength": wavelength, "run": run, "target": target,
            "k": 4 * np.pi / wavelength, "px": p_dev[:, 0].copy(), "py": p_dev[:, 1].copy()}


def _cost(s: dict, xy: np.ndarray) -> float:
    return float(scan_cost(xy, s["phase"], s["rot"], s["wavelength"], 0.45, s["run"]))


@pytest.mark.parametrize("seed", range(4))
def test_grid_cost_is_scan_cost(seed: int) -> None:
    s = _scan(seed)
    xs, ys = np.linspace(-5.0, 5.0, 7), np.linspace(0.3, 9.0, 5)
    grid = np.array([[x, y] for x in xs for y in ys])
    got = _kernels.scan_grid_cost(grid[:, 0].copy(), grid[:, 1].copy(), s["phase"], s["k"], s["px"], s["py"],
                                  s["run"], 3)
    np.testing.assert_allclose(got, [_cost(s, xy) for xy in grid], rtol=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_cost_gradient_and_hessian(seed: int) -> None:
    s = _scan(seed)
    counts = np.bincount(s["run"], minlength=3).astype(float)
    at = s["target"] + np.array([0.3, -0.4])

    def terms(xy: np.ndarray) -> tuple:
        return _kernels._scan_cost_terms(xy[0], xy[1], s["phase"], s["k"], s["px"], s["py"], s["run"], counts)

    f, g0, g1, h00, h01, h11 = terms(at)
    assert f == pytest.approx(_cost(s, at), rel=1e-9)
    gradient = numeric_vector(lambda xy: np.array([terms(xy)[0]]), at)[0]
    np.testing.assert_allclose([g0, g1], gradient, rtol=1e-5, atol=1e-4)
    hessian = numeric_vector(lambda xy: np.array(terms(xy)[1:3]), at)
    np.testing.assert_allclose([[h00, h01], [h01, h11]], hessian, rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("seed", range(4))
def test_fit_is_a_minimum_inside_or_on_the_box(seed: int) -> None:
    s = _scan(seed)
    counts = np.bincount(s["run"], minlength=3).astype(float)
    start = s["target"] + np.array([0.05, 0.1])
    lower, upper = np.array([-10.0, 0.0]), np.array([10.0, 20.0])
    x, y = _kernels.scan_fit(start[0], start[1], s["phase"], s["k"], s["px"], s["py"], s["run"], 3, lower, upper)
    f, g0, g1, *_ = _kernels._scan_cost_terms(x, y, s["phase"], s["k"], s["px"], s["py"], s["run"], counts)
    assert np.hypot(g0, g1) < 1e-6 * max(f, 1.0)
    for dx, dy in ((1e-4, 0.0), (0.0, 1e-4), (-1e-4, 0.0), (0.0, -1e-4)):
        assert _cost(s, np.array([x + dx, y + dy])) >= f * (1 - 1e-12)
    # A box that excludes the minimum: the fit stops on the bound, pushed out by the gradient.
    upper_y = float(y) - 0.5
    x, y = _kernels.scan_fit(start[0], upper_y - 0.2, s["phase"], s["k"], s["px"], s["py"], s["run"], 3, lower,
                             np.array([10.0, upper_y]))
    assert y == upper_y
    _, g0, g1, *_ = _kernels._scan_cost_terms(x, y, s["phase"], s["k"], s["px"], s["py"], s["run"], counts)
    assert g1 < 0.0 and abs(g0) < 1e-6 * max(abs(g1), 1.0)


@pytest.mark.parametrize("scenario,seed", [("exp2a", 1001), ("exp1b", 1002), ("passby", 1003)])
def test_the_compiled_solve_and_ipopt_find_the_same_minima(scenario: str, seed: int) -> None:
    """``fit_scan``'s two solvers on every SCAN of a simulated walk with hopping and multipath."""
    from fg_rfid.handheld.scan_ls import fit_session_scan
    from fg_rfid.handheld.session import build_session
    from fg_rfid.recording import COMMAND, READS, YAW, Commands, TagReads, YawSamples
    from fg_rfid.sim.handheld import simulate_handheld

    sim = simulate_handheld(scenario, seed, channel_plan="etsi", scatterers=6)
    session = build_session(TagReads.from_messages(sim.messages[READS]), YawSamples.from_messages(sim.messages[YAW]),
                            Commands.from_messages(sim.messages[COMMAND]), phase_wrap_rad=sim.setup.phase_wrap_rad,
                            epc=sim.truth.target_epc)
    for scan in session.scans:
        newton, ipopt = (fit_session_scan(scan, solver=solver) for solver in ("newton", "ipopt"))
        assert np.hypot(newton.x_m - ipopt.x_m, newton.y_m - ipopt.y_m) < 1e-5
        assert newton.cost == pytest.approx(ipopt.cost, rel=1e-8, abs=1e-9)


def test_an_unknown_solver_is_refused() -> None:
    from fg_rfid.errors import EstimationError
    from fg_rfid.handheld.scan_ls import fit_scan

    s = _scan(0)
    with pytest.raises(EstimationError, match="solver"):
        fit_scan(s["phase"], s["rot"], s["wavelength"], run=s["run"], solver="lbfgs")
