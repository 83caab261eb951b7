"""IMU logs (CSV) to ``/imu/yaw``: yaw as logged, or yaw from a Madgwick filter.

Columns (names matched ignoring case and punctuation):

- time: ``t_ns``, ``t_us``, ``t_ms``, ``t_s`` or ``t`` (seconds); ``time...`` and
  ``timestamp...`` likewise; ISO 8601 text is read as a datetime. It must be the reader's clock
  (see :mod:`fg_rfid.importers.timebase`).
- yaw as logged: ``yaw_rad`` or ``yaw`` (radians), or ``yaw_deg`` (degrees), counter-clockwise
  positive about z up. Written as given (any zero, possibly wrapped, as the contract allows).
- raw samples otherwise: gyroscope ``gx, gy, gz`` (rad/s), accelerometer ``ax, ay, az``
  (m/s^2; only its direction matters) and optionally magnetometer ``mx, my, mz`` (any unit).
  Body frame right-handed with z up through the screen, so a device lying flat reads
  ``az = +g`` and turning it counter-clockwise gives ``gz > 0``.

Raw samples go through ``ahrs.filters.Madgwick`` (Madgwick 2010, "An efficient orientation
filter for inertial and inertial/magnetic sensor arrays"): MARG updates with a magnetometer,
IMU updates (gyroscope and gravity; yaw then drifts with the gyro bias) without one. The
filter starts from the orientation the first sample's accelerometer (and magnetometer) give,
and each step integrates over the actual interval to the previous sample; the nominal rate
passed to the filter is the median sample rate. Yaw is the heading of the orientation
quaternion ``q = (w, x, y, z)``::

    yaw = atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))

Cost: about 70 us per sample (the filter steps are Python), 7 s for 100 000 samples.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

import fg_rfid.importers.rows as R
from fg_rfid.errors import ImportFormatError, RowRejected
from fg_rfid.importers.report import Flag
from fg_rfid.importers.text_files import CsvTable, find_column
from fg_rfid.importers.timebase import find_time_column, parse_time_ns

_YAW_COLUMNS = (("yaw_rad", "rad"), ("yaw", "rad"), ("yaw_deg", "deg"))
_AXES = "xyz"
_GYRO = tuple((f"g{a}", f"gyr_{a}", f"gyro_{a}") for a in _AXES)
_ACC = tuple((f"a{a}", f"acc_{a}", f"accel_{a}") for a in _AXES)
_MAG = tuple((f"m{a}", f"mag_{a}") for a in _AXES)
#: ahrs' default filter gains (beta in Madgwick 2010, eq. 33).
MADGWICK_GAIN_IMU = 0.033
MADGWICK_GAIN_MARG = 0.041
#: An interval this many times the median is flagged: the filter bridges it with one step.
GAP_FACTOR = 5.0


@dataclass(slots=True)
class ImuSample:
    """One IMU row: ``values`` is ``(yaw_rad,)``, or gyro + accelerometer (+ magnetometer)."""

    line: int | None
    t_ns: int
    values: tuple[float, ...]


@dataclass
class ImuLog:
    """A parsed IMU log; ``kind`` is ``yaw``, ``marg`` (9 axes) or ``imu`` (6 axes)."""

    parsed: R.ParsedInput
    kind: str

    def yaw_messages(self) -> list[dict[str, Any]]:
        """``/imu/yaw`` messages, in time order (call once the time base is settled)."""
        samples = sorted(self.parsed.rows, key=lambda s: s.t_ns)
        if not samples:
            return []
        if self.kind == "yaw":
            return [{"t_ns": s.t_ns, "yaw_rad": s.values[0]} for s in samples]
        yaw = madgwick_yaw(
            np.array([s.t_ns for s in samples], dtype=np.int64),
            np.array([s.values for s in samples], dtype=float),
        )
        self._flag_gaps(samples)
        return [{"t_ns": s.t_ns, "yaw_rad": float(y)} for s, y in zip(samples, yaw)]

    def _flag_gaps(self, samples: list[ImuSample]) -> None:
        if len(samples) < 3:
            return
        dt = np.diff([s.t_ns for s in samples])
        median = float(np.median(dt))
        gaps = [samples[k + 1] for k in np.flatnonzero(dt > GAP_FACTOR * max(median, 1.0))]
        if gaps:
            self.parsed.flags.append(
                Flag(
                    "imu_gaps",
                    f"{self.parsed.name}: {len(gaps)} gaps longer than {GAP_FACTOR:g} sample intervals; "
                    "the filter bridges each with one step",
                    len(gaps),
                    [(self.parsed.name, s.line) for s in gaps],
                )
            )


def read_imu(path: str | os.PathLike[str]) -> ImuLog:
    """Parses an IMU CSV (see the module docstring).

    Raises:
        ImportFormatError: unreadable, or no time column with yaw or gyro + accelerometer columns.
    """
    table = CsvTable(
        path,
        "IMU",
        lambda cells: find_time_column(cells) is not None,
        expected="a time column (t, t_ns, ...)",
    )
    time_index, time_unit = find_time_column(table.header)  # type: ignore[misc]
    columns: list[tuple[int, str]] = []
    for name, unit in _YAW_COLUMNS:
        i = find_column(table.header, name)
        if i is not None:
            columns, kind = [(i, unit)], "yaw"
            break
    else:
        gyro = [find_column(table.header, *aliases) for aliases in _GYRO]
        acc = [find_column(table.header, *aliases) for aliases in _ACC]
        mag = [find_column(table.header, *aliases) for aliases in _MAG]
        if None in gyro or None in acc:
            raise ImportFormatError(
                f"{path}: the IMU log has neither a yaw column (yaw_rad, yaw_deg) nor gyroscope and "
                f"accelerometer columns (gx, gy, gz, ax, ay, az); columns: {', '.join(table.header)}"
            )
        kind = "imu" if None in mag else "marg"
        used = gyro + acc + ([] if kind == "imu" else mag)
        columns = [(i, "") for i in used]  # type: ignore[misc]
    parsed = R.ParsedInput(str(path))
    for line, cells in table.rows():
        parsed.rows_in += 1
        try:
            cells = R.row_cells(table, cells)
            t_ns = parse_time_ns(cells[time_index], time_unit)
            values = tuple(_value(cells[i], unit) for i, unit in columns)
            parsed.rows.append(ImuSample(line, t_ns, values))
        except RowRejected as exc:
            parsed.reject(line, exc)
    parsed.skipped = table.skipped
    return ImuLog(parsed, kind)


def _value(cell: str, unit: str) -> float:
    if R.is_missing(cell):
        raise RowRejected("IMU value missing")
    number = R.as_number(cell, "IMU value")
    return math.radians(number) if unit == "deg" else number


def quaternion_yaw(q: np.ndarray) -> np.ndarray:
    """Heading (rad, counter-clockwise about z) of quaternions ``(..., 4)`` as ``w, x, y, z``."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def madgwick_yaw(t_ns: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Yaw from a Madgwick filter over gyro + accelerometer (+ magnetometer) samples.

    Args:
        t_ns: sample times, sorted.
        samples: ``(n, 6)`` as ``gx gy gz ax ay az`` or ``(n, 9)`` with ``mx my mz`` after.

    Returns:
        Yaw in radians, ``(-pi, pi]``, one per sample.
    """
    from ahrs.common.orientation import acc2q, ecompass
    from ahrs.filters import Madgwick

    n = len(t_ns)
    if n == 0:
        return np.empty(0)
    dt = np.diff(t_ns).astype(float) * 1e-9
    positive = dt[dt > 0]
    rate = 1.0 / float(np.median(positive)) if positive.size else 100.0
    gyr, acc = samples[:, 0:3], samples[:, 3:6]
    mag = samples[:, 6:9] if samples.shape[1] == 9 else None
    filt = Madgwick(frequency=rate, gain=MADGWICK_GAIN_IMU if mag is None else MADGWICK_GAIN_MARG)
    q = _initial_orientation(acc[0], None if mag is None else mag[0], acc2q, ecompass)
    quaternions = np.empty((n, 4))
    quaternions[0] = q
    with np.errstate(all="ignore"):
        for k in range(1, n):
            if mag is None:
                step = filt.updateIMU(q, gyr[k], acc[k], dt=dt[k - 1])
            else:
                step = filt.updateMARG(q, gyr[k], acc[k], mag[k], dt=dt[k - 1])
            # A degenerate sample (zero or parallel vectors) yields NaN: hold the orientation.
            if np.all(np.isfinite(step)):
                q = step
            quaternions[k] = q
    return quaternion_yaw(quaternions)


def _initial_orientation(acc: np.ndarray, mag: np.ndarray | None, acc2q: Any, ecompass: Any) -> np.ndarray:
    # The 'NED' variant of ahrs' e-compass is the one whose yaw matches the filter's frame
    # (az = +g flat, yaw counter-clockwise about z), which is why ahrs starts its MARG filter so.
    with np.errstate(all="ignore"):
        try:
            q = acc2q(acc) if mag is None else ecompass(acc, mag, frame="NED", representation="quaternion")
        except (ValueError, ZeroDivisionError, FloatingPointError):
            q = None
    q = None if q is None else np.asarray(q, dtype=float)
    if q is None or q.shape != (4,) or not np.all(np.isfinite(q)) or not np.linalg.norm(q) > 0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return q / np.linalg.norm(q)
