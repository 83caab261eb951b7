"""The fixed-antenna factor graph against the published NN + Kalman pipeline; speed and memory.

Accuracy: every (path, seed) is simulated by ``fg_rfid.sim.fixed`` in arrangement D, written to
a recording and tracked by both ``fg_rfid.fixed.track.track(path, method='fg')`` (the factor
graph, ``fg_rfid.fixed.factor_graph``) and ``method='nn-kf'`` (the published pipeline), with
the cached hyperbola network for the geometry: the same runs for both. The error is [P2]
eq. (13), the mean distance of a run's positions to the truth at their times, then averaged
over runs. Rows:

- the paper's Table I paths (``straight``, ``triangle``, ``random``): a calibrated reader at
  866.9 MHz, 0.1 rad phase noise, no multipath;
- ``human``: a museum visitor with multipath (``HUMAN_SCATTERERS`` point scatterers), ETSI
  frequency hopping, random per-antenna, per-frequency offsets and one reference tag;
- ``human, 3 reference tags``: the same with three reference tags, and ``human, calibrated``:
  the same room with calibrated offsets and no reference tag (what the calibration costs);
- ``human, no multipath``: the pipeline comparison's ``human`` row.

The hyperbola floor of the multipath rows is the error of solving the noise-free (multipath)
phase differences exactly at every truth sample: what any method that maps instantaneous
hyperbolas to positions gets before noise, calibration and ambiguities.

Speed: ``SPEED_DURATION_S`` of the human path (no multipath) through the streaming tracker:
the distribution of the update time per state (``FactorGraphTracker.update_times_s``: one
iSAM2 / fixed-lag update with its bookkeeping), and the speed factor of the whole offline
run (recording time over ``track_factor_graph``'s ``runtime_s``, which includes acquisition,
turn checks and covariances, not file reading).

Memory: ``MEMORY_DURATION_S`` of the human path streamed from disk through the tracker with the
fixed lag (``lag_s``) and ``keep_history=False``: resident set size and the number of solver
variables sampled every simulated minute.

Writes ``README.md`` (tables, criteria, machine, wall time), ``results.json`` and ``tracks.png``,
``update_times.png``, ``memory.png`` to ``comparisons/results/fixed_fg/``.

Seeds: report seeds from 1001 (``--first-seed``; the tracker's settings were chosen on seeds
1-20); the speed and memory runs use seeds 1011 and 1012.

Usage: ``python -m comparisons.fixed_fg [--quick] [--seeds 5] [--first-seed 1001] [--workers 1]``
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np

from comparisons import REPORT_SEEDS_FROM, RESULTS_DIR, seeds_note

OUT = RESULTS_DIR / "fixed_fg"
TABLE_PATHS = ("straight", "triangle", "random")
HUMAN_SCATTERERS = 3
HUMAN_HARD = {"scatterers": HUMAN_SCATTERERS, "channel_plan": "etsi", "random_offsets": True, "reference_tags": 1}
#: Rows: (label, path, simulator options).
ROWS: tuple[tuple[str, str, dict[str, Any]], ...] = (
    *((p, p, {}) for p in TABLE_PATHS),
    ("human", "human", HUMAN_HARD),
    ("human, 3 reference tags", "human", {**HUMAN_HARD, "reference_tags": 3}),
    ("human, calibrated", "human", {"scatterers": HUMAN_SCATTERERS, "channel_plan": "etsi"}),
    ("human, no multipath", "human", {}),
)
METHODS = ("fg", "nn-kf")
#: The issue's done criteria.
TABLE_TARGET_M = 0.03
TABLE_RATIO_TO_NN_KF = 0.5
HUMAN_TARGET_M = 0.25
UPDATE_TARGET_MS = 2.0
SPEED_TARGET = 60.0
SPEED_DURATION_S = 600.0
MEMORY_DURATION_S = 3600.0
MEMORY_SAMPLE_S = 60.0
#: A profile of one offline run of ``SPEED_DURATION_S``, taken once by hand (this script does not
#: re-measure it): what the tracker's time is spent on.
WHERE_THE_TIME_GOES = """### Where the time goes

