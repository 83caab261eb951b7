"""Monte Carlo of the published particle filter on the simulated experiments of [P1]
(section III: ExpSet1 ``exp1a``-``exp1c``, ExpSet2 ``exp2a``, ``exp2c``).

Every (scenario, seed) is simulated by ``fg_rfid.sim.handheld``, split into a session, and run
through ``fg_rfid.handheld.particle_filter`` with the paper's parameters (M = 1000, N = 20,
s_xy = 0.05 m, s_theta = 3 deg, s_a = 0.05 m) and the PF seed equal to the scenario seed. The
estimate after every SCAN is compared with the truth at that SCAN (the user's pose at its start).

Two particle priors are run: ``box`` (the default: the target uniform in the 20 m x 20 m search
area in front of the user) and ``polar`` (target distance uniform in 0-20 m), to show how much
of the distance estimate the prior decides.

Writes a Markdown report (tables per scenario and iteration), a CSV of every estimate and PNG
plots like the paper's Figs. 16-18 to ``comparisons/results/pf/``.

Seeds: report seeds from 1001 by default (``--first-seed``); the PF's parameters are the
paper's, chosen on none of them.

Usage: ``python -m comparisons.pf_montecarlo [--seeds 30] [--first-seed 1001] [--workers 2]``
"""

from __future__ import annotations

import argparse
import csv
import os
import platform
import time
from multiprocessing import Pool

import numpy as np

from comparisons import REPORT_SEEDS_FROM, RESULTS_DIR, seeds_note

OUT = RESULTS_DIR / "pf"
SCENARIOS = ("exp1a", "exp1b", "exp1c", "exp2a", "exp2c")
#: The experiments where the user walks towards the target (the paper's Figs. 17-18 use these).
APPROACHING = ("exp1c", "exp2a", "exp2c")
PRIORS = ("box", "polar")
#: "Facing the tag": the true bearing within this many degrees of the facing direction.
FACING_DEG = 15.0


def run_one(task: tuple[str, int, str]) -> list[dict]:
    """Rows (one per SCAN) of one simulated session run through the PF."""
    from fg_rfid.handheld.particle_filter import ParticleFilterOptions, run_particle_filter
    from fg_rfid.handheld.session import session_from_messages
    from fg_rfid.signal import wrap_deg
    from fg_rfid.sim.handheld import simulate_handheld

    scenario, seed, prior = task
    sim = simulate_handheld(scenario, seed)
    session = session_from_messages(sim.messages, sim.setup.phase_wrap_rad, epc=sim.setup.target_epc)
    start = time.perf_counter()
    estimates, _ = run_particle_filter(session, ParticleFilterOptions(prior=prior), seed=seed)
    runtime = time.perf_counter() - start
    rows = []
    for est, truth in zip(estimates, sim.truth.scans, strict=True):
        if not est.located:  # a weak SCAN before any update: no figure to score
            continue
        rows.append({
            "scenario": scenario, "seed": seed, "prior": prior, "scan": est.scan,
            "true_distance_m": truth.distance_m, "true_bearing_deg": truth.bearing_deg,
            "distance_m": est.distance_m, "bearing_deg": est.bearing_deg,
            "distance_error_m": est.distance_m - truth.distance_m,
            "bearing_error_deg": float(wrap_deg(est.bearing_deg - truth.bearing_deg)),
            "sigma_distance_m": est.sigma_distance_m, "sigma_bearing_deg": est.sigma_bearing_deg,
            "radius_m": truth.radius_m, "runtime_per_scan_s": runtime / len(estimates),
        })
    return rows


def _col(rows: list[dict], key: str) -> np.ndarray:
    return np.array([r[key] for r in rows], dtype=float)


