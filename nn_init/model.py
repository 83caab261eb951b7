"""The hyperbola network of [P2] (Fig. 6) as a pure-numpy model: load, check, predict.

The network maps the unwrapped phase difference of every antenna pair to the tag's position
in the tag plane, ``F_NN(dphi_12, dphi_34) = A_tag`` ([P2] eq. 11): it stands for solving
the two hyperbola equations (9) and (10), which has no closed form. It is trained once per
installation (``nn_init.train``, which needs torch); this module needs only numpy, so
tracking never imports torch.

Architecture ([P2] section II-C, Fig. 6): inputs one phase difference per pair, hidden
layers of 12, 24, 48, 64, 128 and 256 ReLU units, two outputs (x, y). Two choices of ours:

- Inputs and outputs are normalised inside the model: every pair's phase difference is mapped
  from its range over the training grid to [-1, 1], and the outputs are scaled from [-1, 1] to
  the area. The normalisation is stored with the weights, so callers always pass radians and
  get metres.
- The output layer is linear, not ReLU: normalised outputs are signed, and an output outside
  the area must stay visible, because that is how impossible inputs are recognised
  (section II-C, last paragraph, and II-D).

File format (``.npz``, loaded with ``allow_pickle=False``): arrays ``weight_<i>``, ``bias_<i>``,
``input_offset``, ``input_scale``, ``output_offset``, ``output_scale`` and ``meta``, a JSON
string with the format version, the geometry (``Geometry.to_dict()``), its fingerprint, the
training report and a SHA-256 over all of that and the arrays. Loading checks all of it.
"""

from __future__ import annotations

import hashlib
import io
import itertools
import json
import os
import zipfile
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fg_rfid.errors import GeometryError, ModelFileError
from fg_rfid.geometry import Area, Geometry
from fg_rfid.signal import TWO_PI

#: Hidden layer widths of [P2] Fig. 6.
HIDDEN_LAYER_WIDTHS = (12, 24, 48, 64, 128, 256)
MODEL_FORMAT = "fg_rfid.hyperbola_model/1"
#: ``predict`` evaluates longer inputs in blocks of this many rows.
PREDICT_CHUNK_ROWS = 4096


@dataclass(frozen=True)
class TrainingReport:
    """How a model was trained and how accurate it is on a dense grid of its area.

    The error of a grid point is ``||A_est - A_real||`` ([P2] section III-A); the
    statistics are over ``eval_points`` points ``eval_step_m`` apart covering the area.
    ``history`` holds ``(epoch, held-out mean error in m, elapsed s)`` at every check, the
    held-out points being the centres of the training grid's cells. ``twin_fraction`` is the
    share of the area where the geometry itself is ambiguous (``nn_init.ambiguity``).
    ``optimiser`` is ``nn_init.train.Schedule.optimiser`` (files written before it was recorded
    were trained with RMSProp), ``warm_start`` the fingerprint of the network training started
    from, if any.
    """

    epochs: int
    wall_time_s: float
    mean_error_m: float
    std_error_m: float
    p95_error_m: float
    max_error_m: float
    reached_target: bool
    target_mean_error_m: float
    grid_step_m: float
    training_points: int
    eval_step_m: float
    eval_points: int
    seed: int
    twin_fraction: float
    optimiser: str = "rmsprop"
    warm_start: str | None = None
    history: tuple[tuple[int, float, float], ...] = field(default=(), repr=False)

    def to_json(self) -> dict:
        data = asdict(self)
        data["history"] = [list(h) for h in self.history]
        return data

    @classmethod
    def from_json(cls, data: dict) -> TrainingReport:
        known = {f.name for f in fields(cls)}
        data = {key: value for key, value in data.items() if key in known}
        data["history"] = tuple((int(e), float(m), float(t)) for e, m, t in data.get("history", ()))
        return cls(**data)


@dataclass(frozen=True)
class ErrorStats:
    """Mean, standard deviation, 95th percentile and maximum of position errors, in metres."""

    mean_m: float
    std_m: float
    p95_m: float
    max_m: float

    @classmethod
    def of(cls, errors_m: NDArray[np.float64]) -> ErrorStats:
        return cls(
            float(np.mean(errors_m)),
            float(np.std(errors_m)),
            float(np.percentile(errors_m, 95)),
            float(np.max(errors_m)),
        )


