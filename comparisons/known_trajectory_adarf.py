"""Known-trajectory localisation on the real AdaRF rail recordings: the factor graph against the
plain least-squares baseline.

Six recordings (``data/adarf-d1-train`` in the repository), five tags each, 30 tags in all.
Every estimator runs with one set of parameters for every file; the leave-one-experiment-out
table then chooses, for each held-out recording, the variant (the default or one of
:data:`ABLATION`) with the lowest median error on the other five, and reports it on the
held-out one. Writes, into ``comparisons/results/known_trajectory/``:

- ``adarf_d1_train.md``: per-file and overall error (median, mean, 90th percentile), runtime per
  tag, how often the truth falls inside the reported 1- and 2-sigma ellipses, an ablation of
  the model's parts, and the machine;
- ``adarf_d1_train.png``: estimates against truth with 1-sigma ellipses, and the error CDF;
- ``adarf_d1_train.json``: every tag's numbers.

Run: ``python -m comparisons.known_trajectory_adarf [--data DIR] [--out DIR] [--no-ablation]``.

The baseline is the README's: phase unwrapped per (antenna, frequency) along the rail, fitted by
plain least squares with one offset per frequency (no multipath model, no robust loss), started
from the same coherence-grid peak as the factor graph.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2

from comparisons import RESULTS_DIR
from comparisons.machine import cpu_name
from fg_rfid.known_trajectory.coherence import coherence_grid, coherence_peaks
from fg_rfid.known_trajectory.looks import group_looks, usable_reads
from fg_rfid.known_trajectory import (
    KnownTrajectoryOptions,
    RobustKernel,
    fit_known_trajectory,
)
from fg_rfid.recording import DevicePoses, Setup, TagReads, open_recording
from fg_rfid.signal import unwrap_per_channel, wavelength_m

DEFAULT_DATA = Path(__file__).resolve().parents[1] / "data" / "adarf-d1-train"
DEFAULT_OUT = RESULTS_DIR / "known_trajectory"
NAME = "adarf_d1_train"

#: Variants of the factor graph for the ablation, each differing from the default in one part.
ABLATION: dict[str, KnownTrajectoryOptions] = {
    "no multipath process": KnownTrajectoryOptions(multipath=False),
    "no robust kernel": KnownTrajectoryOptions(robust=RobustKernel.NONE),
    "multipath length 0.2 m": KnownTrajectoryOptions(multipath_length_m=0.2),
    "multipath length 0.8 m": KnownTrajectoryOptions(multipath_length_m=0.8),
}


@dataclass
class TagResult:
    file: str
    epc: str
    truth: tuple[float, float]
    estimate: tuple[float, float]
    covariance: list[list[float]] | None
    runtime_s: float

    @property
    def error_m(self) -> float:
        return float(np.hypot(self.estimate[0] - self.truth[0], self.estimate[1] - self.truth[1]))

    @property
    def mahalanobis2(self) -> float | None:
        if self.covariance is None:
            return None
        e = np.subtract(self.estimate, self.truth)
        return float(e @ np.linalg.solve(np.asarray(self.covariance), e))


# -- the estimators ---------------------------------------------------------------------------------
#
# Both take one tag's reads, the antenna poses and the setup, and return (xy, covariance or None,
# runtime_s); each file is read once (streaming a 1.5 MB recording for every tag would dominate).
# ``fit_known_trajectory`` is the estimator behind ``locate_known_trajectory`` without the file.

Estimator = Callable[[TagReads, DevicePoses, Setup], tuple[np.ndarray, "np.ndarray | None", float]]


def factor_graph(options: KnownTrajectoryOptions) -> Estimator:
    """The project's estimator with ``options``."""

    def estimate(reads: TagReads, poses: DevicePoses, setup: Setup) -> tuple[np.ndarray, np.ndarray, float]:
        started = time.perf_counter()
        fit = fit_known_trajectory(reads, poses, setup.area, phase_wrap_rad=setup.phase_wrap_rad, options=options)
        return fit.position[:2], fit.covariance[:2, :2], time.perf_counter() - started

    return estimate


