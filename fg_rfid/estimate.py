"""The result types every estimator returns, so the CLI, plots and comparisons treat all alike.

``LocateResult`` and ``TrackResult`` serialise to the JSON documents of docs/contract.md section 3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def _num(value: float | None) -> float | None:
    """JSON-safe float: NaN and infinities become null."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


@dataclass
class ScanEstimate:
    """The estimate available once a SCAN ended, relative to the user at that SCAN.

    ``covariance`` is the 2x2 covariance of the target position in the user's frame (user at
    the origin facing +y), when the method has one. ``weak``: the SCAN had fewer reads than a
    SCAN needs (``fg_rfid.handheld.session.MIN_SCAN_READS``), so the estimate leans on what came
    before it; ``distance_m`` and ``bearing_deg`` are ``None`` when the method has no estimate
    at all (null in JSON). The JSON carries ``"weak": true`` only on weak estimates, an optional
    field added to the contract's document (docs/conventions.md).
    """

    scan: int
    t_ns: int
    distance_m: float | None
    bearing_deg: float | None
    sigma_distance_m: float | None = None
    sigma_bearing_deg: float | None = None
    covariance: np.ndarray | None = None
    weak: bool = False

    @property
    def located(self) -> bool:
        """The estimate has a distance and a bearing (a weak SCAN may leave a method with none)."""
        return _num(self.distance_m) is not None and _num(self.bearing_deg) is not None

    def to_json(self) -> dict[str, Any]:
        doc = {
            "scan": int(self.scan),
            "t_ns": int(self.t_ns),
            "distance_m": _num(self.distance_m),
            "bearing_deg": _num(self.bearing_deg),
            "sigma_distance_m": _num(self.sigma_distance_m),
            "sigma_bearing_deg": _num(self.sigma_bearing_deg),
        }
        if self.weak:
            doc["weak"] = True
        return doc


@dataclass
class TargetEstimate:
    """A static tag's position; ``frame`` is ``first_scan`` (handheld) or ``world``."""

    x: float
    y: float
    z: float | None = None
    sigma_x: float | None = None
    sigma_y: float | None = None
    frame: str = "world"
    covariance: np.ndarray | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "x": _num(self.x),
            "y": _num(self.y),
            "z": _num(self.z),
            "sigma_x": _num(self.sigma_x),
            "sigma_y": _num(self.sigma_y),
            "frame": self.frame,
        }


@dataclass
class LocateResult:
    """What ``fg-rfid locate`` prints; ``warnings`` are lines for the user (a weak SCAN's, say),
    which the command line prints on stderr and the JSON leaves out."""

    method: str
    mode: str
    epc: str
    runtime_s: float
    estimates: list[ScanEstimate] = field(default_factory=list)
    target: TargetEstimate | None = None
    warnings: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "mode": self.mode,
            "epc": self.epc,
            "runtime_s": float(self.runtime_s),
            "estimates": [e.to_json() for e in self.estimates],
            "target": None if self.target is None else self.target.to_json(),
        }


@dataclass
class TrackPoint:
    """A moving tag's position at one time, in the antennas' world frame.

    ``covariance`` is the 2x2 covariance of (x, y), when the method has one; ``z`` and
    ``sigma_z`` are set by trackers that estimate the height too (and only then in the JSON).
    """

    t_ns: int
    x: float
    y: float
    sigma_x: float | None = None
    sigma_y: float | None = None
    covariance: np.ndarray | None = None
    z: float | None = None
    sigma_z: float | None = None

    def to_json(self) -> dict[str, Any]:
        doc = {
            "t_ns": int(self.t_ns),
            "x": _num(self.x),
            "y": _num(self.y),
            "sigma_x": _num(self.sigma_x),
            "sigma_y": _num(self.sigma_y),
        }
        if self.z is not None:
            doc.update(z=_num(self.z), sigma_z=_num(self.sigma_z))
        return doc


@dataclass
class TrackResult:
    """What ``fg-rfid track`` prints: positions in time order."""

    method: str
    epc: str
    runtime_s: float
    positions: list[TrackPoint] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "epc": self.epc,
            "runtime_s": float(self.runtime_s),
            "positions": [p.to_json() for p in self.positions],
        }

    def as_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t_ns, xy)``: times (n,) and positions (n, 2)."""
        t = np.array([p.t_ns for p in self.positions], dtype=np.int64)
        xy = np.array([[p.x, p.y] for p in self.positions], dtype=float).reshape(-1, 2)
        return t, xy
