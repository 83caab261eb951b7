"""ResidualScale: the reported covariance grows with what the residuals show, and only then."""

import numpy as np

from fg_rfid.factors import IntervalFactor, IntervalRows
from fg_rfid.fixed.factor_graph.intervals import StateClock
from fg_rfid.fixed.factor_graph.residual_scale import ResidualScale
from fg_rfid.fixed.factor_graph.track_factors import offset_key, position_key
from fg_rfid.geometry import Area, Geometry

GEOMETRY = Geometry(
    antennas={1: (0.0, 0.0, 1.0), 2: (0.13, 0.0, 1.0), 3: (3.0, 0.0, 1.0), 4: (3.0, 0.13, 1.0)},
    pairs=((1, 2), (3, 4)),
    area=Area(0.0, 3.0, 0.5, 3.0),
    tag_height_m=1.0,
)
KAPPA = 4.0 * np.pi / 0.3456
SIGMA = 0.15
TAG = np.array([1.5, 1.5])
INTERVALS = 40  # 4 s at 10 states/s
READS = 24  # per interval, six per antenna


def _window(multipath_rad: float, seed: int, walk_m_s: float = 0.0) -> tuple[ResidualScale, dict[int, np.ndarray]]:
    """A ResidualScale holding 4 s of reads of the four antennas (one run each, a dwell of six
    reads 2 ms apart an interval), each read's
    phase error white noise of ``SIGMA`` plus, per antenna, a slow error of ``multipath_rad``
    (a random walk over the 4 s): the residuals at the true track."""
    rng = np.random.default_rng(seed)
    clock = StateClock(10.0, origin_ns=0)
    scale = ResidualScale(clock, 10.0, GEOMETRY, GEOMETRY.tag_height_m, 2)
    ports = np.repeat([1, 2, 3, 4], READS // 4)
    xyz = np.array([GEOMETRY.antennas[int(p)] for p in ports])
    slow = np.cumsum(rng.normal(0.0, 1.0, (INTERVALS, 4)), axis=0)
    slow *= multipath_rad / max(float(np.std(slow)), 1e-12)
    values: dict[int, np.ndarray] = {offset_key(run): np.zeros(1) for run in range(4)}
    for k in range(INTERVALS + 1):
        values[position_key(1, k)] = TAG + np.array([walk_m_s * k * clock.dt_s, 0.0])
    factors = []
    for k in range(INTERVALS):
        alpha = np.tile(np.linspace(0.0, 0.1, READS // 4), 4) + np.repeat([0.0, 0.25, 0.5, 0.75], READS // 4)
        position = values[position_key(1, k)] + alpha[:, None] * (values[position_key(1, k + 1)] - values[position_key(1, k)])
        d = np.linalg.norm(np.column_stack([position, np.full(READS, 1.0)]) - xyz, axis=1)
        phase = KAPPA * d + rng.normal(0.0, SIGMA, READS) + slow[k, ports - 1]
        rows = IntervalRows.build(2, alpha, xyz, GEOMETRY.tag_height_m, np.full(READS, KAPPA), np.mod(phase, 2 * np.pi),
                                  (ports - 1).astype(np.int64), 4, np.zeros(0), np.zeros((0, 3)), np.zeros(0),
                                  np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), np.zeros(0))
        keys = [position_key(1, k), position_key(1, k + 1), *[offset_key(run) for run in range(4)]]
        factors.append(IntervalFactor(rows, keys, np.full(READS, SIGMA)))
    scale.add(factors)
    return scale, values


def _honesty(scale: ResidualScale, values: dict[int, np.ndarray]) -> tuple[float, np.ndarray]:
    t_ns = scale.clock.t(INTERVALS)
    return scale.honesty(1, t_ns, values[position_key(1, INTERVALS)], values.__getitem__)


def test_white_read_noise_keeps_the_marginal():
    kappas, biases = [], []
    for seed in range(6):
        scale, values = _window(0.0, seed, walk_m_s=1.0)
        kappas.append(_honesty(scale, values)[0])
        biases.append(scale.bias_variance)
    # one window: 16 clusters (4 runs, 4 blocks) and 32 pairs of block means, so each estimate
    # scatters by about a third (kappa) and by the block means' read noise (the bias: 0.15 rad
    # a read, 15 reads a block); the multipath below gives 0.3 rad and a hundred times kappa
    assert max(kappas) < 2.2 and np.mean(kappas) < 1.5
    assert max(biases) < 0.005 and np.mean(biases) < 0.002


def test_slow_multipath_scales_the_marginal_and_adds_the_pair_bias():
    scale, values = _window(0.3, 1, walk_m_s=1.0)
    kappa, bias = _honesty(scale, values)
    # 6 reads an interval, 10 intervals a block, errors twice the assumed scale and shared by
    # the block's reads: tens of times the independent reads' variance
    assert kappa > 10.0
    assert scale.bias_variance > 0.01
    assert np.all(np.diag(bias) > 0.0)


def test_a_standing_tag_teaches_no_bias():
    scale, values = _window(0.3, 1, walk_m_s=0.0)
    _, bias = _honesty(scale, values)
    # a standing tag samples one multipath: its runs' variation says nothing about the spread
    assert scale.bias_variance == 0.0
    assert np.all(bias == 0.0)
