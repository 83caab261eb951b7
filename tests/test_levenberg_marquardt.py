"""fg_rfid.levenberg_marquardt: the two rules' decisions, one by one."""

import numpy as np

from fg_rfid import levenberg_marquardt as lm


def test_marquardt_damps_by_the_floored_diagonal_and_gtsam_by_the_identity():
    hessian = np.array([[4.0, 1.0], [1.0, 0.0]])
    np.testing.assert_array_equal(lm.damped(hessian, 0.5, lm.MARQUARDT), [[6.0, 1.0], [1.0, 0.5 * lm.DIAGONAL_FLOOR]])
    np.testing.assert_array_equal(lm.damped(hessian, 0.5, lm.GTSAM), [[4.5, 1.0], [1.0, 0.5]])
    assert hessian[0, 0] == 4.0  # the linearisation is left as it was


def test_a_step_is_screened_by_its_promise():
    assert lm.screen(lm.MARQUARDT, 1e-6, 1e-3) == lm.STOP  # at a minimum already
    assert lm.screen(lm.MARQUARDT, 1.0, 1e-3) == lm.TRY
    assert lm.screen(lm.GTSAM, -1e-9, 1e-3) == lm.REJECT  # a step uphill in the model
    assert lm.screen(lm.GTSAM, 0.0, 1e-3) == lm.TRY


def test_marquardt_takes_any_finite_decrease():
    assert lm.judge(lm.MARQUARDT, 10.0, 9.999, 5.0, 10.0, 1e-3, 0.0) == lm.ACCEPT
    assert lm.judge(lm.MARQUARDT, 10.0, 10.0, 5.0, 10.0, 1e-3, 0.0) == lm.REJECT
    assert lm.judge(lm.MARQUARDT, 10.0, float("nan"), 5.0, 10.0, 1e-3, 0.0) == lm.REJECT


def test_gtsam_takes_a_step_by_its_model_fidelity_and_stops_on_a_small_change():
    # fidelity (10 - 9) / 2 = 0.5 > 1e-3
    assert lm.judge(lm.GTSAM, 10.0, 9.0, 2.0, 10.0, 1e-3, 1e-3) == lm.ACCEPT
    # the error rose, but by less than the relative tolerance: the damping loop ends
    assert lm.judge(lm.GTSAM, 10.0, 10.001, 2.0, 10.0, 1e-3, 1e-3) == lm.STOP
    assert lm.judge(lm.GTSAM, 10.0, 12.0, 2.0, 10.0, 1e-3, 1e-3) == lm.REJECT
    # a promise below rounding is never taken
    assert lm.judge(lm.GTSAM, 10.0, 5.0, 1e-16, 10.0, 1e-3, 1e-3) != lm.ACCEPT


def test_damping_moves_by_its_factor_and_gives_up_at_its_maximum():
    assert lm.next_damping(1e-3, lm.ACCEPT, 10.0, 0.0) == 1e-3 / 10.0
    assert lm.next_damping(1e-12, lm.ACCEPT, 10.0, 1e-12) == 1e-12
    assert lm.next_damping(1e-3, lm.REJECT, 10.0, 0.0) == 1e-3 * 10.0
    assert not lm.exhausted(lm.MARQUARDT, 1e8, 1e8) and lm.exhausted(lm.MARQUARDT, 1e9, 1e8)
    assert lm.exhausted(lm.GTSAM, 1e5, 1e5) and not lm.exhausted(lm.GTSAM, 1e4, 1e5)


def test_the_stopping_rules():
    # Marquardt: no step taken, a small promise, or out of iterations
    assert lm.converged(lm.MARQUARDT, 10.0, 10.0, 5.0, False, 1, 30, 1e-3, 1e-3)
    assert lm.converged(lm.MARQUARDT, 10.0, 9.0, 5e-3, True, 1, 30, 1e-3, 1e-3)
    assert not lm.converged(lm.MARQUARDT, 10.0, 9.0, 0.5, True, 1, 30, 1e-3, 1e-3)
    assert lm.converged(lm.MARQUARDT, 10.0, 9.0, 0.5, True, 30, 30, 1e-3, 1e-3)
    # GTSAM's checkConvergence: a small decrease over the iteration, a zero error, iterations
    assert lm.converged(lm.GTSAM, 10.0, 9.995, 0.0, True, 1, 10, 1e-3, 1e-5)
    assert not lm.converged(lm.GTSAM, 10.0, 9.0, 0.0, True, 1, 10, 1e-3, 1e-5)
    assert lm.converged(lm.GTSAM, 10.0, 0.0, 0.0, True, 1, 10, 1e-3, 1e-5)
    assert lm.converged(lm.GTSAM, 10.0, 9.0, 0.0, True, 10, 10, 1e-3, 1e-5)
