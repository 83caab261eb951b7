"""Tables and plots of a bench results document (see ``comparisons.bench``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from comparisons import seeds_note  # noqa: E402

COLOURS = {"scan": "tab:gray", "pf": "tab:orange", "fg": "tab:blue", "nn-kf": "tab:orange"}


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def write_report(doc: dict[str, Any], out: Path) -> None:
    """Writes ``README.md`` and the PNG plots of ``doc`` into ``out``."""
    summary = doc["summary"]
    machine = doc["machine"]
    hh = summary["handheld"]
    md = [
        "# fg_rfid bench",
        "",
        f"Machine: {machine['cpu']} ({machine['cpu_count']} cores), {machine['platform']}; "
        + ", ".join(f"{k} {v}" for k, v in machine["versions"].items())
        + f". Wall time {doc['wall_time_s']:.0f} s.",
        "",
        "Plan: " + ", ".join(f"{k}={v}" for k, v in doc["plan"].items()),
        "",
        "Seeds: handheld " + seeds_note(doc["plan"]["handheld_seeds"]) + " Closed loop: "
        + seeds_note(doc["plan"]["guide_seeds"]) + " Fixed antennas: " + seeds_note(doc["plan"]["fixed_seeds"]),
        "",
        "## Handheld: final SCAN of each walk, and every SCAN",
        "",
        markdown_table(
            ["method", "runs", "failed", "final median |d err| m", "final p90 |d err| m", "final median |bearing err| deg",
             "all-scan median |d err| m", "all-scan median |bearing err| deg", "coverage d", "coverage bearing",
             "time per SCAN ms (estimator total / SCANs)", "bound d m (final)", "bound bearing deg (final)"],
            [[m, s["runs"], s["failed_runs"], s["final_median_distance_error_m"], s["final_p90_distance_error_m"],
              s["final_median_bearing_error_deg"], s["all_median_distance_error_m"], s["all_median_bearing_error_deg"],
              s["coverage_distance"], s["coverage_bearing"], s["median_update_ms"], s["final_median_bound_distance_m"],
              s["final_median_bound_bearing_deg"]] for m, s in hh.items()],
        ),
        "",
        "Coverage: share of SCAN estimates whose true value lies within one reported sigma "
        "(68 % for an honest Gaussian sigma). The bound is the Cramer-Rao bound of the phase model "
        "with the walk known (every read up to that SCAN, one offset per channel run): no estimator "
        "that does not know the walk can beat it.",
        "",
        "## Guide: closed-loop walks",
        "",
        markdown_table(
            ["method", "walks", "failed", "success rate", "median iterations", "median final true distance m"],
            [[m, s["walks"], s["failed_runs"], s["success_rate"], s["median_iterations"], s["median_final_true_distance_m"]]
             for m, s in summary["guide"].items()],
        ),
        "",
        "## Fixed antennas: mean position error per path",
        "",
    ]
    rows = []
    for method, per_path in summary["fixed"].items():
        for path, s in per_path.items():
            rows.append([method, path, s["runs"], s["failed_runs"], s["mean_error_m"], s["median_speed_factor"], s["median_bound_m"]])
    md.append(markdown_table(["method", "path", "runs", "failed", "mean error m", "x real time", "bound m (1 s of reads)"], rows))
    failures = [r for rs in doc["records"].values() for r in rs if "failed" in r]
    if failures:
        md += ["", "## Failed runs", ""] + [f"- {r.get('scenario', r.get('path'))} seed {r['seed']} {r['method']}: {r['failed']}" for r in failures]
    md += ["", "## Plots", ""]
    for png in _plots(doc, out):
        md.append(f"![{png}]({png})")
    walks = [r for r in doc["records"]["guide"] if r.get("png")]
    if walks:
        md += ["", "## Guided walks ([P1] Fig. 19)", "",
               "The user's pose at every SCAN, the target, and where each SCAN's estimate put it with its "
               "1-sigma ellipse and its distance error; one walk per scenario and method, from the same start.", ""]
        for r in walks:
            md.append(f"{r['scenario']} seed {r['seed']}, {r['method']}: "
                      f"{'reached the tag' if r.get('success') else 'did not reach the tag'}")
            md += ["", f"![{r['png']}]({r['png']})", ""]
    (out / "README.md").write_text("\n".join(md) + "\n")


def _plots(doc: dict[str, Any], out: Path) -> list[str]:
    written = []
    records = [r for r in doc["records"]["handheld"] if "failed" not in r]
    if records:
        written += [_distance_vs_truth(records, out), _bearing_vs_angle(records, out), _per_iteration(records, out),
                    _error_vs_bound(records, out)]
    fixed = [r for r in doc["records"]["fixed"] if "failed" not in r and r.get("track")]
    if fixed:
        written.append(_tracks(fixed, out))
    return written


def _scatter_by_method(ax: Any, records: list[dict[str, Any]], x: Any, y: Any) -> None:
    """One scatter per method of ``(x(r), y(r))`` over its records."""
    for method in COLOURS:
        rs = [r for r in records if r["method"] == method]
        if rs:
            ax.scatter([x(r) for r in rs], [y(r) for r in rs], s=8, alpha=0.5, color=COLOURS[method], label=method)


def _finish(fig: Any, ax: Any, out: Path, name: str, xlabel: str, ylabel: str, title: str) -> str:
    """Labels, legend and title; writes ``out / name`` and returns ``name``."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def _distance_vs_truth(records: list[dict[str, Any]], out: Path) -> str:
    """[P1] Fig. 17: absolute distance error against the true distance."""
    fig, ax = plt.subplots(figsize=(6, 4))
    _scatter_by_method(ax, records, lambda r: r["true_distance_m"], lambda r: abs(r["distance_error_m"]))
    ax.set_yscale("log")
    return _finish(fig, ax, out, "handheld_distance_error.png", "true distance (m)", "|distance error| (m)",
                   "Distance error vs true distance (cf. [P1] Fig. 17)")


