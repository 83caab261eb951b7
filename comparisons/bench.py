"""``fg-rfid bench``: every method on the same simulated recordings, with the physical floor.

Monte Carlo over the simulators' scenarios and seeds:

- handheld: ``scan`` (single-scan least squares), ``pf`` (the published particle filter) and
  ``fg`` (the factor graph) on the same sessions; errors per iteration and per true distance,
  time per SCAN update, and the Cramer-Rao bound of the measurement model at every SCAN;
- guide: the closed loop (``fg`` and ``pf``) and its success rate (reaching the tag);
- fixed antennas: ``nn-kf`` (the published pipeline) and ``fg`` (the iSAM2 tracker) on the
  same recordings; position errors, time per state update, and the bound.

Everything is deterministic for the seeds; jobs run on ``workers`` processes (both cores by
default). Outputs in ``out_dir``: ``README.md`` (tables), ``results.json`` (every figure and
every per-run record) and PNG plots.
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import platform
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from comparisons import REPORT_SEEDS_FROM, RESULTS_DIR, crb
from comparisons.machine import cpu_name
from fg_rfid import progress
from fg_rfid.signal import wrap_deg

HANDHELD_METHODS = ("scan", "pf", "fg")
FIXED_METHODS = ("nn-kf", "fg")
GUIDE_METHODS = ("fg", "pf")


@dataclass(frozen=True)
class BenchPlan:
    """What to run. ``handheld_options`` and ``fixed_options`` go to the simulators."""

    handheld_scenarios: tuple[str, ...]
    handheld_seeds: tuple[int, ...]
    guide_scenarios: tuple[str, ...]
    guide_seeds: tuple[int, ...]
    fixed_paths: tuple[str, ...]
    fixed_seeds: tuple[int, ...]
    handheld_options: dict[str, Any] = field(default_factory=dict)
    fixed_options: dict[str, Any] = field(default_factory=dict)
    fixed_human_options: dict[str, Any] = field(default_factory=dict)


#: Runs in CI: one seed of a few scenarios, under two minutes on two cores. Both plans run on
#: report seeds (from ``REPORT_SEEDS_FROM``): the estimators' settings were chosen on seeds 1-20.
QUICK = BenchPlan(
    handheld_scenarios=("exp1c", "exp2a", "random"),
    handheld_seeds=(REPORT_SEEDS_FROM,),
    guide_scenarios=("exp2a",),
    guide_seeds=(REPORT_SEEDS_FROM,),
    fixed_paths=("straight", "human"),
    fixed_seeds=(REPORT_SEEDS_FROM,),
    handheld_options={"scatterers": 6, "channel_plan": "etsi"},
    fixed_human_options={"scatterers": 6, "channel_plan": "etsi", "reference_tags": 1},
)

#: The documented full run.
FULL = BenchPlan(
    handheld_scenarios=("exp1a", "exp1b", "exp1c", "exp2a", "exp2c", "random"),
    handheld_seeds=tuple(range(REPORT_SEEDS_FROM, REPORT_SEEDS_FROM + 30)),
    guide_scenarios=("exp2a", "exp2c", "random"),
    guide_seeds=tuple(range(REPORT_SEEDS_FROM, REPORT_SEEDS_FROM + 20)),
    fixed_paths=("straight", "triangle", "random", "human"),
    fixed_seeds=tuple(range(REPORT_SEEDS_FROM, REPORT_SEEDS_FROM + 10)),
    handheld_options={"scatterers": 6, "channel_plan": "etsi"},
    fixed_human_options={"scatterers": 6, "channel_plan": "etsi", "reference_tags": 1},
)


def machine_info() -> dict[str, Any]:
    """Where the figures came from."""
    from importlib.metadata import PackageNotFoundError, version

    import scipy

    versions = {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__}
    for name in ("gtsam", "casadi", "torch", "mcap"):
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            versions[name] = "not installed"
    return {"platform": platform.platform(), "cpu": cpu_name(), "cpu_count": os.cpu_count(), "versions": versions}


# -- handheld ---------------------------------------------------------------------------


def handheld_bound(truth: Any, scan_index: int, sigma_phase_rad: float) -> dict[str, float]:
    """The bound at SCAN ``scan_index`` with the walk known: every target read up to the end of
    that SCAN, from its true device position, with one offset per (frequency, contiguous run);
    in the frame of the user at that SCAN."""
    scan = truth.scans[scan_index]
    reads = truth.reads
    mask = (reads["epc"] == truth.target_epc) & (reads["t_ns"] <= scan.end_t_ns)
    dev = reads["device_xyz"][mask]
    t_ns = reads["t_ns"][mask]
    tag = np.asarray(truth.tags[truth.target_epc], dtype=float)
    freq = reads["frequency_hz"][mask] if "frequency_hz" in reads else np.full(dev.shape[0], 866.9e6)
    # A new run wherever a channel changes or is silent for over 0.25 s (as the session splits).
    new_run = np.ones(t_ns.size, dtype=bool)
    new_run[1:] = (np.diff(freq) != 0) | (np.diff(t_ns) > 250_000_000)
    channel = np.cumsum(new_run)
    cov_world = crb.static_tag_bound(tag, dev, freq, channel, sigma_phase_rad)
    ux, uy, facing = scan.user_start
    # World -> user frame (user at origin facing +y): rotate by (pi/2 - facing).
    c, s = math.cos(math.pi / 2 - facing), math.sin(math.pi / 2 - facing)
    rot = np.array([[c, -s], [s, c]])
    rel = rot @ (tag[:2] - np.array([ux, uy]))
    return crb.polar_summary(rel, rot @ cov_world @ rot.T)


def handheld_job(job: tuple[str, int, dict[str, Any]]) -> list[dict[str, Any]]:
    """All handheld methods on one simulated session; one record per (method, SCAN)."""
    from fg_rfid.handheld.locate import locate_session
    from fg_rfid.handheld.session import build_session
    from fg_rfid.recording import COMMAND, READS, YAW, Commands, TagReads, YawSamples
    from fg_rfid.sim.handheld import simulate_handheld

    scenario, seed, options = job
    sim = simulate_handheld(scenario, seed, **options)
    session = build_session(
        TagReads.from_messages(sim.messages[READS]),
        YawSamples.from_messages(sim.messages[YAW]),
        Commands.from_messages(sim.messages[COMMAND]),
        phase_wrap_rad=sim.setup.phase_wrap_rad,
        epc=sim.truth.target_epc,
    )
    sigma_phase = float(options.get("phase_sigma_rad", 0.1))
    bounds = [handheld_bound(sim.truth, k, sigma_phase) for k in range(len(sim.truth.scans))]
    records = []
    for method in HANDHELD_METHODS:
        opts = {"seed": seed} if method == "pf" else {}
        try:
            result = locate_session(session, method, **opts)
        except Exception as exc:  # noqa: BLE001 - a failing method is a result, not a crash
            records.append({"scenario": scenario, "seed": seed, "method": method, "failed": f"{type(exc).__name__}: {exc}"})
            continue
        n = max(len(result.estimates), 1)
        for est in result.estimates:
            if not est.located:  # a weak SCAN no method could fit: no figure to score
                continue
            truth = sim.truth.scans[est.scan]
            bound = bounds[est.scan]
            dist_err = est.distance_m - truth.distance_m
            bear_err = float(wrap_deg(est.bearing_deg - truth.bearing_deg))
            covered = None
            if est.sigma_distance_m is not None and est.sigma_bearing_deg is not None:
                covered = bool(abs(dist_err) <= est.sigma_distance_m and abs(bear_err) <= est.sigma_bearing_deg * 1.0)
            records.append(
                {
                    "scenario": scenario,
                    "seed": seed,
                    "method": method,
                    "scan": est.scan,
                    "n_scans": len(sim.truth.scans),
                    "true_distance_m": truth.distance_m,
                    "true_bearing_deg": truth.bearing_deg,
                    "distance_m": est.distance_m,
                    "bearing_deg": est.bearing_deg,
                    "distance_error_m": dist_err,
                    "bearing_error_deg": bear_err,
                    "sigma_distance_m": est.sigma_distance_m,
                    "sigma_bearing_deg": est.sigma_bearing_deg,
                    "within_sigma_distance": None if est.sigma_distance_m is None else bool(abs(dist_err) <= est.sigma_distance_m),
                    "within_sigma_bearing": None if est.sigma_bearing_deg is None else bool(abs(bear_err) <= est.sigma_bearing_deg),
                    "within_sigma_both": covered,
                    "update_s": result.runtime_s / n,
                    "bound_distance_m": bound["sigma_distance_m"],
                    "bound_bearing_deg": bound["sigma_bearing_deg"],
                }
            )
    return records


def guide_job(job: tuple[str, int, str, dict[str, Any], str | None]) -> dict[str, Any]:
    """One closed-loop walk; with a PNG path, its picture (the paper's Fig. 19) too."""
    from fg_rfid.handheld.guide import guide

    scenario, seed, method, options, png = job
    start = time.perf_counter()
    try:
        result = guide(scenario, seed, method=method, **options)
        if png is not None:
            from fg_rfid.plots import plot_guide

            plot_guide(result, png)
    except Exception as exc:  # noqa: BLE001
        return {"scenario": scenario, "seed": seed, "method": method, "failed": f"{type(exc).__name__}: {exc}"}
    doc = result.to_json()
    return {
        "scenario": scenario,
        "seed": seed,
        "method": method,
        "success": bool(doc["success"]),
        "iterations": len(doc["iterations"]),
        "final_true_distance_m": doc.get("final_true_distance_m"),
        "wall_s": time.perf_counter() - start,
        "png": None if png is None else Path(png).name,
    }


# -- fixed antennas -----------------------------------------------------------------------


def fixed_job(job: tuple[str, int, dict[str, Any], bool]) -> list[dict[str, Any]]:
    """Both fixed-antenna methods on one simulated recording; one record per method (with the
    track, to be drawn, when the job's last item says so)."""
    from fg_rfid.fixed.track import track
    from fg_rfid.sim.fixed import simulate_fixed

    path_name, seed, options, keep_track = job
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fixed.mcap"
        sim = simulate_fixed(path_name, seed, path, **options)
        for method in FIXED_METHODS:
            try:
                result = track(path, method=method)
            except Exception as exc:  # noqa: BLE001
                records.append({"path": path_name, "seed": seed, "method": method, "failed": f"{type(exc).__name__}: {exc}"})
                continue
            t, xy = result.as_arrays()
            true = sim.truth.position_at(t)[:, :2]
            err = np.linalg.norm(xy - true, axis=1)
            sig = np.array([[p.sigma_x or np.nan, p.sigma_y or np.nan] for p in result.positions])
            within = np.abs(xy - true) <= sig
            duration_s = (t[-1] - t[0]) * 1e-9 if t.size > 1 else float("nan")
            records.append(
                {
                    "path": path_name,
                    "seed": seed,
                    "method": method,
                    "positions": int(t.size),
                    "mean_error_m": float(np.mean(err)),
                    "std_error_m": float(np.std(err)),
                    "median_error_m": float(np.median(err)),
                    "p90_error_m": float(np.percentile(err, 90)),
                    "coverage_x": float(np.mean(within[:, 0])) if np.isfinite(sig).all() else None,
                    "runtime_s": result.runtime_s,
                    "duration_s": duration_s,
                    "speed_factor": duration_s / result.runtime_s if result.runtime_s > 0 else None,
                    "track": {"t_s": ((t - t[0]) * 1e-9).tolist(), "x": xy[:, 0].tolist(), "y": xy[:, 1].tolist(),
                              "true_x": true[:, 0].tolist(), "true_y": true[:, 1].tolist()} if keep_track else None,
                    "bound_m": fixed_bound(sim, options),
                }
            )
    return records


def fixed_bound(sim: Any, options: dict[str, Any]) -> float:
    """Median over the track's states of the position bound from every read of the recording
    (``crb.fixed_track_bound``): the offsets of every (antenna, carrier) unknown when the
    simulated reader is uncalibrated (``random_offsets``), informed then by the reference tags'
    reads. Multipath and the drift of the offsets are left out: the bound is the read noise's."""
    from fg_rfid.recording.schemas import READS

    truth = sim.truth
    reads, messages = truth.reads, sim.messages.get(READS, [])
    if not len(messages) or not np.any(reads["epc"] == truth.target_epc):
        return float("nan")
    moving = reads["epc"] == truth.target_epc
    known = moving | np.isin(reads["epc"], list(truth.reference_tags))
    frequency = np.array([m["frequency_hz"] for m in messages], dtype=float)
    antenna = reads["antenna"]
    if options.get("random_offsets"):
        _, group = np.unique(np.stack([antenna, frequency], axis=1), axis=0, return_inverse=True)
        group = group.ravel().astype(np.int64)
    else:
        group = np.full(antenna.size, -1, dtype=np.int64)
    ports = truth.geometry.antennas
    antenna_xyz = np.array([ports[int(a)] for a in antenna], dtype=float)
    sigma = float(options.get("phase_sigma_rad", 0.1))
    per_state = crb.fixed_track_bound(reads["t_ns"][known] * 1e-9, antenna_xyz[known], frequency[known],
                                      reads["tag_xyz"][known], moving[known], group[known], sigma)
    return float(np.median(per_state))


# -- running -----------------------------------------------------------------------------


def _map(func: Callable[[Any], Any], jobs: list[Any], workers: int, label: str) -> list[Any]:
    """Runs ``func`` over ``jobs`` on ``workers`` processes, in order, with progress on stderr
    (``fg_rfid.progress``: a bar on a terminal, lines with ``--verbose``)."""
    out: list[Any] = []
    if workers <= 1 or len(jobs) <= 1:
        results: Iterable[Any] = map(func, jobs)
        pool = None
    else:
        pool = mp.get_context("fork").Pool(workers, initializer=_worker_init)
        results = pool.imap(func, jobs)
    try:
        with progress.counter(f"bench: {label}", len(jobs), "jobs") as done:
            for r in results:
                out.append(r)
                done.update()
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return out


def _worker_init() -> None:
    # Each worker uses one core; two workers use both.
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def run(plan: BenchPlan, out_dir: str | Path, workers: int = 2) -> dict[str, Any]:
    """Runs ``plan`` and writes tables, JSON and plots into ``out_dir``.

    Returns:
        The results document (also written as ``results.json``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    hh_jobs = [(s, seed, dict(plan.handheld_options)) for s in plan.handheld_scenarios for seed in plan.handheld_seeds]
    # The first seed of every scenario is drawn, for each method (the same walk's start).
    guide_jobs = [(s, seed, m, {}, str(out / f"guide_{s}_seed{seed}_{m}.png") if seed == plan.guide_seeds[0] else None)
                  for s in plan.guide_scenarios for seed in plan.guide_seeds for m in GUIDE_METHODS]
    fx_jobs = [
        (p, seed, dict(plan.fixed_human_options if p == "human" else plan.fixed_options), seed == plan.fixed_seeds[0])
        for p in plan.fixed_paths
        for seed in plan.fixed_seeds
    ]
    handheld = [r for rs in _map(handheld_job, hh_jobs, workers, "handheld") for r in rs]
    guided = _map(guide_job, guide_jobs, workers, "guide")
    fixed = [r for rs in _map(fixed_job, fx_jobs, workers, "fixed") for r in rs]
    doc = {
        "plan": asdict(plan),
        "machine": machine_info(),
        "wall_time_s": time.perf_counter() - start,
        "summary": {
            "handheld": summarize_handheld(handheld),
            "guide": summarize_guide(guided),
            "fixed": summarize_fixed(fixed),
        },
        "records": {"handheld": handheld, "guide": guided, "fixed": fixed},
    }
    (out / "results.json").write_text(json.dumps(doc, indent=1, default=json_default))
    from comparisons import report

    report.write_report(doc, out)
    return doc


def json_default(value: Any) -> Any:
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _median(values: list[float]) -> float | None:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.median(vals)) if vals else None


def _pct(values: list[float], q: float) -> float | None:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.percentile(vals, q)) if vals else None


def summarize_handheld(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Per method: final-SCAN errors, all-SCAN errors, coverage, update time, failures."""
    out: dict[str, Any] = {}
    for method in HANDHELD_METHODS:
        rs = [r for r in records if r["method"] == method and "failed" not in r]
        failed = [r for r in records if r["method"] == method and "failed" in r]
        final = [r for r in rs if r["scan"] == r["n_scans"] - 1]
        cov_d = [r["within_sigma_distance"] for r in rs if r["within_sigma_distance"] is not None]
        cov_b = [r["within_sigma_bearing"] for r in rs if r["within_sigma_bearing"] is not None]
        out[method] = {
            "runs": len({(r["scenario"], r["seed"]) for r in rs}),
            "failed_runs": len(failed),
            "final_median_distance_error_m": _median([abs(r["distance_error_m"]) for r in final]),
            "final_p90_distance_error_m": _pct([abs(r["distance_error_m"]) for r in final], 90),
            "final_median_bearing_error_deg": _median([abs(r["bearing_error_deg"]) for r in final]),
            "all_median_distance_error_m": _median([abs(r["distance_error_m"]) for r in rs]),
            "all_median_bearing_error_deg": _median([abs(r["bearing_error_deg"]) for r in rs]),
            "coverage_distance": float(np.mean(cov_d)) if cov_d else None,
            "coverage_bearing": float(np.mean(cov_b)) if cov_b else None,
            "median_update_ms": None if not rs else 1e3 * _median([r["update_s"] for r in rs]),
            "final_median_bound_distance_m": _median([r["bound_distance_m"] for r in final]),
            "final_median_bound_bearing_deg": _median([r["bound_bearing_deg"] for r in final]),
        }
    return out


def summarize_guide(records: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for method in GUIDE_METHODS:
        rs = [r for r in records if r["method"] == method]
        ok = [r for r in rs if "failed" not in r]
        out[method] = {
            "walks": len(rs),
            "failed_runs": len(rs) - len(ok),
            "success_rate": float(np.mean([r["success"] for r in ok])) if ok else None,
            "median_iterations": _median([r["iterations"] for r in ok]),
            "median_final_true_distance_m": _median([r["final_true_distance_m"] for r in ok]),
        }
    return out


def summarize_fixed(records: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    paths = sorted({r["path"] for r in records})
    for method in FIXED_METHODS:
        out[method] = {}
        for p in paths:
            rs = [r for r in records if r["method"] == method and r["path"] == p and "failed" not in r]
            out[method][p] = {
                "runs": len(rs),
                "failed_runs": len([r for r in records if r["method"] == method and r["path"] == p and "failed" in r]),
                "mean_error_m": float(np.mean([r["mean_error_m"] for r in rs])) if rs else None,
                "median_speed_factor": _median([r["speed_factor"] for r in rs]),
                "median_bound_m": _median([r["bound_m"] for r in rs]),
            }
    return out


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m comparisons", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a small run (CI): under two minutes")
    parser.add_argument("--out", default=None, help="output folder (default comparisons/results/bench[-quick] under the current directory)")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2: both cores)")
    loud = parser.add_mutually_exclusive_group()
    loud.add_argument("--quiet", dest="verbosity", action="store_const", const=progress.QUIET, default=progress.NORMAL)
    loud.add_argument("--verbose", dest="verbosity", action="store_const", const=progress.VERBOSE)
    args = parser.parse_args(argv)
    progress.set_verbosity(args.verbosity)
    out = args.out or str(RESULTS_DIR / ("bench-quick" if args.quick else "bench"))
    doc = run(QUICK if args.quick else FULL, out, workers=args.workers)
    print(f"bench: wrote {out}/README.md and results.json in {doc['wall_time_s']:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
