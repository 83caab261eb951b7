"""``fg-rfid bench --stress``: every estimator on conditions it was not tuned for (issue 13).

A stress matrix: from a realistic base, one condition changes at a time (one cell per level),
plus a cell with everything at once. Every estimator runs with the settings it ships with and
is told nothing about the cell: the simulator's options never reach it, only the recording.

- handheld: ``scan``, ``pf`` and ``fg`` (``locate_session``) on the same walks; per cell the
  final SCAN's distance error (median, p90) and bearing error (median), the share of SCAN
  estimates whose truth lies within the reported 1 sigma (distance and bearing apart), the
  walks that raised, the time per SCAN update and the Cramer-Rao bound at the final SCAN;
- fixed antennas: ``fg`` (the iSAM2 tracker) and ``nn-kf`` (the published pipeline) on the same
  recordings (``track``); per cell the position error (mean of the tracks' means, median and
  p90 of every position), the 1-sigma coverage (x and y pooled), the tracks that raised or
  were lost (over 1 m off for ``LOST_AFTER_S`` or longer), the time per state update and the
  bound. ``fg`` seeds its acquisition with the exact hyperbola solver
  (``ExactHyperbolaSolver``) in every cell, so that no cell waits for a network to be trained
  and no cell gets a network tuned to its layout; ``nn-kf`` needs a trained network and runs
  only where one exists for the recording's geometry (shipped or cached); elsewhere it is
  listed as skipped, never trained here.

Seeds: the estimators' settings were tuned on seeds 1-20 (``TUNING_SEEDS``); the matrix runs on
report seeds 1001 and up (``REPORT_SEEDS_FROM``). Outputs in ``out_dir``: ``README.md``
(the figures, the command, the machine, the seeds), ``results.json`` (every cell's summary
and every run's record) and one heat map PNG per estimator.

Usage: ``python -m comparisons.stress [--quick] [--out DIR] [--seeds 1001 1002 ...] [--workers 2]``
(``--report-only`` rewrites the README and heat maps of ``--out`` from its ``results.json``;
``--mode fixed --methods fg --cells base dwell`` runs a part of the matrix, for work on one
estimator: its README covers only that part).
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import sys
import tempfile
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from comparisons import REPORT_SEEDS_FROM, RESULTS_DIR, TUNING_SEEDS, seed_kind
from comparisons.bench import fixed_bound, handheld_bound, json_default, machine_info
from comparisons.report import markdown_table
from fg_rfid.signal import wrap_deg

HANDHELD_METHODS = ("scan", "pf", "fg")
FIXED_METHODS = ("fg", "nn-kf")
#: A track is lost when it is farther than ``LOST_M`` from the truth for ``LOST_AFTER_S`` or longer
#: (issue 13 asks for re-acquisition within 3 s).
LOST_M = 1.0
LOST_AFTER_S = 3.0
#: Issue 13's targets per cell ("Done when").
HANDHELD_TARGETS = {"median_distance_m": 0.10, "p90_distance_m": 0.5, "median_bearing_deg": 2.0, "coverage": (0.55, 0.85)}
FIXED_TARGETS = {"mean_m": 0.25, "p90_m": 0.6, "ideal_mean_m": 0.05}


@dataclass(frozen=True)
class Cell:
    """One condition of the matrix: simulator options on top of the base.

    Attributes:
        axis: what varies (``IMU``, ``reads``, ...); ``base`` and ``all`` for the two special rows.
        label: the condition as the tables show it.
        options: simulator options that replace the base's.
        scenarios: handheld walks of this cell (``None``: the plan's); the ``walk`` axis.
        arrangement: fixed-antenna installation: ``D`` (paper 2's) or ``random`` (drawn per seed).
    """

    axis: str
    label: str
    options: dict[str, Any] = field(default_factory=dict)
    scenarios: tuple[str, ...] | None = None
    arrangement: str = "D"


#: The handheld base: the bench's conditions (ETSI hopping, a room with 6 scatterers) on the
#: simulator's typical user, reader and IMU (2 pi reader, 30-80 reads/s, IMU white jitter
#: 0.3 deg on a 2 deg slow error, radius 0.35-0.6 m, tag at the antenna's height).
HANDHELD_BASE: dict[str, Any] = {"channel_plan": "etsi", "scatterers": 6}
HANDHELD_SCENARIOS = ("exp2a", "exp2c")
HANDHELD_CELLS = (
    Cell("base", "base"),
    Cell("phase", "pi reader (wrap pi)", {"phase_wrap_rad": math.pi}),
    Cell("phase", "pi slips, 6/min", {"pi_slips_per_min": 6.0}),
    Cell("IMU", "yaw jitter 0.5 deg", {"imu_noise_deg": 0.5}),
    Cell("IMU", "yaw jitter 2 deg", {"imu_noise_deg": 2.0}),
    Cell("IMU", "bias drift 0.1 deg/s", {"imu_bias_drift_deg_per_s": 0.1}),
    Cell("IMU", "magnetic steps 3-5 deg, 3/min", {"imu_steps_per_min": 3.0}),
    Cell("reads", "10 reads/s", {"read_rate_hz": 10.0}),
    Cell("reads", "40 reads/s", {"read_rate_hz": 40.0}),
    Cell("reads", "SCANs of 5-10 reads (3 reads/s)", {"read_rate_hz": 3.0}),
    Cell("arc", "radius 0.65 m", {"radius_m": 0.65}),
    Cell("arc", "radius wobble +-5 cm in a SCAN", {"radius_wobble_m": 0.035}),
    Cell("height", "tag 0.4 m below", {"tag_height_offset_m": -0.4}),
    Cell("height", "tag 0.2 m above", {"tag_height_offset_m": 0.2}),
    Cell("height", "tag 0.4 m above", {"tag_height_offset_m": 0.4}),
    Cell("beam", "beam +-60 deg", {"beam_half_width_deg": 60.0}),
    Cell("channels", "FCC hopping", {"channel_plan": "fcc"}),
    Cell("multipath", "6 scatterers, reflection 0.5", {"scatterer_strength": 0.5}),
    Cell("walk", "random walk (random)", scenarios=("random",)),
    Cell("walk", "pass-by (passby)", scenarios=("passby",)),
    Cell(
        "all",
        "everything at once",
        {
            "phase_wrap_rad": math.pi,
            "imu_noise_deg": 1.5,
            "imu_bias_drift_deg_per_s": 0.05,
            "imu_steps_per_min": 2.0,
            "read_rate_hz": 15.0,
            "radius_wobble_m": 0.035,
            "tag_height_offset_m": 0.25,
            "beam_half_width_deg": 60.0,
            "channel_plan": "fcc",
            "scatterer_strength": 0.4,
        },
    ),
)

#: The fixed-antenna base: paper 2's arrangement D with uncalibrated offsets learnt from one
#: reference tag, ETSI hopping, two scatterers, 25-50 ms dwell, 120 reads/s per antenna.
FIXED_BASE: dict[str, Any] = {"random_offsets": True, "reference_tags": 1, "channel_plan": "etsi", "scatterers": 2}
FIXED_PATHS = ("random", "human")
FIXED_CELLS = (
    Cell("base", "base"),
    Cell("ideal", "ideal (calibrated, one channel, no multipath)",
         {"random_offsets": False, "reference_tags": 0, "channel_plan": "fixed", "scatterers": 0}),
    Cell("dwell", "dwell 5 ms", {"antenna_dwell_s": (0.005, 0.005)}),
    Cell("dwell", "dwell 50 ms", {"antenna_dwell_s": (0.05, 0.05)}),
    Cell("dropout", "a pair drops out 1-5 s, 6/min",
         {"dropouts_per_min": 6.0, "dropout_scope": "pair", "dropout_length_s": (1.0, 5.0)}),
    Cell("reference", "no reference tag", {"reference_tags": 0}),
    Cell("reference", "3 reference tags", {"reference_tags": 3}),
    Cell("reference", "1 reference tag with multipath", {"reference_multipath": 2}),
    Cell("offsets", "offsets drift 0.1 rad/min", {"offset_drift_rad_per_min": 0.1}),
    Cell("height", "tag height +-0.2 m while walking", {"tag_height_wander_m": 0.1}),
    Cell("reads", "40 reads/s", {"read_rate_hz": 40.0}),
    Cell("channels", "FCC hopping", {"channel_plan": "fcc"}),
    Cell("multipath", "6 scatterers, reflection 0.5", {"scatterers": 6, "scatterer_strength": 0.5}),
    Cell("pairs", "pairs 0.10 m wide", {"pair_spacing_m": 0.10}),
    Cell("pairs", "pairs 0.17 m wide", {"pair_spacing_m": 0.17}),
    Cell("geometry", "random installation per seed", arrangement="random"),
    Cell(
        "all",
        "everything at once",
        {
            "antenna_dwell_s": (0.05, 0.05),
            "dropouts_per_min": 4.0,
            "dropout_scope": "pair",
            "dropout_length_s": (1.0, 5.0),
            "reference_multipath": 2,
            "offset_drift_rad_per_min": 0.1,
            "tag_height_wander_m": 0.1,
            "read_rate_hz": 60.0,
            "channel_plan": "fcc",
            "scatterers": 4,
            "scatterer_strength": 0.4,
        },
        arrangement="random",
    ),
)


@dataclass(frozen=True)
class StressPlan:
    """What the matrix runs: its cells, walks and paths, seeds and recording length."""

    handheld_cells: tuple[Cell, ...]
    handheld_scenarios: tuple[str, ...]
    fixed_cells: tuple[Cell, ...]
    fixed_paths: tuple[str, ...]
    seeds: tuple[int, ...]
    fixed_duration_s: float
    handheld_methods: tuple[str, ...] = HANDHELD_METHODS
    fixed_methods: tuple[str, ...] = FIXED_METHODS


def _cells(cells: tuple[Cell, ...], labels: Iterable[str]) -> tuple[Cell, ...]:
    wanted = set(labels)
    return tuple(c for c in cells if c.label in wanted)


def filtered(plan: StressPlan, seeds: Iterable[int] | None = None, mode: str | None = None,
             methods: Iterable[str] | None = None, cells: Iterable[str] | None = None) -> StressPlan:
    """Part of ``plan``: other seeds, one mode, some methods, the cells whose label holds a text.

    A part answers one question quickly (one estimator on the cells it is being worked on); the
    README and the figures that count come from the whole plan.
    """
    texts = tuple(cells or ())

    def keep(all_cells: tuple[Cell, ...], this_mode: str) -> tuple[Cell, ...]:
        if mode is not None and mode != this_mode:
            return ()
        return tuple(c for c in all_cells if not texts or any(t in c.label for t in texts))

    wanted = set(methods) if methods else None
    handheld, fixed = keep(plan.handheld_cells, "handheld"), keep(plan.fixed_cells, "fixed")
    return StressPlan(
        handheld, plan.handheld_scenarios, fixed, plan.fixed_paths, tuple(seeds) if seeds else plan.seeds,
        plan.fixed_duration_s,
        tuple(m for m in plan.handheld_methods if handheld and (wanted is None or m in wanted)),
        tuple(m for m in plan.fixed_methods if fixed and (wanted is None or m in wanted)),
    )


#: The documented run (about 20 minutes on two shared cores).
FULL = StressPlan(HANDHELD_CELLS, HANDHELD_SCENARIOS, FIXED_CELLS, FIXED_PATHS, (1001, 1002), 20.0)
#: CI: a few cells, short recordings, under three minutes on two cores.
QUICK = StressPlan(
    _cells(HANDHELD_CELLS, ("base", "pi reader (wrap pi)", "everything at once")),
    ("exp2a",),
    _cells(FIXED_CELLS, ("base", "ideal (calibrated, one channel, no multipath)", "everything at once")),
    ("random",),
    (1001, 1002),
    15.0,
)


# -- jobs --------------------------------------------------------------------------------


def handheld_job(job: tuple[int, str, int, dict[str, Any], tuple[str, ...]]) -> list[dict[str, Any]]:
    """The plan's handheld methods on one walk of a cell; one record per method.

    A walk whose session cannot be built (a SCAN without enough reads) fails for every method
    alike: that is what a user of any of them would see.
    """
    from fg_rfid.handheld.locate import locate_session
    from fg_rfid.handheld.session import build_session
    from fg_rfid.recording import COMMAND, READS, YAW, Commands, TagReads, YawSamples
    from fg_rfid.sim.handheld import simulate_handheld

    cell, scenario, seed, options, methods = job
    head = {"cell": cell, "scenario": scenario, "seed": seed}
    sim = simulate_handheld(scenario, seed, **options)
    try:
        session = build_session(
            TagReads.from_messages(sim.messages[READS]),
            YawSamples.from_messages(sim.messages[YAW]),
            Commands.from_messages(sim.messages[COMMAND]),
            phase_wrap_rad=sim.setup.phase_wrap_rad,
            epc=sim.truth.target_epc,
        )
    except Exception as exc:  # noqa: BLE001 - a walk no method can use is a result, not a crash
        return [{**head, "method": m, "failed": f"{type(exc).__name__}: {exc}"} for m in methods]
    final_scan = len(sim.truth.scans) - 1
    bound = handheld_bound(sim.truth, final_scan, float(options.get("phase_sigma_rad", 0.1)))
    records = []
    for method in methods:
        try:
            result = locate_session(session, method, **({"seed": seed} if method == "pf" else {}))
        except Exception as exc:  # noqa: BLE001 - a failing method is a result
            records.append({**head, "method": method, "failed": f"{type(exc).__name__}: {exc}"})
            continue
        if not result.estimates:
            records.append({**head, "method": method, "failed": "no estimate: the method returned no SCAN"})
            continue
        within_d, within_b = [], []
        for est in result.estimates:
            if not est.located:
                continue
            truth = sim.truth.scans[est.scan]
            if est.sigma_distance_m is not None:
                within_d.append(bool(abs(est.distance_m - truth.distance_m) <= est.sigma_distance_m))
            if est.sigma_bearing_deg is not None:
                within_b.append(bool(abs(wrap_deg(est.bearing_deg - truth.bearing_deg)) <= est.sigma_bearing_deg))
        final = result.estimates[-1]
        if not final.located:
            # The walk's last SCAN could not be fitted (a weak SCAN of the scan baseline, or a
            # walk no SCAN of which the method could use): the walk has no final estimate.
            records.append({**head, "method": method, "failed": f"no estimate at the final SCAN {final.scan} (weak)"})
            continue
        truth = sim.truth.scans[final.scan]
        records.append(
            {
                **head,
                "method": method,
                "scans": len(sim.truth.scans),
                "estimates": len(result.estimates),
                "weak_estimates": sum(e.weak for e in result.estimates),
                "final_scan": int(final.scan),
                "final_distance_error_m": float(final.distance_m - truth.distance_m),
                "final_bearing_error_deg": float(wrap_deg(final.bearing_deg - truth.bearing_deg)),
                "within_sigma_distance": within_d,
                "within_sigma_bearing": within_b,
                "update_s": result.runtime_s / max(len(result.estimates), 1),
                "bound_distance_m": bound["sigma_distance_m"],
                "bound_bearing_deg": bound["sigma_bearing_deg"],
            }
        )
    return records


def longest_stretch_s(t_s: np.ndarray, off: np.ndarray) -> float:
    """Longest time span over which ``off`` holds at every sample (consecutive samples)."""
    longest, start = 0.0, None
    for k, flag in enumerate(off):
        if flag and start is None:
            start = k
        if start is not None and (not flag or k == off.size - 1):
            end = k if flag else k - 1
            longest = max(longest, float(t_s[end] - t_s[start]))
            start = None
    return longest


def fixed_job(job: tuple[int, str, int, dict[str, Any], str, tuple[str, ...]]) -> list[dict[str, Any]]:
    """The plan's fixed-antenna methods on one recording of a cell; one record per method."""
    from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver
    from fg_rfid.fixed.inputs import recording_geometry
    from fg_rfid.fixed.track import track
    from fg_rfid.recording import open_recording
    from fg_rfid.sim.fixed import simulate_fixed
    from nn_init.cache import model_path

    cell, path_name, seed, options, arrangement, methods = job
    head = {"cell": cell, "path": path_name, "seed": seed}
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fixed.mcap"
        sim = simulate_fixed(path_name, seed, path, arrangement=arrangement, **options)
        geometry = recording_geometry(open_recording(path))
        network = model_path(geometry)
        bound = fixed_bound(sim, options)
        for method in methods:
            if method == "nn-kf" and network is None:
                records.append({**head, "method": method, "skipped": "no trained network for this geometry"})
                continue
            seeder = ExactHyperbolaSolver(geometry) if method == "fg" else str(network)
            try:
                result = track(path, method=method, model=seeder)
            except Exception as exc:  # noqa: BLE001 - a failing method is a result
                records.append({**head, "method": method, "failed": f"{type(exc).__name__}: {exc}"})
                continue
            t, xy = result.as_arrays()
            true = sim.truth.position_at(t)[:, :2]
            err = np.linalg.norm(xy - true, axis=1)
            sig = np.array([[p.sigma_x or np.nan, p.sigma_y or np.nan] for p in result.positions])
            has_sigma = np.isfinite(sig).all(axis=1)
            within = (np.abs(xy - true) <= sig)[has_sigma]
            t_s = (t - t[0]) * 1e-9
            lost_s = longest_stretch_s(t_s, err > LOST_M)
            # A tracker that reports only part of the walk is not as good as its errors look.
            walk_ns = sim.truth.tracks[sim.truth.target_epc]["t_ns"]
            seconds = np.unique(np.floor((t - walk_ns[0]) * 1e-9))
            tracked = float(seconds.size / max(math.ceil((walk_ns[-1] - walk_ns[0]) * 1e-9), 1))
            records.append(
                {
                    **head,
                    "method": method,
                    "positions": int(t.size),
                    "mean_error_m": float(np.mean(err)),
                    "median_error_m": float(np.median(err)),
                    "p90_error_m": float(np.percentile(err, 90)),
                    "errors_m": err,
                    "within_sigma": within.ravel(),
                    "longest_lost_s": lost_s,
                    "tracked_share": min(tracked, 1.0),
                    "lost": bool(lost_s >= LOST_AFTER_S),
                    "update_s": result.runtime_s / max(int(t.size), 1),
                    "bound_m": bound,
                }
            )
    return records


# -- summaries ---------------------------------------------------------------------------


def _quantile(values: list[float], q: float) -> float | None:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.percentile(vals, q)) if vals else None


def _share(flags: Iterable[bool]) -> float | None:
    flags = list(flags)
    return float(np.mean(flags)) if flags else None


def summarize_handheld_cell(records: list[dict[str, Any]], method: str) -> dict[str, Any]:
    """One method's figures over the walks of one cell."""
    ok = [r for r in records if r["method"] == method and "failed" not in r]
    failed = [r for r in records if r["method"] == method and "failed" in r]
    d = [abs(r["final_distance_error_m"]) for r in ok]
    b = [abs(r["final_bearing_error_deg"]) for r in ok]
    return {
        "walks": len(ok) + len(failed),
        "failed": len(failed),
        "failures": sorted({r["failed"].split(":")[0] for r in failed}),
        "median_distance_m": _quantile(d, 50),
        "p90_distance_m": _quantile(d, 90),
        "median_bearing_deg": _quantile(b, 50),
        "coverage_distance": _share(f for r in ok for f in r["within_sigma_distance"]),
        "coverage_bearing": _share(f for r in ok for f in r["within_sigma_bearing"]),
        "weak_estimates": sum(r["weak_estimates"] for r in ok),
        "median_update_ms": None if not ok else 1e3 * _quantile([r["update_s"] for r in ok], 50),
        "median_bound_distance_m": _quantile([r["bound_distance_m"] for r in ok], 50),
        "median_bound_bearing_deg": _quantile([r["bound_bearing_deg"] for r in ok], 50),
    }


def summarize_fixed_cell(records: list[dict[str, Any]], method: str) -> dict[str, Any]:
    """One method's figures over the tracks of one cell."""
    mine = [r for r in records if r["method"] == method]
    skipped = [r for r in mine if "skipped" in r]
    ok = [r for r in mine if "failed" not in r and "skipped" not in r]
    errors = np.concatenate([r["errors_m"] for r in ok]) if ok else np.zeros(0)
    within = np.concatenate([r["within_sigma"] for r in ok]) if ok else np.zeros(0, dtype=bool)
    return {
        "tracks": len(mine) - len(skipped),
        "skipped": len(skipped),
        "failed": sum("failed" in r for r in mine),
        "lost": sum(r["lost"] for r in ok),
        "longest_lost_s": max((r["longest_lost_s"] for r in ok), default=None),
        "mean_error_m": float(np.mean([r["mean_error_m"] for r in ok])) if ok else None,
        "median_error_m": float(np.median(errors)) if errors.size else None,
        "p90_error_m": float(np.percentile(errors, 90)) if errors.size else None,
        "coverage": float(np.mean(within)) if within.size else None,
        "tracked_share": float(np.mean([r["tracked_share"] for r in ok])) if ok else None,
        "median_update_ms": None if not ok else 1e3 * _quantile([r["update_s"] for r in ok], 50),
        "median_bound_m": _quantile([r["bound_m"] for r in ok], 50),
    }


def handheld_meets_targets(s: dict[str, Any]) -> bool:
    """Whether a handheld cell meets issue 13's targets."""
    lo, hi = HANDHELD_TARGETS["coverage"]
    figures = (s["median_distance_m"], s["p90_distance_m"], s["median_bearing_deg"], s["coverage_distance"], s["coverage_bearing"])
    if s["failed"] or any(v is None for v in figures):
        return False
    return bool(
        s["median_distance_m"] <= HANDHELD_TARGETS["median_distance_m"]
        and s["p90_distance_m"] <= HANDHELD_TARGETS["p90_distance_m"]
        and s["median_bearing_deg"] <= HANDHELD_TARGETS["median_bearing_deg"]
        and lo <= s["coverage_distance"] <= hi
        and lo <= s["coverage_bearing"] <= hi
    )


def fixed_meets_targets(s: dict[str, Any], axis: str) -> bool:
    """Whether a fixed-antenna cell meets issue 13's targets (the ideal cell its own)."""
    if s["failed"] or s["lost"] or s["mean_error_m"] is None:
        return False
    mean_target = FIXED_TARGETS["ideal_mean_m"] if axis == "ideal" else FIXED_TARGETS["mean_m"]
    return bool(s["mean_error_m"] <= mean_target and s["p90_error_m"] <= FIXED_TARGETS["p90_m"])


# -- running -----------------------------------------------------------------------------


def _worker_init() -> None:
    # One core per worker: BLAS, and torch where the nn-kf pipeline loads it.
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def _run_jobs(jobs: list[tuple[str, Any]], workers: int) -> list[list[dict[str, Any]]]:
    """Runs ``(kind, job)`` pairs on ``workers`` processes, in order, with progress on stderr."""
    start = time.perf_counter()
    pool = mp.get_context("fork").Pool(workers, initializer=_worker_init) if workers > 1 and len(jobs) > 1 else None
    if pool is None:
        _worker_init()
    results = (pool.imap if pool is not None else map)(_dispatch, jobs)
    out = []
    try:
        for k, (records, (kind, job)) in enumerate(zip(results, jobs), start=1):
            out.append(records)
            where = f"{job[1]} seed {job[2]}"
            print(f"stress: {k}/{len(jobs)} {kind} cell {job[0]} {where} ({time.perf_counter() - start:.0f} s)",
                  file=sys.stderr, flush=True)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return out


def _dispatch(item: tuple[str, Any]) -> list[dict[str, Any]]:
    kind, job = item
    return handheld_job(job) if kind == "handheld" else fixed_job(job)


def run(plan: StressPlan, out_dir: str | Path, workers: int = 2, command: str = "python -m comparisons.stress") -> dict[str, Any]:
    """Runs the matrix of ``plan``; writes ``README.md``, ``results.json`` and heat maps into ``out_dir``.

    Returns:
        The results document (also written as ``results.json``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    load_at_start = os.getloadavg()[0]
    jobs: list[tuple[str, Any]] = []
    for k, cell in enumerate(plan.handheld_cells):
        options = {**HANDHELD_BASE, **cell.options}
        for scenario in cell.scenarios or plan.handheld_scenarios:
            jobs += [("handheld", (k, scenario, seed, options, plan.handheld_methods)) for seed in plan.seeds]
    for k, cell in enumerate(plan.fixed_cells):
        options = {**FIXED_BASE, "duration_s": plan.fixed_duration_s, **cell.options}
        for path in plan.fixed_paths:
            jobs += [("fixed", (k, path, seed, options, cell.arrangement, plan.fixed_methods)) for seed in plan.seeds]
    results = _run_jobs(jobs, workers)
    handheld = [r for (kind, _), rs in zip(jobs, results) if kind == "handheld" for r in rs]
    fixed = [r for (kind, _), rs in zip(jobs, results) if kind == "fixed" for r in rs]

    handheld_cells = []
    for k, cell in enumerate(plan.handheld_cells):
        rs = [r for r in handheld if r["cell"] == k]
        summary = {m: summarize_handheld_cell(rs, m) for m in plan.handheld_methods}
        for s in summary.values():
            s["meets_targets"] = handheld_meets_targets(s)
        handheld_cells.append({**asdict(cell), "scenarios": list(cell.scenarios or plan.handheld_scenarios), "summary": summary})
    fixed_cells = []
    for k, cell in enumerate(plan.fixed_cells):
        rs = [r for r in fixed if r["cell"] == k]
        summary = {m: summarize_fixed_cell(rs, m) for m in plan.fixed_methods}
        for s in summary.values():
            s["meets_targets"] = fixed_meets_targets(s, cell.axis)
        fixed_cells.append({**asdict(cell), "paths": list(plan.fixed_paths), "summary": summary})
    doc = {
        "command": command,
        "machine": machine_info(),
        "wall_time_s": time.perf_counter() - start,
        # Times per update depend on what else the machine ran: its 1-minute load average.
        "load_average": [load_at_start, os.getloadavg()[0]],
        "seeds": {"run": list(plan.seeds), "kind": seed_kind(plan.seeds), "tuning": list(TUNING_SEEDS),
                  "report_from": REPORT_SEEDS_FROM},
        "methods": {"handheld": list(plan.handheld_methods), "fixed": list(plan.fixed_methods)},
        "base": {"handheld": HANDHELD_BASE, "handheld_scenarios": list(plan.handheld_scenarios),
                 "fixed": FIXED_BASE, "fixed_paths": list(plan.fixed_paths), "fixed_duration_s": plan.fixed_duration_s},
        "targets": {"handheld": HANDHELD_TARGETS, "fixed": FIXED_TARGETS, "lost_m": LOST_M, "lost_after_s": LOST_AFTER_S},
        "handheld": handheld_cells,
        "fixed": fixed_cells,
        "records": {
            "handheld": handheld,
            "fixed": [{k: v for k, v in r.items() if k not in ("errors_m", "within_sigma")} for r in fixed],
        },
    }
    (out / "results.json").write_text(json.dumps(doc, indent=1, default=json_default))
    write_report(doc, out)
    return doc


# -- report ------------------------------------------------------------------------------

#: Heat-map columns: (summary key, header, kind) where kind says how a value is coloured:
#: ``error`` by its ratio to the base cell, ``coverage`` by its distance from the 55-85 % band,
#: ``count`` by the share of runs it hits, ``share`` by the share it misses.
HANDHELD_COLUMNS = (
    ("median_distance_m", "median |d err| m", "error"),
    ("p90_distance_m", "p90 |d err| m", "error"),
    ("median_bearing_deg", "median |bearing err| deg", "error"),
    ("coverage_distance", "1-sigma coverage d", "coverage"),
    ("coverage_bearing", "1-sigma coverage bearing", "coverage"),
    ("failed", "failed walks", "count"),
    ("median_update_ms", "ms per SCAN", "error"),
)
FIXED_COLUMNS = (
    ("mean_error_m", "mean err m", "error"),
    ("median_error_m", "median err m", "error"),
    ("p90_error_m", "p90 err m", "error"),
    ("coverage", "1-sigma coverage", "coverage"),
    ("tracked_share", "share of seconds tracked", "share"),
    ("failed", "failed tracks", "count"),
    ("lost", "lost tracks", "count"),
    ("median_update_ms", "ms per update", "error"),
)


def _badness(value: float | None, kind: str, base: float | None, runs: int) -> float:
    """Colour of a heat-map square in [0, 1]: 0 as good as the base (or inside the band)."""
    if value is None:
        return float("nan")
    if kind == "count":
        return min(value / max(runs, 1) * 4.0, 1.0)
    if kind == "share":
        return float(np.clip((1.0 - value) * 4.0, 0.0, 1.0))
    if kind == "coverage":
        lo, hi = HANDHELD_TARGETS["coverage"]
        gap = lo - value if value < lo else (value - hi if value > hi else 0.0)
        return min(gap / 0.3, 1.0)
    if base is None or base <= 0:
        return float("nan")
    # A factor of 8 worse than the base is full red; better than the base is green.
    return float(np.clip(math.log2(max(value, 1e-12) / base) / 3.0, 0.0, 1.0))


def _heat_map(cells: list[dict[str, Any]], method: str, columns: tuple[tuple[str, str, str], ...], runs_key: str,
              title: str, out: Path, name: str) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    base_cell = _on_axis(cells, "base")
    base = base_cell["summary"][method] if base_cell else {}
    colour = np.full((len(cells), len(columns)), np.nan)
    text = []
    for i, cell in enumerate(cells):
        s = cell["summary"][method]
        if s[runs_key] == 0:
            text.append(["skipped"] + ["-"] * (len(columns) - 1))
            continue
        row = []
        for j, (key, _, kind) in enumerate(columns):
            colour[i, j] = _badness(s[key], kind, base.get(key), s[runs_key])
            value = s[key]
            row.append("-" if value is None else (f"{value:.0f}" if kind == "count" else f"{value:.3g}"))
        text.append(row)
    fig, ax = plt.subplots(figsize=(2.0 + 1.25 * len(columns), max(2.4, 0.8 + 0.32 * len(cells))))
    cmap = matplotlib.colormaps["RdYlGn_r"].with_extremes(bad="lightgray")
    ax.imshow(np.ma.masked_invalid(colour), cmap=cmap, vmin=0.0, vmax=1.0, aspect="auto")
    for i, row in enumerate(text):
        for j, value in enumerate(row):
            ax.text(j, i, value, ha="center", va="center", fontsize=7)
    ax.set_xticks(range(len(columns)), [c[1] for c in columns], rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(len(cells)), [c["label"] for c in cells], fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def _rounded(value: Any) -> Any:
    return round(value, 3) if isinstance(value, float) else value


def _methods(doc: dict[str, Any], mode: str) -> tuple[str, ...]:
    """The methods a run measured in ``mode`` (a run filtered by ``--methods`` has fewer)."""
    default = HANDHELD_METHODS if mode == "handheld" else FIXED_METHODS
    return tuple(doc.get("methods", {}).get(mode, default)) if doc[mode] else ()


def _on_axis(cells: list[dict[str, Any]], axis: str) -> dict[str, Any] | None:
    """The cell of a special row (``base``, ``all``), or ``None`` when the run filtered it out."""
    return next((c for c in cells if c["axis"] == axis), None)


def _headline(doc: dict[str, Any]) -> list[str]:
    """The paragraph and table for the top README's Results section."""
    rows = []
    keys = (("handheld", "median_distance_m"), ("fixed", "mean_error_m"))
    for mode, key in keys:
        cells = doc[mode]
        base_cell, all_cell = _on_axis(cells, "base"), _on_axis(cells, "all")
        for method in _methods(doc, mode):
            ran = [c for c in cells if c["summary"][method].get(key) is not None]
            if not ran:
                continue
            base = base_cell["summary"][method] if base_cell else {}
            everything = all_cell["summary"][method] if all_cell else {}
            worst = max(ran, key=lambda c: c["summary"][method][key])
            met = sum(c["summary"][method]["meets_targets"] for c in ran)
            failures = sum(c["summary"][method]["failed"] + c["summary"][method].get("lost", 0) for c in ran)
            rows.append([
                mode, method, base.get(key), everything.get(key),
                f"{worst['label']}: {_rounded(worst['summary'][method][key])}", f"{met}/{len(ran)}", failures,
            ])
    seeds = doc["seeds"]
    lead = []
    for mode, key in keys:
        methods = _methods(doc, mode)
        if "fg" not in methods or len(methods) < 2:
            continue
        # Cells where every method ran, and how many of them the factor graph has the lowest error in.
        shared = [c for c in doc[mode] if all(c["summary"][m].get(key) is not None for m in methods)]
        best = sum(min(methods, key=lambda m: c["summary"][m][key]) == "fg" for c in shared)
        lead.append(f"{mode}: fg has the lowest error in {best} of the {len(shared)} cells where every method ran")
    notes = []
    for mode, key, bound_key in (("handheld", "median_distance_m", "median_bound_distance_m"),
                                 ("fixed", "mean_error_m", "median_bound_m")):
        cells = doc[mode]
        if "fg" not in _methods(doc, mode):
            continue
        base_cell = _on_axis(cells, "base")
        base = base_cell["summary"]["fg"][key] if base_cell else None
        hard = [c for c in cells if c is not base_cell and base and (c["summary"]["fg"][key] or 0.0) > 2.0 * base]
        failing = [c for c in cells if c["summary"]["fg"]["failed"] or c["summary"]["fg"].get("lost")]
        if hard:
            notes.append(f"{mode} fg, cells over twice the base's {base:.3f} m (bound in brackets): " + ", ".join(
                f"{c['label']} {c['summary']['fg'][key]:.3f} m ({c['summary']['fg'][bound_key]:.3f} m)" for c in hard))
        if failing:
            notes.append(f"{mode} fg, cells with failed or lost runs: " + ", ".join(
                f"{c['label']} ({c['summary']['fg']['failed'] + c['summary']['fg'].get('lost', 0)} of "
                f"{c['summary']['fg']['walks' if mode == 'handheld' else 'tracks']})" for c in failing))
    return [
        f"## Stress figures ({seeds['kind']} seeds)",
        "",
        f"Seeds {seeds['run'][0]}-{seeds['run'][-1]} ({seeds['kind']} seeds; the estimators' settings were tuned "
        f"on seeds {seeds['tuning'][0]}-{seeds['tuning'][1]}). Handheld: median |final distance error| in m over "
        f"{'/'.join(doc['base']['handheld_scenarios'])} walks; fixed: mean position error in m over "
        f"{'/'.join(doc['base']['fixed_paths'])} tracks of {doc['base']['fixed_duration_s']:.0f} s. \"cells on target\" "
        "counts the cells meeting issue 13's targets (handheld: median <= 0.10 m, p90 <= 0.5 m, bearing <= 2 deg, "
        "coverage 0.55-0.85 for distance and bearing, no failed walk; fixed: mean <= 0.25 m (ideal <= 0.05 m), "
        "p90 <= 0.6 m, no failed or lost track). Failures count failed walks, and failed or lost tracks, over all cells.",
        "",
        markdown_table(["mode", "method", "base", "everything at once", "worst cell", "cells on target", "failures"], rows),
        "",
        *(["; ".join(lead) + ".", ""] if lead else []),
        *[f"- {note}." for note in notes],
        "",
    ]


def _load_note(doc: dict[str, Any]) -> str:
    """What the machine's load says about the times per update."""
    load, cores = doc.get("load_average"), doc["machine"]["cpu_count"]
    if not load:
        return ""
    note = f" 1-minute load average {load[0]:.1f} at the start, {load[1]:.1f} at the end"
    if max(load) > cores:
        return note + f": other jobs shared the {cores} cores, so the times per update are longer than on an idle machine."
    return note + "."


def write_report(doc: dict[str, Any], out: Path) -> None:
    """Writes ``README.md`` and one heat map per estimator into ``out``."""
    machine = doc["machine"]
    seeds = doc["seeds"]
    md = [
        "# fg_rfid stress matrix",
        "",
        *_headline(doc),
        f"Command: `{doc['command']}`. Machine: {machine['cpu']} ({machine['cpu_count']} cores), "
        f"{machine['platform']}; " + ", ".join(f"{k} {v}" for k, v in machine["versions"].items())
        + f". Wall time {doc['wall_time_s']:.0f} s." + _load_note(doc),
        "",
        f"Seeds: {', '.join(str(s) for s in seeds['run'])} ({seeds['kind']} seeds). The estimators' shipped settings "
        f"were chosen on seeds {seeds['tuning'][0]}-{seeds['tuning'][1]}; report seeds start at {seeds['report_from']}. "
        "No setting depends on a cell: every estimator runs as it ships, told nothing of the condition.",
        "",
        f"Handheld base: simulator defaults plus `{doc['base']['handheld']}`, walks "
        f"{', '.join(doc['base']['handheld_scenarios'])} (the `walk` rows replace them). Each row changes one "
        "simulator option (the `options` in `results.json`); the last row changes them all.",
        "",
        f"Fixed base: arrangement D with `{doc['base']['fixed']}`, paths {', '.join(doc['base']['fixed_paths'])}, "
        f"{doc['base']['fixed_duration_s']:.0f} s each. `fg` seeds its acquisition with the exact hyperbola solver "
        "(`ExactHyperbolaSolver`) in every cell, so no network is trained or tuned to a layout. `nn-kf` runs only "
        "where a trained network exists for the recording's geometry (the shipped one of arrangement D); for "
        "respaced pairs and random installations it is skipped (training one takes about 8 minutes per geometry).",
        f"A track is lost when it stays more than {doc['targets']['lost_m']} m off for "
        f"{doc['targets']['lost_after_s']} s or longer.",
        "",
    ]
    for mode, columns, runs_key in (("handheld", HANDHELD_COLUMNS, "walks"), ("fixed", FIXED_COLUMNS, "tracks")):
        cells = doc[mode]
        for method in _methods(doc, mode):
            if all(c["summary"][method][runs_key] == 0 for c in cells):
                md += [f"## {mode}: {method}", "", "Skipped in every cell (no trained network for the geometries).", ""]
                continue
            bound_key = "median_bound_distance_m" if mode == "handheld" else "median_bound_m"
            header = ["axis", "cell", runs_key] + [c[1] for c in columns] + ["bound m", "on target"]
            rows = []
            for c in cells:
                s = c["summary"][method]
                if s[runs_key] == 0:
                    rows.append([c["axis"], c["label"], "skipped"] + [None] * (len(columns) + 2))
                    continue
                rows.append([c["axis"], c["label"], s[runs_key]] + [s[k] for k, _, _ in columns]
                            + [s[bound_key], "yes" if s["meets_targets"] else "no"])
            png = _heat_map(cells, method, columns, runs_key,
                            f"{mode} {method}: stress cells (colour: worse than base / outside 55-85 %)",
                            out, f"{mode}_{method}.png")
            md += [f"## {mode}: {method}", "", markdown_table(header, rows), "", f"![{png}]({png})", ""]
    md += [
        "Columns: errors of the final SCAN of each walk (handheld) or of every position (fixed); coverage is the "
        "share of estimates whose truth lies within the reported 1 sigma (distance and bearing apart for handheld, "
        "x and y pooled for fixed); `bound` is the Cramer-Rao bound (handheld: distance at the final SCAN with the "
        "walk known; fixed: the median over the track of each state's position bound from every read of the "
        "recording, a state every 0.1 s, the offsets of an uncalibrated reader unknown and told only by its reads "
        "and the reference tags'), the floor of the read noise. Multipath is not in it: a scatterer biases the "
        "phase rather than adding noise, so the cells with scatterers sit far above their bound.",
        "",
    ]
    (out / "README.md").write_text("\n".join(md))


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m comparisons.stress", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few cells, short recordings (CI): under three minutes")
    parser.add_argument("--out", default=None, help="output folder (default comparisons/results/stress[-quick])")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, metavar="SEED",
                        help=f"seeds to run (default: report seeds from {REPORT_SEEDS_FROM})")
    parser.add_argument("--workers", type=int, default=2, help="processes (default 2: both cores)")
    parser.add_argument("--mode", choices=("handheld", "fixed"), default=None, help="run only this mode's cells")
    parser.add_argument("--methods", nargs="+", default=None, metavar="METHOD",
                        help=f"run only these methods (handheld {', '.join(HANDHELD_METHODS)}; fixed {', '.join(FIXED_METHODS)})")
    parser.add_argument("--cells", nargs="+", default=None, metavar="TEXT",
                        help="run only the cells whose label contains one of these texts (e.g. base 'pi reader')")
    parser.add_argument("--report-only", action="store_true",
                        help="rewrite README.md and the heat maps from the output folder's results.json")
    args = parser.parse_args(argv)
    plan = QUICK if args.quick else FULL
    if args.methods and not set(args.methods) <= set(HANDHELD_METHODS) | set(FIXED_METHODS):
        parser.error(f"--methods: unknown {sorted(set(args.methods) - set(HANDHELD_METHODS) - set(FIXED_METHODS))}")
    plan = filtered(plan, seeds=args.seeds, mode=args.mode, methods=args.methods, cells=args.cells)
    if not plan.handheld_cells and not plan.fixed_cells:
        parser.error("no cell of the plan matches --mode and --cells")
    out = args.out or str(RESULTS_DIR / ("stress-quick" if args.quick else "stress"))
    if args.report_only:
        write_report(json.loads((Path(out) / "results.json").read_text()), Path(out))
        print(f"stress: rewrote {out}/README.md", file=sys.stderr)
        return 0
    command = "python -m comparisons.stress" + (" --quick" if args.quick else "") + (
        f" --seeds {' '.join(str(s) for s in args.seeds)}" if args.seeds else "") + (
        f" --mode {args.mode}" if args.mode else "") + (f" --methods {' '.join(args.methods)}" if args.methods else "") + (
        " --cells " + " ".join(repr(c) if " " in c else c for c in args.cells) if args.cells else "")
    doc = run(plan, out, workers=args.workers, command=command)
    print(f"stress: wrote {out}/README.md and results.json in {doc['wall_time_s']:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
