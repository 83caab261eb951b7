"""Known-trajectory localisation on the real robot recordings: leave one experiment out.

Two drives (experiments 12 and 13 of ``data/robot-warehouse-train``), each three recordings,
one per antenna height. Each drive's recordings are merged into one platform recording
(``fg_rfid.known_trajectory.platform``, what ``fg-rfid merge-platform`` does), so one graph
uses all three antennas and estimates the tag's height. Every setting is chosen on one drive
(the candidate of :data:`CANDIDATES` with the lowest median 2-D error there) and reported on
the other, both ways; the results say which drive chose and which reported.

The height: the phase alone places it poorly (each antenna port has its own phase offset), so
the held-out drive is run once more with the RSSI of the three antennas beside the phase
(``fg_rfid.known_trajectory.rssi_height``): the platform's RSSI against elevation (port gains,
elevation pattern, residual sigma) is calibrated on the choosing drive's tags at their true
positions, its azimuth window (:data:`RSSI_WINDOWS_DEG`) is the one with the lowest median
height error there, and the phase's height systematic sigma is calibrated on the choosing
drive's phase-only heights (68.3 % of them within 1 sigma_z), so nothing of the held-out drive
is used but its reads.

Reported per held-out drive (that second run): median and 90th percentile of the 2-D error, the
fraction of tags whose truth lies inside the 1-sigma (68.3 %) ellipse, tags estimated on the
wrong side of the pass (and of those, how many with a 2-sigma ellipse that excludes the truth),
the median height error and the fraction of tags with the true height within 1 sigma_z (with
the RSSI, and the phase alone), the estimator's time per tag, and two baselines on the same
tags and reads:

- **coherence search**: the beam-weighted phase-coherence peak the graph starts from
  (antenna facing direction and strong reads, 2 cm across the boresight, 6 cm along it, then refined);
- **plain least squares**: wrapped phase residuals of the same reads, one offset per antenna,
  no multipath model and no robust loss (scipy), started from the same peak.

Two diagnostics say where the height error comes from: the height error against the
horizontal one beside the graph's own sigma_z against its horizontal sigma (the geometry), and
the phase at the true positions (:func:`truth_phase_statistics`: whether the truth, the
trajectory and a constant offset between the antennas explain the reads).

Run: ``python -m comparisons.known_trajectory_robot [--data DIR] [--out DIR] [--tags N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from importlib import metadata
from multiprocessing import Pool
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2

from comparisons.machine import cpu_name
from fg_rfid.errors import EstimationError
from fg_rfid.known_trajectory import KnownTrajectoryOptions, fit_known_trajectory
from fg_rfid.known_trajectory.coherence import strong_reads
from fg_rfid.known_trajectory.looks import scaled_phase, usable_reads
from fg_rfid.known_trajectory.mirror import mirror_across, straight_line
from fg_rfid.known_trajectory.platform import merge_platform
from fg_rfid.known_trajectory.track import AntennaTrack
from fg_rfid.known_trajectory.rssi_height import RssiHeightModel, calibrate, fuse_height
from fg_rfid.recording import DevicePoses, Setup, TagReads, open_recording
from fg_rfid.signal import wrap_to_pi

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO / "data" / "robot-warehouse-train"
DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "known_trajectory_robot"
DRIVES = ("12", "13")
ANTENNAS = ("first", "second", "third")
#: Inside the 1-sigma ellipse of a 2-D Gaussian: 68.3 % if sigma were right.
INSIDE_1SIGMA = float(chi2.ppf(0.682689, 2))
INSIDE_2SIGMA = float(chi2.ppf(0.954500, 2))

#: The settings a drive chooses from; everything else is the package default.
CANDIDATES: dict[str, KnownTrajectoryOptions] = {
    "beam 70 deg": KnownTrajectoryOptions(multipath=False, knot_spacing_m=0.1, noise_iterations=1),
    "beam 50 deg": KnownTrajectoryOptions(multipath=False, knot_spacing_m=0.1, noise_iterations=1, beam_half_width_deg=50.0),
    "beam 50 deg, multipath": KnownTrajectoryOptions(knot_spacing_m=0.1, noise_iterations=1, beam_half_width_deg=50.0),
}

#: Horizontal windows around boresight the RSSI height may use; the choosing drive picks one.
RSSI_WINDOWS_DEG = (15.0, 30.0, 45.0)

Drive = tuple[TagReads, DevicePoses, Setup]


@dataclass
class TagResult:
    drive: str
    epc: str
    truth: list[float]
    estimate: list[float]
    covariance: list[list[float]]
    runtime_s: float
    coherence: list[float]
    least_squares: list[float]
    other_side_probability: float | None
    ambiguous: bool
    wrong_side: bool
    error: str | None = None
    phase_estimate: list[float] | None = None  # the phase alone, where the estimate adds the RSSI's height
    phase_covariance: list[list[float]] | None = None
    cpu_s: float = 0.0  # the estimator's CPU time: on a shared machine the wall time also counts the others' jobs

    @property
    def error_m(self) -> float:
        return float(np.hypot(self.estimate[0] - self.truth[0], self.estimate[1] - self.truth[1]))

    def height_error_m(self, phase_only: bool = False) -> float:
        estimate = self.phase_estimate if phase_only and self.phase_estimate is not None else self.estimate
        return abs(estimate[2] - self.truth[2])

    def sigma_z_m(self, phase_only: bool = False, systematic_m: float = 0.0) -> float:
        covariance = self.phase_covariance if phase_only and self.phase_covariance is not None else self.covariance
        return float(np.sqrt(covariance[2][2] + systematic_m**2))

    def mahalanobis2(self, systematic_m: float = 0.0) -> float:
        """Squared 2-D Mahalanobis distance of the truth, ``systematic_m`` added in each axis."""
        e = np.subtract(self.estimate[:2], self.truth[:2])
        return float(e @ np.linalg.solve(np.asarray(self.covariance)[:2, :2] + systematic_m**2 * np.eye(2), e))


def plain_least_squares(reads: TagReads, track_xyz: np.ndarray, wrap: float, start: np.ndarray) -> np.ndarray:
    """The baseline: wrapped phase residuals, one offset per antenna port, Point3, scipy LS."""
    phase, k = scaled_phase(reads, wrap)
    _, port = np.unique(reads.antenna, return_inverse=True)
    port = port.ravel()

    def residual(theta: np.ndarray) -> np.ndarray:
        d = np.linalg.norm(track_xyz - theta[None, :3], axis=1)
        return wrap_to_pi(phase - k * d - theta[3 + port])

    d0 = np.linalg.norm(track_xyz - start[None, :3], axis=1)
    offsets = [float(np.angle(np.exp(1j * (phase - k * d0))[port == p].sum())) for p in range(port.max() + 1)]
    solution = least_squares(residual, np.concatenate([start[:3], offsets]), x_scale=np.r_[0.01, 0.01, 0.01, np.ones(len(offsets))])
    return solution.x[:3]


def locate_tag(args: tuple[str, str, list[float], TagReads, DevicePoses, Setup, KnownTrajectoryOptions]) -> TagResult:
    """One tag of one drive: the factor graph and both baselines."""
    drive, epc, truth, reads, poses, setup, options = args
    started, cpu_started = time.perf_counter(), time.process_time()
    try:
        fit = fit_known_trajectory(
            reads, poses, setup.area, phase_wrap_rad=setup.phase_wrap_rad, antennas=setup.antennas, options=options
        )
    except EstimationError as exc:
        nan = [float("nan")] * 3
        return TagResult(drive, epc, truth, nan, np.eye(3).tolist(), 0.0, nan, nan, None, False, False, str(exc))
    runtime, cpu = time.perf_counter() - started, time.process_time() - cpu_started
    seed = np.asarray(fit.starts[0], dtype=float)
    r, track = usable_reads(reads, poses, setup.antennas)
    keep = strong_reads(r.rssi_dbm, r.antenna, options.rssi_window_db)
    keep &= track.off_boresight_rad(seed) <= np.radians(options.beam_half_width_deg)
    ls = plain_least_squares(r.select(keep), track.xyz[keep], setup.phase_wrap_rad, seed)
    centre, direction, _ = straight_line(track.xyz[keep, :2])
    position = np.append(fit.position, np.nan)[:3]
    mirrored = mirror_across(position, centre, direction)
    wrong = bool(np.hypot(*(mirrored[:2] - truth[:2])) < np.hypot(*(position[:2] - truth[:2])) - 0.3)
    covariance = np.full((3, 3), np.nan)
    n = fit.covariance.shape[0]
    covariance[:n, :n] = fit.covariance
    side = fit.other_side
    phase = None if fit.phase_position is None else fit.phase_position.tolist()
    phase_covariance = None if fit.phase_covariance is None else fit.phase_covariance.tolist()
    return TagResult(
        drive, epc, truth, position.tolist(), covariance.tolist(), runtime, seed.tolist(), ls.tolist(),
        None if side is None else float(side.probability), fit.ambiguous, wrong, None, phase, phase_covariance, cpu,
    )


def phase_at_truth(reads: TagReads, poses: DevicePoses, setup: Setup, truth: list[float],
                   options: KnownTrajectoryOptions) -> dict[int, complex]:
    """Each antenna port's mean phasor ``mean exp(j (phase - k d))`` of the reads the estimator
    keeps, at the tag's true position: its modulus says how well the truth and the trajectory
    explain the phase (1 if perfectly), its angle is the port's offset there."""
    r, track = usable_reads(reads, poses, setup.antennas)
    keep = strong_reads(r.rssi_dbm, r.antenna, options.rssi_window_db)
    keep &= track.off_boresight_rad(np.asarray(truth)) <= np.radians(options.beam_half_width_deg)
    phase, k = scaled_phase(r.select(keep), setup.phase_wrap_rad)
    z = np.exp(1j * (phase - k * np.linalg.norm(track.xyz[keep] - np.asarray(truth)[None, :], axis=1)))
    ports = r.antenna[keep]
    return {int(p): complex(np.mean(z[ports == p])) for p in np.unique(ports)}


