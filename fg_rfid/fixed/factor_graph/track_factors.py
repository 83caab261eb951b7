"""The variables of a track and the factors between them: state keys, the motion and height
priors (GTSAM's), and one interval factor per interval (``fg_rfid.factors.IntervalFactor``)."""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import NDArray

from fg_rfid.factors import IntervalFactor, IntervalRows
from fg_rfid.fixed.factor_graph.intervals import Interval, StateClock
from fg_rfid.fixed.factor_graph.options import TRACK_SHIFT, TrackerOptions
from fg_rfid.fixed.factor_graph.runs import ReadPattern
from fg_rfid.signal import circular_mean


def position_key(track: int, k: int) -> int:
    """Key of a track's position ``p_k``."""
    return gtsam.symbol("p", (track << TRACK_SHIFT) | k)


def velocity_key(track: int, k: int) -> int:
    """Key of a track's velocity ``v_k``."""
    return gtsam.symbol("v", (track << TRACK_SHIFT) | k)


def offset_key(run_id: int) -> int:
    """Key of a run's phase offset ``c_s``."""
    return gtsam.symbol("c", run_id)


class StatePlane:
    """Where the states live: the tag's plane ``z = plane_z`` (Point2, ``dim=2``) or space
    (Point3, ``dim=3``); seeds are always in the plane."""

    def __init__(self, dim: int, plane_z: float):
        self.dim = dim
        self.plane_z = float(plane_z)

    def lift(self, xy: NDArray, velocity: bool = False) -> NDArray:
        """Plane coordinates (..., 2) of a seed as state coordinates: on the plane, or moving
        along it, for Point3 states."""
        if self.dim == 2:
            return xy
        z = np.zeros(xy.shape[:-1] + (1,)) if velocity else np.full(xy.shape[:-1] + (1,), self.plane_z)
        return np.concatenate([xy, z], axis=-1)

    def xyz(self, p: NDArray) -> NDArray:
        """A state's position as a point of the world frame."""
        return p if self.dim == 3 else np.append(p, self.plane_z)


class TrackFactors:
    """Makes the factors of a track's graph.

    Args:
        plane: the states' space.
        clock: the states' times.
        options: the noise and robust settings.
        wrap_rad: the reader's phase wrap.
        pattern: the measured density of the reads (sparse reads take ``sparse_accel_psd``).
    """

    def __init__(self, plane: StatePlane, clock: StateClock, options: TrackerOptions, wrap_rad: float,
                 pattern: ReadPattern | None = None):
        self.plane = plane
        self.clock = clock
        self.options = options
        self.wrap_rad = float(wrap_rad)
        self.pattern = pattern
        self._q = np.full(plane.dim, options.accel_psd)
        self._q_sparse = np.full(plane.dim, options.sparse_accel_psd)
        self._wnoa = gtsam.WnoaMotionFactorPoint2 if plane.dim == 2 else gtsam.WnoaMotionFactorPoint3
        # x and y free (zero precision), z about the plane
        self._height_noise = gtsam.noiseModel.Diagonal.Precisions(np.array([0.0, 0.0, options.height_sigma_m**-2]))

    def interval_factor(
        self, track: int, interval: Interval, links: list[tuple[int, int, float]] | None = None
    ) -> tuple[IntervalFactor | None, list[int]]:
        """One factor holding every phase residual, radial velocity and pair link (default: the
        interval's) of an interval (rows in that order); and the runs it involves."""
        links = interval.links if links is None else links
        n, n_dwells, n_links = interval.n_reads, interval.dwell_alpha.size, len(links)
        if n + n_links == 0:
            return None, []
        link_ids = [run for a, b, _ in links for run in (a, b)]
        run_ids = list(dict.fromkeys([*interval.run.tolist(), *link_ids]))
        column = {run: i for i, run in enumerate(run_ids)}
        o = self.options
        if interval.rows is None:
            interval.rows = IntervalRows.of_reads(
                self.plane.dim, interval.alpha, interval.antenna_xyz, self.plane.plane_z, interval.kappa,
                interval.phase_rad, interval.dwell_alpha, interval.dwell_xyz, interval.dwell_rate, self.wrap_rad,
            )
            interval.rows_sigma = np.concatenate([np.full(n, o.phase_sigma_rad), interval.dwell_sigma])
        rows = interval.rows.with_runs(
            np.array([column[run] for run in interval.run.tolist()], dtype=np.int64), len(run_ids),
            np.array([column[a] for a, _, _ in links], dtype=np.int64),
            np.array([column[b] for _, b, _ in links], dtype=np.int64),
            np.array([t for _, _, t in links], dtype=float),
        )
        sigma = interval.rows_sigma
        if n_links:
            sigma = np.concatenate([sigma, np.full(n_links, o.link_sigma_rad)])
        k = interval.k
        velocity_keys = [velocity_key(track, k), velocity_key(track, k + 1)] if n_dwells else []
        keys = [position_key(track, k), position_key(track, k + 1), *velocity_keys, *[offset_key(r) for r in run_ids]]
        return IntervalFactor(rows, keys, sigma, o.robust, o.robust_threshold), run_ids

    def initial_offsets(
        self, interval: Interval, factor: IntervalFactor, p_a: NDArray, p_b: NDArray, values: gtsam.Values
    ) -> None:
        """Initial offsets of the interval's new runs: the circular mean of what their reads
        leave after the distance along the predicted track."""
        if not interval.new_runs:
            return
        r = factor.read_residuals(p_a, p_b, np.zeros(factor.rows.n_offsets))
        for run in interval.new_runs:
            values.insert(offset_key(run), circular_mean(r[interval.run == run], self.wrap_rad))

    def motion_factor(self, track: int, k: int) -> gtsam.NonlinearFactor:
        """White-noise-acceleration prior between states k and k+1 (GTSAM's WNOA factor), with
        the PSD the reads' measured density calls for."""
        t, stamp = self.clock.t, self.clock.stamp
        sparse = self.pattern is not None and not self.pattern.several_per_dwell
        return self._wnoa(
            gtsam.StateData(position_key(track, k), velocity_key(track, k), stamp(t(k))),
            gtsam.StateData(position_key(track, k + 1), velocity_key(track, k + 1), stamp(t(k + 1))),
            self._q_sparse if sparse else self._q,
        )

    def height_prior(self, key: int) -> gtsam.NonlinearFactor:
        """Point3 states: the tag's height about its plane (``height_sigma_m``), x and y free."""
        return gtsam.PriorFactorPoint3(key, np.array([0.0, 0.0, self.plane.plane_z]), self._height_noise)
