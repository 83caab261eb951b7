"""The reported covariance: a sandwich of the model's information and the residuals' own
scatter, so the sigmas follow what the reads show rather than the noise model's constants.

The noise model of the measurements (``graph.py``: the phase's reader noise, multipath shared
by reads within ``multipath_length_m`` of path and the IMU's rotation noise; the step and
heading change between two poses; a SCAN's RSSI) is a guess about a room, a device and a
person it has never seen; its covariance ``I^-1`` is right only where the guess is. The
solution's residuals measure the actual scatter: with ``A_f`` the whitened Jacobian of
measurement ``f`` and ``r_f`` its whitened residuals (robustly whitened, so ``r_f`` and ``A_f``
carry the robust loss's weights: an M-estimator's ``psi`` and ``psi'``), the robust sandwich is

    Sigma = I^-1 (R + sum_f A_f' (K_f o e_f e_f') A_f) I^-1,

``I`` the information of every factor at the solution and ``R`` the information of the
factors that model a random error rather than measure: the nuisances' priors (the runs'
offsets, the wobble, the IMU's heading error), the radius's random walk from SCAN to SCAN, the
gauge and the marginal of old factors, kept as the model states them.

The priors on the scene itself (the target's reading range, the range hypothesis's log-normal
prior, each SCAN's arm radius, the RSSI level at 1 m) are in ``I`` and not in the middle: the
coverage asked of the estimate is over repeated walks of one scene, in which the truth does
not vary, so such a prior shrinks the estimate (the bread) but adds no error of its own (the
sandwich of a penalised estimator). Keeping them in the middle made the sigmas of the early
SCANs, which the priors dominate, the prior's width: over repeated walks of a tag 4-5 m away
the truth lay within 1 sigma in every estimate of the first SCAN.

Reads of one phase factor close along the device's path share their multipath error, so their
residuals' products are weighed by a Gaussian kernel ``K_f`` of the distance between the
reads' device positions (a heteroscedasticity- and correlation-consistent estimate; the kernel
is positive definite, so is the middle). ``K_f`` is sparse: reads more than
``KERNEL_CUTOFF`` kernel lengths apart are not coupled (their weight is below ``4e-6``), and
only the pairs within that distance are formed. The other measurements' rows are independent
(``K_f = I``). ``e_f`` are the residuals corrected for their leverage, ``r_i / sqrt(1 - h_i)``
(HC2): the fit's offsets, wobble and heading splines absorb part of each read's error, more so
in a short run.

Measured on the stress matrix (``python -m comparisons.stress --mode handheld --methods fg``,
tuning seeds 1-5): with the scene's priors in the middle and summaries standing there with
their information, the distance's 1-sigma coverage was 0.84-0.95 in 17 of the 21 cells; as
above, 0.60-0.85 in 18 (the estimates themselves are the same). The bearing's is 0.47-0.66
either way: its sigma is mostly the IMU heading error's prior, and the error the phase shares
with it over a whole sweep (the hand's wobble, multipath) is what the fit's heading and wobble
splines absorb, so no residual shows it.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree

from fg_rfid.dense_lm import DenseSolution, LinearSummary, ValueReader, key_columns, single_threaded_blas
from fg_rfid.factors import ArcPhase, LogRangePrior, RssiRange, arc_device_positions

#: GTSAM factors that are measurements (the IMU's heading change and the step between two
#: poses): their residuals show their noise. Priors and the summaries of old factors are not.
_MEASUREMENTS = (gtsam.BetweenFactorPose2,)

#: Leverage is capped below one: a read that alone fixes a parameter (a run's offset with
#: one read) has no residual to show its error.
_MAX_LEVERAGE = 0.95

#: GTSAM priors whose variable is part of the scene (module docstring): they shrink the
#: estimate, so are in the information, and add no error, so are not in the middle.
_SCENE_PRIORS = (gtsam.PriorFactorPoint2, gtsam.PriorFactorPoint3, gtsam.PriorFactorVector)

#: Symbols of the scene's variables (``variables.py``): the target, the SCANs' arm radii, the
#: RSSI level at 1 m. A ``PriorFactorVector`` on a nuisance (``n``) models a random error.
_SCENE_SYMBOLS = frozenset("tap")

#: Reads farther apart than this many kernel lengths are not coupled: their kernel weight
#: ``exp(-c^2 / 2)`` is below 4e-6.
KERNEL_CUTOFF = 5.0

#: Up to this many reads a phase factor's kernel is formed whole (``path_kernel_meat``).
DENSE_KERNEL_READS = 400


#: A measurement's share of the sandwich, by its native factor's ``id``: its information and
#: its scores' scatter (over its own keys' columns, in their order).
Blocks = dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]]


def sandwich_covariance(graph: gtsam.NonlinearFactorGraph, natives: list[object], solution: DenseSolution,
                        keys: list[int], correlation_m: float, blocks: Blocks | None = None) -> NDArray[np.float64]:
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
        blocks: filled with each native measurement's share, for :func:`summary_middle` at
            the same values (the phase factors' shares are most of the sandwich's cost).

    Raises:
        RuntimeError: the information matrix is singular (as ``DenseSolution.covariance``).
    """
    _, middle, inverse = _bread_and_middle(graph, natives, solution.values, solution.index, correlation_m,
                                           exact=True, record=blocks)
    half = inverse[key_columns(solution.index, keys)]
    cov = half @ middle @ half.T
    return 0.5 * (cov + cov.T)


