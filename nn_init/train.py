"""Training the hyperbola network of [P2] (section II-C) for one antenna geometry (torch).

Data: the theoretical unwrapped phase differences (eq. 7) on a regular grid of the area, the
targets the grid points themselves; no validation split, since the network only has to fit
this one function (section II-C). Loss: the mean Euclidean distance between estimated and
true position (eq. 12). Training stops once the mean error on held-out points, the centres of
the grid's cells (the points farthest from every training point), is below the target (section
III-A: ``mu_error < 0.02 m``), or after ``max_epochs``; the best network seen is kept.

Optimiser. The paper uses RMSProp (``PAPER``); the default is Adam (``FAST``), with the same
network, data, loss and stopping rule: on arrangement D it reaches the 2 cm held-out target in
about half the gradient steps (``comparisons/results/nn/fast.md``), which is what a new
installation waits for. The shipped network was trained with ``PAPER``.

Warm start. ``fit(..., warm_start=model)`` starts from another geometry's trained weights
instead of random ones (the inputs and outputs keep this geometry's normalisation, so the
network starts from "the same shape of map, stretched to this area"); ``nearest_network``
picks, among the shipped and cached networks, the one that already fits this geometry best.

Grid density. The paper uses a 1 x 1 mm grid. We measured instead (``python -m
comparisons.nn_training``, table in ``comparisons/results/nn/README.md``): on a 1 x 1 m area
of arrangement D, with the same budget of 4000 gradient steps, grids of 40, 20, 10 and 5 mm
gave the same error on their own points as on a 2.5 mm grid (within 1 mm), and denser grids
were not more accurate: the held-out mean over two seeds was 1.5-2.8 cm at 40 mm, 1.0-1.5 cm
at 20 mm, 0.8-1.3 cm at 10 mm and 2.3-2.6 cm at 5 mm. The map from phase differences to
position is smooth on the scale of centimetres, so the number of gradient steps limits the
accuracy, not the density of the data, and a denser grid only makes every epoch and every
held-out check longer. The default is 20 mm, the coarser of the two best steps (45 451 points
for 3 x 6 m).

Learning rate: halved whenever ``Schedule.patience_checks`` held-out checks in a row bring no
1 % improvement, down to ``MIN_LEARNING_RATE``. At a constant rate the error stalls around 5-10
cm, jumping from epoch to epoch; lowering the rate lets it settle below 1 cm, and tying the
lowering to the held-out error (not to a step count) fits areas of any size.

Determinism: the same seed, schedule, grid, warm start and thread count give the same weights.
Training runs on ``num_threads`` torch threads (default 1, also for determinism) and restores
the previous setting afterwards.
"""

from __future__ import annotations

import copy
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np
import torch

from fg_rfid.errors import GeometryError
from fg_rfid.geometry import Geometry
from nn_init.ambiguity import find_twins
from nn_init.model import (
    HIDDEN_LAYER_WIDTHS,
    ErrorStats,
    HyperbolaModel,
    TrainingReport,
    area_grid,
    network_normalisation,
)

DEFAULT_GRID_STEP_M = 0.02
#: Spacing of the dense grid the final statistics are computed on.
DEFAULT_EVAL_STEP_M = 0.005
BATCH_SIZE = 512
MIN_LEARNING_RATE = 1e-5
#: Without ``max_epochs``, training stops after this many gradient steps at the latest.
DEFAULT_MAX_STEPS = 80_000


@dataclass(frozen=True)
class Schedule:
    """The optimiser and how its learning rate falls.

    Attributes:
        optimiser: ``rmsprop`` ([P2] section II-C) or ``adam``.
        learning_rate: the initial rate.
        check_every_steps: held-out checks happen about this many gradient steps apart.
        patience_checks: the rate halves after this many checks without a 1 % improvement.
    """

    optimiser: str
    learning_rate: float
    check_every_steps: int
    patience_checks: int

    def make(self, parameters) -> torch.optim.Optimizer:
        if self.optimiser == "adam":
            return torch.optim.Adam(parameters, lr=self.learning_rate)
        if self.optimiser == "rmsprop":
            return torch.optim.RMSprop(parameters, lr=self.learning_rate)
        raise GeometryError(f"unknown optimiser {self.optimiser!r}: use adam or rmsprop")


