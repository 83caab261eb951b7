"""The decisions of Levenberg-Marquardt, for both dense solvers of fg_rfid.

Two loops minimise ``0.5 |r(x)|^2`` by Levenberg-Marquardt on dense normal equations: the
handheld graph's (:func:`fg_rfid.dense_lm.solve`: GTSAM linearises, variables on manifolds,
in Python) and the fixed tracker's windows (``fg_rfid._kernels.window_lm``: vector variables,
compiled). Each loop evaluates: it linearises at ``x`` into ``(H, g) = (J'J, -J'r)``, solves the
damped system (:func:`damped`) for a step, and computes the error at the trial point. Every
decision is taken here, for both: what to do with a solved step (:func:`screen`), whether to
take it (:func:`judge`), the damping after it (:func:`next_damping`), when damping gives up
(:func:`exhausted`) and when to stop (:func:`converged`). The decrease a step promises is the
undamped Gauss-Newton model's, ``predicted = g'dx - 0.5 dx'H dx`` (each loop computes it with
its own BLAS calls: the same products in another order would change the last bits).

The two solvers keep two rules, selected by ``rule``; each was tuned and measured with its own:

- :data:`MARQUARDT` (the handheld windows). Damping ``lambda diag(H)`` (scale-invariant: the
  variables are metres, radians and spline coefficients), the diagonal floored at ``1e-12``,
  ``lambda`` tried up to ``lambda_max`` inclusive. A step is taken when it lowers the error
  (and the error is finite); a step that promises less than ``absolute_tol`` ends the damping
  loop (at a minimum already). Stops after a step that promised less than
  ``max(absolute_tol, relative_tol * error)``, or when no step was taken, or after
  ``max_iterations`` linearisations: near a minimum Gauss-Newton converges quadratically, so
  the small step just taken left far less, and the information matrix of the last
  linearisation (just before that step) is the one the covariance needs.
- :data:`GTSAM` (the fixed tracker's windows), ``gtsam.LevenbergMarquardtOptimizer`` step for
  step with its default parameters: damping ``lambda I``, ``lambda`` tried below
  ``lambda_max``; a step with a negative promise is refused; a step is taken when its model
  fidelity ``(error - trial_error) / predicted`` exceeds ``min_fidelity`` (and its promise is
  above rounding, ``eps * error``); the damping loop ends when the change of the error is below
  ``relative_tol`` of it. Stops (GTSAM's ``checkConvergence``) when the decrease over an
  iteration is at most ``relative_tol`` of the error before it or at most ``absolute_tol``,
  when the error is zero or not finite, or after ``max_iterations`` steps.

Both raise ``lambda`` by ``factor`` after a refused step and lower it by ``factor`` (to
``lambda_min`` at least) after a taken one. The functions are compiled (numba) so that the
compiled loop calls them inline; the Python loop calls them as ordinary functions.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import fg_rfid._numba_cache  # noqa: F401 - the compiled kernels' cache folder, set before they are decorated

#: The stopping rules (see the module's docstring).
MARQUARDT, GTSAM = 0, 1

#: Verdicts on a step: evaluate it, take it, refuse it (raise the damping), end the damping loop.
TRY, ACCEPT, REJECT, STOP = 0, 1, 2, 3

#: Marquardt's damping is relative to the diagonal; a variable the graph barely sees keeps this.
DIAGONAL_FLOOR = 1e-12


@njit(cache=True)
def damped(hessian: np.ndarray, lam: float, rule: int) -> np.ndarray:
    """``H + lambda D``: ``D = diag(H)`` (floored) for :data:`MARQUARDT`, ``I`` for :data:`GTSAM`."""
    out = hessian.copy()
    for i in range(hessian.shape[0]):
        scale = max(hessian[i, i], DIAGONAL_FLOOR) if rule == MARQUARDT else 1.0
        out[i, i] += lam * scale
    return out


@njit(cache=True)
def screen(rule: int, predicted: float, absolute_tol: float) -> int:
    """What to do with a solved step before evaluating it: :data:`TRY`, :data:`REJECT` or :data:`STOP`."""
    if rule == MARQUARDT:
        return STOP if predicted < absolute_tol else TRY
    return TRY if predicted >= 0.0 else REJECT


@njit(cache=True)
def judge(rule: int, error: float, trial_error: float, predicted: float, linear_error: float,
          relative_tol: float, min_fidelity: float) -> int:
    """:data:`ACCEPT`, :data:`REJECT` or :data:`STOP` for a step from ``error`` to ``trial_error``
    (``linear_error``: the error where the system was linearised)."""
    if rule == MARQUARDT:
        return ACCEPT if math.isfinite(trial_error) and trial_error < error else REJECT
    change = error - trial_error
    if predicted > np.finfo(np.float64).eps * linear_error and change / predicted > min_fidelity:
        return ACCEPT
    return STOP if abs(change) < relative_tol * error else REJECT


@njit(cache=True)
def next_damping(lam: float, verdict: int, factor: float, lambda_min: float) -> float:
    """``lambda`` after a step taken (:data:`ACCEPT`) or refused (:data:`REJECT`)."""
    return max(lam / factor, lambda_min) if verdict == ACCEPT else lam * factor


@njit(cache=True)
def exhausted(rule: int, lam: float, lambda_max: float) -> bool:
    """The damping loop gives up at this ``lambda``: no step is tried."""
    return lam > lambda_max if rule == MARQUARDT else lam >= lambda_max


@njit(cache=True)
def converged(rule: int, before: float, error: float, predicted: float, accepted: bool, iterations: int,
              max_iterations: int, relative_tol: float, absolute_tol: float) -> bool:
    """The loop stops after an iteration from ``before`` to ``error`` (``predicted``: the last
    step's promise; ``accepted``: a step was taken; ``iterations``: linearisations so far)."""
    if rule == MARQUARDT:
        return not accepted or predicted < max(absolute_tol, relative_tol * error) or iterations >= max_iterations
    decrease = before - error
    return (iterations >= max_iterations or error <= 0.0 or decrease <= relative_tol * before
            or decrease <= absolute_tol or not math.isfinite(before))