@dataclass(frozen=True)
class CandidatePositions:
    """The network's answer for every 2 k pi shift of the phase differences (section II-D).

    ``m`` shift combinations by ``n`` samples. A candidate is possible when its shifted phase
    differences are within what the pairs' spacings allow (``in_range``), the network puts it
    inside the area (``in_area``) and the geometry, evaluated at the output, reproduces the
    input to within what the network's error allows (``consistent``; catches inputs that no
    position produces but that the network still maps inside the area). ``residual_rad`` is
    that mismatch per pair, shape (m, n, pairs).
    """

    k: NDArray[np.int64]
    phase_differences_rad: NDArray[np.float64]
    positions_m: NDArray[np.float64]
    in_range: NDArray[np.bool_]
    in_area: NDArray[np.bool_]
    residual_rad: NDArray[np.float64]
    consistent: NDArray[np.bool_]

    @property
    def possible(self) -> NDArray[np.bool_]:
        return self.in_range & self.in_area & self.consistent


def geometry_fingerprint(geometry: Geometry) -> str:
    """The fingerprint a model file of ``geometry`` is named by (``Geometry.fingerprint``)."""
    return geometry.fingerprint()


def area_grid(area: Area, step_m: float, *, cell_centres: bool = False) -> NDArray[np.float64]:
    """Points of a regular grid over the area, shape (n, 2).

    Args:
        area: the rectangle to cover.
        step_m: grid spacing; the last row and column sit on the far edges.
        cell_centres: return the centres of the grid's cells instead, the points farthest
            from every grid point (used as held-out points).
    """
    if not step_m > 0:
        raise GeometryError(f"grid step must be positive, got {step_m} m")
    nx = max(int(round((area.x_max - area.x_min) / step_m)), 1)
    ny = max(int(round((area.y_max - area.y_min) / step_m)), 1)
    xs = np.linspace(area.x_min, area.x_max, nx + 1)
    ys = np.linspace(area.y_min, area.y_max, ny + 1)
    if cell_centres:
        xs = (xs[:-1] + xs[1:]) / 2.0
        ys = (ys[:-1] + ys[1:]) / 2.0
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def network_normalisation(geometry: Geometry, step_m: float) -> dict[str, NDArray[np.float64]]:
    """The inputs' and outputs' normalisation of a network for ``geometry`` (``HyperbolaModel``).

    Every pair's phase difference is mapped from its range over a grid ``step_m`` apart to
    [-1, 1], the area to [-1, 1] in x and y.

    Raises:
        GeometryError: a pair's phase difference is the same over the whole area.
    """
    points = area_grid(geometry.area, step_m)
    dphi = geometry.phase_differences(points[:, 0], points[:, 1])
    lo, hi = dphi.min(axis=0), dphi.max(axis=0)
    if np.any(hi - lo <= 1e-9):
        flat = [geometry.pairs[j] for j in np.flatnonzero(hi - lo <= 1e-9)]
        raise GeometryError(f"antenna pair(s) {flat} show the same phase difference everywhere in the area; move them")
    area = geometry.area
    return dict(
        input_offset=(hi + lo) / 2.0,
        input_scale=2.0 / (hi - lo),
        output_offset=np.array([(area.x_min + area.x_max) / 2.0, (area.y_min + area.y_max) / 2.0]),
        output_scale=np.array([(area.x_max - area.x_min) / 2.0, (area.y_max - area.y_min) / 2.0]),
    )


def max_phase_difference_rad(geometry: Geometry) -> NDArray[np.float64]:
    """The largest |dphi| each pair can show, ``4 pi d_12 / lambda`` ([P2] eq. 6, Fig. 1).

    With the tag plane at another height than the antennas, |d_a - d_b| is still at most the
    spacing (triangle inequality), so the bound holds in 3-D too.
    """
    spacing = np.array([geometry.pair_spacing_m(p) for p in geometry.pairs])
    return 4.0 * np.pi * spacing / geometry.wavelength_m