#: The paper's optimiser, as the shipped network was trained.
PAPER = Schedule("rmsprop", 2e-3, 250, 4)
#: The default: Adam, checked and cooled more often (the figures in comparisons/results/nn/fast.md).
FAST = Schedule("adam", 2e-3, 100, 4)


class HyperbolaNet(torch.nn.Module):
    """The network of Fig. 6 with the model's input/output normalisation, in metres out."""

    def __init__(self, pairs: int, input_offset, input_scale, output_offset, output_scale) -> None:
        super().__init__()
        widths = (pairs, *HIDDEN_LAYER_WIDTHS, 2)
        layers: list[torch.nn.Module] = []
        for i in range(len(widths) - 1):
            layers.append(torch.nn.Linear(widths[i], widths[i + 1]))
            if i < len(widths) - 2:
                layers.append(torch.nn.ReLU())
        self.layers = torch.nn.Sequential(*layers)
        for name, value in (
            ("input_offset", input_offset),
            ("input_scale", input_scale),
            ("output_offset", output_offset),
            ("output_scale", output_scale),
        ):
            self.register_buffer(name, torch.as_tensor(np.asarray(value), dtype=torch.float32))

    def normalise(self, dphi_rad: torch.Tensor) -> torch.Tensor:
        return (dphi_rad - self.input_offset) * self.input_scale

    def forward(self, dphi_rad: torch.Tensor) -> torch.Tensor:
        return self.forward_normalised(self.normalise(dphi_rad))

    def forward_normalised(self, inputs: torch.Tensor) -> torch.Tensor:
        return self.layers(inputs) * self.output_scale + self.output_offset

    def linear_layers(self) -> list[torch.nn.Linear]:
        return [m for m in self.layers if isinstance(m, torch.nn.Linear)]


def torch_network(model: HyperbolaModel) -> HyperbolaNet:
    """The torch network holding a model's weights (float32), for checks and fine-tuning."""
    net = HyperbolaNet(
        len(model.geometry.pairs), model.input_offset, model.input_scale, model.output_offset, model.output_scale
    )
    _copy_weights(model, net)
    return net


def _copy_weights(model: HyperbolaModel, net: HyperbolaNet) -> None:
    """``model``'s weights into ``net`` (``net`` keeps its own normalisation).

    Raises:
        GeometryError: the layers' shapes differ (another number of pairs).
    """
    layers = net.linear_layers()
    shapes = [tuple(w.shape) for w in model.weights]
    if shapes != [tuple(layer.weight.shape) for layer in layers]:
        raise GeometryError(
            f"cannot warm-start from the network of {model.geometry.name!r}: its layers {shapes} differ from "
            f"this geometry's (another number of antenna pairs)"
        )
    with torch.no_grad():
        for layer, w, b in zip(layers, model.weights, model.biases):
            layer.weight.copy_(torch.from_numpy(np.asarray(w, dtype=np.float32)))
            layer.bias.copy_(torch.from_numpy(np.asarray(b, dtype=np.float32)))


