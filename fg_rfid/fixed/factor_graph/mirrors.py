"""Mirror images of the pairs' hyperbolas, told apart by the reads' signal strength.

Each pair's phase difference puts the tag on a hyperbola ([P2] eq. 9-10); two pairs' hyperbolas
cross at the tag and, in general, once more elsewhere in the area (a mirror image), where a
tag standing still fits the phase differences as well as at its true place. While the tag
walks, the motion model separates the two (the mirror's track is not a walk); while it stands,
nothing in the phase does where the offsets are unknown, and where they are known the range
they give (modulo half a wavelength) is lost in the centimetres a standing visitor sways.

The reads' RSSI does tell them apart: the backscattered power falls as ``d^-4`` (the radar
equation: one way to the tag and back), so the RSSI difference of two antennas is
``-40 log10(d_a / d_b)`` plus what their gains towards the tag add. A mirror image sits at other
distances (one near a pair's wall, say, when the tag stands in the room's middle): tens of
decibels apart in the stations' difference, where the gains and the shadowing of the reads
make a few. Each antenna's mean over the recent reads is compared: the tag's own gain (its
orientation, the body carrying it) cancels in the differences.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from numpy.typing import NDArray

from fg_rfid.geometry import Area, Geometry
from fg_rfid.recording.types import TagReads

#: Standard deviation of an antenna's mean RSSI (dB) about ``C - 40 log10 d``: its gain towards
#: the tag (a patch antenna loses 10 dB or more off boresight), the shadowing the reads average.
ANTENNA_SIGMA_DB = 5.0
#: The reads' RSSI kept, and the span a misfit looks at (seconds).
KEPT_S = 3.0
#: Fewest reads, and antennas, a misfit needs.
MIN_READS = 8
MIN_ANTENNAS = 3
#: Mirror candidates: points of a grid of this spacing whose distance differences to every pair
#: lie within ``MATCH_M`` of the track's, farther from it than ``MIRROR_DISTANCE_M``.
GRID_M = 0.05
MATCH_M = 0.02
MIRROR_DISTANCE_M = 0.5
#: Gauss-Newton steps from the grid onto the hyperbolas' crossings (each at most ``GRID_M``).
SOLVE_STEPS = 8
#: RSSI misfit lead (0.5 chi^2 units) a mirror needs over the track to re-seed it there.
MIRROR_MARGIN = 6.0
#: Places a mirror check solves (best RSSI misfits first).
MAX_MOVES = 4
#: How often a running track is checked (seconds).
CHECK_EVERY_S = 1.0
#: Places the RSSI alone proposes (``SignalStrength.likely_places``), from a grid this fine.
SIGNAL_PLACES = 2
SIGNAL_GRID_M = 0.25



class SignalStrength:
    """The tracked tag's latest reads' RSSI, and the misfit of a track to it.

    Args:
        geometry: the installation.
    """

    def __init__(self, geometry: Geometry):
        self.geometry = geometry
        self._antennas = {p: np.asarray(geometry.antenna_position(p), dtype=float) for p in geometry.antennas}
        self._reads: deque[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]] = deque()

    def add(self, reads: TagReads) -> None:
        """The tag's reads, in time order (those without RSSI are left out)."""
        known = np.isfinite(reads.rssi_dbm)
        if not np.any(known):
            return
        self._reads.append((reads.t_ns[known], reads.antenna[known], reads.rssi_dbm[known]))
        newest = int(reads.t_ns[known][-1])
        while self._reads and newest - int(self._reads[0][0][-1]) > KEPT_S * 1e9:
            self._reads.popleft()

    def misfit(self, times_ns: NDArray, positions: NDArray, plane_z: float,
               shift: NDArray | None = None) -> float | None:
        """``0.5 sum_a (m_a - mean m)^2 / ANTENNA_SIGMA_DB^2`` over the antennas read from
        ``times_ns[0]`` to ``times_ns[-1]``, ``m_a`` an antenna's mean of ``rssi + 40 log10 d_a``
        along the track through ``positions`` (x, y) at ``times_ns``, linear between them and
        moved by ``shift`` (the tag's unknown gain is the mean); ``None`` with too few reads."""
        found = self.misfits(times_ns, positions, plane_z, np.zeros((1, 2)) if shift is None else shift[None, :2])
        return None if found is None else float(found[0])

    def misfits(self, times_ns: NDArray, positions: NDArray, plane_z: float,
                shifts: NDArray) -> NDArray[np.float64] | None:
        """:meth:`misfit` of the track moved by each of ``shifts`` (m, 2), all at once."""
        if not self._reads:
            return None
        t = np.concatenate([r[0] for r in self._reads])
        port = np.concatenate([r[1] for r in self._reads])
        rssi = np.concatenate([r[2] for r in self._reads])
        times_ns = np.asarray(times_ns, dtype=float)
        inside = (t >= int(times_ns[0])) & (t <= int(times_ns[-1])) & np.isin(port, list(self._antennas))
        if np.count_nonzero(inside) < MIN_READS:
            return None
        t, port, rssi = t[inside], port[inside], rssi[inside]
        ports, inverse = np.unique(port, return_inverse=True)
        if ports.size < MIN_ANTENNAS:
            return None
        xy = np.column_stack([np.interp(t, times_ns, positions[:, i]) for i in range(2)])
        antenna = np.array([self._antennas[int(p)] for p in ports])[inverse]
        gap = xy[None, :, :] + np.asarray(shifts, dtype=float)[:, None, :] - antenna[None, :, :2]
        distance = np.sqrt(np.sum(gap * gap, axis=2) + (plane_z - antenna[None, :, 2]) ** 2)
        level = rssi[None, :] + 40.0 * np.log10(np.maximum(distance, 0.05))
        # each antenna's mean level, for every shift: one matrix product with the reads' one-hot antennas
        one_hot = np.zeros((t.size, ports.size))
        one_hot[np.arange(t.size), inverse] = 1.0
        means = (level @ one_hot) / one_hot.sum(axis=0)[None, :]
        return 0.5 * np.sum((means - means.mean(axis=1, keepdims=True)) ** 2, axis=1) / ANTENNA_SIGMA_DB**2

    def likely_places(self, times_ns: NDArray, positions: NDArray, plane_z: float, area: Area
                      ) -> list[NDArray[np.float64]]:
        """Where the RSSI puts the track's newest position: the ``SIGNAL_PLACES`` points of a
        grid over the area (``SIGNAL_GRID_M``) whose rigid moves of the track fit the RSSI
        best, at least ``MIRROR_DISTANCE_M`` apart, best first. The phase alone cannot reach a
        tag whose pair differences multipath has bent by a radian or more (the hyperbolas of
        some other wrap then fit them best); its signal strength still fits only near it."""
        axes = [np.arange(lo, hi + 1e-9, SIGNAL_GRID_M) for lo, hi in ((area.x_min, area.x_max), (area.y_min, area.y_max))]
        grid = np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 2)
        found = self.misfits(times_ns, positions, plane_z, grid - positions[-1, :2])
        if found is None:
            return []
        order = np.argsort(found, kind="stable")
        out: list[NDArray[np.float64]] = []
        for i in order.tolist():
            if all(np.hypot(*(grid[i] - p)) > MIRROR_DISTANCE_M for p in out):
                out.append(grid[i])
                if len(out) == SIGNAL_PLACES:
                    break
        return out