def truth_phase_statistics(drive: Drive, truth: dict[str, list[float]], options: KnownTrajectoryOptions) -> dict[str, float]:
    """Over a drive's tags, at the true positions: the median modulus of each port's mean phasor,
    and how well the ports' offset differences (to the lowest port) repeat from tag to tag (the
    resultant length of ``exp(j (o_p - o_1))``: 1 if they were a constant of the platform)."""
    reads, poses, setup = drive
    moduli, differences = [], []
    for epc, xyz in sorted(truth.items()):
        try:
            ports = phase_at_truth(reads.select(reads.epc == epc), poses, setup, [float(v) for v in xyz], options)
        except EstimationError:
            continue
        moduli.extend(abs(v) for v in ports.values())
        if len(ports) == len(ANTENNAS):
            first, *others = (ports[p] for p in sorted(ports))
            differences.append([np.exp(1j * (np.angle(o) - np.angle(first))) for o in others])
    resultant = np.abs(np.mean(np.array(differences), axis=0)) if differences else np.array([np.nan])
    return {"port_coherence_median": float(np.median(moduli)), "offset_difference_resultant_max": float(np.max(resultant))}


def inside_fraction(results: Sequence[TagResult], systematic_m: float) -> float:
    """Tags whose truth lies inside the 1-sigma ellipse once ``systematic_m`` is added in each axis."""
    return float(np.mean([r.mahalanobis2(systematic_m) <= INSIDE_1SIGMA for r in results if r.error is None]))