def distance_loss(estimate: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """Mean Euclidean distance between positions, eq. 12.

    A 1e-12 m^2 floor under the square root keeps the gradient finite at zero error.
    """
    return torch.sqrt(torch.sum((estimate - truth) ** 2, dim=1) + 1e-12).mean()


def train_model(
    geometry: Geometry,
    out_path: str | Path,
    *,
    seed: int = 0,
    target_mean_error_m: float = 0.02,
    max_epochs: int | None = None,
    grid_step_m: float = DEFAULT_GRID_STEP_M,
    progress: bool = True,
    schedule: Schedule = FAST,
    warm_start: HyperbolaModel | None = None,
    num_threads: int = 1,
) -> TrainingReport:
    """Trains a hyperbola network for ``geometry`` and saves it to ``out_path`` (``.npz``).

    Args:
        geometry: the installation (antennas, pairs, area, tag height, frequency).
        out_path: where to write the model (atomically: a crash or Ctrl-C leaves no partial file).
        seed: the seed of the initial weights and the batch order.
        target_mean_error_m: stop once the held-out mean error is below this.
        max_epochs: stop after this many epochs at the latest; ``None`` allows
            ``DEFAULT_MAX_STEPS`` gradient steps.
        grid_step_m: spacing of the training grid.
        progress: show progress on stderr.
        schedule: the optimiser and its learning rate (``FAST``, or the paper's ``PAPER``).
        warm_start: a trained network (of any geometry with as many pairs) to start from.
        num_threads: torch threads.

    Returns:
        The training report, also stored in the model file.
    """
    model = fit(
        geometry,
        seed=seed,
        target_mean_error_m=target_mean_error_m,
        max_epochs=max_epochs,
        grid_step_m=grid_step_m,
        progress=progress,
        schedule=schedule,
        warm_start=warm_start,
        num_threads=num_threads,
    )
    model.save(out_path)
    assert model.report is not None
    return model.report


def fit(
    geometry: Geometry,
    *,
    seed: int = 0,
    target_mean_error_m: float = 0.02,
    max_epochs: int | None = None,
    grid_step_m: float = DEFAULT_GRID_STEP_M,
    eval_step_m: float = DEFAULT_EVAL_STEP_M,
    max_time_s: float | None = None,
    num_threads: int = 1,
    progress: bool = True,
    stream: TextIO | None = None,
    schedule: Schedule = FAST,
    warm_start: HyperbolaModel | None = None,
) -> HyperbolaModel:
    """Trains a hyperbola network for ``geometry`` and returns it with its report.

    Args are those of ``train_model``, and:
        eval_step_m: spacing of the dense grid of the final error statistics.
        max_time_s: also stop after this much training time (for quick comparisons).
        num_threads: torch threads while training.
        stream: where progress goes (stderr by default).
    """
    normalisation = network_normalisation(geometry, grid_step_m)
    points = area_grid(geometry.area, grid_step_m)
    held_out = area_grid(geometry.area, grid_step_m, cell_centres=True)
    dphi = geometry.phase_differences(points[:, 0], points[:, 1])
    dphi_held_out = geometry.phase_differences(held_out[:, 0], held_out[:, 1])

    steps_per_epoch = math.ceil(len(points) / BATCH_SIZE)
    if max_epochs is None:
        max_epochs = math.ceil(DEFAULT_MAX_STEPS / steps_per_epoch)
    out = sys.stderr if stream is None else stream
    bar = _Progress(geometry.name, max_epochs, target_mean_error_m, out) if progress else None

    threads_before = torch.get_num_threads()
    torch.set_num_threads(num_threads)
    try:
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            net = HyperbolaNet(len(geometry.pairs), **normalisation)
        if warm_start is not None:
            _copy_weights(warm_start, net)
        batches = torch.Generator().manual_seed(seed)
        inputs = net.normalise(torch.as_tensor(dphi, dtype=torch.float32))
        targets = torch.as_tensor(points, dtype=torch.float32)
        inputs_held_out = net.normalise(torch.as_tensor(dphi_held_out, dtype=torch.float32))
        targets_held_out = torch.as_tensor(held_out, dtype=torch.float32)
        optimiser = schedule.make(net.parameters())

        start = time.perf_counter()
        history: list[tuple[int, float, float]] = []
        plateau = _Plateau(optimiser, schedule.patience_checks)
        best_state, step, epoch, last_check = copy.deepcopy(net.state_dict()), 0, 0, 0
        reached = False
        while epoch < max_epochs and not reached:
            for batch in torch.randperm(len(points), generator=batches).split(BATCH_SIZE):
                loss = distance_loss(net.forward_normalised(inputs[batch]), targets[batch])
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                step += 1
            epoch += 1
            elapsed = time.perf_counter() - start
            out_of_time = max_time_s is not None and elapsed >= max_time_s
            if step - last_check < schedule.check_every_steps and epoch < max_epochs and not out_of_time:
                continue
            last_check = step
            with torch.no_grad():
                estimate = net.forward_normalised(inputs_held_out)
                error = float(torch.linalg.vector_norm(estimate - targets_held_out, dim=1).mean())
            history.append((epoch, error, elapsed))
            if error < plateau.best_error:
                best_state = copy.deepcopy(net.state_dict())
            plateau.observe(error)
            reached = error < target_mean_error_m
            if bar is not None:
                bar.update(epoch, error, elapsed)
            if out_of_time:
                break
        wall_time_s = time.perf_counter() - start
        net.load_state_dict(best_state)
    finally:
        torch.set_num_threads(threads_before)

    layers = net.linear_layers()
    model = HyperbolaModel(
        weights=[layer.weight.detach().numpy().copy() for layer in layers],
        biases=[layer.bias.detach().numpy().copy() for layer in layers],
        geometry=geometry,
        **normalisation,
    )
    eval_points, errors = model.grid_errors(eval_step_m)
    stats = ErrorStats.of(errors)
    twins = find_twins(geometry)
    model.report = TrainingReport(
        epochs=epoch,
        wall_time_s=wall_time_s,
        mean_error_m=stats.mean_m,
        std_error_m=stats.std_m,
        p95_error_m=stats.p95_m,
        max_error_m=stats.max_m,
        reached_target=stats.mean_m < target_mean_error_m,
        target_mean_error_m=target_mean_error_m,
        grid_step_m=grid_step_m,
        training_points=len(points),
        eval_step_m=eval_step_m,
        eval_points=len(eval_points),
        seed=seed,
        twin_fraction=twins.fraction,
        optimiser=schedule.optimiser,
        warm_start=None if warm_start is None else warm_start.fingerprint,
        history=tuple(history),
    )
    if bar is not None:
        bar.finish(model.report)
    return model


class _Plateau:
    """Halves the optimiser's learning rate when the held-out error stops improving."""

    def __init__(self, optimiser: torch.optim.Optimizer, patience_checks: int) -> None:
        self.optimiser = optimiser
        self.patience_checks = patience_checks
        self.best_error = math.inf
        self.stalled = 0

    def observe(self, error_m: float) -> None:
        self.stalled = 0 if error_m < 0.99 * self.best_error else self.stalled + 1
        self.best_error = min(self.best_error, error_m)
        if self.stalled >= self.patience_checks:
            for group in self.optimiser.param_groups:
                group["lr"] = max(0.5 * group["lr"], MIN_LEARNING_RATE)
            self.stalled = 0


class _Progress:
    """A one-line text progress display (no tqdm dependency); plain lines when not a tty."""

    def __init__(self, name: str, max_epochs: int, target_m: float, stream: TextIO) -> None:
        self.name, self.max_epochs, self.target_m, self.stream = name, max_epochs, target_m, stream
        self.tty = stream.isatty()
        self.last_line_s = -math.inf
        self.width = 0

    def _write(self, line: str) -> None:
        if self.tty:
            self.stream.write("\r" + line.ljust(self.width))
            self.width = len(line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def update(self, epoch: int, error_m: float, elapsed_s: float) -> None:
        if not self.tty and elapsed_s - self.last_line_s < 15.0:
            return
        self.last_line_s = elapsed_s
        filled = int(20 * epoch / self.max_epochs)
        self._write(
            f"training {self.name} [{'#' * filled}{'.' * (20 - filled)}] epoch {epoch}/{self.max_epochs} "
            f"held-out mean {error_m * 100:.2f} cm (target {self.target_m * 100:.2f}) {elapsed_s:.0f} s"
        )

    def finish(self, report: TrainingReport) -> None:
        self._write(
            f"training {self.name}: {report.epochs} epochs in {report.wall_time_s:.0f} s, "
            f"error on a {report.eval_step_m * 1000:.0f} mm grid: mean {report.mean_error_m * 100:.2f} cm, "
            f"p95 {report.p95_error_m * 100:.2f} cm, max {report.max_error_m * 100:.1f} cm"
        )
        if self.tty:
            self.stream.write("\n")
        if report.twin_fraction > 0:
            self.stream.write(
                f"warning: {report.twin_fraction:.1%} of the area of {self.name} has twin points (the same "
                "phase differences at two places, see nn_init.ambiguity); no network can tell them apart\n"
            )
        self.stream.flush()