def _table(rows: list[dict], prior: str) -> list[str]:
    lines = [
        "| scenario | scan | n | true distance (m), median | median abs bearing error (deg) | mean abs bearing "
        "error (deg) | median abs distance error (m) | median distance error (m), signed | median PF spread "
        "sigma_d (m) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for sc in SCENARIOS:
        sub = [r for r in rows if r["scenario"] == sc and r["prior"] == prior]
        for k in sorted({r["scan"] for r in sub}):
            it = [r for r in sub if r["scan"] == k]
            be, de = np.abs(_col(it, "bearing_error_deg")), _col(it, "distance_error_m")
            lines.append(
                f"| {sc} | {k} | {len(it)} | {np.median(_col(it, 'true_distance_m')):.2f} | {np.median(be):.1f} | "
                f"{np.mean(be):.1f} | {np.median(np.abs(de)):.2f} | {np.median(de):+.2f} | "
                f"{np.median(_col(it, 'sigma_distance_m')):.2f} |"
            )
    return lines


def _median_change(rows: list[dict], scenarios: tuple[str, ...]) -> float:
    """Median over runs of (signed distance error at the last SCAN) - (at the first SCAN)."""
    changes = []
    for sc in scenarios:
        for seed in {r["seed"] for r in rows if r["scenario"] == sc}:
            run = sorted((r for r in rows if r["scenario"] == sc and r["seed"] == seed), key=lambda r: r["scan"])
            changes.append(run[-1]["distance_error_m"] - run[0]["distance_error_m"])
    return float(np.median(changes))


def _fit_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    slope, intercept = np.polyfit(x, y, 1)
    return float(slope), float(intercept)


def _plots(rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    base = [r for r in rows if r["prior"] == "box"]
    colours = dict(zip(SCENARIOS, plt.cm.tab10(np.arange(len(SCENARIOS)))))

    # Fig. 16: |bearing error| against |true angle|; below the diagonal the guidance converges.
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for sc in SCENARIOS:
        sub = [r for r in base if r["scenario"] == sc]
        ax.plot(np.abs(_col(sub, "true_bearing_deg")), np.abs(_col(sub, "bearing_error_deg")), ".", ms=3,
                alpha=0.5, color=colours[sc], label=sc)
    x, y = np.abs(_col(base, "true_bearing_deg")), np.abs(_col(base, "bearing_error_deg"))
    slope, intercept = _fit_line(x, y)
    xs = np.linspace(0, x.max(), 50)
    ax.plot(xs, xs, "g-", label="|error| = |true angle|")
    ax.plot(xs, slope * xs + intercept, "b-", label=f"fit {slope:.2f} x + {intercept:.1f}")
    ax.set(xlabel="|true angle| (deg)", ylabel="|bearing error| (deg)", ylim=(0, max(45, np.percentile(y, 99))),
           title="PF bearing error vs true angle (paper Fig. 16)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(OUT / "fig16_bearing_error_vs_true_angle.png", dpi=120)
    plt.close(fig)

    # Fig. 17: |distance error| against true distance, approaching experiments, both priors.
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for prior, marker, colour in (("box", ".", "tab:red"), ("polar", "x", "tab:purple")):
        sub = [r for r in rows if r["prior"] == prior and r["scenario"] in APPROACHING]
        x, y = _col(sub, "true_distance_m"), np.abs(_col(sub, "distance_error_m"))
        ax.plot(x, y, marker, ms=3, alpha=0.35, color=colour, label=f"prior {prior}")
        edges = np.arange(0.0, 7.0, 0.5)
        idx = np.digitize(x, edges)
        centres = [(edges[i - 1] + 0.25) for i in np.unique(idx)]
        medians = [np.median(y[idx == i]) for i in np.unique(idx)]
        ax.plot(centres, medians, "-o", color=colour, ms=4, label=f"median per 0.5 m ({prior})")
        slope, intercept = _fit_line(x, y)
        ax.plot(edges, slope * edges + intercept, "--", color=colour, lw=1, label=f"fit {slope:.2f} x + {intercept:.2f}")
    ax.set(xlabel="true distance (m)", ylabel="|distance error| (m)",
           title="PF distance error vs true distance (paper Fig. 17)\nexp1c, exp2a, exp2c")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(OUT / "fig17_distance_error_vs_true_distance.png", dpi=120)
    plt.close(fig)

    # Fig. 18: normalised |distance error| against iteration.
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for prior, colour in (("box", "tab:red"), ("polar", "tab:purple")):
        sub = [r for r in rows if r["prior"] == prior and r["scenario"] in APPROACHING]
        k = _col(sub, "scan")
        y = np.abs(_col(sub, "distance_error_m")) / _col(sub, "true_distance_m")
        ax.plot(k + (0.1 if prior == "polar" else -0.1), y, ".", ms=3, alpha=0.3, color=colour)
        ks = np.unique(k)
        ax.plot(ks, [np.median(y[k == i]) for i in ks], "-o", color=colour, label=f"median, prior {prior}")
    ax.set(xlabel="iteration (scan)", ylabel="|distance error| / true distance", yscale="log",
           title="PF normalised distance error vs iteration (paper Fig. 18)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(OUT / "fig18_normalised_distance_error_vs_iteration.png", dpi=120)
    plt.close(fig)


def _machine() -> str:
    from comparisons.machine import cpu_name

    return (f"{platform.system()} {platform.machine()}, {cpu_name()}, {os.cpu_count()} cores; "
            f"Python {platform.python_version()}, numpy {np.__version__}; 1-minute load average "
            f"{os.getloadavg()[0]:.1f} (other jobs on the cores lengthen the times)")


def _report(rows: list[dict], seeds: list[int], workers: int, wall_s: float) -> None:
    base = [r for r in rows if r["prior"] == "box"]
    facing = [r for r in base if abs(r["true_bearing_deg"]) <= FACING_DEG]
    close = [r for r in base if r["scenario"] in APPROACHING and r["true_distance_m"] <= 1.7]
    far = [r for r in base if r["scenario"] in APPROACHING and r["true_distance_m"] >= 4.0]
    polar_close = [r for r in rows if r["prior"] == "polar" and r["scenario"] in APPROACHING and r["true_distance_m"] <= 1.7]
    lines = [
        "# The published particle filter on the simulated experiments",
        "",
        f"Scenarios {', '.join(SCENARIOS)} of `fg_rfid.sim.handheld` (default options), {len(seeds)} seeds each; "
        "the PF with the paper's parameters (M = 1000, N = 20, s_xy = 0.05 m, s_theta = 3 deg, s_a = 0.05 m), "
        "PF seed = scenario seed. Errors are estimate minus truth at each SCAN; bearings CCW-positive.",
        "",
        seeds_note(seeds) + " The PF runs with the paper's parameters, tuned on none of them.",
        "",
        f"Reproduce: `python -m comparisons.pf_montecarlo --seeds {len(seeds)} --first-seed {seeds[0]}` "
        f"({workers} worker processes).",
        f"Machine: {_machine()}. Wall time {wall_s:.0f} s; PF time per SCAN (one iteration) "
        f"median {1e3 * np.median(_col(base, 'runtime_per_scan_s')):.1f} ms.",
        "",
        "## Summary (prior `box`, the default)",
        "",
        f"- Facing the tag (|true bearing| <= {FACING_DEG:.0f} deg, {len(facing)} estimates): median abs bearing "
        f"error {np.median(np.abs(_col(facing, 'bearing_error_deg'))):.1f} deg, mean "
        f"{np.mean(np.abs(_col(facing, 'bearing_error_deg'))):.1f} deg, "
        f"{100 * np.mean(np.abs(_col(facing, 'bearing_error_deg')) <= 10):.0f}% within 10 deg.",
        f"- All estimates: median abs bearing error {np.median(np.abs(_col(base, 'bearing_error_deg'))):.1f} deg.",
        f"- Approaching experiments ({', '.join(APPROACHING)}): median abs distance error "
        f"{np.median(np.abs(_col(far, 'distance_error_m'))):.2f} m at true distances >= 4 m, "
        f"{np.median(np.abs(_col(close, 'distance_error_m'))):.2f} m at <= 1.7 m "
        f"(prior `polar`: {np.median(np.abs(_col(polar_close, 'distance_error_m'))):.2f} m at <= 1.7 m).",
        "",
        "## Reading the numbers",
        "",
        "- The bearing is what the published PF gets right: errors of a few degrees, in every scenario.",
        "- The distance is weakly observable for it. A MOVE straight at the tag gives every particle on the "
        "bearing line the true step whatever its distance (the quadratic (31) then has the root |CA| - |CB| for "
        "all of them), so it carries no range information; and with the radius unknown, the SCAN cost (21) is "
        "nearly flat in distance beyond a metre or two, while the weight 1/g (20) separates costs only by their "
        "ratio. Where the user walks straight at the tag (exp1c, exp2a, exp2c) the signed distance error "
        f"changes by a median {_median_change(base, APPROACHING):+.2f} m from the first SCAN to the last: the "
        "distance stays where the prior and the first SCANs put it. Where the user walks past the tag "
        f"(exp1a, exp1b) the MOVEs are oblique and the error changes by {_median_change(base, ('exp1a', 'exp1b')):+.2f} m.",
        "- Hence the prior decides much of the distance: the `box` prior has most particles far away (uniform "
        "in area), the `polar` prior puts as many near the user as far.",
        "",
        "## Per scenario and iteration, prior `box` (default)",
        "",
        *_table(rows, "box"),
        "",
        "## Per scenario and iteration, prior `polar` (sensitivity to the prior)",
        "",
        *_table(rows, "polar"),
        "",
        "Figures: `fig16_bearing_error_vs_true_angle.png`, `fig17_distance_error_vs_true_distance.png`, "
        "`fig18_normalised_distance_error_vs_iteration.png`; every estimate: `estimates.csv`.",
        "",
    ]
    (OUT / "README.md").write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=30, help="seeds per scenario (default 30)")
    parser.add_argument("--first-seed", type=int, default=REPORT_SEEDS_FROM,
                        help=f"first seed (default {REPORT_SEEDS_FROM}, the report seeds)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes, at most 2 (default 2)")
    args = parser.parse_args(argv)
    workers = max(1, min(2, args.workers))
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    tasks = [(sc, seed, prior) for prior in PRIORS for sc in SCENARIOS for seed in seeds]
    start = time.perf_counter()
    with Pool(workers) as pool:
        rows = [row for part in pool.imap(run_one, tasks, chunksize=4) for row in part]
    wall = time.perf_counter() - start
    OUT.mkdir(parents=True, exist_ok=True)
    with open(OUT / "estimates.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    _plots(rows)
    _report(rows, seeds, workers, wall)
    print(f"wrote {OUT} ({len(rows)} estimates, {wall:.0f} s)")


if __name__ == "__main__":
    main()
