"""Monte Carlo of the handheld factor graph against the published particle filter.

Every (scenario, seed) is simulated by ``fg_rfid.sim.handheld`` with multipath (``scatterers``
point scatterers, also in ``random``, which has none by default) and frequency hopping
(``--channel-plan``, FCC by default), split into a session and run through both estimators on
the same reads: the factor graph (``HandheldGraph``, one SCAN at a time, as a device would, its
update per SCAN timed) and the particle filter ([P1]'s parameters, PF seed = scenario seed). The
estimate after every SCAN is compared with the truth at that SCAN.

Figures of merit (the issue's done criteria): the final distance error (median, 90th
percentile), the bearing error (median of the final SCAN and of every SCAN), the sigma coverage
(the share of estimates whose error is within one sigma; 55-80 % is honest), and the median
update per SCAN. A few closed-loop runs (``fg_rfid.handheld.guide``) add the success rate.

Writes ``README.md`` (tables, machine, wall time), ``results.json`` and PNGs (error per
iteration, coverage) to ``comparisons/results/handheld_fg/``.

Seeds: report seeds from ``REPORT_SEEDS_FROM`` (1001) by default; the graph's settings were
chosen on seeds 1-20 (``--first-seed 1`` reruns those, in-sample).

Usage: ``python -m comparisons.handheld_fg [--seeds 50] [--first-seed 1001] [--quick] [--workers 2]``
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np

from comparisons import REPORT_SEEDS_FROM, RESULTS_DIR, seeds_note

OUT = RESULTS_DIR / "handheld_fg"
SCENARIOS = ("exp2a", "exp2c", "random")
#: Criteria of the issue.
CRITERIA = {"median_final_distance_m": 0.10, "p90_final_distance_m": 0.5, "median_bearing_deg": 2.0,
            "coverage": (0.55, 0.80), "median_update_ms": 20.0}


def run_one(task: tuple[str, int, str, int]) -> dict[str, Any]:
    """Both estimators on one simulated session; the per-SCAN rows and the FG's update times."""
    from fg_rfid.errors import SessionError
    from fg_rfid.handheld.factor_graph import HandheldGraph
    from fg_rfid.handheld.particle_filter import run_particle_filter
    from fg_rfid.handheld.session import session_from_messages
    from fg_rfid.signal import wrap_deg
    from fg_rfid.sim.handheld import simulate_handheld

    scenario, seed, plan, scatterers = task
    sim = simulate_handheld(scenario, seed, channel_plan=plan, scatterers=scatterers)
    out: dict[str, Any] = {"scenario": scenario, "seed": seed, "fg": [], "pf": [], "update_s": [], "segment_s": []}
    try:
        session = session_from_messages(sim.messages, sim.setup.phase_wrap_rad, epc=sim.setup.target_epc)
    except SessionError as exc:
        # Neither method can run on this session (a SCAN without reads of the tag): it is
        # reported, and left out of both methods' figures alike.
        out["session_failure"] = str(exc)
        return out
    try:
        graph = HandheldGraph(phase_wrap_rad=session.phase_wrap_rad)
        fg_estimates = []
        for it in session.iterations:
            fg_estimates.append(graph.add_scan(it.scan, session.yaw))
            start = time.perf_counter()
            if it.turn is not None:
                graph.add_turn(it.turn, session.yaw)
            if it.move is not None:
                graph.add_move(it.move, session.yaw)
            out["segment_s"].append(time.perf_counter() - start)
        out["update_s"] = list(graph.update_times_s)
        start = time.perf_counter()
        target = graph.target()
        out["smooth_s"] = time.perf_counter() - start
        tx, ty = sim.truth.target_in_first_scan_frame()
        out["target_error_m"] = float(math.hypot(target.x - tx, target.y - ty))
    except Exception as exc:  # a failed run is a result too: it counts against the method
        out["fg_failure"] = f"{type(exc).__name__}: {exc}"
        fg_estimates = []
    pf_estimates, _ = run_particle_filter(session, seed=seed)
    for name, estimates in (("fg", fg_estimates), ("pf", pf_estimates)):
        for est, truth in zip(estimates, sim.truth.scans):
            if not est.located:  # a weak SCAN that could not be fitted: no figure to score
                continue
            out[name].append({
                "scan": est.scan, "true_distance_m": truth.distance_m, "true_bearing_deg": truth.bearing_deg,
                "distance_m": est.distance_m, "bearing_deg": est.bearing_deg,
                "sigma_distance_m": est.sigma_distance_m, "sigma_bearing_deg": est.sigma_bearing_deg,
                "distance_error_m": est.distance_m - truth.distance_m,
                "bearing_error_deg": float(wrap_deg(est.bearing_deg - truth.bearing_deg)),
            })
    return out


