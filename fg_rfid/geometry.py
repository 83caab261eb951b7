"""Antenna geometry of a fixed installation: where the antennas are, which form pairs, the area.

Shared by the simulator, the fixed-antenna estimators and the hyperbola network (``nn_init``),
so it lives in the library. A geometry is what a hyperbola network is trained for, so it
carries a fingerprint: a model saved with one geometry refuses to be applied to another
(``GeometryError``).

TOML layout::

    frequency_hz = 866.9e6
    tag_height_m = 1.0
    pairs = [[1, 2], [3, 4]]
    [area]
    x_min = 0.0
    x_max = 3.0
    y_min = 0.0
    y_max = 6.0
    [[antennas]]
    port = 1
    x = 0.5
    y = 0.0
    z = 1.0
    ...
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import GeometryError
from fg_rfid.signal import wavelength_m

DEFAULT_FREQUENCY_HZ = 866.9e6
#: Spacing of the two antennas of a pair in the built-in arrangements: below lambda / 2 at every
#: UHF RFID carrier (lambda / 2 is 0.162 m at 927.25 MHz), as the paper requires.
PAIR_SPACING_M = 0.15


@dataclass(frozen=True)
class Area:
    """The rectangle (in the tag's plane) where the tag can be."""

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    def contains(self, x: NDArray[np.float64], y: NDArray[np.float64], margin_m: float = 0.0):
        """Whether points lie inside the area grown by ``margin_m`` on every side."""
        return (
            (x >= self.x_min - margin_m)
            & (x <= self.x_max + margin_m)
            & (y >= self.y_min - margin_m)
            & (y <= self.y_max + margin_m)
        )

    def to_dict(self) -> dict[str, float]:
        return {"x_min": self.x_min, "x_max": self.x_max, "y_min": self.y_min, "y_max": self.y_max}


@dataclass(frozen=True)
class Geometry:
    """Antennas (port -> position in metres), antenna pairs, area, tag plane and frequency."""

    antennas: dict[int, tuple[float, float, float]]
    pairs: tuple[tuple[int, int], ...]
    area: Area
    tag_height_m: float
    frequency_hz: float = DEFAULT_FREQUENCY_HZ
    name: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        if len(self.pairs) < 2:
            raise GeometryError("a geometry needs at least two antenna pairs")
        for a, b in self.pairs:
            for port in (a, b):
                if port not in self.antennas:
                    raise GeometryError(f"antenna pair ({a}, {b}) names port {port}, which has no position")
            if a == b:
                raise GeometryError(f"antenna pair ({a}, {b}) pairs a port with itself")
        if not (self.area.x_min < self.area.x_max and self.area.y_min < self.area.y_max):
            raise GeometryError("area must have x_min < x_max and y_min < y_max")
        if not 840e6 <= self.frequency_hz <= 960e6:
            raise GeometryError(f"frequency {self.frequency_hz} Hz is outside 840-960 MHz")

    @property
    def wavelength_m(self) -> float:
        return float(wavelength_m(self.frequency_hz))

    def antenna_position(self, port: int) -> NDArray[np.float64]:
        return np.asarray(self.antennas[port], dtype=float)

    def pair_spacing_m(self, pair: tuple[int, int]) -> float:
        a, b = pair
        return float(np.linalg.norm(self.antenna_position(a) - self.antenna_position(b)))

    def distance_differences(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``d_a - d_b`` for every pair at tag positions ``(x, y)`` on the tag plane: shape (n, pairs).

        3-D distances, so antennas at other heights than the tag give the cut of a 3-D
        hyperboloid with the tag's plane ([P2] section II-D).
        """
        pts = np.stack([np.ravel(x), np.ravel(y), np.full(np.size(x), self.tag_height_m)], axis=1)
        out = np.empty((pts.shape[0], len(self.pairs)))
        for k, (a, b) in enumerate(self.pairs):
            da = np.linalg.norm(pts - self.antenna_position(a), axis=1)
            db = np.linalg.norm(pts - self.antenna_position(b), axis=1)
            out[:, k] = da - db
        return out

    def phase_differences(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Theoretical unwrapped phase differences ``4 pi (d_a - d_b) / lambda`` ([P2] eq. 7)."""
        return 4.0 * np.pi / self.wavelength_m * self.distance_differences(x, y)

    def to_dict(self) -> dict:
        """Plain JSON types; every number a float (so ``0`` and ``0.0`` fingerprint alike)."""
        return {
            "name": self.name,
            "frequency_hz": float(self.frequency_hz),
            "tag_height_m": float(self.tag_height_m),
            "pairs": [[int(a), int(b)] for a, b in self.pairs],
            "area": {k: float(v) for k, v in self.area.to_dict().items()},
            "antennas": [
                {"port": int(port), "x": float(pos[0]), "y": float(pos[1]), "z": float(pos[2])}
                for port, pos in sorted(self.antennas.items())
            ],
        }

    @classmethod
    def from_dict(cls, data: dict) -> Geometry:
        try:
            antennas = {
                int(a["port"]): (float(a["x"]), float(a["y"]), float(a.get("z", 0.0)))
                for a in data["antennas"]
            }
            pairs = tuple((int(p[0]), int(p[1])) for p in data["pairs"])
            area = Area(**{k: float(data["area"][k]) for k in ("x_min", "x_max", "y_min", "y_max")})
            return cls(
                antennas=antennas,
                pairs=pairs,
                area=area,
                tag_height_m=float(data.get("tag_height_m", 0.0)),
                frequency_hz=float(data.get("frequency_hz", DEFAULT_FREQUENCY_HZ)),
                name=str(data.get("name", "custom")),
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise GeometryError(f"geometry is incomplete or malformed: {exc!r}") from None

    def fingerprint(self) -> str:
        """A short hash of everything a trained model depends on (not the name)."""
        data = self.to_dict()
        data.pop("name")
        text = json.dumps(data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_geometry(path: str | Path) -> Geometry:
    """Reads a geometry from a TOML (or JSON) file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise GeometryError(f"cannot read geometry file {path}: {exc.strerror}") from None
    try:
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise GeometryError(f"{path} is not valid {'JSON' if path.suffix == '.json' else 'TOML'}: {exc}") from None
    data.setdefault("name", path.stem)
    return Geometry.from_dict(data)


def geometry_from_setup(setup: dict[str, str], frequency_hz: float | None = None) -> Geometry:
    """The geometry of a fixed-mode recording's ``fg_rfid.setup`` metadata (docs/contract.md section 2)."""
    try:
        data = {
            "antennas": json.loads(setup["antennas"]),
            "pairs": json.loads(setup["antenna_pairs"]),
            "area": json.loads(setup["area"]),
            "tag_height_m": float(setup.get("tag_height_m", "0") or 0.0),
        }
    except KeyError as exc:
        raise GeometryError(f"the recording's setup has no {exc.args[0]!r}: fixed mode needs antennas, antenna_pairs and area") from None
    except json.JSONDecodeError as exc:
        raise GeometryError(f"the recording's setup holds malformed JSON: {exc}") from None
    if frequency_hz is not None:
        data["frequency_hz"] = frequency_hz
    data["name"] = setup.get("geometry_name", "recording")
    return Geometry.from_dict(data)


def _pair(center: tuple[float, float], axis_deg: float, z: float) -> list[tuple[float, float, float]]:
    """Two antennas PAIR_SPACING_M apart, centred at ``center`` along direction ``axis_deg``."""
    ux, uy = np.cos(np.radians(axis_deg)), np.sin(np.radians(axis_deg))
    h = PAIR_SPACING_M / 2.0
    cx, cy = center
    return [(cx - h * ux, cy - h * uy, z), (cx + h * ux, cy + h * uy, z)]


#: The built-in arrangements of [P2] Fig. 8 (:func:`arrangement`).
ARRANGEMENTS = ("A", "B", "C", "D")


def geometry_named(name_or_path: str | Path) -> Geometry:
    """An installation by name: one of :data:`ARRANGEMENTS` (any case), else a geometry file.

    Raises:
        GeometryError: the file cannot be read or is not a geometry.
    """
    text = str(name_or_path)
    return arrangement(text) if text.upper() in ARRANGEMENTS else load_geometry(text)


def arrangement(name: str, antenna_height_m: float = 1.0, tag_height_m: float = 1.0) -> Geometry:
    """One of the four arrangements of [P2] Fig. 8, in its 3 x 6 m area.

    The area is x in [0, 3], y in [0, 6]; the antennas stand on the wall y = 0 or at its
    corners, pairs 0.15 m apart (below lambda / 2):

    - ``A``: three antennas in a line forming two pairs (the middle one shared);
    - ``B``: four antennas in a line, two pairs;
    - ``C``: two pairs perpendicular to each other;
    - ``D``: two pairs at a non-perpendicular angle (the paper's choice: its hyperbolas never
      cross at shallow angles in the area).

    A pair's phase difference is symmetric about the line through its two antennas, so where
    that line crosses the area, mirrored points ("twins") give the same phase differences and no
    network can tell them apart ([P2] section II-B, needs a 1-to-1 map). In ``D`` both axes
    therefore point out of the area: pairs centred 0.3 m from the corners of the wall, at 150
    and 30 degrees. (Axes at 30 and 150 degrees, pointing into the room, would leave 28 % of
    the area with twins and double the median position error per read.)
    """
    z = antenna_height_m
    key = name.upper()
    if key == "A":
        s = PAIR_SPACING_M
        ants = [(1.5 - s, 0.0, z), (1.5, 0.0, z), (1.5 + s, 0.0, z)]
        pairs = ((1, 2), (2, 3))
    elif key == "B":
        ants = _pair((0.9, 0.0), 0.0, z) + _pair((2.1, 0.0), 0.0, z)
        pairs = ((1, 2), (3, 4))
    elif key == "C":
        ants = _pair((0.6, 0.0), 0.0, z) + _pair((0.0, 0.6), 90.0, z)
        pairs = ((1, 2), (3, 4))
    elif key == "D":
        ants = _pair((0.3, 0.0), 150.0, z) + _pair((2.7, 0.0), 30.0, z)
        pairs = ((1, 2), (3, 4))
    else:
        raise GeometryError(f"unknown arrangement {name!r}: use A, B, C or D")
    return Geometry(
        antennas={port: pos for port, pos in enumerate(ants, start=1)},
        pairs=pairs,
        area=Area(0.0, 3.0, 0.0, 6.0),
        tag_height_m=tag_height_m,
        name=f"arrangement-{key}",
    )