def phase_difference_candidates(
    dphi_rad: ArrayLike, limit_rad: ArrayLike, period_rad: float = TWO_PI
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Every shift ``dphi + k * period`` a pair's phase difference can take ([P2] II-D).

    For pairs wider than lambda / 2 a measured phase difference is known only modulo 2 pi;
    ``k`` runs over every integer for which some sample stays within ``|dphi| <= limit``.
    Shifts are combined over pairs, and ``k`` is fixed per combination over all samples, so a
    combination applied to an unwrapped series is one possible trajectory.

    Args:
        dphi_rad: phase differences, shape (n, pairs).
        limit_rad: the largest possible |dphi| of every pair, shape (pairs,).
        period_rad: the ambiguity of the phase difference (2 pi; pi for pi-ambiguous readers).

    Returns:
        ``k`` of shape (m, pairs) and the shifted phase differences, shape (m, n, pairs).
    """
    dphi = np.atleast_2d(np.asarray(dphi_rad, dtype=float))
    limit = np.asarray(limit_rad, dtype=float)
    per_pair = []
    for j in range(dphi.shape[1]):
        k_lo = int(np.ceil((-limit[j] - dphi[:, j].max()) / period_rad))
        k_hi = int(np.floor((limit[j] - dphi[:, j].min()) / period_rad))
        per_pair.append(range(k_lo, k_hi + 1))
    k = np.array(list(itertools.product(*per_pair)), dtype=np.int64).reshape(-1, dphi.shape[1])
    return k, dphi[None, :, :] + period_rad * k[:, None, :]


class HyperbolaModel:
    """A trained hyperbola network for one antenna geometry, evaluated with numpy.

    Args:
        weights: one (out, in) matrix per layer, input layer first.
        biases: one vector per layer.
        input_offset, input_scale: ``(dphi - offset) * scale`` is the normalised input.
        output_offset, output_scale: ``out * scale + offset`` is the position in metres.
        geometry: the geometry the network was trained for.
        report: how it was trained, or ``None``.
    """

    def __init__(
        self,
        weights: list[NDArray[np.float32]],
        biases: list[NDArray[np.float32]],
        input_offset: NDArray[np.float64],
        input_scale: NDArray[np.float64],
        output_offset: NDArray[np.float64],
        output_scale: NDArray[np.float64],
        geometry: Geometry,
        report: TrainingReport | None = None,
    ) -> None:
        self.weights = [np.asarray(w, dtype=np.float32) for w in weights]
        self.biases = [np.asarray(b, dtype=np.float32) for b in biases]
        # Evaluated in float64 so that predictions do not depend on the BLAS's float32 paths.
        self._layers64 = [(w.T.astype(float), b.astype(float)) for w, b in zip(self.weights, self.biases)]
        self._layers32 = [(np.ascontiguousarray(w.T), b) for w, b in zip(self.weights, self.biases)]
        self.input_offset = np.asarray(input_offset, dtype=float)
        self.input_scale = np.asarray(input_scale, dtype=float)
        self.output_offset = np.asarray(output_offset, dtype=float)
        self.output_scale = np.asarray(output_scale, dtype=float)
        self._geometry = geometry
        self.report = report
        self._check_shapes()

    @property
    def geometry(self) -> Geometry:
        return self._geometry

    @property
    def fingerprint(self) -> str:
        return geometry_fingerprint(self._geometry)

    def _check_shapes(self) -> None:
        pairs = len(self._geometry.pairs)
        if len(self.weights) != len(self.biases) or not self.weights:
            raise ModelFileError("a model needs one bias vector per weight matrix")
        width = pairs
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                raise ModelFileError(f"layer {i} has shape {w.shape} / {b.shape}, expected (*, {width}) / (*,)")
            width = w.shape[0]
        if width != 2:
            raise ModelFileError(f"the last layer has {width} outputs, expected 2 (x, y)")
        for name, vec, size in (
            ("input_offset", self.input_offset, pairs),
            ("input_scale", self.input_scale, pairs),
            ("output_offset", self.output_offset, 2),
            ("output_scale", self.output_scale, 2),
        ):
            if vec.shape != (size,):
                raise ModelFileError(f"{name} has shape {vec.shape}, expected ({size},)")

    def check_geometry(self, geometry: Geometry) -> None:
        """Raises ``GeometryError`` unless the model was trained for ``geometry``."""
        theirs_fingerprint = geometry_fingerprint(geometry)
        if theirs_fingerprint == self.fingerprint:
            return
        mine, theirs = self._geometry.to_dict(), geometry.to_dict()
        differ = [key for key in mine if key != "name" and mine[key] != theirs.get(key)]
        raise GeometryError(
            f"the hyperbola model was trained for geometry {self._geometry.name!r} "
            f"(fingerprint {self.fingerprint}), not for {geometry.name!r} "
            f"(fingerprint {theirs_fingerprint}); they differ in {', '.join(differ)}. "
            "Train a model for this geometry (fg-rfid train-nn, or nn_init.cache.model_for)"
        )

    def predict(self, dphi_rad: ArrayLike, *, single: bool = False) -> NDArray[np.float64]:
        """Tag positions for unwrapped phase differences, eq. 11.

        Args:
            dphi_rad: phase differences ``phi_a - phi_b`` of every pair, in radians at the
                geometry's frequency, shape (n, pairs).
            single: evaluate the layers in float32, twice as fast, for statistics over dense
                grids (the outputs differ from float64 by about a micrometre).

        Returns:
            Positions ``(x, y)`` in metres in the tag plane, shape (n, 2).
        """
        dphi = np.asarray(dphi_rad, dtype=float)
        pairs = len(self._geometry.pairs)
        if dphi.ndim != 2 or dphi.shape[1] != pairs:
            raise GeometryError(
                f"the model takes phase differences of shape (n, {pairs}), one column per "
                f"antenna pair {list(self._geometry.pairs)}; got shape {dphi.shape}"
            )
        if len(dphi) > PREDICT_CHUNK_ROWS:
            # Row blocks: the hidden layers of a dense grid (721 801 points for 3 x 6 m at 5 mm)
            # would take 1.5 GB at once and run at half the speed; every row's result is the same.
            return np.concatenate([self.predict(dphi[i:i + PREDICT_CHUNK_ROWS], single=single)
                                   for i in range(0, len(dphi), PREDICT_CHUNK_ROWS)])
        layers = self._layers32 if single else self._layers64
        h = ((dphi - self.input_offset) * self.input_scale).astype(layers[0][0].dtype)
        last = len(layers) - 1
        for i, (w_t, b) in enumerate(layers):
            h = h @ w_t + b
            if i < last:
                h = np.maximum(h, 0.0)
        return h.astype(float) * self.output_scale + self.output_offset

    def predict_distance_differences(self, dd_m: ArrayLike) -> NDArray[np.float64]:
        """Positions for distance differences ``d_a - d_b`` in metres, shape (n, pairs).

        Scales by ``4 pi / lambda`` (eq. 7) at the model's frequency, so phase measured on
        another carrier can be used once converted to distance with that carrier's lambda.
        """
        return self.predict(np.asarray(dd_m, dtype=float) * (4.0 * np.pi / self._geometry.wavelength_m))

    def candidates(
        self, dphi_rad: ArrayLike, *, period_rad: float = TWO_PI, margin_m: float = 0.05
    ) -> CandidatePositions:
        """The network's output for every 2 k pi shift of the inputs (section II-D).

        Args:
            dphi_rad: phase differences known modulo ``period_rad``, shape (n, pairs).
            period_rad: their ambiguity (2 pi; pi for pi-ambiguous readers).
            margin_m: the network error allowed for: an output up to this far outside the
                area counts as inside, and an output is consistent when it is, to first order,
                within this distance of a position that produces the input exactly.
        """
        limit = max_phase_difference_rad(self._geometry)
        k, shifted = phase_difference_candidates(dphi_rad, limit, period_rad)
        m, n, pairs = shifted.shape
        flat = shifted.reshape(m * n, pairs)
        positions = self.predict(flat)
        x, y = positions[:, 0], positions[:, 1]
        residual = np.abs(self._geometry.phase_differences(x, y) - flat)
        # An output e metres from a true solution misses the input by about |grad dphi| * e per
        # pair; the 0.01 rad floor covers curvature where the gradient vanishes (pair axes).
        h = 1e-5
        grad_x = self._geometry.phase_differences(x + h, y) - self._geometry.phase_differences(x - h, y)
        grad_y = self._geometry.phase_differences(x, y + h) - self._geometry.phase_differences(x, y - h)
        allowed = np.hypot(grad_x, grad_y) / (2.0 * h) * margin_m + 0.01
        positions = positions.reshape(m, n, 2)
        return CandidatePositions(
            k=k,
            phase_differences_rad=shifted,
            positions_m=positions,
            # The 1e-9 rad slack keeps points on a pair's axis, where |dphi| = limit, in range.
            in_range=np.all(np.abs(shifted) <= limit + 1e-9, axis=2),
            in_area=self._geometry.area.contains(positions[..., 0], positions[..., 1], margin_m),
            residual_rad=residual.reshape(m, n, pairs),
            consistent=np.all(residual <= allowed, axis=1).reshape(m, n),
        )

    def renormalised(self, geometry: Geometry, step_m: float) -> HyperbolaModel:
        """The same weights with ``geometry``'s normalisation (``network_normalisation``): a
        warm start for ``geometry``'s training."""
        return HyperbolaModel(self.weights, self.biases, geometry=geometry, **network_normalisation(geometry, step_m))

    def grid_errors(self, step_m: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Grid points of the area and the model's error ``||A_est - A_real||`` at each (III-A),
        evaluated in float32 (``predict(single=True)``)."""
        points = area_grid(self._geometry.area, step_m)
        dphi = self._geometry.phase_differences(points[:, 0], points[:, 1])
        return points, np.linalg.norm(self.predict(dphi, single=True) - points, axis=1)

    def _arrays(self) -> dict[str, NDArray]:
        arrays: dict[str, NDArray] = {}
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            arrays[f"weight_{i}"] = w
            arrays[f"bias_{i}"] = b
        arrays.update(
            input_offset=self.input_offset,
            input_scale=self.input_scale,
            output_offset=self.output_offset,
            output_scale=self.output_scale,
        )
        return arrays

    def save(self, path: str | Path) -> Path:
        """Writes the model to ``path`` (``.npz``), atomically; returns the path."""
        path = Path(path)
        arrays = self._arrays()
        meta = {
            "format": MODEL_FORMAT,
            "layers": len(self.weights),
            "geometry": self._geometry.to_dict(),
            "fingerprint": self.fingerprint,
            "report": None if self.report is None else self.report.to_json(),
        }
        meta["sha256"] = _digest(arrays, meta)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, meta=np.array(json.dumps(meta)), **arrays)
        path.parent.mkdir(parents=True, exist_ok=True)
        # Written beside the target and renamed over it (atomic on POSIX and Windows), so a
        # reader, a crash or a Ctrl-C sees the previous file or the whole new one; the data is
        # flushed to disk before the rename, else a power cut could rename an empty file in.
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            with open(tmp, "wb") as handle:
                handle.write(buffer.getvalue())
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | Path) -> HyperbolaModel:
        """Reads a model written by ``save`` and checks its integrity.

        Raises:
            ModelFileError: the file is missing, not a model, or its arrays, geometry or
                fingerprint do not match what was saved.
        """
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as npz:
                files = {name: npz[name] for name in npz.files}
        except FileNotFoundError:
            raise ModelFileError(f"no model file at {path}") from None
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise ModelFileError(f"{path} is not a readable .npz model file: {exc}") from None
        try:
            meta = json.loads(str(files.pop("meta")))
        except (KeyError, json.JSONDecodeError):
            raise ModelFileError(f"{path} has no valid 'meta' record: not a hyperbola model") from None
        if meta.get("format") != MODEL_FORMAT:
            raise ModelFileError(f"{path} has format {meta.get('format')!r}, expected {MODEL_FORMAT!r}")
        if _digest(files, meta) != meta.get("sha256"):
            raise ModelFileError(f"{path} is corrupt: its contents do not match the checksum saved with them; retrain it")
        try:
            geometry = Geometry.from_dict(meta["geometry"])
        except (KeyError, GeometryError) as exc:
            raise ModelFileError(f"{path} holds no valid geometry: {exc}") from None
        if geometry_fingerprint(geometry) != meta.get("fingerprint"):
            raise ModelFileError(
                f"{path} was written for fingerprint {meta.get('fingerprint')}, but its geometry now "
                f"has fingerprint {geometry_fingerprint(geometry)} (another fg_rfid version?); retrain it"
            )
        layers = int(meta["layers"])
        try:
            return cls(
                weights=[files[f"weight_{i}"] for i in range(layers)],
                biases=[files[f"bias_{i}"] for i in range(layers)],
                input_offset=files["input_offset"],
                input_scale=files["input_scale"],
                output_offset=files["output_offset"],
                output_scale=files["output_scale"],
                geometry=geometry,
                report=None if meta.get("report") is None else TrainingReport.from_json(meta["report"]),
            )
        except KeyError as exc:
            raise ModelFileError(f"{path} lacks array {exc.args[0]!r}") from None


def _digest(arrays: dict[str, NDArray], meta: dict) -> str:
    """SHA-256 over the metadata (but its own checksum) and the arrays' names, types and bytes."""
    sha = hashlib.sha256()
    sha.update(json.dumps({k: v for k, v in meta.items() if k != "sha256"}, sort_keys=True).encode())
    for name in sorted(arrays):
        array = np.ascontiguousarray(arrays[name])
        sha.update(f"{name}|{array.dtype.str}|{array.shape}|".encode())
        sha.update(array.tobytes())
    return sha.hexdigest()