def run_guide(task: tuple[str, int, str, str, int]) -> dict[str, Any]:
    from fg_rfid.handheld.guide import guide

    scenario, seed, method, plan, scatterers = task
    result = guide(scenario, seed, method, channel_plan=plan, scatterers=scatterers)
    return {"scenario": scenario, "seed": seed, "method": method, "success": result.success,
            "final_true_distance_m": result.final_true_distance_m, "iterations": len(result.iterations),
            "failure": result.failure}


def _metrics(runs: list[dict[str, Any]], name: str) -> dict[str, Any]:
    rows = [r for run in runs for r in run[name]]
    finals = [run[name][-1] for run in runs if run[name]]
    failures = sum(1 for run in runs if not run[name])
    d_err = np.abs([r["distance_error_m"] for r in finals])
    b_final = np.abs([r["bearing_error_deg"] for r in finals])
    b_all = np.abs([r["bearing_error_deg"] for r in rows])
    cov_d = [abs(r["distance_error_m"]) <= r["sigma_distance_m"] for r in rows if r["sigma_distance_m"] is not None]
    cov_b = [abs(r["bearing_error_deg"]) <= r["sigma_bearing_deg"] for r in rows if r["sigma_bearing_deg"] is not None]
    return {
        "runs": len(runs), "failed_runs": failures, "estimates": len(rows),
        "median_final_distance_m": float(np.median(d_err)), "p90_final_distance_m": float(np.percentile(d_err, 90)),
        "median_final_bearing_deg": float(np.median(b_final)), "median_bearing_deg": float(np.median(b_all)),
        "coverage_distance": float(np.mean(cov_d)) if cov_d else None,
        "coverage_bearing": float(np.mean(cov_b)) if cov_b else None,
        "coverage": float(np.mean(cov_d + cov_b)) if cov_d else None,
    }


def _per_iteration(runs: list[dict[str, Any]], name: str) -> dict[int, dict[str, float]]:
    table: dict[int, list[dict[str, Any]]] = {}
    for run in runs:
        for k, r in enumerate(run[name]):
            table.setdefault(k, []).append(r)
    out = {}
    for k, rows in sorted(table.items()):
        cov = [abs(r["distance_error_m"]) <= r["sigma_distance_m"] for r in rows if r["sigma_distance_m"] is not None]
        cov_b = [abs(r["bearing_error_deg"]) <= r["sigma_bearing_deg"] for r in rows if r["sigma_bearing_deg"] is not None]
        out[k] = {
            "n": len(rows),
            "median_true_distance_m": float(np.median([r["true_distance_m"] for r in rows])),
            "median_distance_error_m": float(np.median(np.abs([r["distance_error_m"] for r in rows]))),
            "median_bearing_error_deg": float(np.median(np.abs([r["bearing_error_deg"] for r in rows]))),
            "coverage_distance": float(np.mean(cov)) if cov else float("nan"),
            "coverage_bearing": float(np.mean(cov_b)) if cov_b else float("nan"),
        }
    return out


def _machine() -> dict[str, Any]:
    import gtsam

    from comparisons.machine import cpu_name

    return {"cpu": cpu_name(), "cpu_count": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "numpy": np.__version__, "gtsam": getattr(gtsam, "__version__", "4.3")}


