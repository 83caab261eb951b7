"""The reported covariance: a sandwich of the model's information and the residuals' own
scatter, so the sigmas follow what the reads show rather than the noise model's constants.

The noise model of the measurements (``graph.py``: the phase's reader noise, multipath shared
by reads within ``multipath_length_m`` of path and the IMU's rotation noise; the step and
heading change between two poses; a SCAN's RSSI) is a guess about a room, a device and a
person it has never seen; its covariance ``I^-1`` is right only where the guess is. The
solution's residuals measure the actual scatter: with ``A_f`` the whitened Jacobian of
measurement ``f`` and ``r_f`` its whitened residuals (robustly whitened, so ``r_f`` and ``A_f``
carry the robust loss's weights: an M-estimator's ``psi`` and ``psi'``), the robust sandwich is

    Sigma = I^-1 (I - sum_f A_f' A_f + sum_f A_f' (K_f o e_f e_f') A_f) I^-1,

the information of the priors (the gauge, the radius, the nuisances' and the range
hypothesis's priors, the marginal of old factors) kept as the model states it and each
measurement's replaced by the empirical one. Reads of one phase factor close along the
device's path share their multipath error, so their residuals' products are weighed by a
Gaussian kernel ``K_f`` of the distance between the reads' device positions (a
heteroscedasticity- and correlation-consistent estimate; the kernel is positive definite, so is
the meat); the other measurements' rows are independent (``K_f = I``). ``e_f`` are the
residuals corrected for their leverage, ``r_i / sqrt(1 - h_i)`` (HC2): the fit's offsets,
wobble and heading splines absorb part of each read's error, more so in a short run.

Measured on the stress cells (``comparisons.stress``, tuning seeds 1-4, base and FCC): the
phase factors' share comes out at the model's (their residuals match the noise model), the
pose links' below it; the distance sigmas of later SCANs shrink to 0.67-0.8 of the model's.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import NDArray

from fg_rfid.dense_lm import DenseSolution, ValueReader, single_threaded_blas
from fg_rfid.factors import ArcPhase, RssiRange, arc_device_positions

#: GTSAM factors that are measurements (the IMU's heading change and the step between two
#: poses): their residuals show their noise. Priors and the summaries of old factors are not.
_MEASUREMENTS = (gtsam.BetweenFactorPose2,)

#: Leverage is capped below one: a read that alone fixes a parameter (a run's offset with
#: one read) has no residual to show its error.
_MAX_LEVERAGE = 0.95


def sandwich_covariance(graph: gtsam.NonlinearFactorGraph, natives: list[object], solution: DenseSolution,
                        keys: list[int], correlation_m: float) -> NDArray[np.float64]:
    """The joint covariance of ``keys`` (stacked in that order), the measurements' information
    replaced by their residuals' (see the module's docstring).

    Every factor is linearised afresh at the solution: the solver's information matrix is the
    one linearised before its last step, which along a weakly observed direction (a far
    target's range) can be a long one, and the sandwich must subtract exactly the
    measurements' share of the information it adds their residuals' for.

    Args:
        graph: the hypothesis's active graph.
        natives: for each factor of ``graph``, its native factor or ``None``
            (:class:`ArcPhase` and :class:`RssiRange` are measurements, other natives priors).
        solution: the hypothesis's solution on ``graph`` (its values and their index).
        keys: the variables whose covariance is wanted.
        correlation_m: the kernel's length: how far along its path the device moves before the
            multipath error changes.

    Raises:
        RuntimeError: the information matrix is singular (as ``DenseSolution.covariance``).
    """
    index = solution.index
    size = solution.information.shape[0]

    def columns(factor_keys: list[int]) -> NDArray[np.int64]:
        return np.concatenate([np.arange(index[k][0], index[k][0] + index[k][1]) for k in factor_keys])

    reader = ValueReader(solution.values)
    # (flat indices of its block in the system, whitened residual, whitened Jacobian, the phase
    # factor or None) of every measurement; the priors' information is kept as the model states
    # it. Blocks are added through flat indices: a factor's columns are distinct, and this is
    # several times cheaper than np.ix_ on the hundreds of factors of a window.
    measured: list[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], ArcPhase | None]] = []
    priors = np.zeros((size, size))
    flat_priors = priors.reshape(-1)
    for i in range(graph.size()):
        native = natives[i]
        if native is not None:
            r, jac = native.evaluate(reader, True)
            assert jac is not None
            cols = columns(list(native.keys))
            is_measurement = isinstance(native, (ArcPhase, RssiRange))
            phase = native if isinstance(native, ArcPhase) else None
        else:
            factor = graph.at(i)
            jac, b = factor.linearize(solution.values).jacobian()
            cols = columns(list(factor.keys()))
            r, is_measurement, phase = -b, isinstance(factor, _MEASUREMENTS), None
        flat = (cols[:, None] * size + cols[None, :]).ravel()
        if is_measurement:
            measured.append((flat, r, jac, phase))
        else:
            flat_priors[flat] += (jac.T @ jac).ravel()
    information = priors.copy()
    flat_information = information.reshape(-1)
    for flat, _, jac, _ in measured:
        flat_information[flat] += (jac.T @ jac).ravel()
    try:
        # One thread: BLAS's pool costs more than it saves on a few hundred rows, and the
        # solver around it runs single-threaded too (``dense_lm``).
        with single_threaded_blas():
            inverse = np.linalg.inv(information)
    except np.linalg.LinAlgError as exc:
        raise RuntimeError(f"indeterminate system: {exc}") from None
    middle = priors
    flat_middle, flat_inverse = middle.reshape(-1), inverse.reshape(-1)
    for flat, r, jac, phase in measured:
        block = flat_inverse[flat].reshape(jac.shape[1], jac.shape[1])
        leverage = np.sum((jac @ block) * jac, axis=1)
        scores = jac * (r / np.sqrt(1.0 - np.clip(leverage, 0.0, _MAX_LEVERAGE)))[:, None]
        if phase is None:
            flat_middle[flat] += (scores.T @ scores).ravel()
        else:
            flat_middle[flat] += (scores.T @ _path_kernel(phase, reader, correlation_m) @ scores).ravel()
    half = inverse[columns(keys)]
    cov = half @ middle @ half.T
    return 0.5 * (cov + cov.T)


def _path_kernel(factor: ArcPhase, reader: ValueReader, correlation_m: float) -> NDArray[np.float64]:
    """``exp(-|P_i - P_j|^2 / (2 L^2))`` between the factor's reads' device positions."""
    keys = factor.keys
    pose_a = reader.pose2(keys[0])
    pose_b = reader.pose2(keys[1]) if factor.moving else None
    radius = float(reader.vector(keys[2 if factor.moving else 1])[0])
    device = arc_device_positions(pose_a, radius, factor.reads, pose_b)
    square = np.sum(device**2, axis=1)
    gap2 = np.maximum(square[:, None] + square[None, :] - 2.0 * device @ device.T, 0.0)
    return np.exp(gap2 * (-0.5 / max(correlation_m, 1e-6) ** 2))

