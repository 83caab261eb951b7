"""A platform's calibration from one drive past tags of known position (``fg-rfid calibrate-platform``).

A recording says where the antennas were, not how well the estimator's own covariance or the
phase's height can be trusted on that platform, nor how its antennas hear a tag at each
elevation. Those are constants of the platform (its antennas, their mounting, the reader, the
kind of place it drives through), measured here on one drive past tags whose positions are
known, and applied to other drives of the same platform (``fg-rfid locate --platform``):

- the estimator setting (one of :data:`SETTINGS`): the one with the lowest median 2-D error
  on the known tags;
- ``systematic_sigma_m``: the error the phase residuals do not show (antenna offsets, the
  trajectory's own error, multipath correlated over a whole pass), the smallest that puts
  68.3 % of the known tags inside their 1-sigma ellipse;
- ``height_systematic_sigma_m``: the same for the phase's height (68.3 % within 1 sigma_z);
- the RSSI against elevation (``fg_rfid.known_trajectory.rssi_height``) fitted on the known
  tags at their known positions, its azimuth window (:data:`RSSI_WINDOWS_DEG`) the one whose
  heights, fused with the phase's, have the lowest median error.

The systematic sigmas only widen the covariance (the fits do not depend on them), so they are
calibrated on the phase-only fits of the chosen setting; the comparison
``comparisons/known_trajectory_robot.py`` calibrates on one drive through
:func:`calibrate_from_fits` and reports on the other.

The calibration is saved as JSON (:meth:`PlatformCalibration.save`, versioned by
:data:`CALIBRATION_VERSION`); known positions are read by :func:`load_known_positions`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from fg_rfid.errors import CalibrationFileError, EstimationError, GeometryError
from fg_rfid.known_trajectory.locate import locate_all_tags
from fg_rfid.known_trajectory.looks import usable_reads
from fg_rfid.known_trajectory.options import KnownTrajectoryOptions
from fg_rfid.known_trajectory.rssi_height import RssiHeightModel, calibrate, fuse_height
from fg_rfid.known_trajectory.track import AntennaTrack
from fg_rfid.options import with_overrides
from fg_rfid.recording import Recording, Setup, TagReads, open_recording

FloatArray = NDArray[np.float64]

#: Version of the JSON a calibration is saved as; a file of another version is refused.
CALIBRATION_VERSION = 1
#: What the JSON file says it is.
CALIBRATION_KIND = "fg_rfid.platform_calibration"

#: The estimator settings a calibration chooses from; everything else is the package default.
#: Coarse knots and one noise iteration: the robot drives read each tag ~1.5 times a second,
#: too sparsely for 2 cm multipath knots to add anything but time.
SETTINGS: dict[str, KnownTrajectoryOptions] = {
    "beam 70 deg": KnownTrajectoryOptions(multipath=False, knot_spacing_m=0.1, noise_iterations=1),
    "beam 50 deg": KnownTrajectoryOptions(multipath=False, knot_spacing_m=0.1, noise_iterations=1, beam_half_width_deg=50.0),
    "beam 50 deg, multipath": KnownTrajectoryOptions(knot_spacing_m=0.1, noise_iterations=1, beam_half_width_deg=50.0),
}

#: Horizontal windows around boresight the RSSI height may use; the calibration picks one.
RSSI_WINDOWS_DEG = (15.0, 30.0, 45.0)

#: Inside the 1-sigma ellipse of a 2-D Gaussian: 68.3 % if sigma were right.
INSIDE_1SIGMA = float(chi2.ppf(0.682689, 2))
#: The coverage the systematic sigmas are calibrated to.
COVERAGE = 0.683

#: Fewer known tags located than this and nothing is calibrated (a percentile of a handful).
MIN_KNOWN_TAGS = 5

KnownPositions = dict[str, FloatArray]


@dataclass(frozen=True)
class KnownTagFit:
    """One known tag's phase-only solution: what the calibration measures its errors on.

    Attributes:
        epc: the tag.
        truth: its known position ``(3,)``.
        position: the estimate ``(3,)`` (the height NaN where it was not estimated).
        covariance: ``(3, 3)``, the estimator's own, without any systematic sigma.
    """

    epc: str
    truth: FloatArray
    position: FloatArray
    covariance: FloatArray

    @property
    def error_m(self) -> float:
        return float(np.hypot(*(self.position[:2] - self.truth[:2])))

    def mahalanobis2(self, systematic_m: float = 0.0) -> float:
        """Squared 2-D Mahalanobis distance of the truth, ``systematic_m`` added in each axis."""
        e = self.position[:2] - self.truth[:2]
        return float(e @ np.linalg.solve(self.covariance[:2, :2] + systematic_m**2 * np.eye(2), e))

    def height_inside(self, systematic_m: float = 0.0) -> bool:
        """The true height within 1 sigma_z, ``systematic_m`` added to sigma_z."""
        return bool(abs(self.position[2] - self.truth[2]) <= np.sqrt(self.covariance[2, 2] + systematic_m**2))


def inside_fraction(fits: Sequence[KnownTagFit], systematic_m: float) -> float:
    """Tags whose truth lies inside the 1-sigma ellipse once ``systematic_m`` is added in each axis."""
    return float(np.mean([f.mahalanobis2(systematic_m) <= INSIDE_1SIGMA for f in fits]))


def inside_fraction_z(fits: Sequence[KnownTagFit], systematic_m: float = 0.0) -> float:
    """Tags whose true height lies within 1 sigma_z (``systematic_m`` added to it)."""
    return float(np.mean([f.height_inside(systematic_m) for f in fits]))


def _covering_sigma(inside: Callable[[float], float]) -> float:
    """The smallest systematic sigma with ``inside(sigma) >=`` :data:`COVERAGE` (bisection)."""
    lo, hi = 0.0, 2.0
    if inside(lo) >= COVERAGE:
        return lo
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if inside(mid) < COVERAGE else (lo, mid)
    return hi


def calibrate_systematic(fits: Sequence[KnownTagFit]) -> float:
    """The ``systematic_sigma_m`` that puts 68.3 % of these tags inside their 1-sigma ellipse.

    The fits do not depend on it (it only widens the covariance), so choosing it on a drive's
    fits is the same as re-running that drive with it.
    """
    return _covering_sigma(lambda sigma: inside_fraction(fits, sigma))


def calibrate_height_systematic(fits: Sequence[KnownTagFit]) -> float:
    """The ``height_systematic_sigma_m`` that puts 68.3 % of these tags' phase-only heights
    within 1 sigma_z."""
    return _covering_sigma(lambda sigma: inside_fraction_z(fits, sigma))


TrackedTag = tuple[TagReads, AntennaTrack, FloatArray]


def calibrate_rssi_height(tags: Mapping[str, TrackedTag], fits: Sequence[KnownTagFit], systematic_m: float,
                          height_systematic_m: float) -> tuple[RssiHeightModel, dict[float, float]]:
    """The platform's RSSI against elevation from tags at their known positions, its window
    (:data:`RSSI_WINDOWS_DEG`) the one whose fused heights, on these phase-only fits, have the
    lowest median error.

    Returns:
        The model, and each window's median height error (m).

    Raises:
        EstimationError: fewer than two antenna ports read the tags near boresight.
    """
    systematic = np.diag([systematic_m**2, systematic_m**2, height_systematic_m**2])
    models, medians = {}, {}
    for window in RSSI_WINDOWS_DEG:
        models[window] = calibrate(list(tags.values()), window_deg=window)
        errors = []
        for fit in fits:
            if fit.epc in tags:
                r, track, xyz = tags[fit.epc]
                fused, _ = fuse_height(models[window], r, track, fit.position, fit.covariance + systematic)
                errors.append(abs(fused[2] - xyz[2]))
        medians[window] = float(np.median(errors))
    return models[min(medians, key=medians.__getitem__)], medians


def tracked_tags(reads: TagReads, poses: Any, setup: Setup, known: Mapping[str, FloatArray]) -> dict[str, TrackedTag]:
    """Each known tag's reads put against their antenna, with its known position; tags never
    read within the trajectory are left out."""
    tags = {}
    for epc, xyz in sorted(known.items()):
        try:
            r, track = usable_reads(reads.select(reads.epc == epc), poses, setup.antennas)
        except EstimationError:
            continue
        tags[epc] = (r, track, np.asarray(xyz, dtype=float))
    return tags


@dataclass(frozen=True)
class PlatformCalibration:
    """What one drive past known tags tells of a platform (see the module docstring).

    Attributes:
        setting: the chosen name of :data:`SETTINGS`.
        estimator: that setting's :class:`KnownTrajectoryOptions` fields that differ from the
            defaults (saved with the calibration: the sigmas were measured with it).
        ports: the antenna ports of the platform.
        systematic_sigma_m: see :class:`KnownTrajectoryOptions`.
        height_systematic_sigma_m: see :class:`KnownTrajectoryOptions`.
        rssi_height: the RSSI against elevation, with its window.
        known_tags: the known tags located on the calibration drive.
        setting_medians_m: each setting's median 2-D error on the known tags.
        window_medians_m: each RSSI window's median height error on the known tags.
        source: the calibration drive's file name.
    """

    setting: str
    estimator: dict[str, Any]
    ports: tuple[int, ...]
    systematic_sigma_m: float
    height_systematic_sigma_m: float
    rssi_height: RssiHeightModel
    known_tags: int
    setting_medians_m: dict[str, float] = field(default_factory=dict)
    window_medians_m: dict[float, float] = field(default_factory=dict)
    source: str = ""

    def options(self, setup: Setup | None = None) -> KnownTrajectoryOptions:
        """The estimator settings with this calibration; ``setup`` (the recording's) is checked
        to have every port the calibration was made with.

        Raises:
            GeometryError: the recording lacks a port of the calibration.
        """
        if setup is not None:
            present = {int(a["port"]) for a in setup.antennas or [] if "port" in a}
            missing = sorted(set(self.ports) - present)
            if missing:
                raise GeometryError(
                    f"the platform calibration is for antenna ports {', '.join(map(str, self.ports))}, "
                    f"but the recording's setup has no port {', '.join(map(str, missing))} "
                    f"(its ports: {', '.join(map(str, sorted(present))) or 'none'}): calibrate this platform on one of its own drives"
                )
        base = with_overrides(KnownTrajectoryOptions, None, self.estimator, "known-trajectory", CalibrationFileError)
        return replace(base, systematic_sigma_m=self.systematic_sigma_m,
                       height_systematic_sigma_m=self.height_systematic_sigma_m, rssi_height=self.rssi_height)

    def to_json(self) -> dict[str, Any]:
        m = self.rssi_height
        return {
            "kind": CALIBRATION_KIND,
            "version": CALIBRATION_VERSION,
            "source": self.source,
            "setting": self.setting,
            "estimator": self.estimator,
            "ports": list(self.ports),
            "systematic_sigma_m": self.systematic_sigma_m,
            "height_systematic_sigma_m": self.height_systematic_sigma_m,
            "rssi_height": {
                "port_gain_db": {str(p): g for p, g in m.port_gain_db},
                "elevation_curvature_db": m.elevation_curvature_db,
                "tilt_rad": m.tilt_rad,
                "sigma_db": m.sigma_db,
                "window_deg": m.window_deg,
            },
            "known_tags": self.known_tags,
            "setting_medians_m": self.setting_medians_m,
            "window_medians_m": {f"{w:g}": v for w, v in self.window_medians_m.items()},
        }

    @classmethod
    def from_json(cls, document: Any, where: str = "the platform calibration") -> PlatformCalibration:
        """Raises: CalibrationFileError: not a calibration of this version, or a field is
        missing or of the wrong type."""
        if not isinstance(document, dict) or document.get("kind") != CALIBRATION_KIND:
            raise CalibrationFileError(f"{where} is not a platform calibration (written by fg-rfid calibrate-platform)")
        if document.get("version") != CALIBRATION_VERSION:
            raise CalibrationFileError(
                f"{where} is a platform calibration of version {document.get('version')!r}; this fg-rfid reads "
                f"version {CALIBRATION_VERSION}: calibrate again with fg-rfid calibrate-platform"
            )
        try:
            m = document["rssi_height"]
            model = RssiHeightModel(
                port_gain_db=tuple((int(p), _number(g)) for p, g in m["port_gain_db"].items()),
                elevation_curvature_db=_number(m["elevation_curvature_db"]),
                tilt_rad=_number(m["tilt_rad"]),
                sigma_db=_positive(m["sigma_db"]),
                window_deg=_positive(m["window_deg"]),
            )
            estimator = document["estimator"]
            if not isinstance(estimator, dict):
                raise TypeError("estimator is not an object")
            calibration = cls(
                setting=str(document["setting"]),
                estimator=_decode_options(estimator),
                ports=tuple(int(p) for p in document["ports"]),
                systematic_sigma_m=_non_negative(document["systematic_sigma_m"]),
                height_systematic_sigma_m=_non_negative(document["height_systematic_sigma_m"]),
                rssi_height=model,
                known_tags=int(document["known_tags"]),
                setting_medians_m={str(k): _number(v) for k, v in document.get("setting_medians_m", {}).items()},
                window_medians_m={float(k): _number(v) for k, v in document.get("window_medians_m", {}).items()},
                source=str(document.get("source", "")),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise CalibrationFileError(f"{where} is damaged or incomplete: {type(exc).__name__}: {exc}") from None
        if len(model.ports) < 2 or set(model.ports) != set(calibration.ports):
            raise CalibrationFileError(f"{where} is damaged: its RSSI model's ports {model.ports} are not its ports {list(calibration.ports)}")
        calibration.options()  # an unknown estimator option is refused now, not at the first locate
        return calibration

    def save(self, path: str | os.PathLike[str]) -> None:
        """Raises: CalibrationFileError: the file cannot be written."""
        try:
            Path(path).write_text(json.dumps(self.to_json(), indent=1, allow_nan=False) + "\n")
        except OSError as exc:
            raise CalibrationFileError(f"cannot write the platform calibration {path}: {exc.strerror}") from None

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> PlatformCalibration:
        """Raises: CalibrationFileError: missing, not JSON, or not a calibration of this version."""
        return cls.from_json(_read_json(path, "platform calibration"), str(path))


def _number(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ValueError(f"{value!r} is not a finite number")
    return float(value)


def _non_negative(value: Any) -> float:
    number = _number(value)
    if number < 0:
        raise ValueError(f"{value!r} is negative")
    return number


def _positive(value: Any) -> float:
    number = _number(value)
    if number <= 0:
        raise ValueError(f"{value!r} is not positive")
    return number


def _encode_options(options: KnownTrajectoryOptions) -> dict[str, Any]:
    """The fields of ``options`` that differ from the defaults, as JSON values."""
    default = KnownTrajectoryOptions()
    out = {}
    for f in fields(KnownTrajectoryOptions):
        value = getattr(options, f.name)
        if value != getattr(default, f.name):
            out[f.name] = value.value if isinstance(value, Enum) else list(value) if isinstance(value, tuple) else value
    return out


def _decode_options(estimator: dict[str, Any]) -> dict[str, Any]:
    """The inverse of :func:`_encode_options` (a tuple field from its list, an enum from its
    value); an unknown name is passed on for ``with_overrides`` to refuse.

    Raises:
        ValueError: a value not of its field's kind.
    """
    default = KnownTrajectoryOptions()
    out = {}
    for name, value in estimator.items():
        current = getattr(default, name, None)
        if isinstance(current, tuple):
            value = tuple(_number(v) for v in value)
        elif isinstance(current, Enum):
            value = type(current)(value)
        elif isinstance(current, bool) and not isinstance(value, bool):
            raise ValueError(f"estimator option {name} is {value!r}, not true or false")
        elif isinstance(current, (int, float)) and not isinstance(current, bool):
            value = _number(value)
            if isinstance(current, int):
                if value != int(value):
                    raise ValueError(f"estimator option {name} is {value!r}, not a whole number")
                value = int(value)
        out[name] = value
    return out


def _read_json(path: str | os.PathLike[str], what: str) -> Any:
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise CalibrationFileError(f"{what} file {path} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationFileError(f"cannot read the {what} file {path}: {exc}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise CalibrationFileError(f"{what} file {path} is not JSON: {exc.msg} (line {exc.lineno})") from None


def _position(value: Any, where: str) -> FloatArray:
    if isinstance(value, dict):
        value = [value.get(axis) for axis in ("x", "y", "z")]
    try:
        xyz = np.array([_number(v) for v in value], dtype=float)
    except (TypeError, ValueError) as exc:
        raise CalibrationFileError(f"{where}: a position needs three finite numbers x, y, z ({exc})") from None
    if xyz.shape != (3,):
        raise CalibrationFileError(f"{where}: a position needs three numbers x, y, z, got {len(xyz)}")
    return xyz


def known_positions(document: Any, where: str, recording_name: str | None = None) -> KnownPositions:
    """Known tag positions from ``{"EPC": [x, y, z]}``, a list of ``{"epc", "x", "y", "z"}``
    (the setup's ``reference_tags``), or ``{"recording.mcap": {"EPC": [x, y, z]}}`` (the robot
    data's ``truth.json``: the entry named ``recording_name`` if there is one, else every
    entry, which must agree where they name the same tag).

    Raises:
        CalibrationFileError: none of these forms, or an entry without three numbers.
    """
    if isinstance(document, list):
        out: KnownPositions = {}
        for i, entry in enumerate(document):
            if not isinstance(entry, dict) or not isinstance(entry.get("epc"), str):
                raise CalibrationFileError(f"{where}: entry {i} is not an object with an \"epc\"")
            out[entry["epc"]] = _position(entry, f"{where}, {entry['epc']}")
        return out
    if not isinstance(document, dict) or not document:
        raise CalibrationFileError(f"{where}: known positions are {{\"EPC\": [x, y, z]}} or a list of {{\"epc\", \"x\", \"y\", \"z\"}}")
    if all(isinstance(v, dict) and "epc" not in v and "x" not in v for v in document.values()):
        if recording_name is not None and recording_name in document:
            return known_positions(document[recording_name], f"{where}, {recording_name}")
        merged: KnownPositions = {}
        for name, entry in document.items():
            for epc, xyz in known_positions(entry, f"{where}, {name}").items():
                if epc in merged and not np.allclose(merged[epc], xyz, atol=1e-3):
                    raise CalibrationFileError(
                        f"{where}: {epc} is at {merged[epc].tolist()} in one entry and {xyz.tolist()} in {name}: "
                        "give the positions of this drive alone"
                    )
                merged[epc] = xyz
        return merged
    return {str(epc): _position(xyz, f"{where}, {epc}") for epc, xyz in document.items()}


def load_known_positions(path: str | os.PathLike[str], recording_name: str | None = None) -> KnownPositions:
    """:func:`known_positions` of a JSON file.

    Raises:
        CalibrationFileError: missing, not JSON, or not of one of the forms.
    """
    return known_positions(_read_json(path, "known positions"), str(path), recording_name)


def calibrate_from_fits(fits: Mapping[str, Sequence[KnownTagFit]], tags: Mapping[str, TrackedTag],
                        ports: Sequence[int], settings: Mapping[str, KnownTrajectoryOptions] = SETTINGS,
                        source: str = "") -> PlatformCalibration:
    """The calibration from each setting's phase-only fits of the known tags (see the module
    docstring).

    Args:
        fits: each setting's fits (the tags it located), by the names of ``settings``.
        tags: the known tags' reads against their antennas, with their positions.
        ports: the platform's antenna ports.
        settings: the settings the fits were made with.
        source: the calibration drive's name, kept in the calibration.

    Raises:
        EstimationError: fewer than :data:`MIN_KNOWN_TAGS` tags located, the height not
            estimated (antennas at one height), or fewer than two ports heard near boresight.
    """
    medians = {}
    for name, located in fits.items():
        if len(located) < MIN_KNOWN_TAGS:
            raise EstimationError(
                f"only {len(located)} of the {len(tags)} known tags could be located with the setting {name!r}: "
                f"a calibration needs at least {MIN_KNOWN_TAGS}"
            )
        medians[name] = float(np.median([f.error_m for f in located]))
    setting = min(medians, key=medians.__getitem__)
    chosen = fits[setting]
    if not all(np.isfinite(f.position[2]) for f in chosen):
        raise EstimationError(
            "the tags' height was not estimated (the antennas do not span enough height): "
            "the platform's RSSI against elevation needs antennas at several heights"
        )
    systematic, height_systematic = calibrate_systematic(chosen), calibrate_height_systematic(chosen)
    model, window_medians = calibrate_rssi_height(tags, chosen, systematic, height_systematic)
    return PlatformCalibration(
        setting=setting,
        estimator=_encode_options(settings[setting]),
        ports=tuple(int(p) for p in ports),
        systematic_sigma_m=systematic,
        height_systematic_sigma_m=height_systematic,
        rssi_height=model,
        known_tags=len(chosen),
        setting_medians_m=medians,
        window_medians_m=window_medians,
        source=source,
    )


def _reference_positions(setup: Setup, where: str) -> KnownPositions:
    if not setup.reference_tags:
        raise CalibrationFileError(
            f"{where} has no reference_tags in its setup: give the known tag positions with --known KNOWN.json"
        )
    return known_positions(setup.reference_tags, f"{where}'s reference_tags")


def calibrate_platform(recording_or_path: Recording | str | os.PathLike[str], known: Mapping[str, Any] | None = None,
                       settings: Mapping[str, KnownTrajectoryOptions] = SETTINGS) -> PlatformCalibration:
    """Calibrates a platform on one drive past tags of known position (``fg-rfid calibrate-platform``).

    Args:
        recording_or_path: a known_trajectory recording of several antennas on one platform
            (``fg-rfid merge-platform``), or its path.
        known: ``{epc: (x, y, z)}`` of the tags whose positions are known; default the setup's
            ``reference_tags``.
        settings: the estimator settings to choose from.

    Raises:
        RecordingError: not a known_trajectory recording.
        CalibrationFileError: no known positions (neither given nor in the setup).
        EstimationError: fewer than two antenna ports, too few known tags read, or the height
            or the RSSI cannot be calibrated.
    """
    recording = recording_or_path if isinstance(recording_or_path, Recording) else open_recording(recording_or_path)
    recording.require_mode("known_trajectory")
    setup = recording.setup
    name = os.path.basename(str(recording.path))
    positions = _reference_positions(setup, name) if known is None else {
        str(epc): _position(xyz, f"known position of {epc}") for epc, xyz in known.items()
    }
    ports = sorted({int(a["port"]) for a in setup.antennas or [] if "port" in a})
    if len(ports) < 2:
        raise EstimationError(
            f"{name}'s setup has {len(ports)} antenna port(s): a platform calibration needs several antennas at "
            "different heights on one platform (fg-rfid merge-platform merges the recordings of one drive, one per antenna)"
        )
    reads, poses = recording.reads(), recording.device_poses()
    # EPCs are hex: a list of known positions may spell them in the other case than the reader.
    read = {epc.lower(): epc for epc in np.unique(reads.epc).tolist()}
    positions = {read[epc.lower()]: xyz for epc, xyz in positions.items() if epc.lower() in read}
    if len(positions) < MIN_KNOWN_TAGS:
        raise EstimationError(
            f"{name} reads {len(positions)} of the tags of known position: a calibration needs at least {MIN_KNOWN_TAGS}"
        )
    fits = {}
    for setting, options in settings.items():
        located = locate_all_tags(recording, options=options, epcs=sorted(positions)).targets
        fits[setting] = [
            KnownTagFit(t.epc, positions[t.epc], np.append(t.fit.position, np.nan)[:3], _padded(t.fit.covariance))
            for t in located if t.fit is not None
        ]
    return calibrate_from_fits(fits, tracked_tags(reads, poses, setup, positions), ports, settings, name)


def _padded(covariance: FloatArray) -> FloatArray:
    """A 2x2 covariance (the height not estimated) as 3x3 with NaN for the height."""
    out = np.full((3, 3), np.nan)
    n = covariance.shape[0]
    out[:n, :n] = covariance
    return out