def _bearing_vs_angle(records: list[dict[str, Any]], out: Path) -> str:
    """[P1] Fig. 16: absolute bearing error against the true angle; the diagonal is where
    guidance stops converging (eq. 48)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    _scatter_by_method(ax, records, lambda r: abs(r["true_bearing_deg"]), lambda r: abs(r["bearing_error_deg"]))
    lim = max(45.0, max(abs(r["true_bearing_deg"]) for r in records))
    ax.plot([0, lim], [0, lim], color="tab:green", lw=1, label="|error| = |angle|")
    return _finish(fig, ax, out, "handheld_bearing_error.png", "|true bearing| (deg)", "|bearing error| (deg)",
                   "Bearing error vs true angle (cf. [P1] Fig. 16)")


def _per_iteration(records: list[dict[str, Any]], out: Path) -> str:
    """[P1] Fig. 18: normalised distance error per iteration (median and quartiles)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for method in COLOURS:
        rs = [r for r in records if r["method"] == method]
        if not rs:
            continue
        scans = sorted({r["scan"] for r in rs})
        med, lo, hi = [], [], []
        for k in scans:
            v = [abs(r["distance_error_m"]) / r["true_distance_m"] for r in rs if r["scan"] == k]
            med.append(np.median(v))
            lo.append(np.percentile(v, 25))
            hi.append(np.percentile(v, 75))
        ax.plot(scans, med, "o-", color=COLOURS[method], label=method)
        ax.fill_between(scans, lo, hi, color=COLOURS[method], alpha=0.15)
    ax.set_yscale("log")
    return _finish(fig, ax, out, "handheld_per_iteration.png", "iteration (SCAN)", "|distance error| / true distance",
                   "Normalised distance error per iteration (cf. [P1] Fig. 18)")


def _error_vs_bound(records: list[dict[str, Any]], out: Path) -> str:
    """Each SCAN's distance error against the Cramer-Rao bound at that SCAN."""
    fig, ax = plt.subplots(figsize=(6, 4))
    bounded = [r for r in records if np.isfinite(r["bound_distance_m"])]
    _scatter_by_method(ax, bounded, lambda r: r["bound_distance_m"], lambda r: abs(r["distance_error_m"]))
    finite = [r["bound_distance_m"] for r in bounded]
    if finite:
        lo, hi = min(finite), max(finite)
        ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="error = bound")
    ax.set_xscale("log")
    ax.set_yscale("log")
    return _finish(fig, ax, out, "handheld_error_vs_bound.png", "Cramer-Rao bound of distance (m)",
                   "|distance error| (m)", "Handheld distance error vs the physical floor")


def _tracks(records: list[dict[str, Any]], out: Path) -> str:
    """[P2] Fig. 16: estimated paths against the truth, one panel per path."""
    paths = sorted({r["path"] for r in records})
    fig, axes = plt.subplots(1, len(paths), figsize=(4 * len(paths), 6), squeeze=False)
    for ax, path in zip(axes[0], paths):
        truth_drawn = False
        for r in records:
            if r["path"] != path:
                continue
            tr = r["track"]
            if not truth_drawn:
                ax.plot(tr["true_x"], tr["true_y"], "k-", lw=2, label="truth")
                truth_drawn = True
            ax.plot(tr["x"], tr["y"], "-", lw=1, color=COLOURS.get(r["method"], "tab:red"),
                    label=f"{r['method']} ({r['mean_error_m']:.3f} m)")
        ax.set_xlim(-0.2, 3.2)
        ax.set_ylim(-0.2, 6.2)
        ax.set_aspect("equal")
        ax.set_title(path)
        ax.set_xlabel("x (m)")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("y (m)")
    fig.suptitle("Fixed antennas: tracks vs truth (cf. [P2] Fig. 16)")
    fig.tight_layout()
    fig.savefig(out / "fixed_tracks.png", dpi=110)
    plt.close(fig)
    return "fixed_tracks.png"
