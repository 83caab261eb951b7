"""Antenna installations for the fixed-antenna simulator beyond paper 2's four arrangements.

- ``respaced``: a built-in arrangement with its pairs' antennas moved apart or together about
  each pair's centre (pair widths of 0.10-0.17 m, all below lambda / 2 at ETSI carriers);
- ``random_installation``: a room and two antenna pairs drawn at random, so that no network or
  setting can be tuned to one layout.

A random installation keeps to what an installer would do (paper 2, section II-B): every pair
stands on or just outside a wall, no pair's axis runs through the part of the room the tag
walks in (where it did, points mirrored about it would give the same phase difference:
"twins" no estimator can tell apart), the two
axes cross at 35 degrees or more (hyperbolas that meet at shallow angles give a poor fix),
and each antenna faces the room, aimed at its centre give or take ``aim_error_deg``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from fg_rfid.errors import SimulationError
from fg_rfid.geometry import Area, Geometry

#: Pair widths of a random installation, in metres.
PAIR_SPACING_RANGE_M = (0.10, 0.17)
#: Sides of a random room, in metres.
ROOM_WIDTH_M = (2.5, 4.0)
ROOM_LENGTH_M = (4.0, 7.0)
#: Heights of the antennas and of the tag's plane, in metres.
ANTENNA_HEIGHT_M = (0.8, 1.6)
TAG_HEIGHT_M = 1.0
#: Longest stretch of a pair's axis inside the walked part of the room, and smallest angle
#: between two axes.
MAX_AXIS_CHORD_M = 0.3
MIN_AXIS_CROSSING_DEG = 35.0
#: Largest error of an antenna's aim at the room's centre.
AIM_ERROR_DEG = 20.0


def respaced(geometry: Geometry, spacing_m: float) -> Geometry:
    """``geometry`` with every pair's two antennas ``spacing_m`` apart, about the pair's centre.

    Raises:
        SimulationError: the spacing is not a pair's (0.02-0.5 m), or pairs share an antenna
            (arrangement A), which no respacing of one pair can keep.
    """
    if not 0.02 <= spacing_m <= 0.5:
        raise SimulationError(f"pair spacing {spacing_m!r} m is not an antenna pair's (0.02-0.5 m)")
    ports = [p for pair in geometry.pairs for p in pair]
    if len(set(ports)) != len(ports):
        raise SimulationError(f"geometry {geometry.name!r} has pairs sharing an antenna: it cannot be respaced")
    antennas = dict(geometry.antennas)
    for a, b in geometry.pairs:
        pa, pb = geometry.antenna_position(a), geometry.antenna_position(b)
        centre, axis = 0.5 * (pa + pb), (pb - pa) / np.linalg.norm(pb - pa)
        antennas[a] = tuple(float(v) for v in centre - 0.5 * spacing_m * axis)
        antennas[b] = tuple(float(v) for v in centre + 0.5 * spacing_m * axis)
    return Geometry(
        antennas=antennas, pairs=geometry.pairs, area=geometry.area, tag_height_m=geometry.tag_height_m,
        frequency_hz=geometry.frequency_hz, name=f"{geometry.name}-pairs-{spacing_m:.3f}m",
    )


def axis_chord_m(centre: NDArray[np.float64], angle_rad: float, area: Area) -> float:
    """Length of the line through ``centre`` at ``angle_rad`` that lies inside ``area``."""
    d = np.array([math.cos(angle_rad), math.sin(angle_rad)])
    lo, hi = -np.inf, np.inf
    for k, (a0, a1) in enumerate(((area.x_min, area.x_max), (area.y_min, area.y_max))):
        if abs(d[k]) < 1e-12:
            if not a0 <= centre[k] <= a1:
                return 0.0
            continue
        s0, s1 = sorted(((a0 - centre[k]) / d[k], (a1 - centre[k]) / d[k]))
        lo, hi = max(lo, s0), min(hi, s1)
    return max(hi - lo, 0.0)


def random_installation(
    rng: np.random.Generator,
    spacing_range_m: tuple[float, float] = PAIR_SPACING_RANGE_M,
    aim_error_deg: float = AIM_ERROR_DEG,
    name: str = "random",
    *,
    margin_m: float,
) -> tuple[Geometry, dict[int, float]]:
    """A room with two antenna pairs drawn at random, and every antenna's boresight.

    The room is ``ROOM_WIDTH_M`` x ``ROOM_LENGTH_M`` with a corner at the origin; each pair
    stands on a wall (or 0-0.2 m behind it) at a random place, at a random height, its axis
    at a random angle that keeps it out of the walked part of the room (``MAX_AXIS_CHORD_M``
    inside the room less ``margin_m`` along every wall), the two axes at
    least ``MIN_AXIS_CROSSING_DEG`` apart; each pair has its own width in ``spacing_range_m``.

    Args:
        rng: the random stream; the same stream state gives the same installation.
        spacing_range_m: ``(narrowest, widest)`` pair.
        aim_error_deg: each antenna's boresight is off the direction to the room's centre by
            up to this angle.
        name: the geometry's name.
        margin_m: the tag keeps this far from the walls.

    Returns:
        The geometry (ports 1-4, pairs (1, 2) and (3, 4)) and port -> boresight in radians.
    """
    width, length = rng.uniform(*ROOM_WIDTH_M), rng.uniform(*ROOM_LENGTH_M)
    area = Area(0.0, float(width), 0.0, float(length))
    walked = Area(margin_m, float(width) - margin_m, margin_m, float(length) - margin_m)
    centre_xy = np.array([width / 2.0, length / 2.0])
    # Walls as (start, end, outward normal); the pairs stand on the two short walls or the
    # long ones near the corners, as readers are mounted where cables reach.
    walls = (
        (np.array([0.0, 0.0]), np.array([width, 0.0]), np.array([0.0, -1.0])),
        (np.array([width, 0.0]), np.array([width, length]), np.array([1.0, 0.0])),
        (np.array([width, length]), np.array([0.0, length]), np.array([0.0, 1.0])),
        (np.array([0.0, length]), np.array([0.0, 0.0]), np.array([-1.0, 0.0])),
    )
    for _ in range(10_000):
        pairs_xy, axes = [], []
        for _pair in range(2):
            start, end, normal = walls[int(rng.integers(len(walls)))]
            point = start + rng.uniform(0.05, 0.95) * (end - start) + rng.uniform(0.0, 0.2) * normal
            pairs_xy.append(point)
            axes.append(float(rng.uniform(0.0, math.pi)))
        if np.linalg.norm(pairs_xy[0] - pairs_xy[1]) < 1.0:
            continue
        if any(axis_chord_m(c, a, walked) > MAX_AXIS_CHORD_M for c, a in zip(pairs_xy, axes)):
            continue
        crossing = abs(math.degrees(axes[0] - axes[1])) % 180.0
        if min(crossing, 180.0 - crossing) < MIN_AXIS_CROSSING_DEG:
            continue
        break
    else:  # pragma: no cover - the constraints leave a large share of the draws
        raise SimulationError("no antenna installation met the constraints in 10000 draws")
    antennas: dict[int, tuple[float, float, float]] = {}
    boresight: dict[int, float] = {}
    for k, (centre, axis) in enumerate(zip(pairs_xy, axes)):
        half = 0.5 * rng.uniform(*spacing_range_m) * np.array([math.cos(axis), math.sin(axis)])
        z = float(rng.uniform(*ANTENNA_HEIGHT_M))
        for j, xy in enumerate((centre - half, centre + half)):
            port = 2 * k + 1 + j
            antennas[port] = (float(xy[0]), float(xy[1]), z)
            aim = math.atan2(centre_xy[1] - xy[1], centre_xy[0] - xy[0])
            boresight[port] = aim + math.radians(rng.uniform(-aim_error_deg, aim_error_deg))
    geometry = Geometry(antennas=antennas, pairs=((1, 2), (3, 4)), area=area, tag_height_m=TAG_HEIGHT_M, name=name)
    return geometry, boresight