def plain_least_squares(reads: TagReads, poses: DevicePoses, setup: Setup) -> tuple[np.ndarray, None, float]:
    """The baseline: unwrapped phase, one offset per frequency, plain least squares."""
    started = time.perf_counter()
    looks = group_looks(*usable_reads(reads, poses))
    shortest = float(np.min(wavelength_m(reads.frequency_hz)))
    gx, gy, cost = coherence_grid(looks, setup.area, shortest / 16.0)
    start = coherence_peaks(gx, gy, cost, 1, shortest / 4.0)[0]
    phase, _ = unwrap_per_channel(reads.t_ns, reads.phase_rad, reads.antenna, reads.frequency_hz)
    antenna = poses.position_at(reads.t_ns)
    k = 4.0 * np.pi / wavelength_m(reads.frequency_hz)
    _, channel = np.unique(np.column_stack([reads.antenna, np.round(reads.frequency_hz)]), axis=0, return_inverse=True)
    channel = channel.ravel()
    n_channels = int(channel.max()) + 1

    def distance(p: np.ndarray) -> np.ndarray:
        return np.sqrt((p[0] - antenna[:, 0]) ** 2 + (p[1] - antenna[:, 1]) ** 2 + antenna[:, 2] ** 2)

    def residual(theta: np.ndarray) -> np.ndarray:
        return phase - k * distance(theta[:2]) - theta[2 + channel]

    first = phase - k * distance(start)
    offsets = np.array([first[channel == c].mean() for c in range(n_channels)])
    solution = least_squares(residual, np.concatenate([start, offsets]), x_scale=np.r_[0.01, 0.01, np.ones(n_channels)])
    return solution.x[:2], None, time.perf_counter() - started


# -- running and summarising ------------------------------------------------------------------------


def load(data_dir: Path, truth: dict[str, dict[str, list[float]]]) -> dict[str, tuple[TagReads, DevicePoses, Setup]]:
    """Every recording's reads, poses and setup, read once."""
    out = {}
    for file in sorted(truth):
        recording = open_recording(data_dir / file)
        recording.require_mode("known_trajectory")
        out[file] = (recording.reads(), recording.device_poses(), recording.setup)
    return out


def run(
    recordings: dict[str, tuple[TagReads, DevicePoses, Setup]],
    estimator: Estimator,
    truth: dict[str, dict[str, list[float]]],
) -> list[TagResult]:
    results = []
    for file in sorted(truth):
        reads, poses, setup = recordings[file]
        for epc, xy in sorted(truth[file].items()):
            estimate, covariance, runtime = estimator(reads.select(reads.epc == epc), poses, setup)
            results.append(
                TagResult(
                    file=file,
                    epc=epc,
                    truth=(float(xy[0]), float(xy[1])),
                    estimate=(float(estimate[0]), float(estimate[1])),
                    covariance=None if covariance is None else np.asarray(covariance).tolist(),
                    runtime_s=float(runtime),
                )
            )
    return results


def statistics(results: Sequence[TagResult]) -> dict[str, float]:
    errors = np.array([r.error_m for r in results])
    out = {
        "median_m": float(np.median(errors)),
        "mean_m": float(np.mean(errors)),
        "p90_m": float(np.percentile(errors, 90)),
        "max_m": float(np.max(errors)),
        "runtime_s": float(np.mean([r.runtime_s for r in results])),
    }
    d2 = [r.mahalanobis2 for r in results if r.mahalanobis2 is not None]
    if d2:
        # Inside the 1- and 2-sigma ellipses: 39.3 % and 86.5 % if sigma were right.
        out["inside_1sigma"] = float(np.mean(np.array(d2) <= chi2.ppf(0.393469, 2)))
        out["inside_2sigma"] = float(np.mean(np.array(d2) <= chi2.ppf(0.864665, 2)))
    return out


def leave_one_out(variants: dict[str, list[TagResult]]) -> tuple[dict[str, str], list[TagResult]]:
    """For each recording, the variant with the lowest median error on the others, and its
    results on that recording: every setting is chosen without the held-out experiment."""
    files = sorted({r.file for r in next(iter(variants.values()))})
    chosen, held_out = {}, []
    for file in files:
        chosen[file] = min(
            variants, key=lambda name: float(np.median([r.error_m for r in variants[name] if r.file != file]))
        )
        held_out += [r for r in variants[chosen[file]] if r.file == file]
    return chosen, held_out


def _cm(value: float) -> str:
    return f"{100 * value:.1f}"