def _plots(doc: dict[str, Any], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for name, style in (("fg", "-o"), ("pf", "--s")):
        it = doc["per_iteration"][name]
        ks = sorted(int(k) for k in it)
        axes[0].semilogy(ks, [it[k]["median_distance_error_m"] for k in ks], style, label=name.upper())
        axes[1].plot(ks, [it[k]["median_bearing_error_deg"] for k in ks], style, label=name.upper())
    axes[0].set_ylabel("median |distance error| (m)")
    axes[1].set_ylabel("median |bearing error| (deg)")
    for ax in axes:
        ax.set_xlabel("SCAN (iteration)")
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.suptitle("Error per iteration, factor graph vs particle filter (same runs)")
    fig.tight_layout()
    fig.savefig(out / "error_per_iteration.png", dpi=110)
    plt.close(fig)
    files.append("error_per_iteration.png")

    fig, ax = plt.subplots(figsize=(6, 4))
    it = doc["per_iteration"]["fg"]
    ks = sorted(int(k) for k in it)
    ax.plot(ks, [it[k]["coverage_distance"] for k in ks], "-o", label="distance")
    ax.plot(ks, [it[k]["coverage_bearing"] for k in ks], "-s", label="bearing")
    ax.axhspan(0.55, 0.80, color="tab:green", alpha=0.15, label="55-80 %")
    ax.axhline(0.683, color="k", lw=0.8, ls=":")
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("SCAN (iteration)")
    ax.set_ylabel("share of errors within 1 sigma")
    ax.set_title("Factor graph sigma coverage")
    ax.legend()
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "coverage.png", dpi=110)
    plt.close(fig)
    files.append("coverage.png")
    return files


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def write_report(doc: dict[str, Any], out: Path) -> None:
    fg, pf = doc["metrics"]["fg"], doc["metrics"]["pf"]
    timing = doc["timing"]
    lo, hi = CRITERIA["coverage"]
    checks = [
        ("median final distance error (m)", fg["median_final_distance_m"], pf["median_final_distance_m"], f"<= {CRITERIA['median_final_distance_m']}",
         fg["median_final_distance_m"] <= CRITERIA["median_final_distance_m"]),
        ("p90 final distance error (m)", fg["p90_final_distance_m"], pf["p90_final_distance_m"], f"<= {CRITERIA['p90_final_distance_m']}",
         fg["p90_final_distance_m"] <= CRITERIA["p90_final_distance_m"]),
        ("median bearing error, every SCAN (deg)", fg["median_bearing_deg"], pf["median_bearing_deg"], f"<= {CRITERIA['median_bearing_deg']}",
         fg["median_bearing_deg"] <= CRITERIA["median_bearing_deg"]),
        ("median bearing error, final SCAN (deg)", fg["median_final_bearing_deg"], pf["median_final_bearing_deg"], f"<= {CRITERIA['median_bearing_deg']}",
         fg["median_final_bearing_deg"] <= CRITERIA["median_bearing_deg"]),
        ("sigma coverage, distance and bearing", fg["coverage"], pf["coverage"], f"{lo}-{hi}", fg["coverage"] is not None and lo <= fg["coverage"] <= hi),
        ("  of which distance", fg["coverage_distance"], pf["coverage_distance"], "", None),
        ("  of which bearing", fg["coverage_bearing"], pf["coverage_bearing"], "", None),
        ("median update per SCAN, 2 workers (ms)", timing["median_update_ms"], None, f"<= {CRITERIA['median_update_ms']}",
         timing["median_update_ms"] <= CRITERIA["median_update_ms"]),
        ("median update per SCAN, one process (ms)", timing["sequential_median_update_ms"], None,
         f"<= {CRITERIA['median_update_ms']}", timing["sequential_median_update_ms"] <= CRITERIA["median_update_ms"]),
    ]
    lines = [
        "# Handheld factor graph vs the published particle filter",
        "",
        f"{doc['runs']} simulated sessions: scenarios {', '.join(doc['scenarios'])}, {doc['seeds']} seeds each, "
        f"channel plan `{doc['channel_plan']}`, {doc['scatterers']} scatterers (multipath) in every scenario. "
        "Both estimators see the same reads; the estimate after every SCAN is compared with the truth at that SCAN.",
        "",
        seeds_note(doc["seed_list"]) + f" Closed loop: seeds {doc['guide_seed_list'][0]}-{doc['guide_seed_list'][-1]}.",
        "",
        "| figure | factor graph | particle filter | criterion | met |",
        "| --- | --- | --- | --- | --- |",
    ]
    for label, a, b, crit, ok in checks:
        lines.append(f"| {label} | {_fmt(a)} | {_fmt(b)} | {crit} | {'' if ok is None else ('yes' if ok else 'NO')} |")
    lines += [
        "",
        f"Sessions the simulator made unusable for both methods (a SCAN without reads of the tag): "
        f"{len(doc['skipped_sessions'])}. Factor-graph runs that failed: {fg['failed_runs']} of {fg['runs']}. "
        "Smoothed target in the first "
        f"SCAN's frame: median error {_fmt(doc['target_error_median_m'])} m.",
        "",
        f"Timing (this machine, {doc['machine']['cpu_count']} cores shared with other jobs, load average "
        f"{', '.join(f'{x:.1f}' for x in timing['load_average'])} at the end; "
        f"one process: {timing['sequential_sessions']} sessions re-run one after another): 2 workers: update "
        f"per SCAN median {_fmt(timing['median_update_ms'], 1)} ms, 90th percentile {_fmt(timing['p90_update_ms'], 1)} ms "
        f"(every SCAN counted; the first, which builds the hypothesis bank and the single-scan fit, median "
        f"{_fmt(timing['median_first_update_ms'], 1)} ms, the later ones median {_fmt(timing['median_later_update_ms'], 1)} ms); "
        f"TURN and MOVE together median {_fmt(timing['median_segment_ms'], 1)} ms; final smoothing median {_fmt(timing['median_smooth_ms'], 1)} ms.",
        "",
        "## Per iteration",
        "",
        "| SCAN | n | true distance (m) | FG distance err (m) | PF distance err (m) | FG bearing err (deg) | PF bearing err (deg) | FG coverage d / b |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    fgi, pfi = doc["per_iteration"]["fg"], doc["per_iteration"]["pf"]
    for k in sorted(fgi, key=int):
        a, b = fgi[k], pfi.get(k, {})
        lines.append(f"| {k} | {a['n']} | {_fmt(a['median_true_distance_m'], 2)} | {_fmt(a['median_distance_error_m'])} | "
                     f"{_fmt(b.get('median_distance_error_m'))} | {_fmt(a['median_bearing_error_deg'], 2)} | "
                     f"{_fmt(b.get('median_bearing_error_deg'), 2)} | {_fmt(a['coverage_distance'], 2)} / {_fmt(a['coverage_bearing'], 2)} |")
    if doc.get("guide"):
        lines += ["", "## Closed loop (guide)", "", "| method | runs | success rate | median final true distance (m) | median SCANs |",
                  "| --- | --- | --- | --- | --- |"]
        for method, g in doc["guide"].items():
            lines.append(f"| {method} | {g['runs']} | {_fmt(g['success_rate'], 2)} | {_fmt(g['median_final_distance_m'], 2)} | {_fmt(g['median_iterations'], 0)} |")
    m = doc["machine"]
    lines += ["", f"Machine: {m['cpu']} ({m['cpu_count']} cores), {m['platform']}, Python {m['python']}, numpy {m['numpy']}, "
              f"gtsam {m['gtsam']}. Wall time {doc['wall_time_s']:.0f} s.", "",
              "Plots: " + ", ".join(f"`{f}`" for f in doc["plots"]), "",
              f"Reproduce: `python -m comparisons.handheld_fg --seeds {doc['seeds']} --first-seed {doc['seed_list'][0]}"
              f" --channel-plan {doc['channel_plan']} --scatterers {doc['scatterers']}`", ""]
    (out / "README.md").write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(prog="python -m comparisons.handheld_fg", description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50, help="seeds per scenario (default 50)")
    parser.add_argument("--first-seed", type=int, default=REPORT_SEEDS_FROM,
                        help=f"first seed (default {REPORT_SEEDS_FROM}, the report seeds; 1 reruns the tuning seeds)")
    parser.add_argument("--quick", action="store_true", help="8 seeds per scenario, 4 guide runs")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--channel-plan", default="fcc", choices=("fixed", "etsi", "fcc"))
    parser.add_argument("--scatterers", type=int, default=6)
    parser.add_argument("--guide-seeds", type=int, default=20, help="closed-loop runs per method (default 20)")
    parser.add_argument("--timing-seeds", type=int, default=3,
                        help="seeds per scenario re-run in this one process for the update time (default 3)")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)
    seeds = 8 if args.quick else args.seeds
    guide_seeds = 4 if args.quick else args.guide_seeds
    args.out.mkdir(parents=True, exist_ok=True)
    wall = time.perf_counter()
    seed_list = list(range(args.first_seed, args.first_seed + seeds))
    guide_seed_list = list(range(args.first_seed, args.first_seed + guide_seeds))
    tasks = [(s, k, args.channel_plan, args.scatterers) for s in SCENARIOS for k in seed_list]
    guide_tasks = [("random", k, method, args.channel_plan, args.scatterers) for method in ("fg", "pf") for k in guide_seed_list]
    with Pool(args.workers) as pool:
        all_runs = pool.map(run_one, tasks, chunksize=1)
        guides = pool.map(run_guide, guide_tasks, chunksize=1)
    runs = [r for r in all_runs if "session_failure" not in r]
    # The update time again, one session after another in this process: the pool's two workers
    # compete for the cores with each other (and with anything else running).
    sequential = [run_one((s, k, args.channel_plan, args.scatterers)) for s in SCENARIOS for k in seed_list[:args.timing_seeds]]
    # Every SCAN's update counts, the first (which builds the hypothesis bank) included.
    sequential_updates = np.array([t for run in sequential for t in run["update_s"]]) * 1e3
    updates = np.array([t for run in runs for t in run["update_s"]]) * 1e3
    later = np.array([t for run in runs for t in run["update_s"][1:]]) * 1e3
    firsts = np.array([run["update_s"][0] for run in runs if run["update_s"]]) * 1e3
    segments = np.array([t for run in runs for t in run["segment_s"]]) * 1e3
    smooths = np.array([run["smooth_s"] for run in runs if "smooth_s" in run]) * 1e3
    from fg_rfid.handheld.guide import GuideResult, guide_summary

    guide_doc = {}
    for method in ("fg", "pf"):
        rs = [GuideResult(method=method, scenario=g["scenario"], seed=g["seed"], target_xy=(0.0, 0.0),
                          final_true_distance_m=g["final_true_distance_m"], success=g["success"]) for g in guides if g["method"] == method]
        summary = guide_summary(rs)
        summary["median_iterations"] = float(np.median([g["iterations"] for g in guides if g["method"] == method]))
        guide_doc[method] = summary
    doc: dict[str, Any] = {
        "scenarios": list(SCENARIOS), "seeds": seeds, "seed_list": seed_list, "guide_seed_list": guide_seed_list,
        "runs": len(runs), "channel_plan": args.channel_plan,
        "scatterers": args.scatterers,
        "metrics": {"fg": _metrics(runs, "fg"), "pf": _metrics(runs, "pf")},
        "per_iteration": {"fg": _per_iteration(runs, "fg"), "pf": _per_iteration(runs, "pf")},
        "timing": {"median_update_ms": float(np.median(updates)), "p90_update_ms": float(np.percentile(updates, 90)),
                   "sequential_median_update_ms": float(np.median(sequential_updates)) if sequential_updates.size else float("nan"),
                   "sequential_sessions": len(sequential), "load_average": list(os.getloadavg()),
                   "median_first_update_ms": float(np.median(firsts)),
                   "median_later_update_ms": float(np.median(later)), "median_segment_ms": float(np.median(segments)),
                   "median_smooth_ms": float(np.median(smooths)) if smooths.size else float("nan")},
        "target_error_median_m": float(np.median([run["target_error_m"] for run in runs if "target_error_m" in run])),
        "failures": [{"scenario": r["scenario"], "seed": r["seed"], "error": r["fg_failure"]} for r in runs if "fg_failure" in r],
        "skipped_sessions": [{"scenario": r["scenario"], "seed": r["seed"], "error": r["session_failure"]}
                             for r in all_runs if "session_failure" in r],
        "guide": guide_doc,
        "machine": _machine(),
    }
    doc["plots"] = _plots(doc, args.out)
    doc["wall_time_s"] = time.perf_counter() - wall
    (args.out / "results.json").write_text(json.dumps({**doc, "runs_detail": runs, "guide_detail": guides}, indent=1, default=float))
    write_report(doc, args.out)
    print((args.out / "README.md").read_text())
    return doc


if __name__ == "__main__":
    main()
