"""Training time and accuracy of the hyperbola network ([P2] section III-A, Figs. 7 and 8).

Run ``python -m comparisons.nn_training [--quick] [--out DIR]``. It writes, into
``comparisons/results/nn/`` (``comparisons/results/tmp/nn/`` with ``--quick``):

- ``grid_density.png``: held-out error against the training grid's step, at a fixed number of
  gradient steps, on a 1 x 1 m area (how the default grid step was chosen);
- ``arrangements.png``: error colour maps over the 3 x 6 m area for arrangements A-D (Fig. 8);
- ``epochs.png``: error maps of arrangement D after increasing epochs (Fig. 7);
- ``error_vs_epochs.png``: held-out mean error against epochs for every arrangement;
- ``README.md``: the tables, the shipped models' figures, the machine and the times.

These figures are [P2]'s, so they are trained with the paper's RMSProp (``nn_init.train.PAPER``).

``--quick`` trains every network for a few epochs only (under two minutes); its numbers show
that the pipeline works, not how accurate the networks get.

``--part fast`` runs instead what a new installation waits for, and writes ``fast.md`` (and
``fast.json``) beside the README: the default training (``nn_init.train.FAST``: Adam) against
the paper's RMSProp (``PAPER``) on arrangement D, cold and warm-started
(``nn_init.cache.nearest_network``) on two geometries that ship no network; the cost and
accuracy of ``ExactHyperbolaSolver`` against the network per call; and the factor-graph
tracker seeded by the exact solver against the network on the fixed bench's recordings
(``comparisons.fixed_fg.ROWS``, arrangement D, seeds ``SEED_RUNS``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
import numpy as np  # noqa: E402
import torch  # noqa: E402

from comparisons.machine import cpu_name  # noqa: E402
from fg_rfid.geometry import Area, Geometry, arrangement  # noqa: E402
from nn_init.model import HyperbolaModel, area_grid  # noqa: E402
from nn_init.train import BATCH_SIZE, DEFAULT_GRID_STEP_M, FAST, PAPER, Schedule, fit  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
MODELS_DIR = REPO / "fg_rfid" / "data" / "models"
MAP_STEP_M = 0.01
SHIPPED_COMMAND = (
    "python -c \"from fg_rfid.geometry import arrangement; from nn_init.model import geometry_fingerprint; "
    "from nn_init.train import PAPER, train_model; g = arrangement('D'); "
    "print(train_model(g, f'fg_rfid/data/models/{geometry_fingerprint(g)}.npz', max_epochs=500, schedule=PAPER))\""
)


@dataclass(frozen=True)
class Plan:
    """How long each part trains, in epochs of the default 20 mm grid (gradient steps for density)."""

    density_steps_m: tuple[float, ...]
    density_budget_steps: int
    density_seeds: tuple[int, ...]
    epochs_a_to_c: int
    epochs_d: int
    fig7_epochs: tuple[int, ...]
    eval_step_m: float


FULL = Plan((0.04, 0.02, 0.01, 0.005), 4000, (0, 1), 60, 200, (10, 40), 0.005)
QUICK = Plan((0.04, 0.02, 0.01), 600, (0,), 4, 6, (2,), 0.02)


def density_study(plan: Plan) -> list[dict]:
    """Same gradient-step budget, different training grids; error on a 2.5 mm grid."""
    base = arrangement("D")
    geometry = Geometry(base.antennas, base.pairs, Area(1.0, 2.0, 2.5, 3.5), base.tag_height_m, name="density-1x1m")
    rows = []
    for step in plan.density_steps_m:
        for seed in plan.density_seeds:
            points = len(area_grid(geometry.area, step))
            epochs = max(1, round(plan.density_budget_steps / math.ceil(points / BATCH_SIZE)))
            model = fit(geometry, seed=seed, grid_step_m=step, max_epochs=epochs, target_mean_error_m=0.0,
                        eval_step_m=0.0025, progress=False, schedule=PAPER)
            train_points = area_grid(geometry.area, step)
            dphi = geometry.phase_differences(train_points[:, 0], train_points[:, 1])
            train_error = np.linalg.norm(model.predict(dphi) - train_points, axis=1).mean()
            report = model.report
            rows.append(dict(step_m=step, seed=seed, points=points, epochs=report.epochs, time_s=report.wall_time_s,
                             train_mean_m=float(train_error), dense_mean_m=report.mean_error_m,
                             dense_p95_m=report.p95_error_m))
            print(f"density: step {step * 1000:.0f} mm seed {seed}: dense-grid mean "
                  f"{report.mean_error_m * 100:.2f} cm in {report.wall_time_s:.0f} s", file=sys.stderr)
    return rows


def train_arrangements(plan: Plan) -> dict[str, HyperbolaModel]:
    return {
        name: fit(arrangement(name), max_epochs=plan.epochs_d if name == "D" else plan.epochs_a_to_c,
                  eval_step_m=plan.eval_step_m, schedule=PAPER)
        for name in "ABCD"
    }


def plot_density(rows: list[dict], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(5, 3.5))
    steps_mm = sorted({r["step_m"] * 1000 for r in rows})
    for key, label, marker in (("dense_mean_m", "2.5 mm grid (held out)", "o"), ("train_mean_m", "training grid", "x")):
        ax.scatter([r["step_m"] * 1000 for r in rows], [r[key] * 100 for r in rows], marker=marker, label=f"{label}, each seed")
        mean = [np.mean([r[key] for r in rows if r["step_m"] * 1000 == s]) * 100 for s in steps_mm]
        ax.plot(steps_mm, mean, linewidth=1)
    ax.set_xscale("log")
    ax.set_xticks(steps_mm, [f"{s:g}" for s in steps_mm])
    ax.minorticks_off()
    ax.set_ylim(bottom=0)
    ax.set_xlabel("training grid step (mm)")
    ax.set_ylabel("mean error (cm)")
    ax.set_title("same number of gradient steps, 1 x 1 m area", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _density_summary(rows: list[dict]) -> str:
    """Per grid step, the range of the held-out mean error over seeds, as one phrase."""
    parts = []
    for step in sorted({r["step_m"] for r in rows}, reverse=True):
        errors = [r["dense_mean_m"] * 100 for r in rows if r["step_m"] == step]
        parts.append(f"{step * 1000:g} mm {min(errors):.1f}-{max(errors):.1f} cm")
    return ", ".join(parts)


def _error_map(ax, model: HyperbolaModel, title: str, vmax_m: float):
    points, errors = model.grid_errors(MAP_STEP_M)
    area = model.geometry.area
    nx = int(round((area.x_max - area.x_min) / MAP_STEP_M)) + 1
    image = ax.imshow(errors.reshape(-1, nx) * 100, origin="lower", cmap="viridis", vmin=0, vmax=vmax_m * 100,
                      extent=(area.x_min, area.x_max, area.y_min, area.y_max))
    antennas = np.array(list(model.geometry.antennas.values()))
    ax.plot(antennas[:, 0], antennas[:, 1], "r*", markersize=9, clip_on=False)
    # Antennas may stand just outside the area; keep every panel at the area's own scale.
    ax.set_xlim(area.x_min - 0.1, area.x_max + 0.1)
    ax.set_ylim(area.y_min - 0.1, area.y_max + 0.1)
    ax.set_title(f"{title}\nmean {errors.mean() * 100:.1f} cm", fontsize=9)
    ax.set_xlabel("x (m)")
    return image


def plot_maps(models: dict[str, HyperbolaModel], path: Path, vmax_m: float = 0.2) -> None:
    """One error map per model, titled by its key."""
    fig, axes = plt.subplots(1, len(models), figsize=(2.6 * len(models), 5.2), sharey=True)
    for ax, (title, model) in zip(axes, models.items()):
        image = _error_map(ax, model, title, vmax_m)
    axes[0].set_ylabel("y (m)")
    fig.colorbar(image, ax=axes, label="error (cm), clipped", shrink=0.8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_error_vs_epochs(models: dict[str, HyperbolaModel], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, model in models.items():
        history = np.array(model.report.history)
        ax.plot(history[:, 0], history[:, 1] * 100, label=name)
    ax.axhline(2.0, color="k", linestyle=":", label="target 2 cm")
    ax.set_yscale("log")
    ax.set_xlabel("epoch (20 mm grid, 45 451 points)")
    ax.set_ylabel("held-out mean error (cm)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _stats_row(name: str, model: HyperbolaModel) -> str:
    r = model.report
    return (f"| {name} | {r.twin_fraction:.1%} | {r.epochs} | {r.wall_time_s:.0f} | {r.mean_error_m * 100:.2f} | "
            f"{r.std_error_m * 100:.2f} | {r.p95_error_m * 100:.2f} | {r.max_error_m * 100:.1f} | "
            f"{'yes' if r.reached_target else 'no'} |")


STATS_HEADER = ("| geometry | area with twins | epochs | training time (s) | mean (cm) | std (cm) | p95 (cm) | "
                "max (cm) | mean < 2 cm |\n|---|---|---|---|---|---|---|---|---|")


def write_readme(out: Path, plan: Plan, quick: bool, density: list[dict], models: dict[str, HyperbolaModel],
                 fig7: dict[str, HyperbolaModel], total_s: float, load_before: tuple[float, float, float]) -> None:
    shipped = sorted(MODELS_DIR.glob("*.npz"))
    lines = [
        "# Hyperbola network: training time and accuracy",
        "",
        f"Generated by `python -m comparisons.nn_training{' --quick' if quick else ''}` "
        f"in {total_s / 60:.1f} min. {'QUICK RUN: a few epochs only, the errors are not representative.' if quick else ''}",
        "",
        f"Errors are `||A_est - A_real||` at every point of a {plan.eval_step_m * 1000:.0f} mm grid over the area "
        "([P2] section III-A),",
        "on theoretical phase differences. Training time is the optimisation only (one torch thread).",
        "",
        "What a new installation waits for (the faster default training, warm starts, the exact solver as the "
        "tracker's seed): [fast.md](fast.md), `python -m comparisons.nn_training --part fast`.",
        "",
        "## Machine",
        "",
        f"- platform: {platform.platform()}, Python {platform.python_version()}, torch {torch.__version__}",
        f"- CPU: {cpu_name()}, {os.cpu_count()} logical CPUs, training on 1 thread",
        f"- load average before the run: {load_before[0]:.1f} / {load_before[1]:.1f} / {load_before[2]:.1f} "
        "(the machine is shared by several jobs: the same training can take 3 times longer in one run",
        "than in another; the shipped model's time is from its own run)",
        "",
        "## Shipped models (`fg_rfid/data/models/`)",
        "",
        STATS_HEADER,
    ]
    for path in shipped:
        model = HyperbolaModel.load(path)
        lines.append(_stats_row(f"{model.geometry.name} (`{path.name}`)", model))
    lines += [
        "",
        "Reproduce the shipped model (same weights for the same torch version, one thread; it was trained with the "
        "paper's RMSProp, `nn_init.train.PAPER`, before the faster default of [fast.md](fast.md)):",
        "",
        "```",
        SHIPPED_COMMAND,
        "```",
        "",
        "## Choice of the training grid",
        "",
        f"The paper trains on a 1 x 1 mm grid. Here every grid step got the same budget of "
        f"{plan.density_budget_steps} gradient steps (batch {BATCH_SIZE}) on a 1 x 1 m area (x 1-2 m,",
        "y 2.5-3.5 m, antennas of arrangement D); the error is measured on a 2.5 mm grid, mostly points",
        "the network never saw. ![grid density](grid_density.png)",
        "",
        "| grid step (mm) | seed | points | epochs | time (s) | mean on training grid (cm) | mean on 2.5 mm grid (cm) | p95 on 2.5 mm grid (cm) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in density:
        lines.append(f"| {r['step_m'] * 1000:.0f} | {r['seed']} | {r['points']} | {r['epochs']} | {r['time_s']:.0f} | "
                     f"{r['train_mean_m'] * 100:.2f} | {r['dense_mean_m'] * 100:.2f} | {r['dense_p95_m'] * 100:.2f} |")
    lines += [
        "",
        "The error between the grid points is the error on them (largest difference "
        f"{max(abs(r['train_mean_m'] - r['dense_mean_m']) for r in density) * 1000:.1f} mm), and denser grids",
        f"are not more accurate (held-out mean over the seeds: {_density_summary(density)}). The map from",
        "phase differences to position is smooth on the scale of centimetres, so the number of gradient",
        "steps limits the accuracy, not the density of the data, and a denser grid only makes every epoch",
        f"and every held-out check longer. The default is therefore {DEFAULT_GRID_STEP_M * 1000:.0f} mm, the coarser "
        "of the two best",
        "steps: 45 451 points for 3 x 6 m, whose cell centres, the held-out points of the stopping rule,",
        "are 14 mm from the nearest training point.",
        "",
        "## Arrangements A-D (Fig. 8)",
        "",
        f"A-C trained for {plan.epochs_a_to_c} epochs, D for up to {plan.epochs_d} "
        "(stopping at a held-out mean of 2 cm). Red stars: antennas.",
        "",
        "![arrangements](arrangements.png)",
        "",
        STATS_HEADER,
    ]
    lines += [_stats_row(name, model) for name, model in models.items()]
    lines += [
        "",
        "\"Area with twins\" is the share of the area where two points give the same phase differences",
        "(`nn_init.ambiguity.find_twins`), so that no network can tell them apart: with the distance loss",
        "of eq. 12 (every point between two twins costs the same) it settles on one, and the other gets",
        "their whole separation as its error. A pair's phase difference is mirror-symmetric about the",
        "line through its antennas; A and B have those lines on the wall, and their only twins are on the",
        "wall beyond the pairs, where the phase difference of a pair is constant. In A-C the large errors",
        "after these epochs are where the hyperbolas of the two pairs cross at shallow angles (both pairs",
        "on one line in A and B; the line joining the pair centres in C), as the paper describes. In D",
        "they are left only along the wall y = 0, the line joining D's pair centres.",
        "",
        "## Error against epochs (Fig. 7)",
        "",
        "![error vs epochs](error_vs_epochs.png)",
        "",
        "![epochs](epochs.png)",
        "",
        "| D after | training time (s) | mean (cm) | p95 (cm) |",
        "|---|---|---|---|",
    ]
    for label, model in fig7.items():
        r = model.report
        lines.append(f"| {label} | {r.wall_time_s:.0f} | {r.mean_error_m * 100:.2f} | {r.p95_error_m * 100:.2f} |")
    (out / "README.md").write_text("\n".join(lines) + "\n")


def run(out: Path, quick: bool = False) -> Path:
    """Runs the whole comparison and returns the README it wrote."""
    plan = QUICK if quick else FULL
    out.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    start = time.perf_counter()
    density = density_study(plan)
    plot_density(density, out / "grid_density.png")
    models = train_arrangements(plan)
    plot_maps({f"{name}, {m.report.epochs} epochs": m for name, m in models.items()}, out / "arrangements.png")
    plot_error_vs_epochs(models, out / "error_vs_epochs.png")
    fig7 = {
        f"{e} epochs": fit(arrangement("D"), max_epochs=e, target_mean_error_m=0.0, eval_step_m=plan.eval_step_m,
                           schedule=PAPER)
        for e in plan.fig7_epochs
    }
    fig7[f"{models['D'].report.epochs} epochs"] = models["D"]
    plot_maps({f"D, {label}": m for label, m in fig7.items()}, out / "epochs.png", vmax_m=0.3)
    write_readme(out, plan, quick, density, models, fig7, time.perf_counter() - start, load_before)
    return out / "README.md"


#: Fast-training runs: (label, geometry, schedule, warm-start from the nearest known network).
#: ``D, antennas at 1.3 m`` and ``C`` ship no network: new installations.
FAST_RUNS: tuple[tuple[str, Geometry, Schedule, bool], ...] = (
    ("D, paper (RMSProp)", arrangement("D"), PAPER, False),
    ("D, fast (Adam)", arrangement("D"), FAST, False),
    ("D, antennas at 1.3 m, fast", arrangement("D", antenna_height_m=1.3), FAST, False),
    ("D, antennas at 1.3 m, fast, warm start", arrangement("D", antenna_height_m=1.3), FAST, True),
    ("C, fast", arrangement("C"), FAST, False),
    ("C, fast, warm start", arrangement("C"), FAST, True),
)
#: A run that has not reached the target by then stops (reported as not reached).
FAST_MAX_TIME_S = 240.0
#: Seeds of the tracker comparison (reporting only: nothing was tuned on them).
SEED_RUNS = (1, 2, 3)


def fast_training(quick: bool) -> list[dict]:
    """Every ``FAST_RUNS`` entry: training time to the 2 cm held-out target and the 5 mm grid error."""
    from nn_init.cache import nearest_network

    rows = []
    for label, geometry, schedule, warm in FAST_RUNS:
        start = time.perf_counter()
        warm_start, warm_error = nearest_network(geometry) if warm else (None, None)
        model = fit(geometry, schedule=schedule, warm_start=warm_start, progress=False,
                    max_time_s=10.0 if quick else FAST_MAX_TIME_S)
        r = model.report
        rows.append(dict(
            label=label, geometry=geometry.name, fingerprint=geometry.fingerprint(), optimiser=schedule.optimiser,
            warm_start=None if warm_start is None else warm_start.geometry.name,
            warm_start_error_m=warm_error, steps=r.history[-1][0] * math.ceil(r.training_points / BATCH_SIZE),
            epochs=r.epochs, training_s=r.wall_time_s, total_s=time.perf_counter() - start,
            mean_m=r.mean_error_m, p95_m=r.p95_error_m, max_m=r.max_error_m, reached=r.reached_target,
            held_out_m=min(h[1] for h in r.history),
        ))
        print(f"fast: {label}: {r.mean_error_m * 100:.2f} cm in {r.wall_time_s:.0f} s", file=sys.stderr)
    return rows


def solver_cost(repeat_s: float) -> list[dict]:
    """Time per call and error of the exact solver and of the shipped network, arrangement D."""
    from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver
    from nn_init.cache import cached_model

    geometry = arrangement("D")
    maps = {"ExactHyperbolaSolver": ExactHyperbolaSolver(geometry), "network (shipped)": cached_model(geometry)}
    rng = np.random.default_rng(0)
    xy = np.column_stack([rng.uniform(0, 3, 20000), rng.uniform(0, 6, 20000)])
    dd = geometry.distance_differences(xy[:, 0], xy[:, 1])
    rows = []
    for name, hyperbola_map in maps.items():
        errors = np.linalg.norm(hyperbola_map.predict_distance_differences(dd) - xy, axis=1)
        row = dict(map=name, mean_m=float(errors.mean()), p99_m=float(np.percentile(errors, 99)),
                   over_5cm=float(np.mean(errors > 0.05)))
        for n in (1, 8):
            calls, tic = 0, time.perf_counter()
            while time.perf_counter() - tic < repeat_s:
                hyperbola_map.predict_distance_differences(dd[:n])
                calls += 1
            row[f"call_{n}_ms"] = (time.perf_counter() - tic) / calls * 1e3
        rows.append(row)
    return rows


def seed_comparison(quick: bool) -> list[dict]:
    """fg on the fixed bench's recordings, seeded by the network and by the exact solver."""
    import tempfile

    from comparisons.fixed_fg import ROWS
    from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver
    from fg_rfid.fixed.track import track
    from fg_rfid.sim.fixed import simulate_fixed
    from nn_init.cache import cached_model

    network = cached_model(arrangement("D"))
    rows = []
    for label, path_name, options in ROWS[:2] if quick else ROWS:
        for seed in SEED_RUNS[:1] if quick else SEED_RUNS:
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "run.mcap"
                sim = simulate_fixed(path_name, seed, path, **({"duration_s": 10.0} if quick else {}), **options)
                solver = ExactHyperbolaSolver(sim.truth.geometry)
                for name, seed_map in (("network", network), ("exact", solver)):
                    result = track(path, model=seed_map)
                    t, xy = result.as_arrays()
                    error = np.linalg.norm(xy - sim.truth.position_at(t)[:, :2], axis=1)
                    rows.append(dict(row=label, seed=seed, map=name, mean_m=float(error.mean()),
                                     p95_m=float(np.percentile(error, 95)), runtime_s=float(result.runtime_s),
                                     positions=int(t.size)))
            print(f"seed: {label} seed {seed} done", file=sys.stderr)
    return rows