def inside_fraction_z(results: Sequence[TagResult], systematic_m: float = 0.0, phase_only: bool = False) -> float:
    """Tags whose true height lies within 1 sigma_z (``systematic_m`` added to it)."""
    ok = [r for r in results if r.error is None]
    return float(np.mean([r.height_error_m(phase_only) <= r.sigma_z_m(phase_only, systematic_m) for r in ok]))


def _covering_sigma(inside: Callable[[float], float]) -> float:
    """The smallest systematic sigma with ``inside(sigma) >= 68.3 %`` (bisection)."""
    lo, hi = 0.0, 2.0
    if inside(lo) >= 0.683:
        return lo
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if inside(mid) < 0.683 else (lo, mid)
    return hi


def calibrate_systematic(results: Sequence[TagResult]) -> float:
    """The ``systematic_sigma_m`` that puts 68.3 % of these tags inside their 1-sigma ellipse.

    The fits do not depend on it (it only widens the covariance), so choosing it on a drive's
    results is the same as re-running that drive with it.
    """
    return _covering_sigma(lambda sigma: inside_fraction(results, sigma))


def calibrate_height_systematic(results: Sequence[TagResult]) -> float:
    """The ``height_systematic_sigma_m`` that puts 68.3 % of these tags' phase-only heights
    within 1 sigma_z (the phase alone does not depend on it)."""
    return _covering_sigma(lambda sigma: inside_fraction_z(results, sigma, phase_only=True))


