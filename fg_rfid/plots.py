"""Figures of fg_rfid's results (matplotlib, Agg: no display needed).

Plotting is kept apart from the estimators: each function takes a result object and a path.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from fg_rfid.estimate import TrackResult
    from fg_rfid.handheld.guide import GuideResult


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _ellipse(ax, centre: np.ndarray, cov: np.ndarray, **style) -> None:
    """Draws the 1-sigma ellipse of a 2x2 covariance."""
    from matplotlib.patches import Ellipse

    values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
    values = np.maximum(values, 0.0)
    angle = math.degrees(math.atan2(vectors[1, 1], vectors[0, 1]))
    ax.add_patch(Ellipse(centre, 2 * math.sqrt(values[1]), 2 * math.sqrt(values[0]), angle=angle, fill=False, **style))


def plot_guide(result: GuideResult, path: str | Path) -> None:
    """The guided walk (like [P1] Fig. 19): the user's pose at every SCAN, the target,
    and where each SCAN's estimate put the target, with its 1-sigma ellipse and its distance
    error. World frame of the simulation, metres."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 7))
    xs = np.array([it.user_xy[0] for it in result.iterations])
    ys = np.array([it.user_xy[1] for it in result.iterations])
    ax.plot(xs, ys, "-o", color="tab:blue", ms=5, label="user at each SCAN")
    for it in result.iterations:
        x, y = it.user_xy
        ax.arrow(x, y, 0.3 * math.cos(it.user_facing_rad), 0.3 * math.sin(it.user_facing_rad),
                 head_width=0.06, color="tab:blue", length_includes_head=True)
        est = it.estimate
        beta = math.radians(est.bearing_deg)
        rot = it.user_facing_rad - math.pi / 2
        c, s = math.cos(rot), math.sin(rot)
        r = np.array([[c, -s], [s, c]])
        local = np.array([-est.distance_m * math.sin(beta), est.distance_m * math.cos(beta)])
        guess = np.array([x, y]) + r @ local
        ax.plot([x, guess[0]], [y, guess[1]], ":", color="tab:green", lw=1)
        ax.plot(*guess, "x", color="tab:green")
        if est.covariance is not None:
            _ellipse(ax, guess, r @ est.covariance @ r.T, color="tab:green", lw=1)
        ax.annotate(f"{it.distance_error_m:+.2f}", guess, textcoords="offset points", xytext=(4, 4),
                    fontsize=8, color="tab:red")
    ax.plot(*result.target_xy, "*", color="tab:red", ms=16, label="target")
    ax.plot([], [], "x:", color="tab:green", label="estimate, 1-sigma ellipse")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    verdict = "reached" if result.success else "not reached"
    ax.set_title(f"guide {result.scenario} seed {result.seed}, {result.method}: {verdict}, "
                 f"final distance {result.final_true_distance_m:.2f} m")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _area_box(ax: Any, area: dict[str, float] | None) -> None:
    """The setup's area as a dashed rectangle."""
    if area is None:
        return
    from matplotlib.patches import Rectangle

    ax.add_patch(Rectangle((area["x_min"], area["y_min"]), area["x_max"] - area["x_min"], area["y_max"] - area["y_min"],
                           fill=False, color="0.6", lw=1, ls="--"))


def _track_ellipses(ax: Any, result: TrackResult, every_s: float, colour: str, alpha: float) -> None:
    """1-sigma ellipses of the track's positions, one every ``every_s`` seconds."""
    last = None
    for p in result.positions:
        if p.covariance is None and p.sigma_x is None:
            continue
        if last is not None and (p.t_ns - last) * 1e-9 < every_s:
            continue
        last = p.t_ns
        cov = p.covariance if p.covariance is not None else np.diag([p.sigma_x**2, p.sigma_y**2])
        _ellipse(ax, np.array([p.x, p.y]), np.asarray(cov), color=colour, lw=0.8, alpha=alpha)


def plot_track(
    result: TrackResult,
    path: str | Path,
    truth_t_ns: np.ndarray | None = None,
    truth_xy: np.ndarray | None = None,
    antennas_xy: np.ndarray | None = None,
    area: dict[str, float] | None = None,
    ellipse_every_s: float = 2.0,
) -> None:
    """A tracked path against the truth (when given), with 1-sigma ellipses every
    ``ellipse_every_s`` seconds (like [P2] Fig. 16). World frame of the antennas, metres."""
    plt = _pyplot()
    t, xy = result.as_arrays()
    fig, ax = plt.subplots(figsize=(5, 8))
    _area_box(ax, area)
    if truth_xy is not None and len(truth_xy):
        ax.plot(truth_xy[:, 0], truth_xy[:, 1], "k-", lw=2, label="truth")
    label = f"{result.method}"
    if truth_xy is not None and truth_t_ns is not None and len(truth_xy) and len(t):
        true_at = np.stack([np.interp(t, truth_t_ns, truth_xy[:, k]) for k in (0, 1)], axis=1)
        label += f" (mean error {np.mean(np.linalg.norm(xy - true_at, axis=1)):.3f} m)"
    ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:blue", lw=1, label=label)
    _track_ellipses(ax, result, ellipse_every_s, "tab:blue", 0.7)
    if antennas_xy is not None:
        ax.plot(antennas_xy[:, 0], antennas_xy[:, 1], "r*", ms=10, label="antennas")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"Tracked tag {result.epc}")
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_track_comparison(
    results: dict[str, TrackResult],
    path: str | Path,
    truth_t_ns: np.ndarray,
    truth_xy: np.ndarray,
    antennas_xy: np.ndarray | None = None,
    area: dict[str, float] | None = None,
    ellipse_every_s: float = 2.0,
    title: str = "",
) -> None:
    """Several trackers' paths of one recording against the truth, like [P2] Fig. 16, which
    compares the estimates before and after its Kalman filter: one panel per method, each with
    its 1-sigma ellipses every ``ellipse_every_s`` seconds and its error over time below.
    World frame of the antennas, metres."""
    plt = _pyplot()
    methods = list(results)
    fig, axes = plt.subplots(2, len(methods), figsize=(4.2 * len(methods), 9),
                             gridspec_kw={"height_ratios": [3, 1]}, squeeze=False)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:purple")
    for col, (method, colour) in enumerate(zip(methods, colours)):
        result = results[method]
        ax, err_ax = axes[0, col], axes[1, col]
        t, xy = result.as_arrays()
        _area_box(ax, area)
        ax.plot(truth_xy[:, 0], truth_xy[:, 1], "k-", lw=2, label="truth")
        true_at = np.stack([np.interp(t, truth_t_ns, truth_xy[:, k]) for k in (0, 1)], axis=1)
        err = np.linalg.norm(xy - true_at, axis=1)
        ax.plot(xy[:, 0], xy[:, 1], "-", color=colour, lw=1, label=f"{method}: mean error {err.mean():.3f} m")
        _track_ellipses(ax, result, ellipse_every_s, colour, 0.8)
        if antennas_xy is not None:
            ax.plot(antennas_xy[:, 0], antennas_xy[:, 1], "r*", ms=10, label="antennas")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=7, loc="upper right")
        err_ax.plot((t - truth_t_ns[0]) * 1e-9, err, color=colour, lw=1)
        err_ax.set_xlabel("time (s)")
        err_ax.set_ylabel("error (m)")
        err_ax.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
