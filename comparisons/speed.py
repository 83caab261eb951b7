"""Speed: every figure of issue 14 side by side, in one run, on this machine.

- **Start-up**: the wall time of ``python -c pass``, ``fg-rfid --version`` and ``fg-rfid info``
  on the bundled recordings; for ``locate`` and ``track``, the command's wall time against the
  estimator's own time (the ``runtime_s`` it reports): what the command adds is the difference
  (interpreter start, imports, reading the file, printing). Each the median of ``--repeats``
  runs, after one run that fills the compiled-kernel cache, with the package byte-compiled
  first, as an installation is (pip compiles on install; a checkout run with
  ``PYTHONDONTWRITEBYTECODE`` would otherwise compile every module at every start).
- **Tracker**: the fixed-antenna factor graph (``track``, the default ``fg``) on realistic
  recordings (random antenna offsets, ETSI hopping, a reference tag, two scatterers, pair
  dropouts: the stress matrix's base, ``comparisons.stress.FIXED_BASE``) of 90 s on report
  seeds, and on one of 10 minutes: the real-time factor (recording length over the time of the
  whole ``track`` call: opening, reading and tracking) and the time per state update, with the
  mean error so that speed is not bought with accuracy.
- **Handheld**: the factor graph's update per SCAN (``HandheldGraph.update_times_s``, first SCAN
  included) and the published particle filter's (Algorithm 1, M = 1000) on the same walks.
- **A new installation**: the first ``fg-rfid track`` of a geometry the model cache has never
  seen (an empty ``FG_RFID_CACHE``): the time until its positions are printed; and the time to
  train a hyperbola network for a 3 x 6 m area (arrangement D) to a mean grid error of 2 cm.

Seeds: the settings of every estimator were tuned on seeds 1-20 (``comparisons.stress``); the
recordings here use seeds 1001 and up. Outputs: ``README.md`` (the table of goals, the machine,
the load), ``results.json`` and ``speed.png`` in ``--out`` (default
``comparisons/results/speed``).

Run: ``python -m comparisons.speed [--out DIR] [--repeats N] [--quick] [--only PART]``
(``--quick``: shorter recordings and fewer walks, no training; for a check, not for the
figures. ``--only startup|tracker|handheld|new-installation``: that part alone, its table
printed with the machine and the load, no file written).
"""

from __future__ import annotations

import argparse
import compileall
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from comparisons import RESULTS_DIR
from comparisons.bench import json_default, machine_info
from comparisons.report import markdown_table
from comparisons.stress import FIXED_BASE

REPO = Path(__file__).resolve().parents[1]
DEFAULT_OUT = RESULTS_DIR / "speed"
REPORT_SEED = 1001
HANDHELD_WALKS = (("exp2a", 1001), ("exp1a", 1002), ("exp1c", 1003), ("random", 1004), ("passby", 1005),
                  ("exp2c", 1006))
#: The realistic recordings: the stress matrix's base with a pair dropping out now and then.
REALISTIC = {**FIXED_BASE, "dropouts_per_min": 2.0, "dropout_scope": "pair", "dropout_length_s": (1.0, 3.0)}
#: Issue 14's goals.
#: The tracker's other solver, on every recording: the native fixed-lag window.
OTHER_SOLVER = {"backend": "native"}
GOALS = {"tracker_real_time_factor": 300.0, "tracker_update_median_ms": 1.0, "handheld_scan_median_ms": 5.0,
         "info_s": 0.5, "command_overhead_s": 0.5, "training_s": 120.0, "training_error_m": 0.02}


def _cli() -> list[str]:
    """The ``fg-rfid`` command of this interpreter's environment."""
    script = Path(sys.executable).with_name("fg-rfid")
    return [str(script)] if script.exists() else [sys.executable, "-m", "fg_rfid.cli"]


def _wall(argv: list[str], env: dict[str, str] | None = None) -> tuple[float, str]:
    """Wall time of one command, and its standard output; a failure stops the comparison."""
    tic = time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, env=env, check=False)
    wall = time.perf_counter() - tic
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({done.returncode}): {done.stderr.strip()[-400:]}")
    return wall, done.stdout


