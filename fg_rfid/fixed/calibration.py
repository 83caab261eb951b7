"""Per-antenna, per-carrier phase offsets from the reads of static reference tags."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from fg_rfid.errors import RecordingError
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import TWO_PI, wavelength_m, wrap_centred, wrap_phase

#: Smallest variance of one tag's estimate (rad^2): the phase noise of a reference tag read
#: for minutes averages out, its residual multipath does not.
MIN_VARIANCE = 1e-4
#: Rounds of re-weighting the reference tags' consensus by their bias scales.
BIAS_ITERATIONS = 3
#: Phasors are summed in fixed point, in units of ``2^-PHASOR_BITS``: integer sums do not depend
#: on how the reads were batched (a driver adds them slice by slice, a single-tag run at once),
#: and the rounding (1e-12) is far below any phase noise.
PHASOR_BITS = 40


class PhaseOffsetCalibration:
    """Per-antenna, per-frequency phase offsets from the reads of static reference tags.

    Each reference read is an observation ``phi - 4 pi d / lambda`` of its (antenna, carrier)
    offset ([P2] eq. 1 without noise). Each reference tag gives its own estimate per channel,
    the circular mean of its observations (a running sum of phasors, updated as reads arrive);
    the offset is the weighted circular mean of the tags' estimates, each weighted by what its
    residuals show (:meth:`tag_bias`): the spread of its own observations, and how far its
    estimates lie from the other tags' over every channel they share. A reference tag with
    multipath of its own (a shelf or a frame next to it) bends its phase by a constant per
    channel that its spread does not show, but the other tags do: it is then outweighed
    instead of biasing every track. Without reference tags, every offset is taken as
    calibrated, i.e. zero.

    Every tag's tracker of an installation needs the same offsets: a driver that sees every
    reference read calibrates once and hands each tracker the result (:meth:`channels`,
    :meth:`use`), instead of each tracker accumulating the reference reads itself.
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
        #: (tag, port, carrier) -> the sum of the tag's phasors on the channel (fixed point, real
        #: and imaginary parts), and their number
        self._sums: dict[tuple[str, int, int], tuple[int, int]] = {}
        self._counts: dict[tuple[str, int, int], int] = {}
        #: the combined offsets and their standard deviations, made when first asked after reads
        self._combined: dict[tuple[int, int], tuple[float, float]] | None = None
        #: whether the offsets come from another calibration (:meth:`use`), not from reads
        self._shared = False

    @property
    def epcs(self) -> set[str]:
        """The reference tags' EPCs, lower case."""
        return set(self._tags)

    def add(self, reads: TagReads) -> None:
        """Accumulates the reads of reference tags (other EPCs are ignored; all of them once the
        offsets come from another calibration, :meth:`use`)."""
        if not self._tags or len(reads) == 0 or self._shared:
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
            angle = TWO_PI / self.wrap_rad * observed
            unit = float(1 << PHASOR_BITS)
            phasor = np.stack([np.cos(angle), np.sin(angle)], axis=1)
            fixed = np.round(phasor * unit).astype(np.int64)
            keys = np.stack([ports, np.round(freqs).astype(np.int64)], axis=1)
            uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
            sums = np.zeros((uniq.shape[0], 2), dtype=np.int64)
            np.add.at(sums, inverse.ravel(), fixed)
            counts = np.bincount(inverse.ravel(), minlength=uniq.shape[0])
            for (port, f), (re, im), n in zip(uniq, sums.tolist(), counts.tolist()):
                key = (epc, int(port), int(f))
                old_re, old_im = self._sums.get(key, (0, 0))
                self._sums[key] = (old_re + re, old_im + im)
                self._counts[key] = self._counts.get(key, 0) + n
            self._combined = None

    def offset(self, port: int, frequency_hz: float) -> float | None:
        """The offset of ``port`` at ``frequency_hz`` in ``[0, wrap)``; ``None`` when not yet seen
        (with reference tags), ``0.0`` without reference tags."""
        if not self.enabled:
            return 0.0
        found = self._channels().get((int(port), int(round(frequency_hz))))
        return None if found is None else found[0]

    def offset_sigma(self, port: int, frequency_hz: float) -> float:
        """The standard deviation of :meth:`offset` as the reference tags' residuals show it
        (radians; 0 without reference tags, infinite before the channel is seen)."""
        if not self.enabled:
            return 0.0
        found = self._channels().get((int(port), int(round(frequency_hz))))
        return float("inf") if found is None else found[1]

    def offsets(self) -> dict[tuple[int, float], float]:
        """Every calibrated ``(port, frequency_hz) -> offset``."""
        return {(p, float(f)): o for (p, f), (o, _) in self._channels().items()}

    @property
    def channel_count(self) -> int:
        """The channels (antenna, carrier) that some reference tag has been read on."""
        if self._shared:
            return len(self._combined or ())
        return len({(port, f) for _, port, f in self._counts})

    def channels(self) -> dict[tuple[int, int], tuple[float, float]]:
        """Every calibrated channel: ``(port, carrier in Hz, rounded) -> (offset, its standard
        deviation)``, what another tracker's calibration takes in :meth:`use` (a copy)."""
        return dict(self._channels())

    def use(self, channels: Mapping[tuple[int, int], tuple[float, float]]) -> None:
        """Takes the offsets of another calibration of the same reference tags (its
        :meth:`channels`) in place of its own reads: from now on :meth:`add` ignores reads and
        the offsets are these until the next call."""
        self._shared = True
        self._combined = dict(channels)

    def tag_bias(self) -> dict[str, float]:
        """Each reference tag's bias scale (radians): the root mean square, over the channels it
        shares with other tags, of its estimate's distance to theirs (their circular mean,
        weighted by their own scales: ``BIAS_ITERATIONS`` rounds from equal weights, so that
        a biased tag stops pulling the others' consensus, and so their scales, towards it);
        0 for a tag that shares no channel (nothing shows a bias)."""
        by_channel: dict[tuple[int, int], dict[str, float]] = {}
        for (epc, port, f), (angle, _) in self._estimates().items():
            by_channel.setdefault((port, f), {})[epc] = angle
        scale = {epc: 0.0 for epc in self._tags}
        for _ in range(BIAS_ITERATIONS):
            weight = {epc: 1.0 / (s * s + MIN_VARIANCE) for epc, s in scale.items()}
            squares: dict[str, list[float]] = {epc: [] for epc in self._tags}
            for tags in by_channel.values():
                for epc, angle in tags.items():
                    others = [(weight[e], a) for e, a in tags.items() if e != epc]
                    if others:
                        consensus = np.angle(sum(w * np.exp(1j * a) for w, a in others))
                        squares[epc].append(float(wrap_centred(angle - consensus, TWO_PI)) ** 2)
            scale = {epc: float(np.sqrt(np.mean(sq))) if sq else 0.0 for epc, sq in squares.items()}
        return scale

    def _estimates(self) -> dict[tuple[str, int, int], tuple[float, float]]:
        """Each tag's estimate per channel: the angle (of ``2 pi / wrap`` times the offset) of
        its mean phasor, and the variance of that angle (``-2 ln R / n``, from the mean
        resultant length ``R`` of its ``n`` phasors)."""
        out = {}
        unit = float(1 << PHASOR_BITS)
        for key, (re, im) in self._sums.items():
            z = complex(re / unit, im / unit)
            n = self._counts[key]
            resultant = min(abs(z) / n, 1.0)
            if resultant <= 0.0:
                continue
            out[key] = (float(np.angle(z)), max(-2.0 * np.log(resultant), 0.0) / n)
        return out

    def _channels(self) -> dict[tuple[int, int], tuple[float, float]]:
        """``(port, carrier) -> (offset, its standard deviation)``: the tags' estimates, each
        weighted by the inverse of its variance plus its tag's squared bias scale."""
        if self._combined is not None:
            return self._combined
        bias = self.tag_bias()
        sums: dict[tuple[int, int], complex] = {}
        weights: dict[tuple[int, int], float] = {}
        for (epc, port, f), (angle, variance) in self._estimates().items():
            w = 1.0 / (variance + bias[epc] ** 2 + MIN_VARIANCE)
            sums[(port, f)] = sums.get((port, f), 0.0) + w * np.exp(1j * angle)
            weights[(port, f)] = weights.get((port, f), 0.0) + w
        scale = self.wrap_rad / TWO_PI
        self._combined = {
            key: (float(wrap_phase(np.angle(z) * scale, self.wrap_rad)), float(scale / np.sqrt(weights[key])))
            for key, z in sums.items() if z != 0
        }
        return self._combined