def summary_middle(graph: gtsam.NonlinearFactorGraph, natives: list[object], values: gtsam.Values,
                   pose_keys: set[int], keep: list[int], correlation_m: float,
                   blocks: Blocks | None = None) -> NDArray[np.float64]:
    """The middle of the sandwich that factors summarised onto ``keep`` contribute
    (``LinearSummary.middle``): their scores' scatter carried through the same elimination
    as their information, ``T M T'`` with ``T = [I, -H_km H_mm^-1]``.

    A summary otherwise stands in the middle with its information, as the model states it:
    the old SCANs' phase at the noise model's weight and their scene priors as errors, which
    the sandwich of the factors still live does not make them.

    Args:
        graph, natives: the factors summarised (earlier summaries among them).
        values: their variables at the linearisation point.
        pose_keys: which of them are poses.
        keep: the variables the summary is on, in its order.
        correlation_m: as for :func:`sandwich_covariance`.
        blocks: the measurements' shares from the last :func:`sandwich_covariance` at
            ``values`` (its leverages are those of the whole active graph); a measurement not
            among them is evaluated here, its leverage taken from these factors alone.
    """
    index, at = {}, 0
    for key in sorted(values.keys()):
        dim = 3 if key in pose_keys else int(np.asarray(values.atVector(key)).size)
        index[key], at = (at, dim), at + dim
    bread, middle, _ = _bread_and_middle(graph, natives, values, index, correlation_m, exact=False, known=blocks)
    kept = key_columns(index, keep)
    gone = np.setdiff1d(np.arange(at), kept)
    if not gone.size:
        return middle[np.ix_(kept, kept)]
    # The eliminated variables' share: solving H_mm y = H_mk (the summary exists, so H_mm is
    # determined: ``dense_lm.marginalize`` factors it too); one thread, as ``dense_lm``.
    with single_threaded_blas():
        transfer = np.linalg.solve(bread[np.ix_(gone, gone)], bread[np.ix_(gone, kept)])
        t = np.zeros((kept.size, at))
        t[:, kept] = np.eye(kept.size)
        t[:, gone] = -transfer.T
        out = t @ middle @ t.T
    return 0.5 * (out + out.T)


