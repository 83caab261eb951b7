"""Per-antenna, per-carrier phase offsets from the reads of static reference tags."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from fg_rfid.errors import RecordingError
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import TWO_PI, wavelength_m, wrap_phase


class PhaseOffsetCalibration:
    """Per-antenna, per-frequency phase offsets from the reads of static reference tags.

    Each reference read is an observation ``phi - 4 pi d / lambda`` of its (antenna, carrier)
    offset ([P2] eq. 1 without noise); the offset is the circular mean of all of them, updated
    as reads arrive (a running sum of phasors). Without reference tags, every offset is taken as
    calibrated, i.e. zero.
    """

    def __init__(
        self,
        reference_tags: Sequence[Mapping[str, Any]] | None,
        antennas: Mapping[int, tuple[float, float, float]],
        wrap_rad: float = TWO_PI,
    ):
        self.wrap_rad = float(wrap_rad)
        self.enabled = bool(reference_tags)
        self._tags = {}
        for tag in reference_tags or []:
            try:
                self._tags[str(tag["epc"]).lower()] = np.array(
                    [float(tag["x"]), float(tag["y"]), float(tag.get("z", 0.0))]
                )
            except (KeyError, TypeError, ValueError):
                raise RecordingError(f"reference tag {tag!r} needs an epc and x, y (and z) numbers") from None
        self._antennas = {int(p): np.asarray(xyz, dtype=float) for p, xyz in antennas.items()}
        self._sums: dict[tuple[int, int], complex] = {}

    @property
    def epcs(self) -> set[str]:
        """The reference tags' EPCs, lower case."""
        return set(self._tags)

    def add(self, reads: TagReads) -> None:
        """Accumulates the reads of reference tags (other EPCs are ignored)."""
        if not self._tags or len(reads) == 0:
            return
        epcs = np.char.lower(reads.epc.astype(str))
        for epc, xyz in self._tags.items():
            mine = epcs == epc
            if not np.any(mine):
                continue
            ports = reads.antenna[mine]
            known = np.isin(ports, list(self._antennas))
            if not np.any(known):
                continue
            ports = ports[known]
            freqs = reads.frequency_hz[mine][known]
            ant = np.array([self._antennas[int(p)] for p in ports])
            d = np.linalg.norm(xyz - ant, axis=1)
            observed = reads.phase_rad[mine][known] - 4.0 * np.pi * d / wavelength_m(freqs)
            phasor = np.exp(1j * TWO_PI / self.wrap_rad * observed)
            keys = np.stack([ports, np.round(freqs).astype(np.int64)], axis=1)
            uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
            sums = np.zeros(uniq.shape[0], dtype=complex)
            np.add.at(sums, inverse.ravel(), phasor)
            for (port, f), z in zip(uniq, sums):
                key = (int(port), int(f))
                self._sums[key] = self._sums.get(key, 0.0) + complex(z)

    def offset(self, port: int, frequency_hz: float) -> float | None:
        """The offset of ``port`` at ``frequency_hz`` in ``[0, wrap)``; ``None`` when not yet seen
        (with reference tags), ``0.0`` without reference tags."""
        if not self.enabled:
            return 0.0
        z = self._sums.get((int(port), int(round(frequency_hz))))
        if z is None or z == 0:
            return None
        return float(wrap_phase(np.angle(z) * self.wrap_rad / TWO_PI, self.wrap_rad))

    def offsets(self) -> dict[tuple[int, float], float]:
        """Every calibrated ``(port, frequency_hz) -> offset``."""
        return {(p, float(f)): self.offset(p, f) for p, f in self._sums}
