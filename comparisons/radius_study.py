"""The assumed-radius study of [P1] section II-C (Figs. 5-7).

One SCAN sweeps +-45 deg at the true radius 0.5 m; the target is 1-10 m from the user at a
random bearing within the sweep. The single-scan least squares (``fg_rfid.handheld.scan_ls``)
is solved for assumed radii 0.45-0.55 m:

- ideal (noiseless phase and rotation), unbounded search: the bearing error (Fig. 5) and the
  distance error (Fig. 6) against the true distance;
- noisy (phase N(0, 0.1 rad), rotation N(0, 1 deg)), the paper's bounded 20 m x 20 m search
  area: the distance error and the minimised cost (11) against the assumed radius (Fig. 7).

Writes PNG plots and a Markdown table to ``comparisons/results/radius_study/``.

Usage: ``python -m comparisons.radius_study [--quick] [--workers 2]``
"""

from __future__ import annotations

import argparse
import platform
import time
from multiprocessing import Pool

import numpy as np

from comparisons import RESULTS_DIR
from fg_rfid.handheld.scan_ls import SEARCH_BOX, device_positions, fit_scan
from fg_rfid.signal import wrap_deg
from fg_rfid.signal import wavelength_m

OUT = RESULTS_DIR / "radius_study"
TRUE_RADIUS_M = 0.5
RADII_M = (0.45, 0.475, 0.5, 0.525, 0.55)
DISTANCES_M = tuple(float(d) for d in range(1, 11))
SWEEP_DEG = 45.0
READS = 120
FREQUENCY_HZ = 866.9e6
PHASE_NOISE_RAD = 0.1
ROT_NOISE_DEG = 1.0


def simulate_scan(rng: np.random.Generator, distance_m: float, noisy: bool):
    """``(phase, rot, target_xy)`` of one SCAN: rot = 45 deg sin(2 pi tau), as a hand sweeps
    (ahead, to one side, across, back)."""
    rot = np.radians(SWEEP_DEG) * np.sin(2 * np.pi * np.arange(READS) / READS)
    bearing = np.radians(rng.uniform(-SWEEP_DEG, SWEEP_DEG))
    target = distance_m * np.array([-np.sin(bearing), np.cos(bearing)])
    lam = float(wavelength_m(FREQUENCY_HZ))
    d = np.linalg.norm(target - device_positions(rot, TRUE_RADIUS_M), axis=1)
    phase = 4 * np.pi / lam * d + rng.uniform(0, 2 * np.pi)
    if noisy:
        phase = phase + rng.normal(0, PHASE_NOISE_RAD, READS)
        rot = rot + np.radians(rng.normal(0, ROT_NOISE_DEG, READS))
    return phase, rot, target


def _run_cell(task: tuple[int, int, int, int]) -> tuple[int, int, np.ndarray]:
    """Errors and costs (3, radius, trial) of one (condition, distance); its own random stream."""
    c, i, trials, seed = task
    rng = np.random.default_rng([seed, c, i])
    noisy = c == 1
    bounds = SEARCH_BOX if noisy else None
    lam = float(wavelength_m(FREQUENCY_HZ))
    out = np.full((3, len(RADII_M), trials), np.nan)
    for t in range(trials):
        phase, rot, target = simulate_scan(rng, DISTANCES_M[i], noisy)
        true_angle = np.degrees(np.arctan2(target[1], target[0]))
        for j, a in enumerate(RADII_M):
            fit = fit_scan(phase, rot, lam, radius_m=a, bounds=bounds)
            # eqs. (16)-(17): angle and distance errors of the estimate.
            out[0, j, t] = abs(wrap_deg(true_angle - np.degrees(np.arctan2(fit.y_m, fit.x_m))))
            out[1, j, t] = abs(DISTANCES_M[i] - fit.distance_m)
            out[2, j, t] = fit.cost
    return c, i, out


