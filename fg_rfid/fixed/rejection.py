"""Rejection of candidate trajectories ([P2] II-A3, II-C): points outside the area, steps no
person could take, and "non-logical" positions that do not reproduce their distance differences."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import EstimationError
from fg_rfid.geometry import Area, Geometry


@dataclass
class CandidateTrajectory:
    """One combination of candidate sequences passed through the network.

    Attributes:
        shifts: the whole-step shift of every pair's sequence (``pairs.PairDifference``).
        xy: the network's positions, shape (n, 2).
        outside: points outside the area (grown by the margin).
        impossible_steps: steps faster than the maximum speed.
        non_logical: positions that do not produce their distance differences.
        path_length_m: total length of the steps.
        mismatch_m: mean over the points of the largest ``|dd_k(position) - dd_k|``: how
            badly the positions reproduce the distance differences they came from.
    """

    shifts: tuple[int, ...]
    xy: NDArray[np.float64]
    outside: int
    impossible_steps: int
    path_length_m: float
    non_logical: int = 0
    mismatch_m: float = 0.0

    @property
    def violations(self) -> int:
        return self.outside + self.impossible_steps + self.non_logical

    @property
    def rejected(self) -> bool:
        """Section II-A3 (and II-C): points outside the area, abnormal steps or non-logical
        positions reject a trajectory."""
        return self.violations > 0


def score_trajectory(
    t_ns: NDArray[np.int64],
    xy: NDArray[np.float64],
    area: Area,
    max_speed_m_s: float,
    area_margin_m: float,
    shifts: tuple[int, ...] = (),
    step_tolerance_m: float = 0.0,
    mismatch_m: NDArray[np.float64] | None = None,
    consistency_tolerance_m: float = np.inf,
) -> CandidateTrajectory:
    """Counts a trajectory's points outside the area, impossible steps and non-logical points.

    Args:
        t_ns, xy: the trajectory's times (n,) and positions (n, 2).
        area: where the tag can be.
        max_speed_m_s, step_tolerance_m: a step longer than ``max_speed * dt + tolerance``
            is impossible.
        area_margin_m: tolerance on the area's walls.
        shifts: the candidate's whole-step shifts, kept for reference.
        mismatch_m: per point, ``max_k |dd_k(xy) - dd_k|`` (:func:`hyperbola_mismatch`).
        consistency_tolerance_m: a larger mismatch makes a point non-logical.
    """
    finite = np.all(np.isfinite(xy), axis=1)
    inside = finite & area.contains(xy[:, 0], xy[:, 1], margin_m=area_margin_m)
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    dt = np.diff(t_ns).astype(float) * 1e-9
    impossible = ~(step <= max_speed_m_s * dt + step_tolerance_m)
    mismatch = np.zeros(xy.shape[0]) if mismatch_m is None else np.asarray(mismatch_m, dtype=float)
    return CandidateTrajectory(
        shifts=tuple(shifts),
        xy=xy,
        outside=int(np.sum(~inside)),
        impossible_steps=int(np.sum(impossible)),
        path_length_m=float(np.sum(np.where(np.isfinite(step), step, 0.0))),
        non_logical=int(np.sum(~(mismatch <= consistency_tolerance_m))),
        mismatch_m=float(np.mean(mismatch)) if mismatch.size else 0.0,
    )


def hyperbola_mismatch(geometry: Geometry, xy: NDArray[np.float64], dd: NDArray[np.float64]) -> NDArray[np.float64]:
    """Per point, ``max_k |dd_k(xy) - dd_k|``: eqs. (9)-(10) evaluated at the network's output
    (infinite for non-finite positions)."""
    finite = np.all(np.isfinite(xy), axis=1)
    out = np.full(xy.shape[0], np.inf)
    if np.any(finite):
        back = geometry.distance_differences(xy[finite, 0], xy[finite, 1])
        out[finite] = np.max(np.abs(back - dd[finite]), axis=1)
    return out


def select_trajectory(candidates: Sequence[CandidateTrajectory]) -> int:
    """Index of the trajectory kept: fewest violations, then smallest mismatch (the choice where
    the paper is silent, see ``fg_rfid.fixed.nn_kf``)."""
    if not candidates:
        raise EstimationError("no candidate trajectory to choose from")
    return min(range(len(candidates)), key=lambda i: (candidates[i].violations, candidates[i].mismatch_m))