def _bread_and_middle(graph: gtsam.NonlinearFactorGraph, natives: list[object], values: gtsam.Values,
                      index: dict[int, tuple[int, int]], correlation_m: float, exact: bool,
                      record: Blocks | None = None, known: Blocks | None = None
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(I, middle, I^-1)`` of the sandwich (module docstring) at ``values``.

    ``exact``: ``I`` must be invertible (the hypothesis's whole active graph); otherwise (the
    factors of a summary alone, which leave the newest variables partly free) leverages are
    taken from its pseudo-inverse, on the directions the factors see. ``record`` is filled
    with the native measurements' shares; those in ``known`` are taken from there.

    Raises:
        RuntimeError: ``exact`` and ``I`` is singular.
    """
    size = sum(dim for _, dim in index.values())
    reader = ValueReader(values)
    # (flat indices of its block in the system, whitened residual, whitened Jacobian, the native
    # factor or None, the phase factor or None) of every measurement; the random errors' priors are in the middle as the
    # model states them (a summary's with its own middle), the scene's priors only in the
    # information. Blocks are added through flat indices: a factor's columns are distinct, and
    # this is several times cheaper than np.ix_ on the hundreds of factors of a window.
    measured: list[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], object | None, ArcPhase | None]] = []
    information = np.zeros((size, size))
    middle = np.zeros((size, size))
    flat_information, flat_middle = information.reshape(-1), middle.reshape(-1)
    for i in range(graph.size()):
        native = natives[i]
        if known is not None and id(native) in known:
            cols = key_columns(index, list(native.keys))
            flat = (cols[:, None] * size + cols[None, :]).ravel()
            share_information, share_middle = known[id(native)]
            flat_information[flat] += share_information.ravel()
            flat_middle[flat] += share_middle.ravel()
            continue
        if native is not None:
            r, jac = native.evaluate(reader, True)
            assert jac is not None
            cols = key_columns(index, list(native.keys))
            is_measurement = isinstance(native, (ArcPhase, RssiRange))
            phase = native if isinstance(native, ArcPhase) else None
            scene = isinstance(native, LogRangePrior)
        else:
            factor = graph.at(i)
            jac, b = factor.linearize(values).jacobian()
            cols = key_columns(index, list(factor.keys()))
            r, is_measurement, phase = -b, isinstance(factor, _MEASUREMENTS), None
            scene = _is_scene_prior(factor)
        flat = (cols[:, None] * size + cols[None, :]).ravel()
        block = (jac.T @ jac).ravel()
        flat_information[flat] += block
        if is_measurement:
            measured.append((flat, r, jac, native, phase))
        elif isinstance(native, LinearSummary) and native.middle is not None:
            flat_middle[flat] += native.middle.ravel()
        elif not scene:
            flat_middle[flat] += block
    # One thread: BLAS's pool costs more than it saves on a few hundred rows, and the solver
    # around it runs single-threaded too (``dense_lm``).
    with single_threaded_blas():
        if exact:
            try:
                inverse = np.linalg.inv(information)
            except np.linalg.LinAlgError as exc:
                raise RuntimeError(f"indeterminate system: {exc}") from None
        else:
            inverse = np.linalg.pinv(information, hermitian=True)
    flat_inverse = inverse.reshape(-1)
    for flat, r, jac, native, phase in measured:
        block = flat_inverse[flat].reshape(jac.shape[1], jac.shape[1])
        leverage = np.sum((jac @ block) * jac, axis=1)
        scores = jac * (r / np.sqrt(1.0 - np.clip(leverage, 0.0, _MAX_LEVERAGE)))[:, None]
        if phase is None:
            share = scores.T @ scores
        else:
            share = path_kernel_meat(scores, _device_positions(phase, reader), correlation_m)
        flat_middle[flat] += share.ravel()
        if record is not None and native is not None:
            record[id(native)] = (jac.T @ jac, share)
    return information, middle, inverse


def _is_scene_prior(factor: gtsam.NonlinearFactor) -> bool:
    """Whether a GTSAM factor is a prior on the scene (module docstring)."""
    if not isinstance(factor, _SCENE_PRIORS):
        return False
    return chr(gtsam.Symbol(factor.keys()[0]).chr()) in _SCENE_SYMBOLS


def _device_positions(factor: ArcPhase, reader: ValueReader) -> NDArray[np.float64]:
    """The device positions (n, 2) of a phase factor's reads at the solution."""
    keys = factor.keys
    pose_a = reader.pose2(keys[0])
    pose_b = reader.pose2(keys[1]) if factor.moving else None
    radius = float(reader.vector(keys[2 if factor.moving else 1])[0])
    return arc_device_positions(pose_a, radius, factor.reads, pose_b)


def path_kernel_meat(scores: NDArray[np.float64], positions: NDArray[np.float64],
                     correlation_m: float) -> NDArray[np.float64]:
    """``S' K S`` with ``K_ij = exp(-|P_i - P_j|^2 / (2 L^2))`` over the reads' device positions,
    ``K`` kept sparse: only pairs closer than ``KERNEL_CUTOFF`` lengths are formed. Up to
    ``DENSE_KERNEL_READS`` reads the whole kernel is formed instead: one matrix product over
    a SCAN's hundred or two reads costs less than finding the pairs (measured: 2 against 17 ms
    for 150 reads), most of which a sweep of a few tenths of a metre keeps anyway.

    Args:
        scores: the reads' scores (n, p): each read's whitened Jacobian row times its residual.
        positions: the reads' device positions (n, 2).
        correlation_m: the kernel's length ``L``.
    """
    length = max(correlation_m, 1e-6)
    if scores.shape[0] <= DENSE_KERNEL_READS:
        square = np.sum(positions**2, axis=1)
        gap2 = np.maximum(square[:, None] + square[None, :] - 2.0 * positions @ positions.T, 0.0)
        return scores.T @ np.exp(gap2 * (-0.5 / length**2)) @ scores
    pairs = cKDTree(positions).query_pairs(KERNEL_CUTOFF * length, output_type="ndarray")
    meat = scores.T @ scores
    if pairs.size:
        i, j = pairs[:, 0], pairs[:, 1]
        weight = np.exp(np.sum((positions[i] - positions[j]) ** 2, axis=1) * (-0.5 / length**2))
        n = scores.shape[0]
        coupling = coo_matrix((weight, (i, j)), shape=(n, n)).tocsr()
        cross = scores.T @ (coupling @ scores)
        meat += cross + cross.T
    return meat
