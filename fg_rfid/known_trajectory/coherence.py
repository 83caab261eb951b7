"""Seeds for the factor graph: where the reads' phases agree (phase coherence).

Two searches, both with the channel offsets eliminated analytically (the offset that maximises
a channel's coherence makes its term the modulus of its phasor sum):

- :func:`coherence_grid` over the setup's ``area``, for an antenna of unknown boresight (a
  rail): ``area`` names the side of a straight aperture.
- :func:`beam_search` where the poses carry the boresight (a robot): a grid in the frame of the
  strongest read's antenna (across its boresight and along it, at a few heights when these are
  observable), each read weighed by its amplitude (``10^(rssi/20)``, relative to the port's
  strongest) and by a cosine beam at the candidate point, so that a point behind the antenna
  (the mirror side of a pass) gets no weight from the reads that faced away from it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import fg_rfid._numba_cache  # noqa: F401 - the compiled kernels' cache folder, set before they are decorated
from numpy.typing import NDArray
from scipy.ndimage import maximum_filter

from fg_rfid.known_trajectory.looks import Looks
from fg_rfid.known_trajectory.track import AntennaTrack
from fg_rfid.signal import TWO_PI

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Grid-point x cell products evaluated per block of the coherence search (~100 MB).
GRID_BLOCK_CELLS = 4_000_000
#: Upper bound on grid points; a larger area is searched on a coarser grid.
MAX_GRID_POINTS = 250_000
#: Strongest reads whose boresight frames the beam search.
STRONGEST_READS = 5
#: Coarse local maxima of the beam search refined per peak asked for.
RANGE_CANDIDATES_PER_PEAK = 4



def coherence_grid(looks: Looks, area: dict[str, float], step_m: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Phase coherence ``sum_c |sum_b S_b exp(-j k_b d_b)|`` on a grid over ``area``.

    ``S_b`` is a cell's phasor sum; maximising ``sum_c Re(exp(-j o_c) sum_b ...)`` over the
    channel offsets ``o_c`` gives the modulus, so the offsets drop out.

    Returns:
        ``(gx, gy, cost)``: the grid axes and the cost, shape ``(len(gx), len(gy))``.
    """
    width = float(area["x_max"]) - float(area["x_min"])
    height = float(area["y_max"]) - float(area["y_min"])
    step = max(step_m, np.sqrt(width * height / MAX_GRID_POINTS))
    gx = np.arange(float(area["x_min"]), float(area["x_max"]) + 0.5 * step, step)
    gy = np.arange(float(area["y_min"]), float(area["y_max"]) + 0.5 * step, step)
    X, Y = np.meshgrid(gx, gy, indexing="ij")
    points = np.column_stack([X.ravel(), Y.ravel()])
    a = looks.cell_antenna_xyz
    one_hot = (looks.cell_channel[:, None] == np.arange(len(looks.channels))[None, :]).astype(complex)
    dz2 = (looks.tag_z_m - a[:, 2]) ** 2
    cost = np.empty(points.shape[0])
    block = max(1, GRID_BLOCK_CELLS // looks.n_cells)
    for start in range(0, points.shape[0], block):
        p = points[start : start + block]
        d = np.sqrt((p[:, 0:1] - a[None, :, 0]) ** 2 + (p[:, 1:2] - a[None, :, 1]) ** 2 + dz2)
        terms = looks.cell_phasor[None, :] * np.exp(-1j * looks.cell_wavenumber[None, :] * d)
        cost[start : start + block] = np.abs(terms @ one_hot).sum(axis=1)
    return gx, gy, cost.reshape(X.shape)


def coherence_peaks(gx: FloatArray, gy: FloatArray, cost: FloatArray, n: int, window_m: float) -> list[FloatArray]:
    """The ``n`` highest local maxima of a coherence grid, each the highest within ``window_m``."""
    step = gx[1] - gx[0] if gx.size > 1 else window_m
    size = max(3, int(round(window_m / step)) | 1)
    is_peak = cost == maximum_filter(cost, size=size, mode="nearest")
    idx = np.flatnonzero(is_peak.ravel())
    idx = idx[np.argsort(-cost.ravel()[idx])][:n]
    i, j = np.unravel_index(idx, cost.shape)
    return [np.array([gx[a], gy[b]]) for a, b in zip(i, j)]



def beam_gain(cos_off_boresight: FloatArray, half_width_rad: float) -> FloatArray:
    """The beam's amplitude gain: 1 on boresight, falling linearly in the cosine of the angle off
    boresight to 0 at ``half_width_rad`` and beyond (a cosine taper, with no arctangent per point)."""
    floor = np.cos(half_width_rad)
    return np.clip((cos_off_boresight - floor) / (1.0 - floor), 0.0, 1.0)


def strong_reads(rssi_dbm: FloatArray, port: IntArray, window_db: float) -> NDArray[np.bool_]:
    """Reads within ``window_db`` of their port's strongest read (all reads where RSSI is missing)."""
    keep = np.ones(rssi_dbm.size, dtype=bool)
    for p in np.unique(port):
        on = port == p
        r = rssi_dbm[on]
        if np.any(np.isfinite(r)):
            keep[on] = ~np.isfinite(r) | (r >= np.nanmax(r) - window_db)
    return keep


def read_amplitude(rssi_dbm: FloatArray, port: IntArray) -> FloatArray:
    """``10^((rssi - strongest of the port) / 20)``, 1 where RSSI is missing."""
    out = np.ones(rssi_dbm.size)
    for p in np.unique(port):
        on = (port == p) & np.isfinite(rssi_dbm)
        if np.any(on):
            out[on] = 10.0 ** ((rssi_dbm[on] - np.max(rssi_dbm[on])) / 20.0)
    return out


@njit(cache=True, fastmath=True)
def _beam_coherence(
    points: FloatArray, phasor_re: FloatArray, phasor_im: FloatArray, wavenumber: FloatArray, channel: IntArray,
    n_channels: int, xyz: FloatArray, boresight_x: FloatArray, boresight_y: FloatArray, floor: float,
) -> FloatArray:
    # One fused loop: a read whose beam misses the point (gain 0) costs a dot product, not a
    # complex exponential. The phase is reduced modulo 2 pi in double precision and its cosine
    # and sine taken in single precision (1e-7 rad: far below the phase noise, and the search
    # only ranks points), which halves the cost of the trigonometry.
    out = np.empty(points.shape[0])
    sum_re = np.empty(n_channels)
    sum_im = np.empty(n_channels)
    scale = 1.0 / (1.0 - floor)
    for q in range(points.shape[0]):
        sum_re[:] = 0.0
        sum_im[:] = 0.0
        for i in range(xyz.shape[0]):
            dx = points[q, 0] - xyz[i, 0]
            dy = points[q, 1] - xyz[i, 1]
            horizontal2 = dx * dx + dy * dy
            cos_off = (dx * boresight_x[i] + dy * boresight_y[i]) / max(math.sqrt(horizontal2), 1e-9)
            gain = min((cos_off - floor) * scale, 1.0)
            if gain <= 0.0:
                continue
            dz = points[q, 2] - xyz[i, 2]
            angle = wavenumber[i] * math.sqrt(horizontal2 + dz * dz)
            reduced = np.float32(angle - TWO_PI * math.floor(angle / TWO_PI))
            # gain * z_i * exp(-j angle)
            c, s = gain * math.cos(reduced), -gain * math.sin(reduced)
            k = channel[i]
            sum_re[k] += phasor_re[i] * c - phasor_im[i] * s
            sum_im[k] += phasor_re[i] * s + phasor_im[i] * c
        total = 0.0
        for k in range(n_channels):
            total += math.sqrt(sum_re[k] * sum_re[k] + sum_im[k] * sum_im[k])
        out[q] = total
    return out


def beam_coherence(
    points: FloatArray,
    phasor: NDArray[np.complex128],
    wavenumber: FloatArray,
    channel: IntArray,
    n_channels: int,
    track: AntennaTrack,
    half_width_rad: float,
) -> FloatArray:
    """``sum_c |sum_i w_i b_i(p) exp(-j k_i d_i(p)) z_i|`` at each of ``points`` ``(N, 3)``.

    ``phasor`` is each read's ``w_i exp(j phase_i)``; ``b_i`` the beam gain of read ``i``'s
    antenna towards ``p`` (:func:`beam_gain`).
    """
    return _beam_coherence(
        np.ascontiguousarray(points, dtype=float), np.ascontiguousarray(phasor.real, dtype=float),
        np.ascontiguousarray(phasor.imag, dtype=float), np.ascontiguousarray(wavenumber, dtype=float), np.ascontiguousarray(channel, dtype=np.int64), int(n_channels),
        np.ascontiguousarray(track.xyz, dtype=float), np.cos(track.boresight_rad), np.sin(track.boresight_rad),
        float(np.cos(half_width_rad)),
    )


def beam_search(
    phasor: NDArray[np.complex128],
    wavenumber: FloatArray,
    channel: IntArray,
    n_channels: int,
    track: AntennaTrack,
    *,
    half_width_rad: float,
    range_m: tuple[float, float],
    along_m: float,
    step_m: float,
    heights_m: FloatArray,
    n_peaks: int,
    window_m: float,
    range_coarsening: int = 3,
) -> list[FloatArray]:
    """The ``n_peaks`` best points ``(3,)`` of :func:`beam_coherence` in the strongest reads' beam.

    The grid lies in the frame of the strongest reads' antenna (their mean position and
    boresight): ``range_m`` along the boresight, ``+-along_m`` across it, at ``heights_m``;
    the peaks are local maxima within ``window_m`` of each other, at any height.

    Coarse to fine: the reads' bearings to a tag in the beam span up to twice the beam's half
    width across the boresight but only ``1 - cos(half width)`` along it, so the coherence's
    lobes are several times wider along the boresight than across it. The grid is first
    searched ``range_coarsening`` times coarser along the boresight (``step_m`` across), and
    each of the best ``RANGE_CANDIDATES_PER_PEAK * n_peaks`` local maxima is refined on the
    fine grid between its coarse neighbours.
    """
    strongest = np.argsort(-np.abs(phasor))[:STRONGEST_READS]
    origin = np.mean(track.xyz[strongest, :2], axis=0)
    facing = float(np.angle(np.exp(1j * track.boresight_rad[strongest]).sum()))
    forward = np.array([np.cos(facing), np.sin(facing)])
    left = np.array([-forward[1], forward[0]])

    def coherence_at(u: FloatArray, v: FloatArray, z: FloatArray) -> FloatArray:
        points = np.column_stack([origin[0] + u * forward[0] + v * left[0], origin[1] + u * forward[1] + v * left[1], z])
        return beam_coherence(points, phasor, wavenumber, channel, n_channels, track, half_width_rad)

    coarse = max(1, int(range_coarsening)) * step_m
    u = np.arange(range_m[0], range_m[1] + 0.5 * step_m, coarse)
    v = np.arange(-along_m, along_m + 0.5 * step_m, step_m)
    H, U, V = np.meshgrid(heights_m, u, v, indexing="ij")
    cost = coherence_at(U.ravel(), V.ravel(), H.ravel()).reshape(H.shape)
    size_u = max(3, int(round(window_m / coarse)) | 1)
    size_v = max(3, int(round(window_m / step_m)) | 1)
    is_peak = cost == maximum_filter(cost, size=(len(heights_m) * 2 + 1, size_u, size_v), mode="nearest")
    idx = np.flatnonzero(is_peak.ravel())
    idx = idx[np.argsort(-cost.ravel()[idx])][: RANGE_CANDIDATES_PER_PEAK * n_peaks]
    # Refine: every fine range step between the coarse neighbours, one fine step either side across.
    du = np.arange(1 - coarse / step_m, coarse / step_m - 0.5, 1.0) * step_m
    dv = np.array([-step_m, 0.0, step_m])
    DU, DV = (a.ravel() for a in np.meshgrid(du, dv, indexing="ij"))
    fine_u = (U.ravel()[idx, None] + DU[None, :]).ravel()
    fine_v = (V.ravel()[idx, None] + DV[None, :]).ravel()
    fine_z = np.repeat(H.ravel()[idx], DU.size)
    fine = coherence_at(fine_u, fine_v, fine_z).reshape(idx.size, DU.size)
    best = np.argmax(fine, axis=1)
    rows = np.arange(idx.size)
    refined = np.column_stack([fine_u.reshape(fine.shape)[rows, best], fine_v.reshape(fine.shape)[rows, best]])
    value, height = fine[rows, best], fine_z.reshape(fine.shape)[rows, best]
    peaks: list[int] = []
    for c in np.argsort(-value):
        # Two candidates refined onto one lobe are one peak.
        if all(np.max(np.abs(refined[c] - refined[p])) >= 0.5 * window_m for p in peaks):
            peaks.append(int(c))
        if len(peaks) == n_peaks:
            break
    return [np.array([*(origin + refined[c, 0] * forward + refined[c, 1] * left), height[c]]) for c in peaks]