def run(trials: int, seed: int = 0, workers: int = 2) -> dict[str, np.ndarray]:
    """Errors and costs, arrays (condition, distance, radius, trial): ``a_err_deg``, ``d_err_m``, ``cost``.

    Condition 0 is ideal and unbounded, 1 noisy and bounded.
    """
    shape = (2, len(DISTANCES_M), len(RADII_M), trials)
    out = {k: np.full(shape, np.nan) for k in ("a_err_deg", "d_err_m", "cost")}
    tasks = [(c, i, trials, seed) for c in (0, 1) for i in range(len(DISTANCES_M))]
    with Pool(max(1, min(2, workers))) as pool:
        for c, i, cell in pool.imap_unordered(_run_cell, tasks):
            out["a_err_deg"][c, i], out["d_err_m"][c, i], out["cost"][c, i] = cell
    return out


def _spearman(x: np.ndarray, y: np.ndarray) -> float:
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


def write_outputs(res: dict[str, np.ndarray], trials: int, wall_s: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    OUT.mkdir(parents=True, exist_ok=True)
    med = {k: np.median(v, axis=-1) for k, v in res.items()}
    dist = np.array(DISTANCES_M)

    fig, ax = plt.subplots(figsize=(6, 4))
    for j, a in enumerate(RADII_M):
        ax.plot(dist, med["a_err_deg"][0, :, j], marker="o", label=f"a_smd = {a:.3f} m")
    ax.set(xlabel="true distance (m)", ylabel="median A_err (deg)",
           title="Fig. 5: bearing error, ideal, unbounded (true a = 0.5 m)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(OUT / "fig5_angle_error_ideal.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    for j, a in enumerate(RADII_M):
        ax.semilogy(dist, np.maximum(med["d_err_m"][0, :, j], 1e-9), marker="o", label=f"a_smd = {a:.3f} m")
    ax.set(xlabel="true distance (m)", ylabel="median D_err (m)",
           title="Fig. 6: distance error, ideal, unbounded (true a = 0.5 m)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(OUT / "fig6_distance_error_ideal.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax2 = ax.twinx()
    radii = np.array(RADII_M)
    colours = plt.cm.viridis(np.linspace(0, 1, len(DISTANCES_M)))
    for i, d in enumerate(DISTANCES_M):
        ax.semilogy(radii, np.maximum(med["d_err_m"][1, i], 1e-6), "-o", color=colours[i], label=f"{d:.0f} m", ms=3)
        ax2.semilogy(radii, med["cost"][1, i], "--", color=colours[i], ms=3)
    ax.axvline(TRUE_RADIUS_M, color="gray", ls=":")
    ax.set(xlabel="assumed radius a_smd (m)", ylabel="median D_err (m), solid",
           title="Fig. 7: noisy (0.1 rad, 1 deg), 20 m x 20 m box")
    ax2.set_ylabel("median cost (11), dashed")
    ax.legend(fontsize=7, ncol=2, title="true distance", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(OUT / "fig7_distance_error_cost_noisy.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.loglog(res["cost"][1].ravel(), np.maximum(res["d_err_m"][1].ravel(), 1e-4), ".", alpha=0.4)
    ax.set(xlabel="cost (11)", ylabel="D_err (m)", title="noisy fits: cost vs distance error")
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(OUT / "cost_vs_distance_error_noisy.png", dpi=120)
    plt.close(fig)

    rho_per_d = [_spearman(res["cost"][1, i].ravel(), res["d_err_m"][1, i].ravel()) for i in range(len(DISTANCES_M))]
    # Cost as a criterion: for every noisy scan, keep the assumed radius with the lowest cost.
    pick = np.argmin(res["cost"][1], axis=1)  # (distance, trial)
    picked_err = np.take_along_axis(res["d_err_m"][1], pick[:, None, :], axis=1)[:, 0, :]
    true_j = RADII_M.index(TRUE_RADIUS_M)
    lines = [
        "# Assumed-radius study (handheld paper, section II-C, Figs. 5-7)",
        "",
        f"True radius {TRUE_RADIUS_M} m, sweep +-{SWEEP_DEG:.0f} deg, {READS} reads per scan at "
        f"{FREQUENCY_HZ / 1e6:.1f} MHz, target at a uniform random bearing within the sweep, "
        f"{trials} random targets per distance; medians over them.",
        "Ideal: noiseless, unbounded search. Noisy: phase N(0, 0.1 rad), rotation N(0, 1 deg), "
        "the paper's 20 m x 20 m search box in front of the user.",
        "",
        "Nothing here is tuned: the paper's single-SCAN cost on random targets, no estimator setting chosen "
        "on these draws (the simulated walks' tuning seeds 1-20 do not enter).",
        "",
        "Reproduce: `python -m comparisons.radius_study" + (" --quick`" if trials < 10 else "`"),
        f"({platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
        f"{platform.processor() or platform.platform()}; wall time {wall_s:.0f} s).",
        "",
    ]
    for c, name in enumerate(("ideal, unbounded", "noisy, bounded")):
        lines += [f"## {name}: median A_err (deg) / median D_err (m) / median cost (11)", ""]
        lines.append("| distance (m) | " + " | ".join(f"a = {a:.3f} m" for a in RADII_M) + " |")
        lines.append("| --- |" + " --- |" * len(RADII_M))
        for i, d in enumerate(DISTANCES_M):
            cells = [f"{med['a_err_deg'][c, i, j]:.2f} / {med['d_err_m'][c, i, j]:.3g} / {med['cost'][c, i, j]:.2g}"
                     for j in range(len(RADII_M))]
            lines.append(f"| {d:.0f} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += [
        "## Findings",
        "",
        f"- Bearing: the largest median A_err over all distances and assumed radii is "
        f"{np.max(med['a_err_deg'][0]):.2f} deg (ideal) and {np.max(med['a_err_deg'][1]):.2f} deg (noisy): "
        "the direction barely depends on the assumed radius.",
        f"- Distance: with the true radius the ideal median D_err is at most {np.max(med['d_err_m'][0, :, true_j]):.2g} m; "
        f"with a = 0.45 m it reaches {np.max(med['d_err_m'][0, :, 0]):.3g} m at the larger distances. With an "
        f"assumed radius above the true one the unbounded minimum runs off towards the far field "
        f"(median D_err up to {np.max(med['d_err_m'][0, :, -1]):.3g} m at a = 0.55 m): the cost keeps falling "
        "with distance, which is why the paper bounds the search area.",
        f"- Cost: the ideal median cost is {np.median(med['cost'][0, :, true_j]):.2g} at the true radius against "
        f"{np.median(med['cost'][0, :, [0, -1]]):.2g} at 0.45/0.55 m. In the noisy fits, within one distance the "
        f"Spearman rank correlation of cost and D_err is {min(rho_per_d):.2f} to {max(rho_per_d):.2f}; keeping, "
        f"for every scan, the assumed radius with the lowest cost picks the true radius in "
        f"{100 * np.mean(pick == true_j):.0f}% of the scans (chance: {100 / len(RADII_M):.0f}%) and gives a median "
        f"D_err of {np.median(picked_err):.2f} m, against {np.median(res['d_err_m'][1]):.2f} m over all assumed radii: "
        "low cost marks good estimates.",
        "",
        "Figures: `fig5_angle_error_ideal.png`, `fig6_distance_error_ideal.png`, "
        "`fig7_distance_error_cost_noisy.png`, `cost_vs_distance_error_noisy.png`.",
        "",
    ]
    (OUT / "README.md").write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 targets per distance instead of 10")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="worker processes, at most 2 (default 2)")
    args = parser.parse_args(argv)
    trials = 3 if args.quick else 10
    start = time.perf_counter()
    res = run(trials, args.seed, args.workers)
    write_outputs(res, trials, time.perf_counter() - start)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