def new_installations(quick: bool) -> list[dict]:
    """``track`` of recordings of installations drawn at random (``arrangement='random'``) with an
    empty model cache: what a new user gets at once, from the exact solver."""
    import tempfile

    from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver
    from fg_rfid.fixed.inputs import open_fixed
    from fg_rfid.fixed.track import track
    from fg_rfid.sim.fixed import simulate_fixed

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        saved = os.environ.get("FG_RFID_CACHE")
        os.environ["FG_RFID_CACHE"] = str(Path(tmp) / "empty-cache")
        try:
            for seed in SEED_RUNS[:1] if quick else SEED_RUNS:
                path = Path(tmp) / f"random-{seed}.mcap"
                sim = simulate_fixed("human", seed, path, arrangement="random", duration_s=10.0 if quick else 90.0)
                assert isinstance(open_fixed(path, train_missing=False).model, ExactHyperbolaSolver)
                tic = time.perf_counter()
                result = track(path)
                wall = time.perf_counter() - tic
                t, xy = result.as_arrays()
                error = np.linalg.norm(xy - sim.truth.position_at(t)[:, :2], axis=1)
                area = sim.truth.geometry.area
                rows.append(dict(seed=seed, area=f"{area.x_max - area.x_min:.1f} x {area.y_max - area.y_min:.1f} m",
                                 duration_s=float((t[-1] - t[0]) * 1e-9), mean_m=float(error.mean()),
                                 p95_m=float(np.percentile(error, 95)), runtime_s=float(result.runtime_s),
                                 wall_s=wall))
        finally:
            if saved is None:
                os.environ.pop("FG_RFID_CACHE")
            else:
                os.environ["FG_RFID_CACHE"] = saved
    return rows


