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

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import maximum_filter

from fg_rfid.known_trajectory.looks import Looks
from fg_rfid.known_trajectory.track import AntennaTrack

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Grid-point x cell products evaluated per block of the coherence search (~100 MB).
GRID_BLOCK_CELLS = 4_000_000
#: Upper bound on grid points; a larger area is searched on a coarser grid.
MAX_GRID_POINTS = 250_000
#: Strongest reads whose boresight frames the beam search.
STRONGEST_READS = 5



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
    antenna towards ``p``.
    """
    a = track.xyz
    bx, by = np.cos(track.boresight_rad), np.sin(track.boresight_rad)
    one_hot = (channel[:, None] == np.arange(n_channels)[None, :]).astype(complex)
    out = np.empty(points.shape[0])
    block = max(1, GRID_BLOCK_CELLS // max(1, a.shape[0]))
    for start in range(0, points.shape[0], block):
        p = points[start : start + block]
        dx = p[:, 0:1] - a[None, :, 0]
        dy = p[:, 1:2] - a[None, :, 1]
        d = np.sqrt(dx**2 + dy**2 + (p[:, 2:3] - a[None, :, 2]) ** 2)
        cos_off = (dx * bx[None, :] + dy * by[None, :]) / np.maximum(np.hypot(dx, dy), 1e-9)
        terms = beam_gain(cos_off, half_width_rad) * phasor[None, :] * np.exp(-1j * wavenumber[None, :] * d)
        out[start : start + block] = np.abs(terms @ one_hot).sum(axis=1)
    return out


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
) -> list[FloatArray]:
    """The ``n_peaks`` best points ``(3,)`` of :func:`beam_coherence` in the strongest reads' beam.

    The grid lies in the frame of the strongest reads' antenna (their mean position and
    boresight): ``range_m`` along the boresight, ``+-along_m`` across it, at ``heights_m``;
    the peaks are local maxima within ``window_m`` of each other, at any height.
    """
    strongest = np.argsort(-np.abs(phasor))[:STRONGEST_READS]
    origin = np.mean(track.xyz[strongest, :2], axis=0)
    facing = float(np.angle(np.exp(1j * track.boresight_rad[strongest]).sum()))
    forward = np.array([np.cos(facing), np.sin(facing)])
    left = np.array([-forward[1], forward[0]])
    u = np.arange(range_m[0], range_m[1] + 0.5 * step_m, step_m)
    v = np.arange(-along_m, along_m + 0.5 * step_m, step_m)
    U, V = np.meshgrid(u, v, indexing="ij")
    plane = origin[None, :] + U.reshape(-1, 1) * forward[None, :] + V.reshape(-1, 1) * left[None, :]
    levels = []
    for z in heights_m:
        points = np.column_stack([plane, np.full(plane.shape[0], z)])
        levels.append(beam_coherence(points, phasor, wavenumber, channel, n_channels, track, half_width_rad))
    cost = np.stack(levels).reshape(len(heights_m), u.size, v.size)
    size = max(3, int(round(window_m / step_m)) | 1)
    is_peak = cost == maximum_filter(cost, size=(len(heights_m) * 2 + 1, size, size), mode="nearest")
    idx = np.flatnonzero(is_peak.ravel())
    idx = idx[np.argsort(-cost.ravel()[idx])][:n_peaks]
    h, i, j = np.unravel_index(idx, cost.shape)
    return [np.array([*(origin + u[a] * forward + v[b] * left), heights_m[c]]) for c, a, b in zip(h, i, j)]