def _tracked_tags(drive: Drive, truth: dict[str, list[float]]) -> dict[str, tuple[TagReads, AntennaTrack, np.ndarray]]:
    reads, poses, setup = drive
    tags = {}
    for epc, xyz in sorted(truth.items()):
        try:
            r, track = usable_reads(reads.select(reads.epc == epc), poses, setup.antennas)
        except EstimationError:
            continue
        tags[epc] = (r, track, np.asarray(xyz, dtype=float))
    return tags


def calibrate_rssi_height(drive: Drive, truth: dict[str, list[float]], phase_only: Sequence[TagResult],
                          systematic_m: float, height_systematic_m: float) -> tuple[RssiHeightModel, dict[float, float]]:
    """The platform's RSSI against elevation from one drive's tags at their true positions, its
    window (:data:`RSSI_WINDOWS_DEG`) the one whose fused heights, on that drive's phase-only
    results, have the lowest median error.

    Returns:
        The model, and each window's median height error (m) on that drive.
    """
    tags = _tracked_tags(drive, truth)
    systematic = np.diag([systematic_m**2, systematic_m**2, height_systematic_m**2])
    models, medians = {}, {}
    for window in RSSI_WINDOWS_DEG:
        models[window] = calibrate(list(tags.values()), window_deg=window)
        errors = []
        for result in phase_only:
            if result.error is None and result.epc in tags:
                r, track, xyz = tags[result.epc]
                covariance = np.asarray(result.covariance) + systematic
                fused, _ = fuse_height(models[window], r, track, np.asarray(result.estimate), covariance)
                errors.append(abs(fused[2] - xyz[2]))
        medians[window] = float(np.median(errors))
    return models[min(medians, key=medians.__getitem__)], medians


def statistics(results: Sequence[TagResult], systematic_m: float = 0.0, in_covariance: bool = False) -> dict[str, float]:
    """The figures of one drive; ``systematic_m`` is added to the covariances for the coverage
    unless the estimator already did (``in_covariance``), then only reported."""
    ok = [r for r in results if r.error is None]
    errors = np.array([r.error_m for r in ok])
    d2 = np.array([r.mahalanobis2() for r in ok])
    height = np.array([r.height_error_m() for r in ok])
    phase_height = np.array([r.height_error_m(phase_only=True) for r in ok])

    def planar(attr: str) -> np.ndarray:
        return np.array([np.hypot(getattr(r, attr)[0] - r.truth[0], getattr(r, attr)[1] - r.truth[1]) for r in ok])

    coherence, ls = planar("coherence"), planar("least_squares")
    # The graph's own sigma of the height against its largest horizontal one: the geometry's share.
    covariance = [np.asarray(r.covariance) for r in ok]
    sigma_ratio = [np.sqrt(c[2, 2] / np.linalg.eigvalsh(c[:2, :2])[-1]) for c in covariance if np.all(np.isfinite(c))]
    return {
        "tags": len(results),
        "failed": len(results) - len(ok),
        "median_m": float(np.median(errors)),
        "p90_m": float(np.percentile(errors, 90)),
        "inside_1sigma_graph": float(np.mean(d2 <= INSIDE_1SIGMA)),
        "systematic_sigma_m": systematic_m,
        "inside_1sigma": inside_fraction(ok, 0.0 if in_covariance else systematic_m),
        "wrong_side": int(sum(r.wrong_side for r in ok)),
        "wrong_side_excluded": int(
            sum(r.wrong_side and r.mahalanobis2(0.0 if in_covariance else systematic_m) > INSIDE_2SIGMA for r in ok)
        ),
        "ambiguous": int(sum(r.ambiguous for r in ok)),
        "height_median_m": float(np.nanmedian(height)) if np.any(np.isfinite(height)) else float("nan"),
        "height_over_planar": float(np.nanmedian(height) / np.median(errors)) if np.any(np.isfinite(height)) else float("nan"),
        "inside_1sigma_z": inside_fraction_z(ok),
        "phase_height_median_m": float(np.nanmedian(phase_height)) if np.any(np.isfinite(phase_height)) else float("nan"),
        "phase_inside_1sigma_z": inside_fraction_z(ok, phase_only=True),
        "sigma_z_over_sigma_h": float(np.median(sigma_ratio)) if sigma_ratio else float("nan"),
        "runtime_s": float(np.mean([r.runtime_s for r in ok])),
        "cpu_s": float(np.mean([r.cpu_s for r in ok])),
        "coherence_median_m": float(np.median(coherence)),
        "coherence_p90_m": float(np.percentile(coherence, 90)),
        "least_squares_median_m": float(np.median(ls)),
        "least_squares_p90_m": float(np.percentile(ls, 90)),
    }