def markdown(
    ours: list[TagResult], baseline: list[TagResult], ablation: dict[str, list[TagResult]], data_dir: Path, wall_s: float
) -> str:
    loo = ""
    if ablation:
        chosen, held_out = leave_one_out({"default": ours} | ablation)
        h, b = statistics(held_out), statistics(baseline)
        gain = 1.0 - h["median_m"] / b["median_m"]
        loo = "\n".join(
            [
                "## Leave one experiment out",
                "",
                "For each recording, the variant (default or one of the ablation's) with the lowest median error on the",
                "other five is chosen and reported on the held-out one. Plain LS has no setting to choose.",
                "",
                "| held out | chosen variant |",
                "| --- | --- |",
                *[f"| {file} | {name} |" for file, name in chosen.items()],
                "",
                "| estimator | median (cm) | mean (cm) | p90 (cm) | max (cm) | runtime per tag (s) | inside 1-sigma | inside 2-sigma |",
                "| --- | --- | --- | --- | --- | --- | --- | --- |",
                _overall_row("factor graph, held out", h),
                _overall_row("plain LS", b),
                "",
                f"Held-out median {100 * gain:.0f} % below plain least squares (issue 13 asks for at least 30 %).",
                "",
            ]
        )
    files = sorted({r.file for r in ours})
    lines = [
        "# Known-trajectory localisation on the AdaRF rail recordings",
        "",
        f"Data: `data/{data_dir.name}` ({len(files)} recordings, {len(ours)} tags; truth from `truth.json`).",
        "Reproduce: `python -m comparisons.known_trajectory_adarf`. One set of parameters for every file",
        "(`KnownTrajectoryOptions()` defaults).",
        "",
        "Tuning: the defaults were developed on these six recordings, so the first tables are in-sample; "
        "the section *Leave one experiment out* chooses every setting without the held-out recording and "
        "gives the held-out figures.",
        "",
        "- **factor graph**: `fg_rfid.known_trajectory.locate_known_trajectory`: wrapped phase",
        "  residuals of every read, one offset per channel, a Gauss-Markov multipath process along the",
        "  rail shared by the channels, Huber looks, noise estimated from the data, GTSAM LM.",
        "- **plain LS**: the README's baseline: phase unwrapped per frequency, one offset per frequency,",
        "  plain least squares (scipy), started from the same coherence peak.",
        "",
        "## Error per file (cm)",
        "",
        "| file | tags | factor graph median | mean | p90 | plain LS median | mean | p90 |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for file in files:
        a = statistics([r for r in ours if r.file == file])
        b = statistics([r for r in baseline if r.file == file])
        n = sum(r.file == file for r in ours)
        lines.append(
            f"| {file} | {n} | {_cm(a['median_m'])} | {_cm(a['mean_m'])} | {_cm(a['p90_m'])} "
            f"| {_cm(b['median_m'])} | {_cm(b['mean_m'])} | {_cm(b['p90_m'])} |"
        )
    a, b = statistics(ours), statistics(baseline)
    lines += [
        f"| **all** | {len(ours)} | **{_cm(a['median_m'])}** | **{_cm(a['mean_m'])}** | **{_cm(a['p90_m'])}** "
        f"| {_cm(b['median_m'])} | {_cm(b['mean_m'])} | {_cm(b['p90_m'])} |",
        "",
        "## Overall",
        "",
        "| estimator | median (cm) | mean (cm) | p90 (cm) | max (cm) | runtime per tag (s) | truth inside 1-sigma ellipse | inside 2-sigma |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
        _overall_row("factor graph", a),
        _overall_row("plain LS", b),
        "",
        "A right sigma puts the truth inside the 1-sigma ellipse for 39 % of the tags and inside the",
        "2-sigma ellipse for 86 %. On simulated rails with the modelled error (read noise plus a",
        "Gauss-Markov multipath along the rail) the factor graph's sigma is about right",
        "(`tests/known_trajectory/test_graph.py`); on these recordings it is too small, because part of the",
        "error is systematic and does not show in the residuals: antenna and tag phase patterns, the",
        "antenna's phase centre against the rail coordinates, the tags' placement. One aperture cannot",
        "tell these from the tag's distance; a calibration (reference tags) could.",
        "",
    ]
    if loo:
        lines.append(loo)
    if ablation:
        lines += [
            "## Ablation: the factor graph with one part changed",
            "",
            "| variant | median (cm) | mean (cm) | p90 (cm) | max (cm) | runtime per tag (s) | inside 1-sigma | inside 2-sigma |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
            _overall_row("default", a),
        ]
        lines += [_overall_row(name, statistics(results)) for name, results in ablation.items()]
        lines.append("")
    lines += [
        "## Machine",
        "",
        f"- processor: `{platform.processor() or platform.machine()}` ({cpu_name()}), cpu_count: {os.cpu_count()}",
        f"- {platform.platform()}, Python {platform.python_version()}, numpy {np.__version__}, "
        f"gtsam {metadata.version('gtsam')}",
        f"- runtime is the estimator's own time per tag (file reading excluded); whole run {wall_s:.0f} s",
        "",
    ]
    return "\n".join(lines)


def _overall_row(name: str, s: dict[str, float]) -> str:
    inside1 = f"{100 * s['inside_1sigma']:.0f} %" if "inside_1sigma" in s else "n/a"
    inside2 = f"{100 * s['inside_2sigma']:.0f} %" if "inside_2sigma" in s else "n/a"
    return (
        f"| {name} | {_cm(s['median_m'])} | {_cm(s['mean_m'])} | {_cm(s['p90_m'])} | {_cm(s['max_m'])} "
        f"| {s['runtime_s']:.2f} | {inside1} | {inside2} |"
    )


def plot(ours: list[TagResult], baseline: list[TagResult], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    files = sorted({r.file for r in ours})
    fig, axes = plt.subplots(2, 4, figsize=(17, 8.5))
    for ax, file in zip(axes.ravel(), files):
        for r, base in zip([r for r in ours if r.file == file], [r for r in baseline if r.file == file]):
            ax.plot(*r.truth, "k+", ms=10, mew=1.5)
            ax.plot(*base.estimate, "o", color="0.6", ms=4)
            ax.plot(*r.estimate, "o", color="C0", ms=4)
            ax.plot([r.truth[0], r.estimate[0]], [r.truth[1], r.estimate[1]], color="C0", lw=0.6)
            vals, vecs = np.linalg.eigh(np.asarray(r.covariance))
            angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
            width, height = 2 * np.sqrt(vals[1]), 2 * np.sqrt(vals[0])
            ax.add_patch(Ellipse(r.estimate, width, height, angle=angle, fill=False, color="C0", lw=1))
        ax.plot([0.02, 1.0], [0, 0], color="C3", lw=3, label="rail (antenna)")
        ax.set_title(file, fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlim(-0.1, 1.1)
        ax.set_ylim(-0.05, 1.15)
        ax.grid(alpha=0.3)
    axes[0, 0].plot([], [], "k+", label="truth")
    axes[0, 0].plot([], [], "o", color="C0", label="factor graph (1-sigma ellipse)")
    axes[0, 0].plot([], [], "o", color="0.6", label="plain LS")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    cdf = axes[1, 2]
    for results, label, color in [(ours, "factor graph", "C0"), (baseline, "plain LS", "0.5")]:
        e = np.sort([100 * r.error_m for r in results])
        cdf.step(e, np.arange(1, e.size + 1) / e.size, where="post", color=color, label=label)
    cdf.set_xlabel("error (cm)")
    cdf.set_ylabel("fraction of tags")
    cdf.set_title("error CDF, 30 tags", fontsize=9)
    cdf.grid(alpha=0.3)
    cdf.legend(fontsize=8)
    calib = axes[1, 3]
    d = np.sqrt([r.mahalanobis2 for r in ours])
    d.sort()
    calib.step(d, np.arange(1, d.size + 1) / d.size, where="post", color="C0", label="factor graph")
    grid = np.linspace(0, max(4.0, float(d.max())), 200)
    calib.plot(grid, chi2.cdf(grid**2, 2), "k--", lw=1, label="if sigma were right")
    calib.set_xlabel("error in sigmas (Mahalanobis distance)")
    calib.set_title("uncertainty calibration", fontsize=9)
    calib.grid(alpha=0.3)
    calib.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", dest="data_dir", type=Path, default=DEFAULT_DATA, help="folder with the .mcap files and truth.json")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="where the table, plot and JSON go")
    parser.add_argument("--no-ablation", action="store_true", help="skip the ablation variants")
    args = parser.parse_args(argv)
    truth_path = args.data_dir / "truth.json"
    if not truth_path.exists():
        print(f"error: {truth_path} not found: give the folder of the AdaRF recordings", file=sys.stderr)
        return 2
    truth = json.loads(truth_path.read_text())
    started = time.perf_counter()
    recordings = load(args.data_dir, truth)
    ours = run(recordings, factor_graph(KnownTrajectoryOptions()), truth)
    baseline = run(recordings, plain_least_squares, truth)
    ablation = {}
    if not args.no_ablation:
        for name, options in ABLATION.items():
            ablation[name] = run(recordings, factor_graph(options), truth)
    wall = time.perf_counter() - started
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{NAME}.md").write_text(markdown(ours, baseline, ablation, args.data_dir, wall))
    plot(ours, baseline, args.out / f"{NAME}.png")
    document = {
        "factor_graph": {"summary": statistics(ours), "tags": [vars(r) | {"error_m": r.error_m} for r in ours]},
        "plain_least_squares": {"summary": statistics(baseline), "tags": [vars(r) | {"error_m": r.error_m} for r in baseline]},
        "ablation": {name: statistics(results) for name, results in ablation.items()},
        "leave_one_out": (
            {"chosen": leave_one_out({"default": ours} | ablation)[0],
             "summary": statistics(leave_one_out({"default": ours} | ablation)[1])}
            if ablation else None
        ),
        "machine": {
            "processor": platform.processor(),
            "cpu_model": cpu_name(),
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
        },
    }
    (args.out / f"{NAME}.json").write_text(json.dumps(document, indent=1))
    a, b = statistics(ours), statistics(baseline)
    print(
        f"factor graph: median {_cm(a['median_m'])} cm, mean {_cm(a['mean_m'])} cm, p90 {_cm(a['p90_m'])} cm, "
        f"{a['runtime_s']:.2f} s/tag; plain LS: median {_cm(b['median_m'])} cm, mean {_cm(b['mean_m'])} cm, "
        f"p90 {_cm(b['p90_m'])} cm; written to {args.out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
