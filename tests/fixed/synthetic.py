"""Synthetic reads, recordings and a stand-in network shared by the fixed-antenna tests."""

import numpy as np

from fg_rfid.recording import READS, RecordingWriter, Setup
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import TWO_PI, wavelength_m, wrap_phase
from fg_rfid.geometry import arrangement

F0 = 866.9e6
GEOM = arrangement("D")
NS = 1_000_000_000
#: Where the synthetic recordings' clock starts.
T0_NS = 1_700_000_000_300_000_000


def tag_reads(t_s, antenna, phase, freq):
    n = len(t_s)
    return TagReads(
        t_ns=np.round(np.asarray(t_s) * 1e9).astype(np.int64),
        epc=np.full(n, "e1"),
        antenna=np.asarray(antenna, dtype=np.int64),
        phase_rad=np.asarray(phase, dtype=float),
        frequency_hz=np.broadcast_to(np.asarray(freq, dtype=float), (n,)).copy(),
        rssi_dbm=np.full(n, np.nan),
        doppler_hz=np.full(n, np.nan),
    )


def cycling_reads(
    path, duration_s, rate_hz=100.0, freq=F0, noise=0.0, seed=0, wrap=TWO_PI, offsets=None, dwell_s=None
):
    """A reader cycling antennas 1..4 of a tag at ``path(t)``.

    Without ``dwell_s`` one read every ``1 / rate_hz`` goes to the next antenna; with it the
    reader dwells ``dwell_s`` on each antenna, reading at ``rate_hz`` while there.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    if dwell_s is None:
        ant = 1 + (np.arange(t.size) % 4)
    else:
        t = t + rng.uniform(0, 0.5 / rate_hz, t.size)
        ant = 1 + ((t // dwell_s).astype(int) % 4)
    xy = path(t)
    pos = np.stack([xy[:, 0], xy[:, 1], np.full(t.size, GEOM.tag_height_m)], axis=1)
    ant_xyz = np.array([GEOM.antennas[a] for a in ant])
    d = np.linalg.norm(pos - ant_xyz, axis=1)
    f = np.broadcast_to(np.asarray(freq, dtype=float), t.shape)
    off = np.zeros(t.size) if offsets is None else np.array([offsets[(a, fi)] for a, fi in zip(ant, f)])
    phase = 4 * np.pi * d / wavelength_m(f) + off + noise * rng.standard_normal(t.size)
    return tag_reads(t, ant, wrap_phase(phase, wrap), f)


class ExactSolver:
    """Stand-in for the network: eqs. (9)-(10) solved by Gauss-Newton from a grid of starts.

    Like the network, it returns a position for any input: of several intersections the one
    inside the area, and for inputs that no point of the area explains wherever the
    iterations end (often outside the area).
    """

    def __init__(self, geometry, iterations=25):
        self.geometry = geometry
        a = geometry.area
        gx, gy = np.meshgrid(np.linspace(a.x_min, a.x_max, 5)[1:-1], np.linspace(a.y_min, a.y_max, 7)[1:-1])
        self.starts = np.stack([gx.ravel(), gy.ravel()], axis=1)
        self.iterations = iterations
        self.calls = 0

    def predict_distance_differences(self, dd):
        self.calls += 1
        g, dd = self.geometry, np.atleast_2d(dd)
        n, s = dd.shape[0], self.starts.shape[0]
        goal = np.repeat(dd, s, axis=0)
        q = np.tile(self.starts, (n, 1))
        h = 1e-6
        for _ in range(self.iterations):
            r = g.distance_differences(q[:, 0], q[:, 1]) - goal
            jx = (g.distance_differences(q[:, 0] + h, q[:, 1]) - g.distance_differences(q[:, 0] - h, q[:, 1])) / (2 * h)
            jy = (g.distance_differences(q[:, 0], q[:, 1] + h) - g.distance_differences(q[:, 0], q[:, 1] - h)) / (2 * h)
            J = np.stack([jx, jy], axis=2)
            jtj = np.einsum("nki,nkj->nij", J, J)
            # Levenberg-Marquardt damping: near a pair's axis J is nearly singular
            mu = 1e-6 + 1e-3 * np.trace(jtj, axis1=1, axis2=2)[:, None, None]
            step = np.linalg.solve(jtj + mu * np.eye(2), -np.einsum("nki,nk->ni", J, r)[..., None])[..., 0]
            q = q + np.clip(step, -1.0, 1.0)
        cost = np.sum((g.distance_differences(q[:, 0], q[:, 1]) - goal) ** 2, axis=1).reshape(n, s)
        q = q.reshape(n, s, 2)
        # the network knows only the area: of two exact intersections, the one inside it
        cost = cost + 1.0 * ~g.area.contains(q[..., 0], q[..., 1])
        return q[np.arange(n), np.argmin(cost, axis=1)]


def far_walk(t):
    """Back and forth in the far half of the area (no twin points there), about 0.2 m/s."""
    y = 3.0 + 2.0 * np.abs(((t / 10.0) % 2.0) - 1.0)
    return np.stack([0.8 + 0.05 * t, y], axis=1)


def write_recording(path, reads, simulated, reference=None):
    """A fixed-mode recording of ``reads`` (EPC E1); ``reference``: ``(xyz, reads)`` of a
    static reference tag E2, listed in the setup."""
    g = GEOM.to_dict()
    setup = Setup(
        mode="fixed",
        target_epc="E1",
        antennas=g["antennas"],
        antenna_pairs=g["pairs"],
        area=g["area"],
        tag_height_m=GEOM.tag_height_m,
        reference_tags=None if reference is None else [dict(zip(("epc", "x", "y", "z"), ("E2", *reference[0])))],
        extra={"simulator": "tests"} if simulated else {},
    )
    messages = []
    for epc, epc_reads in [("E1", reads)] + ([] if reference is None else [("E2", reference[1])]):
        for m in epc_reads.to_messages():
            m["t_ns"] += T0_NS
            m["epc"] = epc
            messages.append(m)
    messages.sort(key=lambda m: m["t_ns"])
    with RecordingWriter(path, setup) as out:
        out.declare(READS)
        for m in messages:
            out.write(READS, m)


def smoothed_errors(tracker, sim):
    """The times of ``tracker``'s smoothed states and their position errors against ``sim``'s truth."""
    points = tracker.smoothed()
    t = np.array([p.t_ns for p in points])
    xy = np.array([[p.x, p.y] for p in points])
    return t, np.linalg.norm(xy - sim.truth.position_at(t)[:, :2], axis=1)


def track_simulation(sim, reads=None):
    """The factor-graph tracker over ``reads`` (default: every read of the simulation) of the
    simulation's target, all pushed at once; returns the tracker and :func:`smoothed_errors`."""
    from fg_rfid.fixed.factor_graph import FactorGraphTracker

    reads = TagReads.from_messages(sim.messages[READS]) if reads is None else reads
    tracker = FactorGraphTracker(sim.setup, sim.setup.target_epc)
    tracker.push(reads)
    tracker.flush()
    return (tracker, *smoothed_errors(tracker, sim))