def distinct_places(xy: NDArray[np.float64], places: list[NDArray[np.float64]]) -> list[NDArray[np.float64]]:
    """The ``places`` farther than ``MIRROR_DISTANCE_M`` from ``xy`` and from the places kept
    before them (in their order)."""
    out: list[NDArray[np.float64]] = []
    for place in places:
        if np.hypot(*(place - xy)) > MIRROR_DISTANCE_M and all(np.hypot(*(place - p)) > MIRROR_DISTANCE_M for p in out):
            out.append(place)
    return out


def mirror_candidates(geometry: Geometry, xy: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """The places in the area whose distance differences to every pair are ``xy``'s (within
    ``MATCH_M``: the grid's points, moved onto the hyperbolas' crossings), farther than
    ``MIRROR_DISTANCE_M`` from it and from each other, best first."""
    area = geometry.area
    axes = [np.arange(lo, hi + 1e-9, GRID_M) for lo, hi in ((area.x_min, area.x_max), (area.y_min, area.y_max))]
    grid = np.stack(np.meshgrid(*axes), axis=-1).reshape(-1, 2)
    target = geometry.distance_differences(np.array([xy[0]]), np.array([xy[1]]))[0]
    gap = np.abs(geometry.distance_differences(grid[:, 0], grid[:, 1]) - target[None, :]).max(axis=1)
    far = np.hypot(grid[:, 0] - xy[0], grid[:, 1] - xy[1]) > MIRROR_DISTANCE_M
    near = far & (gap < MATCH_M)
    starts = grid[near][np.argsort(gap[near], kind="stable")]
    places, misses = _solve(geometry, starts, target)
    return distinct_places(xy, [places[i] for i in np.argsort(misses, kind="stable").tolist() if misses[i] < MATCH_M])


def _solve(geometry: Geometry, starts: NDArray[np.float64], target: NDArray[np.float64]
           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gauss-Newton from each start on ``dd(x, y) = target`` ([P2] eq. 9-10), held in the area:
    the crossings of the hyperbolas near the starts (a pair's hyperbolas bend sharply by its
    wall, where a grid point is centimetres of distance difference off), and each one's
    largest miss."""
    area, h = geometry.area, 1e-5
    q = starts.copy()
    for _ in range(SOLVE_STEPS):
        r = geometry.distance_differences(q[:, 0], q[:, 1]) - target[None, :]
        jx = (geometry.distance_differences(q[:, 0] + h, q[:, 1]) - r - target[None, :]) / h
        jy = (geometry.distance_differences(q[:, 0], q[:, 1] + h) - r - target[None, :]) / h
        a, b, c = (jx * jx).sum(1), (jx * jy).sum(1), (jy * jy).sum(1)
        gx, gy = (jx * r).sum(1), (jy * r).sum(1)
        mu = 1e-6 * (a + c) + 1e-12  # damped where the two hyperbolas run nearly parallel
        det = (a + mu) * (c + mu) - b * b
        step = np.column_stack([(c + mu) * gx - b * gy, (a + mu) * gy - b * gx]) / det[:, None]
        q = np.clip(q - np.clip(step, -GRID_M, GRID_M), [area.x_min, area.y_min], [area.x_max, area.y_max])
    miss = np.abs(geometry.distance_differences(q[:, 0], q[:, 1]) - target[None, :]).max(axis=1)
    return q, miss
