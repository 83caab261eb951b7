"""``fg-rfid locate`` on known_trajectory recordings: one tag, or every tag in one pass.

The file is read once (``Recording.reads()`` streams every read, ``device_poses()`` the
trajectory), the trajectory is interpolated once at every read, and each EPC's reads are
handed to the estimator (``fit_tracked_reads``); ``runtime_s`` is the estimators' own time
(the shared interpolation included), without reading the file.
"""

from __future__ import annotations

import os
import time
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fg_rfid.errors import EstimationError
from fg_rfid.estimate import LocateResult, TargetEstimate, _num
from fg_rfid.known_trajectory.graph import KnownTrajectoryFit, fit_known_trajectory, fit_tracked_reads
from fg_rfid.known_trajectory.looks import NO_READ_IN_SPAN, usable_reads
from fg_rfid.known_trajectory.options import KnownTrajectoryOptions
from fg_rfid.recording import Recording, open_recording


@dataclass
class TagTarget:
    """One tag of ``locate --all-tags`` (docs/contract.md section 4), in the world frame.

    ``z`` and ``sigma_z`` are null where the height was not estimated; ``other_*`` give the
    mirror image's place and probability where ``ambiguous``; ``error`` says why a tag could
    not be located (its position fields are then null).
    """

    epc: str
    fit: KnownTrajectoryFit | None
    runtime_s: float
    error: str | None = None

    def to_json(self) -> dict[str, Any]:
        if self.fit is None:
            return {"epc": self.epc, "x": None, "y": None, "z": None, "sigma_x": None, "sigma_y": None,
                    "sigma_z": None, "frame": "world", "error": self.error}
        p, cov = self.fit.position, self.fit.covariance
        out: dict[str, Any] = {
            "epc": self.epc,
            "x": _num(p[0]),
            "y": _num(p[1]),
            "z": _num(p[2]) if p.size == 3 else None,
            "sigma_x": _num(np.sqrt(cov[0, 0])),
            "sigma_y": _num(np.sqrt(cov[1, 1])),
            "sigma_z": _num(np.sqrt(cov[2, 2])) if p.size == 3 else None,
            "frame": "world",
            "runtime_s": float(self.runtime_s),
        }
        side = self.fit.other_side
        if side is not None:
            out["other_side_probability"] = float(side.probability)
        if self.fit.ambiguous and side is not None:
            out["ambiguous"] = True
            out["other_x"], out["other_y"] = _num(side.position[0]), _num(side.position[1])
        return out


@dataclass
class AllTagsResult:
    """What ``fg-rfid locate --all-tags`` prints."""

    mode: str
    runtime_s: float
    targets: list[TagTarget] = field(default_factory=list)
    method: str = "fg"

    def to_json(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "mode": self.mode,
            "runtime_s": float(self.runtime_s),
            "targets": [t.to_json() for t in self.targets],
        }


def _open(recording_or_path: Recording | str | os.PathLike[str]) -> Recording:
    recording = recording_or_path if isinstance(recording_or_path, Recording) else open_recording(recording_or_path)
    recording.require_mode("known_trajectory")
    return recording


def locate_known_trajectory(
    recording_or_path: Recording | str | os.PathLike[str],
    epc: str | None = None,
    *,
    options: KnownTrajectoryOptions | None = None,
) -> LocateResult:
    """Finds the static tag ``epc`` of a known_trajectory recording (``fg-rfid locate``).

    Args:
        recording_or_path: an open :class:`Recording`, or the path of one.
        epc: the tag; default the setup's ``target_epc``, or the only EPC read.
        options: estimator settings (:class:`KnownTrajectoryOptions`).

    Returns:
        A :class:`LocateResult` with method ``fg``, mode ``known_trajectory``, no per-scan
        estimates, and the target in the world frame of ``/device/pose`` with its 2x2
        covariance (``z`` is set where the height was estimated).

    Raises:
        RecordingError: not a known_trajectory recording, or the EPC is never read.
        EstimationError: the reads cannot locate the tag (see :func:`fit_known_trajectory`).
    """
    recording = _open(recording_or_path)
    chosen = recording.resolve_epc(epc)
    reads = recording.reads(chosen)
    poses = recording.device_poses()
    setup = recording.setup
    started = time.perf_counter()
    fit = fit_known_trajectory(
        reads, poses, setup.area, phase_wrap_rad=setup.phase_wrap_rad, antennas=setup.antennas, options=options
    )
    runtime = time.perf_counter() - started
    cov_xy = fit.covariance[:2, :2]
    target = TargetEstimate(
        x=float(fit.position[0]),
        y=float(fit.position[1]),
        z=float(fit.position[2]) if fit.position.size == 3 else None,
        sigma_x=float(np.sqrt(cov_xy[0, 0])),
        sigma_y=float(np.sqrt(cov_xy[1, 1])),
        frame="world",
        covariance=cov_xy,
    )
    return LocateResult(method="fg", mode="known_trajectory", epc=chosen, runtime_s=runtime, estimates=[], target=target)


def locate_all_tags(
    recording_or_path: Recording | str | os.PathLike[str],
    *,
    options: KnownTrajectoryOptions | None = None,
    epcs: Collection[str] | None = None,
) -> AllTagsResult:
    """Locates every EPC of a known_trajectory recording (``fg-rfid locate --all-tags``).

    The setup's ``reference_tags`` are left out, unless ``epcs`` names them. A tag the reads
    cannot locate is listed with null position and its reason in ``error``; the others are
    unaffected.

    Args:
        recording_or_path: an open :class:`Recording`, or the path of one.
        options: estimator settings (:class:`KnownTrajectoryOptions`).
        epcs: only these tags (those the recording reads); default every EPC but the
            reference tags (``fg_rfid.known_trajectory.calibration`` locates those).

    Raises:
        RecordingError: not a known_trajectory recording.
    """
    recording = _open(recording_or_path)
    setup = recording.setup
    reads = recording.reads()
    poses = recording.device_poses()
    references = {str(t.get("epc")) for t in setup.reference_tags or []}
    started = time.perf_counter()
    try:
        # The trajectory is interpolated once, at every read of every tag.
        usable, track = usable_reads(reads, poses, setup.antennas)
        shared_error = None
    except EstimationError as exc:
        usable, track, shared_error = reads.select(np.zeros(len(reads), dtype=bool)), None, str(exc)
    shared = time.perf_counter() - started
    read = set(np.unique(reads.epc).tolist())
    epcs = sorted(read - references if epcs is None else read & set(epcs))
    order = np.argsort(usable.epc, kind="stable")
    keys = usable.epc[order]
    targets, total = [], shared
    for epc in epcs:
        started = time.perf_counter()
        mine = np.sort(order[np.searchsorted(keys, epc, "left") : np.searchsorted(keys, epc, "right")])
        fit: KnownTrajectoryFit | None = None
        if track is None:
            error = shared_error
        elif mine.size == 0:
            error = NO_READ_IN_SPAN
        else:
            try:
                fit = fit_tracked_reads(
                    usable.select(mine), track.select(mine), setup.area, phase_wrap_rad=setup.phase_wrap_rad, options=options
                )
                error = None
            except EstimationError as exc:
                error = str(exc)
        runtime = time.perf_counter() - started
        total += runtime
        targets.append(TagTarget(str(epc), fit, runtime, error))
    return AllTagsResult(mode="known_trajectory", runtime_s=total, targets=targets)
