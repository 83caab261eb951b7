"""Monte Carlo of the published fixed-antenna pipeline (NN + Kalman) on the simulated paths.

Paper: [P2] (``docs/references.md``). Every (path, seed) is simulated by ``fg_rfid.sim.fixed``
(a 3 x 6 m area, two antenna pairs 0.15 m apart, a calibrated reader at 866.9 MHz with 0.1 rad
phase noise, cycling its antennas), written to a recording, and tracked with
``fg_rfid.fixed.nn_kf.track_nn_kf`` (what ``fg_rfid.fixed.track.track(path, method='nn-kf')``
runs) and the cached hyperbola network for the geometry (``nn_init.cache.model_for``, trained
on first use). Two geometries:

- ``D``: ``fg_rfid.geometry.arrangement('D')``, the pairs' axes at 150 and 30 degrees,
  pointing out of the area, so only one branch of each hyperbola lies in it and no point has a
  twin: the condition of the paper's section II-B ("a unique 1-to-1 mapping"); its network
  reaches 1.4 cm;
- ``D-inward``: the same pair centres with the axes at 30 and 150 degrees, running through
  the area. A pair's hyperbolas are symmetric about its axis, so 48 % of that area has a twin
  point with the same phase differences (``nn_init.ambiguity``) and the network (15 cm mean
  error on its own grid) cannot tell them apart: the row shows why ``D`` points its axes out.

The error is eq. (13), the mean distance between each estimate and the true position at its
time:

- *NN*: the kept trajectory's network positions: the simulation pipeline of section III-B,
  which is what Table I reports (the paper's simulations use no Kalman filter);
- *KF*: what ``track`` returns, the constant-velocity Kalman filter's positions (section
  IV-B; filtered estimates, plus predictions wherever a second of reads had no estimate);
- *RTS*: the same with the Rauch-Tung-Striebel smoother (an option, not in the paper).

The smoothing is the paper's for simulated data (second-order Savitzky-Golay, section III-B);
one extra row runs the human path with the 5 s averaging the paper uses on real data (IV-A),
and one the random path with a harder reader: ETSI hopping over four channels, a random
phase offset per antenna and channel calibrated from two reference tags, and dropouts.
"candidate right" is the share of trust intervals where the rejection kept the whole-wrap
reading of both pairs that the truth has.

Writes ``README.md`` (table, machine, wall time), ``results.json`` (every run) and
``tracks.png`` (tracks against the truth, like the paper's Fig. 16) to
``comparisons/results/fixed_nn_kf/``.

Seeds: report seeds from 1001 by default (``--first-seed``); the pipeline's settings are the
paper's, chosen on none of them.

Usage: ``python -m comparisons.fixed_nn_kf [--seeds 5] [--first-seed 1001] [--quick] [--workers 1]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from multiprocessing import Pool
from pathlib import Path
from typing import Any

import numpy as np

from comparisons import REPORT_SEEDS_FROM, RESULTS_DIR, seeds_note

OUT = RESULTS_DIR / "fixed_nn_kf"
PATHS = ("straight", "triangle", "random", "human")
#: Paper Table I (simulation, arrangement D): mean error and standard deviation in metres.
PAPER_TABLE_I = {"straight": (0.05, 0.03), "triangle": (0.07, 0.05), "random": (0.06, 0.05)}
#: The done criterion of the issue: mean error, in metres.
TARGET_MEAN_ERROR_M = {"straight": 0.10, "triangle": 0.10, "random": 0.10, "human": 0.50}
#: Harder reader settings for the ``random+hopping`` row (``fg_rfid.sim.fixed.FixedOptions``).
HARD_READER = {"channel_plan": "etsi", "random_offsets": True, "reference_tags": 2, "dropouts_per_min": 4.0}
#: Rows: (label, path, smoothing, simulator options); smoothing ``None`` is the paper's
#: default for simulated data.
VARIANTS: tuple[tuple[str, str, str | None, dict[str, Any]], ...] = (
    *((p, p, None, {}) for p in PATHS),
    ("human", "human", "average", {}),
    ("random+hopping", "random", None, HARD_READER),
)
GEOMETRIES = ("D", "D-inward")


def geometry(name: str) -> Any:
    """``D`` as ``fg_rfid.geometry`` builds it, or ``D-inward``: the same pair centres with
    the axes at 30 and 150 degrees instead of 150 and 30."""
    from fg_rfid.geometry import PAIR_SPACING_M, Geometry, arrangement

    d = arrangement("D")
    if name == "D":
        return d
    antennas = {}
    h = PAIR_SPACING_M / 2.0
    for (a, b), (cx, cy), axis_deg in zip(d.pairs, ((0.3, 0.0), (2.7, 0.0)), (30.0, 150.0)):
        ux, uy = np.cos(np.radians(axis_deg)), np.sin(np.radians(axis_deg))
        z = d.antennas[a][2]
        antennas[a] = (cx - h * ux, cy - h * uy, z)
        antennas[b] = (cx + h * ux, cy + h * uy, z)
    return Geometry(
        antennas=antennas, pairs=d.pairs, area=d.area, tag_height_m=d.tag_height_m, name="arrangement-D-inward"
    )


def _errors(t_ns: np.ndarray, xy: np.ndarray, truth: Any) -> np.ndarray:
    """Eq. (13) terms: distance of every estimate to the true position at its time."""
    return np.linalg.norm(xy - truth.position_at(t_ns)[:, :2], axis=1)


def run_one(task: tuple[str, str, str, str | None, dict[str, Any], int]) -> dict[str, Any]:
    """One simulated recording through the pipeline: errors, candidate choice, runtime."""
    from fg_rfid.fixed.inputs import open_fixed
    from fg_rfid.fixed.nn_kf import NnKfOptions, run_recording, track_nn_kf
    from fg_rfid.sim.fixed import simulate_fixed

    geometry_name, label, path_name, smoothing, sim_options, seed = task
    options = {} if smoothing is None else {"smoothing": smoothing}
    with tempfile.TemporaryDirectory() as tmp:
        file = Path(tmp) / f"{path_name}-{seed}.mcap"
        sim = simulate_fixed(path_name, seed, out=file, arrangement=geometry(geometry_name), **sim_options)
        recording = open_fixed(file, progress=False)
        result = track_nn_kf(recording, **options)
        reads = recording.recording.reads(recording.epc)
        detail, _ = run_recording(recording, NnKfOptions(**options))
        rts, _ = run_recording(recording, NnKfOptions(rts=True, **options))
    truth = sim.truth
    t_kf, xy_kf = result.as_arrays()
    nn_err = _errors(detail.t_ns, detail.xy, truth)
    kf_err = _errors(t_kf, xy_kf, truth)
    rts_err = _errors(rts.kf_t_ns, rts.kf_xy, truth)
    # the rejection was right in a trust interval when it kept the candidate nearest the truth
    right = []
    for interval in detail.trust_intervals:
        true_xy = truth.position_at(interval.t_ns)[:, :2]
        miss = [np.nanmean(np.linalg.norm(c.xy - true_xy, axis=1)) for c in interval.candidates]
        right.append(int(np.argmin(miss)) == interval.chosen)
    duration_s = (int(reads.t_ns[-1]) - int(reads.t_ns[0])) * 1e-9
    plot_t = np.linspace(reads.t_ns[0], reads.t_ns[-1], 400).astype(np.int64)
    plot = {
        "truth_xy": np.round(truth.position_at(plot_t)[:, :2], 3).tolist(),
        "nn_xy": np.round(detail.xy, 3).tolist(),
        "kf_xy": np.round(xy_kf, 3).tolist(),
    }
    return {
        "geometry": geometry_name,
        "path": path_name,
        "label": label,
        "seed": seed,
        "smoothing": detail.smoothing,
        "duration_s": duration_s,
        "reads": len(reads),
        "nn_points": int(len(detail.t_ns)),
        "kf_points": int(len(t_kf)),
        "segments": len(detail.trust_intervals),
        "candidate_right": float(np.mean(right)) if right else None,
        "nn_mean_m": float(np.mean(nn_err)),
        "nn_std_m": float(np.std(nn_err)),
        "kf_mean_m": float(np.mean(kf_err)),
        "kf_std_m": float(np.std(kf_err)),
        "kf_p90_m": float(np.percentile(kf_err, 90)),
        "rts_mean_m": float(np.mean(rts_err)),
        "rts_std_m": float(np.std(rts_err)),
        "runtime_s": float(result.runtime_s),
        "plot": plot if label == path_name and smoothing is None else None,
    }


def _machine() -> dict[str, Any]:
    import numpy
    import scipy

    return {
        "platform": platform.platform(),
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "load_average": os.getloadavg()[0],
    }


def _summary(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for geometry_name in GEOMETRIES:
        for label, path_name, smoothing, _ in VARIANTS:
            wanted = smoothing or "savgol"
            mine = [
                r for r in rows if r["geometry"] == geometry_name and r["label"] == label and r["smoothing"] == wanted
            ]
            if not mine:
                continue

            def mean(key: str) -> float:
                return float(np.mean([r[key] for r in mine]))

            plain = smoothing is None and label == path_name
            paper = PAPER_TABLE_I.get(path_name, (None, None)) if plain else (None, None)
            out.append(
                {
                    "geometry": geometry_name,
                    "path": label,
                    "smoothing": wanted,
                    "runs": len(mine),
                    "nn_mean_m": mean("nn_mean_m"),
                    "nn_std_m": mean("nn_std_m"),
                    "nn_worst_run_m": float(np.max([r["nn_mean_m"] for r in mine])),
                    "kf_mean_m": mean("kf_mean_m"),
                    "kf_std_m": mean("kf_std_m"),
                    "kf_worst_run_m": float(np.max([r["kf_mean_m"] for r in mine])),
                    "rts_mean_m": mean("rts_mean_m"),
                    "candidate_right": float(np.mean([r["candidate_right"] for r in mine])),
                    "runtime_s": mean("runtime_s"),
                    "paper_mean_m": paper[0],
                    "paper_std_m": paper[1],
                    "target_m": TARGET_MEAN_ERROR_M[path_name] if plain else None,
                }
            )
    return out


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3f}"
    return str(value)


def _plot(rows: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [g for g in GEOMETRIES if any(r["geometry"] == g for r in rows)]
    fig, axes = plt.subplots(len(names), len(PATHS), figsize=(3.0 * len(PATHS), 5.9 * len(names)), squeeze=False)
    for axes_row, geometry_name in zip(axes, names):
        installation = geometry(geometry_name)
        a = installation.area
        ants = np.array([installation.antennas[k][:2] for k in sorted(installation.antennas)])
        for ax, path_name in zip(axes_row, PATHS):
            shown = [
                r for r in rows
                if r["geometry"] == geometry_name and r["label"] == path_name
                and r["smoothing"] == "savgol" and r["plot"]
            ]
            walls_x = [a.x_min, a.x_max, a.x_max, a.x_min, a.x_min]
            ax.plot(walls_x, [a.y_min, a.y_min, a.y_max, a.y_max, a.y_min], "k-", lw=2)
            ax.plot(ants[:, 0], ants[:, 1], "*", color="tab:red", ms=9, label="antennas")
            if shown:
                row = shown[0]
                truth, nn, kf = (np.asarray(row["plot"][k]) for k in ("truth_xy", "nn_xy", "kf_xy"))
                ax.plot(truth[:, 0], truth[:, 1], "k-", lw=1.5, label="truth")
                ax.plot(nn[:, 0], nn[:, 1], ".", color="tab:orange", ms=2, label="NN (initial)")
                ax.plot(kf[:, 0], kf[:, 1], "-", color="tab:green", lw=1, label="after Kalman")
                ax.set_title(
                    f"{geometry_name}, {path_name} (seed {row['seed']})\n"
                    f"NN {row['nn_mean_m']:.2f} m, KF {row['kf_mean_m']:.2f} m",
                    fontsize=9,
                )
            ax.set_xlim(a.x_min - 0.5, a.x_max + 0.5)
            ax.set_ylim(a.y_min - 0.5, a.y_max + 0.5)
            ax.set_aspect("equal")
            ax.set_xlabel("x (m)")
        axes_row[0].set_ylabel("y (m)")
    axes[0][0].legend(fontsize=7, loc="upper right")
    fig.suptitle("NN + Kalman ([P2]) on the simulated paths: estimates against the truth", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "tracks.png", dpi=100)
    plt.close(fig)


def write_report(doc: dict[str, Any], out: Path) -> None:
    """Writes ``README.md``, ``results.json`` and ``tracks.png`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    m = doc["machine"]
    header = [
        "geometry", "path", "smoothing", "runs", "NN mean (m)", "NN std (m)", "NN worst run (m)", "KF mean (m)",
        "KF std (m)", "KF worst run (m)", "RTS mean (m)", "candidate right", "paper Table I mean / std (m)",
        "target (m)", "runtime per run (s)",
    ]
    lines = [
        "# Published fixed-antenna pipeline (NN + Kalman) on simulated paths",
        "",
        "Paper: Megalou et al., *Passive UHF-RFID Hyperbolic Positioning of Moving Tags by Exploiting "
        "Neural Networks*, Table I (simulation, arrangement D). Produced by "
        f"`{doc['command']}`.",
        "",
        seeds_note(doc["seed_list"]) + " The pipeline runs with the paper's settings, tuned on none of them.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for s in doc["summary"]:
        paper = "-" if s["paper_mean_m"] is None else f"{s['paper_mean_m']:.2f} / {s['paper_std_m']:.2f}"
        values = (
            s["geometry"], s["path"], s["smoothing"], s["runs"], s["nn_mean_m"], s["nn_std_m"], s["nn_worst_run_m"],
            s["kf_mean_m"], s["kf_std_m"], s["kf_worst_run_m"], s["rts_mean_m"], s["candidate_right"], paper,
            s["target_m"], s["runtime_s"],
        )
        lines.append("| " + " | ".join(_fmt(v) for v in values) + " |")
    lines += [
        "",
        "Error: eq. (13), the mean over a run's estimates of the distance to the true position at the "
        "estimate's time, then averaged over runs (std likewise: the within-run standard deviation, "
        "averaged). *NN*: the kept trajectory's network positions, the simulation pipeline of section "
        "III-B that Table I reports (no Kalman filter there). *KF*: the positions `track` returns "
        "(constant-velocity Kalman filter of section IV-B; with 5 s averaging most of them are "
        "predictions between the averages, one per second). *RTS*: with the smoother option. "
        "*candidate right*: share of trust intervals where the rejection kept the candidate "
        "trajectory nearest the truth.",
        "",
        "Geometries: *D* is `fg_rfid.geometry.arrangement('D')`; each pair's axis points out of the area "
        "(no twins), the condition of the paper's section II-B. *D-inward* turns the axes into the room: "
        "about half of the area then has twin points with identical phase differences and the network "
        "cannot be unique there.",
        "",
        "Networks: " + "; ".join(f"{k}: {v}" for k, v in doc["models"].items()) + ".",
        "",
        f"Machine: {m['cpu']} ({m['cpu_count']} cores), {m['platform']}, Python {m['python']}, "
        f"numpy {m['numpy']}, scipy {m['scipy']}. Wall time {doc['wall_time_s']:.0f} s "
        f"({doc['workers']} worker(s)), simulation included; runtime per run is `track`'s own "
        f"`runtime_s`; 1-minute load average {m.get('load_average', float('nan')):.1f} at the end (other jobs on "
        "the cores lengthen the runtimes).",
        "",
        "![tracks](tracks.png)",
        "",
    ]
    (out / "README.md").write_text("\n".join(lines))
    (out / "results.json").write_text(json.dumps(doc, separators=(",", ":")))
    _plot(doc["runs"], out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m comparisons.fixed_nn_kf", description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=5, help="seeds per path (default 5)")
    parser.add_argument("--first-seed", type=int, default=REPORT_SEEDS_FROM,
                        help=f"first seed (default {REPORT_SEEDS_FROM}, the report seeds)")
    parser.add_argument("--quick", action="store_true", help="2 seeds per path")
    parser.add_argument("--geometry", choices=(*GEOMETRIES, "both"), default="both", help="geometries to run")
    parser.add_argument("--workers", type=int, default=1, choices=(1, 2), help="processes (at most 2)")
    parser.add_argument("--out", type=Path, default=OUT, help="output directory")
    args = parser.parse_args(argv)
    seeds = 2 if args.quick else args.seeds
    names = GEOMETRIES if args.geometry == "both" else (args.geometry,)
    start = time.perf_counter()

    from fg_rfid.fixed.inputs import resolve_model

    models = {}
    for name in names:
        # train (or load) each network once, before the workers need it
        model = resolve_model(None, geometry(name), progress=True)
        report = getattr(model, "report", None)
        models[name] = f"fingerprint {model.geometry.fingerprint()}" + (
            f", grid mean error {report.mean_error_m * 100:.1f} cm, p95 {report.p95_error_m * 100:.0f} cm"
            if report is not None
            else ""
        )
    seed_list = list(range(args.first_seed, args.first_seed + seeds))
    tasks = [(name, *variant, seed) for name in names for variant in VARIANTS for seed in seed_list]
    if args.workers > 1:
        with Pool(args.workers) as pool:
            rows = pool.map(run_one, tasks)
    else:
        rows = [run_one(t) for t in tasks]
    for r in rows:
        # tracks.png draws the first seed's tracks; the others keep only their figures.
        if r["seed"] != seed_list[0]:
            r["plot"] = None
        print(
            f"{r['geometry']:>9} {r['label']:>14} seed {r['seed']} {r['smoothing']:>7}: "
            f"NN {r['nn_mean_m']:.3f} m, KF {r['kf_mean_m']:.3f} m",
            file=sys.stderr,
        )
    doc = {
        "command": "python -m comparisons.fixed_nn_kf " + " ".join(argv if argv is not None else sys.argv[1:]),
        "seeds": seeds,
        "seed_list": seed_list,
        "workers": args.workers,
        "models": models,
        "machine": _machine(),
        "wall_time_s": time.perf_counter() - start,
        "summary": _summary(rows),
        "runs": rows,
    }
    write_report(doc, args.out)
    print((args.out / "README.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