def load_drives(data_dir: Path, work_dir: Path) -> dict[str, Drive]:
    """Each drive's three recordings merged into one platform recording, read once."""
    drives = {}
    for drive in DRIVES:
        merged = work_dir / f"cc{drive}_platform.mcap"
        merge_platform([data_dir / f"cc{drive}_{name}.mcap" for name in ANTENNAS], merged)
        recording = open_recording(merged)
        drives[drive] = (recording.reads(), recording.device_poses(), recording.setup)
    return drives


def run(drives: dict[str, Drive], truth: dict[str, dict[str, list[float]]], options: KnownTrajectoryOptions,
        drive_names: Sequence[str], n_tags: int | None, workers: int) -> list[TagResult]:
    jobs = []
    for drive in drive_names:
        reads, poses, setup = drives[drive]
        for epc, xyz in sorted(truth[f"cc{drive}_first.mcap"].items())[:n_tags]:
            jobs.append((drive, epc, [float(v) for v in xyz], reads.select(reads.epc == epc), poses, setup, options))
    if workers > 1:
        with Pool(workers) as pool:
            return pool.map(locate_tag, jobs)
    return [locate_tag(job) for job in jobs]


def _cm(value: float) -> str:
    return f"{100 * value:.1f}"


def markdown(report: dict[str, dict], chosen: dict[str, str], models: dict[str, RssiHeightModel],
             window_medians: dict[str, dict[float, float]], command: str, wall_s: float, tuning: dict,
             load: tuple[float, float]) -> str:
    lines = [
        "# Known trajectory on a robot: leave one experiment out",
        "",
        "Data: `data/robot-warehouse-train` (experiments 12 and 13, three antennas each, merged into one",
        "platform recording per drive; 59 tags per drive, truth from `truth.json`).",
        f"Reproduce: `{command}`.",
        "",
        "Every setting is chosen on one drive (the candidate with the lowest median 2-D error there) and",
        "reported on the other. Candidates: " + "; ".join(f"`{n}`" for n in CANDIDATES) + ". The systematic",
        "sigma (`KnownTrajectoryOptions.systematic_sigma_m`, added to the covariance in each axis) is calibrated on",
        "the choosing drive (68.3 % of its tags inside their 1-sigma ellipse) and its coverage reported on the held-out one.",
        "The held-out drive is then run with the RSSI height (`fg_rfid.known_trajectory.rssi_height`): the platform's",
        "RSSI against elevation calibrated on the choosing drive's tags at their true positions (its azimuth window the one",
        "with the lowest height error there), the phase's height systematic sigma on the choosing drive's phase-only heights",
        "(68.3 % within 1 sigma_z). The figures below are that run's; \"phase alone\" is the same run's phase solution before",
        "the RSSI is added.",
        "",
        "## Held-out figures",
        "",
        "| held out | chosen on | setting | median (cm) | p90 (cm) | inside 1-sigma (graph's own sigma) | systematic sigma (cm) | wrong side (sigma excludes truth) | ambiguous | height median (cm), phase alone | z inside 1 sigma_z, phase alone | height systematic sigma (cm) | time per tag (s), wall / CPU | coherence median / p90 (cm) | plain LS median / p90 (cm) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for drive, s in report.items():
        other = [d for d in DRIVES if d != drive][0]
        lines.append(
            f"| {drive} | {other} | {chosen[drive]} | {_cm(s['median_m'])} | {_cm(s['p90_m'])} "
            f"| {100 * s['inside_1sigma']:.0f} % ({100 * s['inside_1sigma_graph']:.0f} %) | {_cm(s['systematic_sigma_m'])} "
            f"| {s['wrong_side']} ({s['wrong_side_excluded']}) | {s['ambiguous']} | {_cm(s['height_median_m'])}, {_cm(s['phase_height_median_m'])} "
            f"| {100 * s['inside_1sigma_z']:.0f} %, {100 * s['phase_inside_1sigma_z']:.0f} % | {_cm(s['height_systematic_sigma_m'])} | {s['runtime_s']:.2f} / {s['cpu_s']:.2f} "
            f"| {_cm(s['coherence_median_m'])} / {_cm(s['coherence_p90_m'])} | {_cm(s['least_squares_median_m'])} / {_cm(s['least_squares_p90_m'])} |"
        )
    lines += [
        "",
        "The phase alone: its height against its horizontal error (median over median) and the graph's own sigma_z against",
        "its largest horizontal sigma (median over tags, the phase-only run); the phase at the true positions (the held-out setting's reads): the",
        "median modulus of each antenna's mean phasor, and the largest resultant length of the antennas' offset",
        "differences over the tags (1 if the offsets between antennas were a constant of the platform):",
        "",
        "| held out | height / horizontal error | sigma_z / sigma_h | phasor modulus at truth | offset-difference resultant |",
        "| --- | --- | --- | --- | --- |",
    ]
    for drive, s in report.items():
        lines.append(
            f"| {drive} | {s['phase_height_over_planar']:.2f} | {s['sigma_z_over_sigma_h']:.2f} | {s['port_coherence_median']:.2f} "
            f"| {s['offset_difference_resultant_max']:.2f} |"
        )
    lines += [
        "",
        "The RSSI against elevation, calibrated on the choosing drive (port gains relative to port 1, the",
        "elevation pattern's curvature and tilt, the residual of a port's mean RSSI):",
        "",
        "| held out | calibrated on | gain port 2, 3 (dB) | curvature (dB / rad^2) | tilt (deg) | sigma (dB) | window (deg) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for drive, m in models.items():
        other = [d for d in DRIVES if d != drive][0]
        gains = ", ".join(f"{g:.2f}" for _, g in m.port_gain_db[1:])
        lines.append(
            f"| {drive} | {other} | {gains} | {m.elevation_curvature_db:.1f} | {np.degrees(m.tilt_rad):.1f} "
            f"| {m.sigma_db:.2f} | {m.window_deg:.0f} |"
        )
    lines += [
        "",
        "Targets (issue 17): median <= 12 cm, p90 <= 40 cm, inside 1-sigma 55-85 %, no wrong side with a",
        "sigma that excludes the right one, height median <= 15 cm with all three antennas.",
        "",
        "## Tuning: each candidate's median on each drive (cm)",
        "",
        "| candidate | " + " | ".join(f"drive {d}" for d in DRIVES) + " |",
        "| --- | " + " | ".join("---" for _ in DRIVES) + " |",
    ]
    for name, per_drive in tuning.items():
        lines.append(f"| {name} | " + " | ".join(_cm(per_drive[d]["median_m"]) for d in DRIVES) + " |")
    lines += [
        "",
        "RSSI window (reads within this of boresight, in azimuth): each drive's median height error with the RSSI,",
        "the model calibrated on that drive's truth and fused with that drive's phase-only results (cm); the",
        "lowest is the window used on the other drive:",
        "",
        "| window (deg) | " + " | ".join(f"drive {d}" for d in DRIVES) + " |",
        "| --- | " + " | ".join("---" for _ in DRIVES) + " |",
    ]
    for window in RSSI_WINDOWS_DEG:
        lines.append(f"| {window:.0f} | " + " | ".join(_cm(window_medians[d][window]) for d in DRIVES) + " |")
    lines += [
        "",
        "## Machine",
        "",
        f"- {cpu_name()}, cpu_count {os.cpu_count()} (shared with other jobs while this ran)",
        f"- {platform.platform()}, Python {platform.python_version()}, numpy {np.__version__}, gtsam {metadata.version('gtsam')}",
        f"- time per tag is the estimator's own (file reading and merging excluded), wall clock and the process's CPU"
        f" time (the wall time also counts other jobs on a shared machine); whole run {wall_s:.0f} s",
        f"- load average (1 min, `uptime`) {load[0]:.1f} at the start of the run and {load[1]:.1f} at its end, on 2 cores:"
        " with more than two runnable jobs the wall time per tag grows in proportion",
        "",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder with cc12_*.mcap, cc13_*.mcap and truth.json")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="where README.md and results.json go")
    parser.add_argument("--tags", type=int, default=None, help="only the first N tags of each drive (a quick look)")
    parser.add_argument("--workers", type=int, default=2, help="processes")
    args = parser.parse_args(argv)
    truth_path = args.data / "truth.json"
    if not truth_path.exists():
        print(f"error: {truth_path} not found: give the folder of the robot recordings with --data", file=sys.stderr)
        return 2
    truth = json.loads(truth_path.read_text())
    started = time.perf_counter()
    load_start = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as work:
        drives = load_drives(args.data, Path(work))
    results = {name: run(drives, truth, options, DRIVES, args.tags, args.workers) for name, options in CANDIDATES.items()}
    tuning = {name: {d: statistics([r for r in rs if r.drive == d]) for d in DRIVES} for name, rs in results.items()}
    report, chosen, held_out, models, window_medians = {}, {}, {}, {}, {}
    for drive in DRIVES:
        other = [d for d in DRIVES if d != drive][0]
        chosen[drive] = min(CANDIDATES, key=lambda name: tuning[name][other]["median_m"])
        choosing = [r for r in results[chosen[drive]] if r.drive == other]
        systematic, height_systematic = calibrate_systematic(choosing), calibrate_height_systematic(choosing)
        models[drive], window_medians[other] = calibrate_rssi_height(
            drives[other], truth[f"cc{other}_first.mcap"], choosing, systematic, height_systematic
        )
        options = replace(
            CANDIDATES[chosen[drive]], systematic_sigma_m=systematic, height_systematic_sigma_m=height_systematic,
            rssi_height=models[drive],
        )
        held_out[drive] = run(drives, truth, options, [drive], args.tags, args.workers)
        phase_only = tuning[chosen[drive]][drive]
        report[drive] = (
            statistics(held_out[drive], systematic, in_covariance=True)
            # The graph's own sigma and geometry, from the phase-only run (this one adds the systematic sigmas).
            | {"height_systematic_sigma_m": height_systematic, "sigma_z_over_sigma_h": phase_only["sigma_z_over_sigma_h"],
               "phase_height_over_planar": phase_only["height_over_planar"], "inside_1sigma_graph": phase_only["inside_1sigma_graph"]}
            | truth_phase_statistics(drives[drive], truth[f"cc{drive}_first.mcap"], CANDIDATES[chosen[drive]])
        )
    wall = time.perf_counter() - started
    command = "python -m comparisons.known_trajectory_robot" + (f" --tags {args.tags}" if args.tags else "")
    args.out.mkdir(parents=True, exist_ok=True)
    load = (load_start, os.getloadavg()[0])
    (args.out / "README.md").write_text(markdown(report, chosen, models, window_medians, command, wall, tuning, load))
    document = {
        "held_out": report,
        "chosen": chosen,
        "rssi_height": {drive: asdict(model) for drive, model in models.items()},
        "rssi_window_height_median_m": window_medians,
        "tuning": tuning,
        "tags": {name: [asdict(r) | {"error_m": r.error_m} for r in rs] for name, rs in results.items()},
        "held_out_tags": {drive: [asdict(r) | {"error_m": r.error_m} for r in rs] for drive, rs in held_out.items()},
        "machine": {"cpu_model": cpu_name(), "cpu_count": os.cpu_count(), "platform": platform.platform()},
    }
    (args.out / "results.json").write_text(json.dumps(document, indent=1))
    for drive, s in report.items():
        print(
            f"held out {drive} ({chosen[drive]}): median {_cm(s['median_m'])} cm, p90 {_cm(s['p90_m'])} cm, "
            f"inside 1-sigma {100 * s['inside_1sigma']:.0f} %, wrong side {s['wrong_side']}, height {_cm(s['height_median_m'])} cm "
            f"(phase alone {_cm(s['phase_height_median_m'])}), z inside 1 sigma {100 * s['inside_1sigma_z']:.0f} %, "
            f"{s['runtime_s']:.2f} s/tag ({s['cpu_s']:.2f} s CPU); coherence {_cm(s['coherence_median_m'])} cm, plain LS {_cm(s['least_squares_median_m'])} cm"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
