"""The ``fg_rfid.setup`` metadata record: what a recording is and how it was made."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from fg_rfid.errors import RecordingError
from fg_rfid.recording.schemas import FORMAT_VERSION, MODES

#: The reader of an ``antennas`` entry that names none.
DEFAULT_READER = "reader-1"
_JSON_KEYS = ("antennas", "antenna_pairs", "area", "hop_table_hz", "reference_tags")
_KNOWN_KEYS = ("format_version", "mode", "phase_wrap_rad", "target_epc", "tag_height_m", *_JSON_KEYS)


@dataclass
class Setup:
    """Typed view of the setup record. ``extra`` keeps keys this version does not know."""

    mode: str
    phase_wrap_rad: float = 2.0 * math.pi
    target_epc: str | None = None
    antennas: list[dict[str, Any]] | None = None
    antenna_pairs: list[list[int]] | None = None
    area: dict[str, float] | None = None
    tag_height_m: float | None = None
    hop_table_hz: list[float] | None = None
    reference_tags: list[dict[str, Any]] | None = None
    format_version: str = FORMAT_VERSION
    extra: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise RecordingError(f"setup mode {self.mode!r} is not one of {', '.join(MODES)}")
        wrap = float(self.phase_wrap_rad)
        if not (math.isclose(wrap, math.pi, rel_tol=1e-6) or math.isclose(wrap, 2 * math.pi, rel_tol=1e-6)):
            raise RecordingError(f"setup phase_wrap_rad must be pi or 2*pi, not {self.phase_wrap_rad!r}")
        self.phase_wrap_rad = wrap
        if self.area is not None:
            a = self.area
            try:
                ok = float(a["x_min"]) < float(a["x_max"]) and float(a["y_min"]) < float(a["y_max"])
            except (KeyError, TypeError, ValueError):
                ok = False
            if not ok:
                raise RecordingError("setup area needs numbers x_min < x_max and y_min < y_max")

    def antenna_positions(self) -> dict[int, tuple[float, float, float]]:
        """Fixed mode: antenna port -> (x, y, z)."""
        if not self.antennas:
            raise RecordingError("the setup lists no antennas; fixed mode needs their positions")
        return {int(a["port"]): (float(a["x"]), float(a["y"]), float(a.get("z", 0.0))) for a in self.antennas}

    def reader_antennas(self) -> dict[tuple[str, int], int]:
        """Fixed mode: (reader, the reader's port) -> installation-wide antenna id.

        An ``antennas`` entry names its reader in ``reader`` (default ``DEFAULT_READER``) and its
        port on that reader in ``reader_port`` (default its own ``port``, the antenna id).

        Raises:
            RecordingError: no antennas, a malformed entry, or two entries on one reader's port.
        """
        if not self.antennas:
            raise RecordingError("the setup lists no antennas; fixed mode needs their positions")
        out: dict[tuple[str, int], int] = {}
        for entry in self.antennas:
            try:
                antenna = int(entry["port"])
                key = (str(entry.get("reader", DEFAULT_READER)), int(entry.get("reader_port", antenna)))
            except (KeyError, TypeError, ValueError, AttributeError):
                raise RecordingError("setup antennas need a port, and reader_port must be an integer") from None
            if key in out:
                raise RecordingError(f"setup antennas {out[key]} and {antenna} are both port {key[1]} of {key[0]}")
            out[key] = antenna
        return out

    def to_metadata(self) -> dict[str, str]:
        """String key/values for the MCAP metadata record."""
        out = {"format_version": self.format_version, "mode": self.mode, "phase_wrap_rad": repr(self.phase_wrap_rad)}
        if self.target_epc is not None:
            out["target_epc"] = self.target_epc
        if self.tag_height_m is not None:
            out["tag_height_m"] = repr(float(self.tag_height_m))
        for key in _JSON_KEYS:
            value = getattr(self, key)
            if value is not None:
                out[key] = json.dumps(value)
        out.update(self.extra)
        return out

    @classmethod
    def from_metadata(cls, data: dict[str, str]) -> Setup:
        """Parses and validates a setup record written by any program following the contract."""
        version = data.get("format_version")
        if version is None:
            raise RecordingError("the setup record has no format_version")
        if version != FORMAT_VERSION:
            raise RecordingError(
                f"recording format_version {version!r} is not supported (this fg_rfid reads version {FORMAT_VERSION})"
            )
        if "mode" not in data:
            raise RecordingError("the setup record has no mode (handheld, fixed or known_trajectory)")
        kwargs: dict[str, Any] = {"mode": data["mode"], "format_version": version}
        try:
            if "phase_wrap_rad" in data:
                kwargs["phase_wrap_rad"] = float(data["phase_wrap_rad"])
            if "tag_height_m" in data and data["tag_height_m"] != "":
                kwargs["tag_height_m"] = float(data["tag_height_m"])
        except ValueError as exc:
            raise RecordingError(f"setup holds a malformed number: {exc}") from None
        if data.get("target_epc"):
            kwargs["target_epc"] = data["target_epc"]
        for key in _JSON_KEYS:
            if key in data:
                try:
                    kwargs[key] = json.loads(data[key])
                except json.JSONDecodeError as exc:
                    raise RecordingError(f"setup key {key!r} is not valid JSON: {exc}") from None
        kwargs["extra"] = {k: v for k, v in data.items() if k not in _KNOWN_KEYS}
        return cls(**kwargs)