def write_fast(out: Path, quick: bool, training: list[dict], cost: list[dict], seeds: list[dict], new: list[dict],
               total_s: float, load: tuple[tuple[float, float, float], tuple[float, float, float]]) -> None:
    """``fast.md`` and ``fast.json``."""
    (out / "fast.json").write_text(json.dumps(dict(training=training, solver=cost, seeds=seeds, new_installations=new,
                                                   total_s=total_s, load_before=load[0], load_after=load[1]), indent=1))
    lines = [
        "# A new installation: the tracker at once, the network in minutes",
        "",
        f"Generated by `python -m comparisons.nn_training --part fast{' --quick' if quick else ''}` in "
        f"{total_s / 60:.1f} min. {'QUICK RUN: short runs, the figures are not representative.' if quick else ''}",
        "",
        f"- platform: {platform.platform()}, Python {platform.python_version()}, torch {torch.__version__}",
        f"- CPU: {cpu_name()}, {os.cpu_count()} logical CPUs; training on 1 torch thread (on this shared machine two "
        "threads were slower at batch 512, the other core being busy)",
        f"- load average before / after: {load[0][0]:.1f} / {load[1][0]:.1f} (1 min; the machine is shared with other "
        "jobs, so times vary by a factor 2-3 between runs; gradient steps do not)",
        "",
        "## Training to the 2 cm target",
        "",
        "Every run trains the network of [P2] Fig. 6 on the default 20 mm grid until the held-out mean (cell centres) "
        f"is below 2 cm, or for {FAST_MAX_TIME_S:.0f} s; the errors are on the 5 mm grid. `steps`: gradient steps of "
        f"batch {BATCH_SIZE} until the best check. `total`: what the user waits for, with the warm start's choice and "
        "the 5 mm grid statistics.",
        "",
        "| run | warm start (its error before training) | steps | training (s) | total (s) | mean (cm) | p95 (cm) | "
        "max (cm) | mean < 2 cm |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in training:
        warm = "-" if r["warm_start"] is None else f"{r['warm_start']} ({r['warm_start_error_m'] * 100:.0f} cm)"
        lines.append(f"| {r['label']} | {warm} | {r['steps']} | {r['training_s']:.0f} | {r['total_s']:.0f} | "
                     f"{r['mean_m'] * 100:.2f} | {r['p95_m'] * 100:.2f} | {r['max_m'] * 100:.1f} | "
                     f"{'yes' if r['reached'] else 'no'} |")
    lines += [
        "",
        "## The exact solver against the network, per call",
        "",
        "20 000 random points of arrangement D's area, noise-free distance differences; time per call of one and of "
        "eight rows (`hypothesis_centres` maps all of an acquisition's whole-wrap candidates in one call).",
        "",
        "| map | mean error (cm) | p99 (cm) | share > 5 cm | 1 row (ms) | 8 rows (ms) |",
        "|---|---|---|---|---|---|",
    ]
    for r in cost:
        lines.append(f"| {r['map']} | {r['mean_m'] * 100:.3f} | {r['p99_m'] * 100:.2f} | {r['over_5cm']:.2%} | "
                     f"{r['call_1_ms']:.2f} | {r['call_8_ms']:.2f} |")
    lines += [
        "",
        "## The tracker seeded by the exact solver or by the network",
        "",
        "`fg-rfid track` (`fg`) on the fixed bench's recordings (`comparisons.fixed_fg.ROWS`, arrangement D, seeds "
        f"{', '.join(map(str, SEED_RUNS[:1] if quick else SEED_RUNS))}), once with the shipped network and once with "
        "`ExactHyperbolaSolver` as the seed map; error = [P2] eq. 13, averaged over seeds.",
        "",
        "| recording | mean error, network (cm) | mean error, exact (cm) | p95, network (cm) | p95, exact (cm) | "
        "runtime, network (s) | runtime, exact (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for label in dict.fromkeys(r["row"] for r in seeds):
        by = {m: [r for r in seeds if r["row"] == label and r["map"] == m] for m in ("network", "exact")}

        def mean(m: str, key: str) -> float:
            return float(np.mean([r[key] for r in by[m]]))

        lines.append(f"| {label} | {mean('network', 'mean_m') * 100:.2f} | {mean('exact', 'mean_m') * 100:.2f} | "
                     f"{mean('network', 'p95_m') * 100:.2f} | {mean('exact', 'p95_m') * 100:.2f} | "
                     f"{mean('network', 'runtime_s'):.1f} | {mean('exact', 'runtime_s'):.1f} |")
    lines += [
        "",
        "Without multipath both maps seed the same hypotheses and the tracks are the same; with multipath the "
        "distorted readings' exact solutions and the network's answers differ, some acquisitions keep another "
        "hypothesis, and single runs come out better or worse either way (every run in `fast.json`).",
    ]
    lines += [
        "",
        "## New installations, no network",
        "",
        "`track` (`fg`) with an empty model cache on the human path (no multipath, calibrated) in installations drawn "
        "at random per seed (`simulate_fixed(..., arrangement='random')`: room size, pair places, heights, widths "
        "and aims): the tracker starts from the exact solver and trains nothing. `wall`: the whole `track` call, "
        "opening the recording included.",
        "",
        "| seed | room | recording (s) | mean error (cm) | p95 (cm) | runtime (s) | wall (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in new:
        lines.append(f"| {r['seed']} | {r['area']} | {r['duration_s']:.0f} | {r['mean_m'] * 100:.2f} | "
                     f"{r['p95_m'] * 100:.2f} | {r['runtime_s']:.1f} | {r['wall_s']:.1f} |")
    (out / "fast.md").write_text("\n".join(lines) + "\n")


def run_fast(out: Path, quick: bool = False) -> Path:
    """The new-installation figures; returns the ``fast.md`` it wrote."""
    out.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    start = time.perf_counter()
    cost = solver_cost(0.2 if quick else 2.0)
    seeds = seed_comparison(quick)
    new = new_installations(quick)
    training = fast_training(quick)
    write_fast(out, quick, training, cost, seeds, new, time.perf_counter() - start, (load_before, os.getloadavg()))
    return out / "fast.md"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m comparisons.nn_training", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few epochs only (under two minutes)")
    parser.add_argument("--part", choices=("paper", "fast"), default="paper",
                        help="paper: the grid, arrangement and epoch figures (README.md); fast: a new installation "
                        "(fast.md)")
    parser.add_argument("--out", type=Path, help="output directory (default comparisons/results/nn, "
                        "or comparisons/results/tmp/nn with --quick)")
    args = parser.parse_args(argv)
    out = args.out or REPO / "comparisons" / "results" / ("tmp/nn" if args.quick else "nn")
    print((run_fast if args.part == "fast" else run)(out, quick=args.quick))
    return 0


if __name__ == "__main__":
    sys.exit(main())
