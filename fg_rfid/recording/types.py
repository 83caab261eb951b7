"""Typed arrays of a recording's topics: what estimators consume.

Each type holds one numpy array per field, all of one length, in time order. ``null`` values
(RSSI or Doppler a reader did not report, an optional yaw) become NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

T = TypeVar("T", bound="_Columns")


def _float_or_nan(value: Any) -> float:
    return float("nan") if value is None else float(value)


@dataclass
class _Columns:
    """Shared behaviour: length, boolean/index selection, concatenation."""

    t_ns: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.t_ns.size)

    def select(self: T, index: Any) -> T:
        """A new instance holding ``self[index]`` of every column."""
        return type(self)(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    @classmethod
    def concatenate(cls: type[T], parts: list[T]) -> T:
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)})

    @property
    def t_s(self) -> NDArray[np.float64]:
        """Times in seconds (float; fine for differences, not for absolute epochs)."""
        return self.t_ns.astype(float) * 1e-9


@dataclass
class TagReads(_Columns):
    epc: NDArray[np.str_]
    antenna: NDArray[np.int64]
    phase_rad: NDArray[np.float64]
    frequency_hz: NDArray[np.float64]
    rssi_dbm: NDArray[np.float64]
    doppler_hz: NDArray[np.float64]

    @classmethod
    def from_messages(cls, messages: list[dict[str, Any]]) -> TagReads:
        return cls(
            t_ns=np.array([m["t_ns"] for m in messages], dtype=np.int64),
            epc=np.array([m["epc"] for m in messages], dtype=str),
            antenna=np.array([m["antenna"] for m in messages], dtype=np.int64),
            phase_rad=np.array([m["phase_rad"] for m in messages], dtype=float),
            frequency_hz=np.array([m["frequency_hz"] for m in messages], dtype=float),
            rssi_dbm=np.array([_float_or_nan(m.get("rssi_dbm")) for m in messages], dtype=float),
            doppler_hz=np.array([_float_or_nan(m.get("doppler_hz")) for m in messages], dtype=float),
        )

    @classmethod
    def empty(cls) -> TagReads:
        return cls.from_messages([])

    def to_messages(self) -> list[dict[str, Any]]:
        out = []
        for i in range(len(self)):
            rssi, doppler = self.rssi_dbm[i], self.doppler_hz[i]
            out.append(
                {
                    "t_ns": int(self.t_ns[i]),
                    "epc": str(self.epc[i]),
                    "antenna": int(self.antenna[i]),
                    "phase_rad": float(self.phase_rad[i]),
                    "frequency_hz": float(self.frequency_hz[i]),
                    "rssi_dbm": None if np.isnan(rssi) else float(rssi),
                    "doppler_hz": None if np.isnan(doppler) else float(doppler),
                }
            )
        return out


@dataclass
class YawSamples(_Columns):
    yaw_rad: NDArray[np.float64]

    @classmethod
    def from_messages(cls, messages: list[dict[str, Any]]) -> YawSamples:
        return cls(
            t_ns=np.array([m["t_ns"] for m in messages], dtype=np.int64),
            yaw_rad=np.array([m["yaw_rad"] for m in messages], dtype=float),
        )


@dataclass
class Commands(_Columns):
    command: NDArray[np.str_]
    event: NDArray[np.str_]

    @classmethod
    def from_messages(cls, messages: list[dict[str, Any]]) -> Commands:
        return cls(
            t_ns=np.array([m["t_ns"] for m in messages], dtype=np.int64),
            command=np.array([m["command"] for m in messages], dtype=str),
            event=np.array([m["event"] for m in messages], dtype=str),
        )


@dataclass
class DevicePoses(_Columns):
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    z: NDArray[np.float64]
    yaw_rad: NDArray[np.float64]

    @classmethod
    def from_messages(cls, messages: list[dict[str, Any]]) -> DevicePoses:
        return cls(
            t_ns=np.array([m["t_ns"] for m in messages], dtype=np.int64),
            x=np.array([m["x"] for m in messages], dtype=float),
            y=np.array([m["y"] for m in messages], dtype=float),
            z=np.array([m["z"] for m in messages], dtype=float),
            yaw_rad=np.array([_float_or_nan(m.get("yaw_rad")) for m in messages], dtype=float),
        )

    def position_at(self, t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
        """Antenna positions (n, 3) at times ``t_ns``, linearly interpolated between poses."""
        t = self.t_ns.astype(float)
        q = np.asarray(t_ns, dtype=float)
        return np.stack([np.interp(q, t, self.x), np.interp(q, t, self.y), np.interp(q, t, self.z)], axis=1)


@dataclass
class UserPoses(_Columns):
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    yaw_rad: NDArray[np.float64]

    @classmethod
    def from_messages(cls, messages: list[dict[str, Any]]) -> UserPoses:
        return cls(
            t_ns=np.array([m["t_ns"] for m in messages], dtype=np.int64),
            x=np.array([m["x"] for m in messages], dtype=float),
            y=np.array([m["y"] for m in messages], dtype=float),
            yaw_rad=np.array([m["yaw_rad"] for m in messages], dtype=float),
        )


@dataclass
class TagPositions(_Columns):
    epc: NDArray[np.str_]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    z: NDArray[np.float64]

    @classmethod
    def from_messages(cls, messages: list[dict[str, Any]]) -> TagPositions:
        return cls(
            t_ns=np.array([m["t_ns"] for m in messages], dtype=np.int64),
            epc=np.array([m["epc"] for m in messages], dtype=str),
            x=np.array([m["x"] for m in messages], dtype=float),
            y=np.array([m["y"] for m in messages], dtype=float),
            z=np.array([m["z"] for m in messages], dtype=float),
        )