def startup(repeats: int) -> dict[str, Any]:
    """Start-up and command overhead (see the module doc)."""
    for package in ("fg_rfid", "nn_init"):
        compileall.compile_dir(REPO / package, quiet=1)
    cli = _cli()
    handheld, fixed = str(REPO / "data" / "handheld-exp2a-seed1.mcap"), str(REPO / "data" / "fixed-human-seed1.mcap")
    commands = {
        "python -c pass": [sys.executable, "-c", "pass"],
        "fg-rfid --version": cli + ["--version"],
        "fg-rfid info (handheld walk)": cli + ["info", handheld],
        "fg-rfid info (fixed, 120 s, 30 000 reads)": cli + ["info", fixed],
    }
    out: dict[str, Any] = {"commands": {}, "estimators": {}}
    for name, argv in commands.items():
        _wall(argv)
        out["commands"][name] = float(np.median([_wall(argv)[0] for _ in range(repeats)]))
    for name, argv in (("locate", cli + ["locate", handheld, "--json"]), ("track", cli + ["track", fixed, "--json"])):
        _wall(argv)  # fills the compiled-kernel cache
        runs = [_wall(argv) for _ in range(repeats)]
        walls = [wall for wall, _ in runs]
        # The estimator's own time is what it reports (``runtime_s``): the rest of the command's
        # wall time is start-up, imports, reading the file and printing.
        own = [float(json.loads(stdout)["runtime_s"]) for _, stdout in runs]
        out["estimators"][name] = {"command_s": float(np.median(walls)), "estimator_s": float(np.median(own)),
                                   "overhead_s": float(np.median(np.subtract(walls, own))),
                                   "imports_s": _import_profile(argv[len(cli):])}
    return out