Profiled once on the 10-minute human path (6000 states; 2-core Xeon shared with other work), when
the offline run took about 8.5 s: 3.5-4 s of GTSAM's own work in the fixed-lag iSAM2 updates
(0.6 ms per state: every update re-eliminates the whole window, as the oldest state is
marginalised, and about one in fifteen relinearises most of it), 0.6 s in the interval factors'
Python callbacks (25 000 linearisations of 15-25 us, 10 us of them GTSAM's own), 1.4 s in marginal
covariances and estimate back-substitution, 0.4 s in the turn checks (about 100, each 4 coarse and
1-5 fine window solutions of 1.2 s of reads, 0.2 ms each), the rest, about 2 s, in Python
bookkeeping.

What keeps it there: the per-read work is compiled (`fg_rfid._kernels`: the interval rows with
their Jacobian, the dwell velocities, the initial velocities, the windows' Levenberg-Marquardt),
the reads' rows of an interval are made once for all its factors, a factor linearised again at the
point it was last evaluated at (iSAM2's batch steps relinearise every factor, most of them where
they were) answers from memory, and turn-model seeds that reach the same coarse solution share one
fine solution. The kernels compile once (about 10 s, then cached in `__pycache__`); loading them
costs about 0.2 s per process."""


def accuracy_job(task: tuple[str, str, dict[str, Any], int, bool]) -> list[dict[str, Any]]:
    """Both methods on one simulated recording; one record per method (with the track, to be
    drawn, when ``keep_track``)."""
    from fg_rfid.fixed.track import track
    from fg_rfid.sim.fixed import simulate_fixed

    label, path_name, options, seed, keep_track = task
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.mcap"
        sim = simulate_fixed(path_name, seed, path, **options)
        floor = _hyperbola_floor(sim) if options.get("scatterers") else None
        for method in METHODS:
            record: dict[str, Any] = {"row": label, "path": path_name, "seed": seed, "method": method, "options": options}
            try:
                result = track(path, method=method)
            except Exception as exc:  # noqa: BLE001 - a failed run is a result too
                records.append({**record, "failed": f"{type(exc).__name__}: {exc}"})
                continue
            t, xy = result.as_arrays()
            truth = sim.truth.position_at(t)[:, :2]
            err = np.linalg.norm(xy - truth, axis=1)
            sigma = np.array([[p.sigma_x or np.nan, p.sigma_y or np.nan] for p in result.positions])
            duration = (t[-1] - t[0]) * 1e-9 if t.size > 1 else float("nan")
            record.update(
                mean_error_m=float(err.mean()),
                median_error_m=float(np.median(err)),
                p95_error_m=float(np.percentile(err, 95)),
                sigma_median_m=float(np.nanmedian(sigma)) if np.isfinite(sigma).any() else None,
                within_1_sigma=float(np.mean(np.abs(xy - truth) <= sigma)) if np.isfinite(sigma).all() else None,
                positions=int(t.size),
                runtime_s=float(result.runtime_s),
                speed_factor=float(duration / result.runtime_s) if result.runtime_s > 0 else None,
                hyperbola_floor_m=floor,
                result=result if keep_track else None,
                truth=(sim.truth.tracks[sim.truth.target_epc]["t_ns"], np.stack(
                    [sim.truth.tracks[sim.truth.target_epc][k] for k in ("x", "y")], axis=1)) if keep_track else None,
            )
            records.append(record)
    return records


def _hyperbola_floor(sim: Any) -> float:
    """Mean error of the exact hyperbola solution of the noise-free phase differences (with the
    simulation's multipath) at the truth samples."""
    from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver
    from fg_rfid.signal import wavelength_m
    from fg_rfid.sim.propagation import backscatter_phase

    geometry = sim.truth.geometry
    track = sim.truth.tracks[sim.truth.target_epc]
    xyz = np.stack([track["x"], track["y"], track["z"]], axis=1)[::5]
    f = np.full(len(xyz), geometry.frequency_hz)
    phase = {p: backscatter_phase(np.broadcast_to(geometry.antenna_position(p), xyz.shape), xyz, f, sim.truth.scatterers)
             for p in geometry.antennas}
    dd = np.stack([(phase[a] - phase[b]) * float(wavelength_m(f[0])) / (4 * np.pi) for a, b in geometry.pairs], axis=1)
    xy = ExactHyperbolaSolver(geometry).predict_distance_differences(dd)
    return float(np.mean(np.linalg.norm(xy - xyz[:, :2], axis=1)))


def speed_job(duration_s: float) -> dict[str, Any]:
    """Update times and the speed factor on a long human path."""
    from fg_rfid.estimate import TrackResult
    from fg_rfid.fixed.factor_graph import tracker_over
    from fg_rfid.fixed.inputs import open_fixed
    from fg_rfid.sim.fixed import simulate_fixed

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "long.mcap"
        sim = simulate_fixed("human", REPORT_SEEDS_FROM + 10, path, duration_s=duration_s, keep_messages=False)
        fixed = open_fixed(path)
        rec = fixed.recording
        rec.reads()  # decoded before the clock starts, as track_factor_graph does
        tic = time.perf_counter()
        tracker = tracker_over(fixed)
        positions = tracker.smoothed()
        result = TrackResult(method="fg", epc=fixed.epc, runtime_s=time.perf_counter() - tic, positions=positions)
        truth = rec.truth_tag_positions()
    t, xy = result.as_arrays()
    true = np.stack([np.interp(t, truth.t_ns, truth.x), np.interp(t, truth.t_ns, truth.y)], axis=1)
    updates_ms = np.asarray(tracker.update_times_s) * 1e3
    return {
        "duration_s": duration_s,
        "reads": int(sum(sim.counts.values())),
        "runtime_s": float(result.runtime_s),
        "speed_factor": float(duration_s / result.runtime_s),
        "mean_error_m": float(np.mean(np.linalg.norm(xy - true, axis=1))),
        "updates": int(updates_ms.size),
        "update_median_ms": float(np.median(updates_ms)),
        "update_p90_ms": float(np.percentile(updates_ms, 90)),
        "update_p99_ms": float(np.percentile(updates_ms, 99)),
        "update_max_ms": float(updates_ms.max()),
        "updates_ms": updates_ms.tolist(),
        "counters": {"tracks": tracker.tracks, "reseeds": tracker.reseeds, "losses": tracker.losses,
                     "misfits": tracker.misfits},
    }


def memory_job(duration_s: float) -> dict[str, Any]:
    """Resident memory and solver size over a long stream with the fixed lag."""
    from fg_rfid.fixed.factor_graph import FactorGraphTracker
    from fg_rfid.fixed.inputs import open_fixed
    from fg_rfid.sim.fixed import simulate_fixed

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "hour.mcap"
        simulate_fixed("human", REPORT_SEEDS_FROM + 11, path, duration_s=duration_s, keep_messages=False)
        fixed = open_fixed(path)
        rec = fixed.recording
        tracker = FactorGraphTracker(rec.setup, fixed.epc, model=fixed.model, keep_history=False)
        samples: list[dict[str, float]] = []
        start_ns = next_ns = None
        tic = time.perf_counter()
        for chunk in rec.read_chunks(chunk_size=4096):
            if start_ns is None:
                start_ns = next_ns = int(chunk.t_ns[0])
            tracker.push(chunk)
            while int(chunk.t_ns[-1]) >= next_ns:
                samples.append({"t_s": (next_ns - start_ns) * 1e-9, "rss_mb": _rss_mb(),
                                "variables": tracker.num_variables, "wall_s": time.perf_counter() - tic})
                next_ns += int(MEMORY_SAMPLE_S * 1e9)
        tracker.flush()
    rss = np.array([s["rss_mb"] for s in samples])
    half = len(rss) // 2
    return {
        "duration_s": duration_s,
        "lag_s": tracker.options.lag_s,
        "samples": samples,
        "rss_first_half_max_mb": float(rss[:half].max()) if half else float(rss.max()),
        "rss_second_half_max_mb": float(rss[half:].max()),
        "rss_growth_second_half_mb": float(rss[half:].max() - rss[half]) if half else 0.0,
        "variables_max": int(max(s["variables"] for s in samples)),
        "variables_last": int(samples[-1]["variables"]),
    }


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def summarize(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One line per (row, method): means over the runs."""
    out = []
    for label, _, options in ROWS:
        for method in METHODS:
            mine = [r for r in records if r["row"] == label and r["method"] == method]
            ok = [r for r in mine if "failed" not in r]
            if not mine:
                continue
            floor = [r["hyperbola_floor_m"] for r in ok if r.get("hyperbola_floor_m") is not None]
            out.append({
                "row": label,
                "method": method,
                "runs": len(mine),
                "failed": len(mine) - len(ok),
                "mean_error_m": float(np.mean([r["mean_error_m"] for r in ok])) if ok else None,
                "worst_run_m": float(np.max([r["mean_error_m"] for r in ok])) if ok else None,
                "median_error_m": float(np.mean([r["median_error_m"] for r in ok])) if ok else None,
                "p95_error_m": float(np.mean([r["p95_error_m"] for r in ok])) if ok else None,
                "within_1_sigma": _mean([r.get("within_1_sigma") for r in ok]),
                "runtime_s": float(np.mean([r["runtime_s"] for r in ok])) if ok else None,
                "hyperbola_floor_m": float(np.mean(floor)) if floor else None,
                "options": options,
            })
    return out


def _mean(values: list[Any]) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def criteria(summary: list[dict[str, Any]], speed: dict[str, Any], memory: dict[str, Any]) -> list[dict[str, Any]]:
    """The issue's done criteria, each met or not."""
    by = {(s["row"], s["method"]): s for s in summary}
    out = []
    for path in TABLE_PATHS:
        fg, nn = by.get((path, "fg")), by.get((path, "nn-kf"))
        if fg and nn and fg["mean_error_m"] is not None and nn["mean_error_m"] is not None:
            bound = min(TABLE_TARGET_M, TABLE_RATIO_TO_NN_KF * nn["mean_error_m"])
            out.append({"criterion": f"{path}: mean error <= {TABLE_TARGET_M} m and <= half nn-kf ({bound:.3f} m)",
                        "value": fg["mean_error_m"], "met": fg["mean_error_m"] <= bound})
    human = by.get(("human", "fg"))
    if human and human["mean_error_m"] is not None:
        out.append({"criterion": f"human (multipath, hopping, a reference tag): mean error <= {HUMAN_TARGET_M} m",
                    "value": human["mean_error_m"], "met": human["mean_error_m"] <= HUMAN_TARGET_M})
    out.append({"criterion": f"median update <= {UPDATE_TARGET_MS} ms per state",
                "value": speed["update_median_ms"], "met": speed["update_median_ms"] <= UPDATE_TARGET_MS})
    out.append({"criterion": f"{speed['duration_s'] / 60:.0f}-minute recording >= {SPEED_TARGET:.0f}x real time",
                "value": speed["speed_factor"], "met": speed["speed_factor"] >= SPEED_TARGET})
    growth = memory["rss_growth_second_half_mb"]
    out.append({"criterion": f"memory flat over {memory['duration_s'] / 3600:.2g} h with the fixed lag "
                             "(RSS growth over the second half <= 5 MB)", "value": growth, "met": growth <= 5.0})
    return out


def write(doc: dict[str, Any], out: Path) -> None:
    """README.md, results.json and the figures."""
    from fg_rfid.plots import plot_track_comparison
    from fg_rfid.geometry import arrangement

    out.mkdir(parents=True, exist_ok=True)
    g = arrangement("D")
    antennas = np.array([g.antenna_position(p)[:2] for p in sorted(g.antennas)])
    figures = []
    for label, _, _ in ROWS:
        runs = {r["method"]: r for r in doc["records"] if r["row"] == label and r.get("result") is not None}
        if set(runs) == set(METHODS):
            name = f"tracks_{label.replace(', ', '_').replace(' ', '_')}.png"
            t_ns, xy = runs["fg"]["truth"]
            plot_track_comparison({m: runs[m]["result"] for m in METHODS}, out / name, t_ns, xy, antennas,
                                  g.area.to_dict(), title=f"{label}, seed 1")
            figures.append(name)
    _plot_updates(doc["speed"], out / "update_times.png")
    _plot_memory(doc["memory"], out / "memory.png")
    records = [{k: v for k, v in r.items() if k not in ("result", "truth")} for r in doc["records"]]
    body = {k: v for k, v in doc.items() if k != "records"}
    (out / "results.json").write_text(json.dumps({**body, "records": records}, indent=1, default=_json))
    (out / "README.md").write_text(_markdown(doc, figures))


def _plot_updates(speed: dict[str, Any], path: Path) -> None:
    from fg_rfid.plots import _pyplot

    plt = _pyplot()
    ms = np.asarray(speed["updates_ms"])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(np.clip(ms, 0, 10), bins=100, color="tab:blue")
    ax.axvline(speed["update_median_ms"], color="k", ls="--", label=f"median {speed['update_median_ms']:.2f} ms")
    ax.axvline(UPDATE_TARGET_MS, color="tab:red", ls=":", label=f"target {UPDATE_TARGET_MS} ms")
    ax.set_xlabel("update time per state (ms, clipped at 10)")
    ax.set_ylabel("states")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title(f"{speed['duration_s'] / 60:.0f} min human path, {speed['updates']} updates")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_memory(memory: dict[str, Any], path: Path) -> None:
    from fg_rfid.plots import _pyplot

    plt = _pyplot()
    t = np.array([s["t_s"] for s in memory["samples"]]) / 60
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(t, [s["rss_mb"] for s in memory["samples"]], color="tab:blue", label="resident memory (MB)")
    ax.set_xlabel("recording time (min)")
    ax.set_ylabel("RSS (MB)")
    other = ax.twinx()
    other.plot(t, [s["variables"] for s in memory["samples"]], color="tab:orange", label="solver variables")
    other.set_ylabel("variables")
    ax.set_title(f"streaming with lag_s = {memory['lag_s']:g} s")
    fig.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _json(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON: {type(value).__name__}")


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "**no**"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _markdown(doc: dict[str, Any], figures: list[str]) -> str:
    lines = [
        "# Fixed-antenna factor graph (`--method fg`) against the published NN + Kalman pipeline",
        "",
        f"Produced by `python -m comparisons.fixed_fg{' --quick' if doc['quick'] else ''}"
        f"{'' if doc['seed_list'][0] == REPORT_SEEDS_FROM else ' --first-seed ' + str(doc['seed_list'][0])}` "
        f"({doc['seeds']} seed(s) per row, arrangement D, the cached hyperbola network).",
        "",
        seeds_note(doc["seed_list"]) + f" Speed and memory runs: seeds {REPORT_SEEDS_FROM + 10} and {REPORT_SEEDS_FROM + 11}.",
        "",
        "## Done criteria",
        "",
        "| criterion | value | met |",
        "|---|---|---|",
    ]
    lines += [f"| {c['criterion']} | {_fmt(c['value'])} | {_fmt(c['met'])} |" for c in doc["criteria"]]
    lines += [
        "",
        "## Accuracy (the same runs for both methods)",
        "",
        "| row | method | runs | failed | mean error (m) | worst run (m) | median (m) | p95 (m) | within 1 sigma | "
        "hyperbola floor (m) | runtime per run (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in doc["summary"]:
        lines.append(
            f"| {s['row']} | {s['method']} | {s['runs']} | {s['failed']} | {_fmt(s['mean_error_m'])} | "
            f"{_fmt(s['worst_run_m'])} | {_fmt(s['median_error_m'])} | {_fmt(s['p95_error_m'])} | "
            f"{_fmt(s['within_1_sigma'], 2)} | {_fmt(s['hyperbola_floor_m'])} | {_fmt(s['runtime_s'], 2)} |"
        )
    speed, memory = doc["speed"], doc["memory"]
    lines += [
        "",
        f"Multipath rows: `{HUMAN_SCATTERERS}` point scatterers (strength 0.3) in and around the room, "
        "ETSI hopping; *within 1 sigma*: share of position coordinates whose error is within the "
        "reported sigma (0.68 if calibrated). The *hyperbola floor* is what solving the noise-free "
        "phase differences of that multipath exactly gives, before noise and calibration.",
        "",
        "## Speed",
        "",
        f"{speed['duration_s'] / 60:.0f} minutes of the human path (no multipath, {speed['reads']} messages): "
        f"offline runtime {speed['runtime_s']:.1f} s, **{speed['speed_factor']:.1f}x real time**, mean error "
        f"{speed['mean_error_m']:.3f} m. Update per state (one fixed-lag iSAM2 update and its bookkeeping, "
        f"{speed['updates']} updates): median **{speed['update_median_ms']:.2f} ms**, p90 "
        f"{speed['update_p90_ms']:.2f} ms, p99 {speed['update_p99_ms']:.2f} ms, max {speed['update_max_ms']:.1f} ms. "
        f"Tracker counters: {speed['counters']}.",
        "",
        "![update times](update_times.png)",
        "",
        WHERE_THE_TIME_GOES,
        "",
        "## Memory",
        "",
        f"{memory['duration_s'] / 60:.0f} minutes of the human path streamed from disk, `lag_s={memory['lag_s']:g}`, "
        f"`keep_history=False`: resident memory {memory['rss_first_half_max_mb']:.0f} MB at most in the first half, "
        f"{memory['rss_second_half_max_mb']:.0f} MB in the second (growth over the second half "
        f"{memory['rss_growth_second_half_mb']:.1f} MB); solver variables at most {memory['variables_max']}, "
        f"{memory['variables_last']} at the end.",
        "",
        "![memory](memory.png)",
        "",
        f"## Tracks (seed {doc['seed_list'][0]})",
        "",
    ]
    lines += [f"![{name}]({name})" for name in figures]
    m = doc["machine"]
    lines += [
        "",
        f"Machine: {m['cpu']} ({m['cpu_count']} cores), {m['platform']}; versions {m['versions']}. "
        f"Wall time {doc['wall_s']:.0f} s ({doc['workers']} worker(s)).",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Fixed-antenna factor graph vs NN + Kalman; speed and memory.")
    parser.add_argument("--quick", action="store_true", help="2 seeds, 2-minute speed run, 10-minute memory run")
    parser.add_argument("--seeds", type=int, default=None, help="seeds per row (default 5, quick 2)")
    parser.add_argument("--first-seed", type=int, default=REPORT_SEEDS_FROM,
                        help=f"first seed (default {REPORT_SEEDS_FROM}, the report seeds; 1 reruns the tuning seeds)")
    parser.add_argument("--workers", type=int, default=1, help="processes for the accuracy runs")
    parser.add_argument("--out", default=str(OUT), help="output directory")
    args = parser.parse_args(argv)
    from comparisons.bench import machine_info

    seeds = args.seeds or (2 if args.quick else 5)
    tic = time.perf_counter()
    seed_list = list(range(args.first_seed, args.first_seed + seeds))
    tasks = [(label, path, options, seed, seed == seed_list[0]) for label, path, options in ROWS for seed in seed_list]
    if args.workers > 1:
        with Pool(args.workers) as pool:
            chunks = pool.map(accuracy_job, tasks)
    else:
        chunks = [accuracy_job(task) for task in tasks]
    records = [r for chunk in chunks for r in chunk]
    print(f"accuracy runs done in {time.perf_counter() - tic:.0f} s", file=sys.stderr)
    speed = speed_job(120.0 if args.quick else SPEED_DURATION_S)
    print(f"speed run done: {speed['speed_factor']:.1f}x, median update {speed['update_median_ms']:.2f} ms", file=sys.stderr)
    memory = memory_job(600.0 if args.quick else MEMORY_DURATION_S)
    print(f"memory run done: growth {memory['rss_growth_second_half_mb']:.1f} MB", file=sys.stderr)
    summary = summarize(records)
    doc = {
        "quick": args.quick,
        "seeds": seeds,
        "seed_list": seed_list,
        "workers": args.workers,
        "summary": summary,
        "criteria": criteria(summary, speed, memory),
        "speed": speed,
        "memory": memory,
        "machine": machine_info(),
        "wall_s": time.perf_counter() - tic,
        "records": records,
    }
    write(doc, Path(args.out))
    for c in doc["criteria"]:
        print(f"{'met' if c['met'] else 'NOT MET'}: {c['criterion']}: {_fmt(c['value'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
