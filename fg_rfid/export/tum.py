"""Trajectories in the TUM format, which trajectory scorers read (``evo_ape tum truth.tum est.tum``).

One pose per line, ``timestamp x y z qx qy qz qw``: the timestamp in seconds (the recording's
``t_ns`` divided by 1e9), the position in metres, the orientation a unit quaternion. A tag has
no orientation, so every pose carries the identity rotation.

Scorers pair an estimate with the truth pose closest in time (``evo`` within 10 ms by
default), and a tracker's states rarely fall on the truth's samples, so the truth is written
resampled on a grid of :data:`TRUTH_RATE_HZ` (linear between its samples, which a walking
tag's 20 Hz truth allows to a few millimetres), unless asked for as recorded.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from fg_rfid.errors import ExportError, RecordingError
from fg_rfid.estimate import TrackResult
from fg_rfid.export import TRUTH_RATE_HZ
from fg_rfid.recording import open_recording



def write_tum(path: str | os.PathLike[str], t_ns: ArrayLike, xyz: ArrayLike) -> int:
    """Writes the poses ``(t_ns[i], xyz[i])`` as a TUM file; returns how many.

    Raises:
        ExportError: the file cannot be written, or the arrays do not match.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    xyz = np.asarray(xyz, dtype=float).reshape(-1, 3)
    if t.size != len(xyz):
        raise ExportError(f"{t.size} timestamps for {len(xyz)} positions")
    path = Path(path)
    # seconds with nanosecond digits: integer division keeps them exact
    lines = [f"{ti // 1_000_000_000}.{ti % 1_000_000_000:09d} {x:.6f} {y:.6f} {z:.6f} 0 0 0 1\n" for ti, (x, y, z) in zip(t.tolist(), xyz)]
    try:
        if path.parent != Path(""):
            path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(lines), encoding="ascii")
    except OSError as exc:
        raise ExportError(f"cannot write {path}: {exc.strerror or exc}") from None
    return len(lines)


def write_track_tum(path: str | os.PathLike[str], result: TrackResult, height_m: float = 0.0) -> int:
    """Writes a track's positions as a TUM file; ``z`` is the tracker's or else ``height_m``.

    Raises:
        ExportError: the file cannot be written.
    """
    t = [p.t_ns for p in result.positions]
    xyz = [(p.x, p.y, height_m if p.z is None else p.z) for p in result.positions]
    return write_tum(path, t, xyz)


def _file_name(epc: str) -> str:
    return re.sub(r"[^0-9A-Za-z]", "_", epc) + ".tum"


def resample(t_ns: np.ndarray, xyz: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """``(t_ns, xyz)`` on a grid of ``rate_hz`` from the first sample to the last, linear between
    samples; a single sample (a static tag) stays as it is."""
    if t_ns.size < 2:
        return t_ns, xyz
    grid = np.arange(int(t_ns[0]), int(t_ns[-1]) + 1, int(round(1e9 / rate_hz)), dtype=np.int64)
    return grid, np.stack([np.interp(grid, t_ns, xyz[:, k]) for k in range(3)], axis=1)


def export_truth_tum(path: str | os.PathLike[str], out_dir: str | os.PathLike[str],
                     rate_hz: float | None = TRUTH_RATE_HZ) -> dict[str, str]:
    """Writes the ``/truth/tag_position`` track of every EPC of a recording as ``<EPC>.tum`` in ``out_dir``.

    Args:
        path: the recording.
        out_dir: the folder to write into (created if needed).
        rate_hz: resample the truth at this rate (see the module doc); ``None``: as recorded.

    Returns:
        EPC -> the file written.

    Raises:
        RecordingError: the recording is unreadable or holds no ``/truth/tag_position``.
        ExportError: a file cannot be written, or ``rate_hz`` is not positive.
    """
    if rate_hz is not None and not (rate_hz > 0 and np.isfinite(rate_hz)):
        raise ExportError(f"the truth's rate must be a positive number of hertz, not {rate_hz!r}")
    recording = open_recording(path)
    truth = recording.truth_tag_positions()
    if len(truth) == 0:
        raise RecordingError(f"{recording.path} holds no /truth/tag_position messages: there is no truth to export")
    out = Path(out_dir)
    written: dict[str, str] = {}
    epcs = truth.epc.astype(str)
    for epc in sorted(set(epcs.tolist())):
        mine = truth.select(epcs == epc)
        t, xyz = mine.t_ns.astype(np.int64), np.stack([mine.x, mine.y, mine.z], axis=1)
        if rate_hz is not None:
            t, xyz = resample(t, xyz, rate_hz)
        file = out / _file_name(epc)
        write_tum(file, t, xyz)
        written[epc] = str(file)
    return written