def _import_profile(args: list[str]) -> dict[str, float]:
    """Where a command's start goes: the self time of every module it imports (``python -X
    importtime``, one run), summed by top-level package, in seconds, largest first."""
    argv = [sys.executable, "-X", "importtime", "-m", "fg_rfid.cli", *args]
    done = subprocess.run(argv, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({done.returncode}): {done.stderr.strip()[-400:]}")
    by_package: dict[str, float] = {}
    for line in done.stderr.splitlines():
        # "import time: <self us> | <cumulative us> | <indent><module>"
        head, _, rest = line.partition(":")
        parts = rest.split("|")
        if head != "import time" or len(parts) != 3 or not parts[0].strip().isdigit():
            continue
        package = parts[2].strip().split(".")[0]
        by_package[package] = by_package.get(package, 0.0) + int(parts[0]) * 1e-6
    ranked = sorted(by_package.items(), key=lambda kv: -kv[1])
    # the packages of a millisecond or more by name, the many small ones together
    kept = {package: t for package, t in ranked if t >= 1e-3}
    kept["(the smaller ones)"] = sum(t for _, t in ranked if t < 1e-3)
    return kept


def _track_one(path: Path, **options: Any) -> dict[str, Any]:
    """One ``track`` call, as the library's offline path does it (with the tracker's
    ``options``, default: its defaults), keeping the tracker's update times."""
    from fg_rfid.fixed.factor_graph import tracker_over
    from fg_rfid.fixed.inputs import open_fixed

    tic = time.perf_counter()
    fixed = open_fixed(path, progress=False)
    rec = fixed.recording
    tracker = tracker_over(fixed, **options)
    positions = tracker.smoothed()
    wall = time.perf_counter() - tic
    truth = rec.truth_tag_positions()
    t = np.array([p.t_ns for p in positions], dtype=float)
    xy = np.array([[p.x, p.y] for p in positions])
    true = np.stack([np.interp(t, truth.t_ns, truth.x), np.interp(t, truth.t_ns, truth.y)], axis=1)
    duration = (int(truth.t_ns[-1]) - int(truth.t_ns[0])) * 1e-9
    updates = np.asarray(tracker.update_times_s) * 1e3
    o = tracker.options
    solver = f"{o.backend if o.lag_s is not None else 'isam2'}, lag {o.lag_s:g} s" if o.lag_s else "isam2, no lag"
    return {"recording": path.name, "solver": solver, "baseline": bool(options), "duration_s": duration,
            "reads": len(rec.reads()), "wall_s": wall,
            "real_time_factor": duration / wall, "states": len(positions),
            "update_median_ms": float(np.median(updates)), "update_p90_ms": float(np.percentile(updates, 90)),
            "mean_error_m": float(np.mean(np.linalg.norm(xy - true, axis=1))), "updates_ms": updates.tolist()}


def tracker(duration_s: float, long_s: float, seeds: int) -> list[dict[str, Any]]:
    """The tracker on ``seeds`` realistic recordings of ``duration_s`` and one of ``long_s``."""
    from fg_rfid.sim.fixed import simulate_fixed

    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        jobs = [(f"human-{REPORT_SEED + i}.mcap", REPORT_SEED + i, duration_s) for i in range(seeds)]
        jobs.append((f"human-{REPORT_SEED + seeds}-long.mcap", REPORT_SEED + seeds, long_s))
        for name, seed, duration in jobs:
            path = Path(tmp) / name
            simulate_fixed("human", seed, path, duration_s=duration, keep_messages=False, **REALISTIC)
            runs.append(_track_one(path))
            print(f"  tracker {name}: {runs[-1]['real_time_factor']:.1f}x real time", file=sys.stderr, flush=True)
            # the same recording with the other solver, side by side: whether it can be the default
            runs.append(_track_one(path, **OTHER_SOLVER))
            print(f"  tracker {name} (native): {runs[-1]['real_time_factor']:.1f}x real time", file=sys.stderr,
                  flush=True)
    return runs


def handheld(walks: tuple[tuple[str, int], ...]) -> list[dict[str, Any]]:
    """Update time per SCAN of the factor graph and of the particle filter on the same walks:
    wall time (the graph's own ``update_times_s``) and the process's CPU time, which other jobs
    on a shared machine inflate less."""
    from fg_rfid.handheld.factor_graph import HandheldGraph
    from fg_rfid.handheld.particle_filter import ParticleFilter, ParticleFilterOptions
    from fg_rfid.handheld.session import session_from_messages
    from fg_rfid.sim.handheld import simulate_handheld

    runs = []
    for scenario, seed in walks:
        sim = simulate_handheld(scenario, seed)
        session = session_from_messages(sim.messages, sim.setup.phase_wrap_rad, epc=sim.setup.target_epc)
        graph = HandheldGraph(phase_wrap_rad=session.phase_wrap_rad)
        pf = ParticleFilter(ParticleFilterOptions(), seed)
        pf_ms, fg_cpu_ms, pf_cpu_ms = [], [], []
        for it in session.iterations:
            cpu = time.process_time()
            graph.add_scan(it.scan, session.yaw)
            fg_cpu_ms.append((time.process_time() - cpu) * 1e3)
            tic, cpu = time.perf_counter(), time.process_time()
            pf.scan(it.scan)
            pf_ms.append((time.perf_counter() - tic) * 1e3)
            pf_cpu_ms.append((time.process_time() - cpu) * 1e3)
            if it.turn is not None:
                graph.add_turn(it.turn, session.yaw)
                pf.turn(it.turn.turn_rad)
            if it.move is not None:
                graph.add_move(it.move, session.yaw)
                pf.move(it.move)
        runs.append({"scenario": scenario, "seed": seed, "fg_ms": [t * 1e3 for t in graph.update_times_s],
                     "pf_ms": pf_ms, "fg_cpu_ms": fg_cpu_ms, "pf_cpu_ms": pf_cpu_ms})
    return runs


def new_installation(train: bool) -> dict[str, Any]:
    """The first ``track`` of an unseen geometry with an empty model cache, and the training time."""
    from fg_rfid.sim.fixed import simulate_fixed

    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "unseen.mcap"
        simulate_fixed("human", REPORT_SEED, path, arrangement="random", duration_s=90.0, **REALISTIC)
        cache = Path(tmp) / "empty-cache"
        env = {**os.environ, "FG_RFID_CACHE": str(cache)}
        wall, stdout = _wall(_cli() + ["track", str(path), "--json"], env=env)
        out["first_track_s"] = wall
        out["first_track_positions"] = len(json.loads(stdout)["positions"])
        shutil.rmtree(cache, ignore_errors=True)
    if train:
        from fg_rfid.geometry import arrangement
        from nn_init.train import train_model

        with tempfile.TemporaryDirectory() as tmp:
            tic = time.perf_counter()
            report = train_model(arrangement("D"), Path(tmp) / "d.npz", progress=False)
            out["training_s"] = time.perf_counter() - tic
            out["training_epochs"] = report.epochs
            out["training_error_m"] = report.mean_error_m
    return out


def _summary(doc: dict[str, Any]) -> list[list[Any]]:
    """The goals against what was measured: (figure, goal, measured, met)."""
    rows: list[list[Any]] = []
    default = [r for r in doc["tracker"] if not r.get("baseline")]
    realistic = [r for r in default if "long" not in r["recording"]]
    long = [r for r in default if "long" in r["recording"]]
    for label, runs in (("tracker, realistic 90 s recordings (worst)", realistic), ("tracker, 10 minutes", long)):
        if runs:
            rtf = min(r["real_time_factor"] for r in runs)
            rows.append([f"{label}: real-time factor", f">= {GOALS['tracker_real_time_factor']:g}x", f"{rtf:.1f}x",
                         rtf >= GOALS["tracker_real_time_factor"]])
    updates = np.concatenate([r["updates_ms"] for r in default])
    med = float(np.median(updates))
    rows.append(["tracker: update per state, median", f"<= {GOALS['tracker_update_median_ms']:g} ms", f"{med:.2f} ms",
                 med <= GOALS["tracker_update_median_ms"]])
    fg = np.concatenate([r["fg_ms"] for r in doc["handheld"]])
    pf = np.concatenate([r["pf_ms"] for r in doc["handheld"]])
    rows.append(["handheld fg: update per SCAN, median (first SCAN included)",
                 f"<= {GOALS['handheld_scan_median_ms']:g} ms", f"{np.median(fg):.1f} ms",
                 float(np.median(fg)) <= GOALS["handheld_scan_median_ms"]])
    slower = [r for r in doc["handheld"] if np.sum(r["fg_ms"]) > np.sum(r["pf_ms"])]
    rows.append(["handheld fg against pf (M = 1000): walks where fg is slower", "0",
                 f"{len(slower)} of {len(doc['handheld'])} (pf median {np.median(pf):.1f} ms)", not slower])
    info = doc["startup"]["commands"]
    base = info["python -c pass"]
    for name, wall in info.items():
        if name.startswith("fg-rfid info"):
            rows.append([f"{name}", f"< {GOALS['info_s']:g} s", f"{wall:.2f} s (python alone {base:.2f} s)",
                         wall < GOALS["info_s"]])
    for name, e in doc["startup"]["estimators"].items():
        rows.append([f"fg-rfid {name}: added to the estimator's {e['estimator_s']:.2f} s",
                     f"<= {GOALS['command_overhead_s']:g} s", f"{e['overhead_s']:.2f} s",
                     e["overhead_s"] <= GOALS["command_overhead_s"]])
    new = doc["new_installation"]
    rows.append(["first track of an unseen geometry, empty model cache", "positions at once",
                 f"{new['first_track_positions']} positions in {new['first_track_s']:.1f} s", new["first_track_positions"] > 0])
    if new.get("training_s") is not None:
        err = new["training_error_m"]
        rows.append(["training a 3 x 6 m network to 2 cm mean grid error", f"<= {GOALS['training_s']:g} s",
                     f"{new['training_s']:.0f} s, {100 * err:.2f} cm",
                     new["training_s"] <= GOALS["training_s"] and err <= GOALS["training_error_m"]])
    return rows


def _plot(doc: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    fg = np.concatenate([r["fg_ms"] for r in doc["handheld"]])
    pf = np.concatenate([r["pf_ms"] for r in doc["handheld"]])
    bins = np.geomspace(max(0.1, min(fg.min(), pf.min())), max(fg.max(), pf.max()), 30)
    axes[0].hist(pf, bins=bins, alpha=0.6, label=f"pf, M = 1000 (median {np.median(pf):.1f} ms)", color="tab:orange")
    axes[0].hist(fg, bins=bins, alpha=0.6, label=f"fg (median {np.median(fg):.1f} ms)", color="tab:blue")
    axes[0].axvline(GOALS["handheld_scan_median_ms"], color="k", ls="--", label="goal: 5 ms median")
    axes[0].set(xscale="log", xlabel="update per SCAN (ms)", ylabel="SCANs", title="handheld, same walks")
    axes[0].legend(fontsize=8)
    for r in doc["tracker"]:
        ms = np.sort(r["updates_ms"])
        axes[1].plot(ms, np.linspace(0, 1, ms.size), ls=":" if r.get("baseline") else "-",
                     label=f"{r['recording']}, {r.get('solver', '')} ({r['real_time_factor']:.0f}x real time)")
    axes[1].axvline(GOALS["tracker_update_median_ms"], color="k", ls="--", label="goal: 1 ms median")
    axes[1].set(xscale="log", xlabel="update per state (ms)", ylabel="fraction of updates", title="fixed-antenna tracker")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(doc: dict[str, Any], out: Path) -> None:
    """``README.md`` and ``speed.png`` of a results document."""
    m = doc["machine"]
    rows = _summary(doc)
    tracker_rows = [[r["recording"], r.get("solver", ""), r["duration_s"], r["reads"], r["wall_s"],
                     r["real_time_factor"], r["states"], r["update_median_ms"], r["update_p90_ms"], r["mean_error_m"]]
                    for r in doc["tracker"]]
    walk_rows = [[f"{r['scenario']} {r['seed']}", len(r["fg_ms"]), float(np.median(r["fg_ms"])), r["fg_ms"][0],
                  float(np.median(r["fg_cpu_ms"])), float(np.median(r["pf_ms"])), r["pf_ms"][0],
                  float(np.median(r["pf_cpu_ms"]))] for r in doc["handheld"]]
    start = _startup_rows(doc["startup"])
    md = [
        "# Speed (issue 14)", "",
        f"Generated by `python -m comparisons.speed{' --quick' if doc['quick'] else ''}` in {doc['wall_time_s'] / 60:.1f} min.",
        "", f"Machine: {m['cpu']} ({m['cpu_count']} cores), {m['platform']}; "
        + ", ".join(f"{k} {v}" for k, v in m["versions"].items()) + ".",
        f"Load average before the run {doc['load_before']}, after {doc['load_after']} "
        "(with other jobs on the two cores every time here grows).", "",
        "Recordings and walks use report seeds (1001 and up); the estimators' settings were tuned on seeds 1-20.", "",
        "## Goals", "", markdown_table(["figure", "goal", "measured", "met"], rows), "",
        "![speed](speed.png)", "",
        "## Tracker (realistic: offsets, ETSI hopping, reference tag, scatterers, pair dropouts)", "",
        "The tracker's default solver is GTSAM's fixed-lag smoother over iSAM2 (`backend=\"isam2\"`); "
        "every recording is tracked again with the native fixed-lag window (`backend=\"native\"`, "
        "`fg_rfid/fixed/factor_graph/sliding.py`) for comparison (not in the goals).", "",
        markdown_table(["recording", "solver", "length (s)", "reads", "track (s)", "x real time", "states",
                        "update median (ms)", "update p90 (ms)", "mean error (m)"], tracker_rows), "",
        "## Handheld: update per SCAN (ms)", "",
        "Wall time per SCAN; CPU: the process's CPU time over the same calls (less inflated by other jobs).", "",
        markdown_table(["walk", "SCANs", "fg median", "fg first SCAN", "fg CPU median", "pf median", "pf first SCAN",
                        "pf CPU median"], walk_rows), "",
        "## Start-up (s, median of the runs)", "", markdown_table(["command", "wall time (s)"], start), "",
        "### What `locate` and `track` add: the imports", "",
        "Self time of every imported module, summed by package (one run with `python -X importtime`, "
        "which itself slows imports a little); *the rest* is what the command adds beyond its imports "
        "(interpreter start, reading and checking the file, printing).", "",
        markdown_table(["command", "added (s)", "imports in all (s)", "largest packages (s)", "the rest (s)"],
                       _import_rows(doc["startup"])), "",
    ]
    (out / "README.md").write_text("\n".join(md) + "\n")
    _plot(doc, out / "speed.png")


def _startup_rows(startup_doc: dict[str, Any]) -> list[list[Any]]:
    rows: list[list[Any]] = [[name, wall] for name, wall in startup_doc["commands"].items()]
    rows += [[f"fg-rfid {n} (command / estimator alone)", f"{e['command_s']:.2f} / {e['estimator_s']:.2f}"]
             for n, e in startup_doc["estimators"].items()]
    return rows


def _import_rows(startup_doc: dict[str, Any]) -> list[list[Any]]:
    rows: list[list[Any]] = []
    for name, e in startup_doc["estimators"].items():
        imports = e.get("imports_s")
        if imports is None:  # a results file written before the import profile was measured
            continue
        total = sum(imports.values())
        largest = ", ".join(f"{package} {t:.2f}" for package, t in list(imports.items())[:6])
        rows.append([f"fg-rfid {name}", e["overhead_s"], total, largest, max(e["overhead_s"] - total, 0.0)])
    return rows


PARTS = ("startup", "tracker", "handheld", "new-installation")


def _run_part(part: str, quick: bool, repeats: int) -> Any:
    """One part of the comparison (``PARTS``), as the whole run runs it."""
    if part == "startup":
        return startup(2 if quick else repeats)
    if part == "tracker":
        return tracker(20.0, 40.0, 1) if quick else tracker(90.0, 600.0, 3)
    if part == "handheld":
        return handheld(HANDHELD_WALKS[:2] if quick else HANDHELD_WALKS)
    return new_installation(train=not quick)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="short recordings, two walks, no training")
    parser.add_argument("--only", choices=PARTS, default=None,
                        help="run this part alone and print its figures (JSON, and the start-up table) with the "
                        "machine and the load; writes no file")
    args = parser.parse_args(argv)
    wall = time.perf_counter()
    doc: dict[str, Any] = {"machine": machine_info(), "quick": args.quick, "load_before": os.getloadavg()}
    if args.only is not None:
        doc[args.only] = _run_part(args.only, args.quick, args.repeats)
        doc["load_after"] = os.getloadavg()
        doc["wall_time_s"] = time.perf_counter() - wall
        print(json.dumps(doc, indent=1, default=json_default))
        if args.only == "startup":
            print(markdown_table(["command", "wall time (s)"], _startup_rows(doc["startup"])))
            print(markdown_table(["command", "added (s)", "imports in all (s)", "largest packages (s)", "the rest (s)"],
                                 _import_rows(doc["startup"])))
        return
    args.out.mkdir(parents=True, exist_ok=True)
    for part in PARTS:
        print(f"{part} ...", file=sys.stderr, flush=True)
        doc[part.replace("-", "_")] = _run_part(part, args.quick, args.repeats)
    doc["load_after"] = os.getloadavg()
    doc["wall_time_s"] = time.perf_counter() - wall
    (args.out / "results.json").write_text(json.dumps(doc, indent=1, default=json_default) + "\n")
    write_report(doc, args.out)
    print(f"wrote {args.out / 'README.md'}", file=sys.stderr)


if __name__ == "__main__":
    main()
