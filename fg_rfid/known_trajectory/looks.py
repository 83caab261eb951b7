"""The reads of one tag, put against their antenna and grouped for the factor graph.

A *look* is what one antenna port saw from one place along the path (one knot of the
multipath process), on every channel; a *cell* is one channel of one look. A cell enters the
graph as the circular mean of its reads' residuals (``fg_rfid.known_trajectory.graph``).

Phase is scaled to a 2 pi wrap: a pi-ambiguous reader's phase is doubled, and its wavenumber
with it, so ``exp(j 2 phase)`` no longer carries the pi ambiguity and the factors see one
convention. The residual against the known motion's range, ``2 phase - 2 k d(t)``, is then
wrapped: that *is* unwrapping with the known motion, and it stays right however far the
antenna moved between two reads of a channel.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import EstimationError
from fg_rfid.known_trajectory.track import AntennaTrack, antenna_track
from fg_rfid.recording import DevicePoses, TagReads
from fg_rfid.signal import TWO_PI, wavelength_m

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

NO_READ_IN_SPAN = (
    "none of the tag's reads lies within the time span of /device/pose: the antenna position of every read is unknown"
)


@dataclass
class Looks:
    """The reads, grouped for the factor graph: looks (one per knot) made of cells.

    ``phase`` and ``wavenumber`` are scaled to a 2 pi wrap (a pi-ambiguous reader's phase is
    doubled, and its wavenumber with it), so the factors see one convention.
    """

    read_phase: FloatArray  # (n,) each read's phase, scaled to a 2 pi wrap
    read_wavenumber: FloatArray  # (n,) its round-trip wavenumber, scaled with it
    read_antenna_xyz: FloatArray  # (n, 3) its antenna's phase centre
    read_cell: IntArray  # (n,) its cell
    cell_look: IntArray  # (C,) look (= knot) of every cell, non-decreasing: a look's cells are one run
    cell_size: FloatArray  # (C,) reads in every cell
    cell_channel: IntArray  # (C,) channel of every cell, all looks
    cell_phasor: NDArray[np.complex128]  # (C,) sum of exp(j phase) over the cell's reads
    cell_wavenumber: FloatArray  # (C,)
    cell_antenna_xyz: FloatArray  # (C, 3) mean antenna position of the cell
    knot_port: IntArray  # (J,) antenna port of each knot (= look)
    knot_s: FloatArray  # (J,) mean path length of each knot's reads
    channels: list[tuple[int, float]]  # (port, frequency_hz) of each channel
    n_reads: int
    tag_z_m: float
    aperture_m: float
    height_span_m: float  # spread of the antennas' heights over the reads

    @property
    def n_cells(self) -> int:
        return int(self.cell_channel.size)

    @property
    def n_looks(self) -> int:
        return int(self.knot_s.size)

    @property
    def look_start(self) -> IntArray:
        """``(J + 1,)``: look ``j``'s cells are ``look_start[j] : look_start[j + 1]``."""
        return np.searchsorted(self.cell_look, np.arange(self.n_looks + 1)).astype(np.int64)


def usable_reads(
    reads: TagReads, poses: DevicePoses, antennas: list[dict[str, Any]] | None = None
) -> tuple[TagReads, AntennaTrack]:
    """The reads whose antenna position is known, with their :class:`AntennaTrack`.

    Raises:
        EstimationError: no reads, no poses, or no read within the poses' time span.
    """
    if len(reads) == 0:
        raise EstimationError("no reads of the tag: nothing to locate it from")
    if len(poses) == 0:
        raise EstimationError("the recording has no /device/pose: the antenna trajectory is unknown")
    usable = (reads.t_ns >= poses.t_ns[0]) & (reads.t_ns <= poses.t_ns[-1]) & np.isfinite(reads.phase_rad)
    usable &= np.isfinite(reads.frequency_hz) & (reads.frequency_hz > 0)
    if not np.any(usable):
        raise EstimationError(NO_READ_IN_SPAN)
    r = reads.select(usable)
    return r, antenna_track(r, poses, antennas)


def scaled_phase(reads: TagReads, phase_wrap_rad: float) -> tuple[FloatArray, FloatArray]:
    """``(phase, round-trip wavenumber)`` scaled to a 2 pi wrap (see the module docstring)."""
    scale = TWO_PI / phase_wrap_rad
    return reads.phase_rad * scale, scale * 4.0 * np.pi / wavelength_m(reads.frequency_hz)


def group_looks(
    r: TagReads,
    track: AntennaTrack,
    phase_wrap_rad: float = TWO_PI,
    knot_spacing_m: float = 0.02,
    tag_z_m: float | None = None,
) -> Looks:
    """Groups reads (all with a known antenna, :func:`usable_reads`) into looks and cells.

    Raises:
        EstimationError: the antenna hardly moved while reading (no aperture to locate from).
    """
    if len(r) == 0:
        raise EstimationError("no reads of the tag are left to locate it from")
    antenna_xyz, path_s = track.xyz, track.path_s
    extent = float(np.max(np.ptp(antenna_xyz, axis=0)))
    shortest = float(np.min(wavelength_m(r.frequency_hz)))
    if extent < shortest / 2:
        raise EstimationError(
            f"the antenna moved only {extent:.3f} m while reading the tag; locating it needs an aperture "
            f"of at least half a wavelength ({shortest / 2:.2f} m)"
        )
    phase, k = scaled_phase(r, phase_wrap_rad)
    chan_keys, channel = np.unique(
        np.column_stack([r.antenna, np.round(r.frequency_hz).astype(np.int64)]), axis=0, return_inverse=True
    )
    channel = channel.ravel()
    knot_index = np.round(path_s / knot_spacing_m).astype(np.int64)
    knot_keys, knot = np.unique(np.column_stack([r.antenna, knot_index]), axis=0, return_inverse=True)
    knot = knot.ravel()
    n_knots = knot_keys.shape[0]
    # Cells are numbered knot-major, so each look's cells are one contiguous run.
    cell_keys, cell = np.unique(np.column_stack([knot, channel]), axis=0, return_inverse=True)
    cell = cell.ravel()
    n_cells = cell_keys.shape[0]
    size = np.bincount(cell, minlength=n_cells).astype(float)
    z = tag_z_m if tag_z_m is not None else float(np.mean(antenna_xyz[:, 2]))

    def cell_mean(values: FloatArray) -> FloatArray:
        return np.bincount(cell, values, n_cells) / size

    return Looks(
        read_phase=phase,
        read_wavenumber=k,
        read_antenna_xyz=antenna_xyz,
        read_cell=cell,
        cell_look=cell_keys[:, 0].astype(np.int64),
        cell_size=size,
        cell_channel=cell_keys[:, 1].astype(np.int64),
        cell_phasor=np.bincount(cell, np.cos(phase), n_cells) + 1j * np.bincount(cell, np.sin(phase), n_cells),
        cell_wavenumber=cell_mean(k),
        cell_antenna_xyz=np.column_stack([cell_mean(antenna_xyz[:, i]) for i in range(3)]),
        knot_port=knot_keys[:, 0].astype(np.int64),
        knot_s=np.bincount(knot, path_s, n_knots) / np.bincount(knot, minlength=n_knots),
        channels=[(int(p), float(f)) for p, f in chan_keys],
        n_reads=int(r.t_ns.size),
        tag_z_m=z,
        aperture_m=extent,
        height_span_m=float(np.ptp(antenna_xyz[:, 2])),
    )
