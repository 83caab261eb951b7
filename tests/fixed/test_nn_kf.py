"""The published NN + Kalman pipeline (fg_rfid.fixed.nn_kf), alone and through track().

The network is stood in for by an exact solver of eqs. (9)-(10), so these tests check the
pipeline, not a trained model.
"""

import numpy as np
import pytest

from fg_rfid.errors import EstimationError
from fg_rfid.fixed import nn_kf
from fg_rfid.fixed.track import track
from fg_rfid.recording import Setup
from tests.fixed.synthetic import (
    GEOM,
    NS,
    T0_NS,
    ExactSolver,
    cycling_reads,
    far_walk,
    write_recording,
)

# -- the pipeline on synthetic reads --------------------------------------------------------


def test_pipeline_keeps_the_true_candidates_and_tracks_accurately():
    reads = cycling_reads(far_walk, 20.0, rate_hz=120.0, noise=0.05, dwell_s=0.03, seed=4)
    model = ExactSolver(GEOM)
    result = nn_kf.run_nn_kf(reads, GEOM, model, nn_kf.NnKfOptions(smoothing="savgol"))
    assert len(result.trust_intervals) == 1
    seg = result.trust_intervals[0]
    # four combinations of the two readings per pair, where both readings are in bound
    truth_dd = GEOM.distance_differences(*far_walk(seg.t_ns * 1e-9).T)
    assert len(seg.candidates) == 4
    chosen = seg.candidates[seg.chosen]
    assert not chosen.rejected
    assert sum(not c.rejected for c in seg.candidates) == 1
    err = np.linalg.norm(result.xy - far_walk(result.t_ns * 1e-9), axis=1)
    assert np.mean(err) < 0.05
    kf_err = np.linalg.norm(result.kf_xy - far_walk(result.kf_t_ns * 1e-9), axis=1)
    assert np.mean(kf_err) < 0.06
    assert truth_dd.shape == (len(seg.t_ns), 2)


def test_pipeline_with_averaging_reports_every_second():
    reads = cycling_reads(far_walk, 21.0, rate_hz=120.0, noise=0.05, dwell_s=0.03, seed=5)
    result = nn_kf.run_nn_kf(reads, GEOM, ExactSolver(GEOM), nn_kf.NnKfOptions(smoothing="average"))
    # one network position per 5 s window
    assert len(result.t_ns) == 5
    seconds = set(((result.kf_t_ns - reads.t_ns[0]) // NS).tolist())
    assert seconds >= set(range(21))
    assert np.all(np.diff(result.kf_t_ns) > 0)


def test_block_average_and_savgol():
    t = np.arange(0, 12 * NS, NS // 10, dtype=np.int64)
    values = np.stack([np.ones(t.size), t * 1e-9], axis=1)
    t_out, v_out = nn_kf.block_average(t, values, 5.0, 0)
    assert len(t_out) == 3
    np.testing.assert_allclose(v_out[:, 0], 1.0)
    np.testing.assert_allclose(v_out[:2, 1], [2.45, 7.45])
    np.testing.assert_allclose(t_out * 1e-9, v_out[:, 1], atol=1e-9)
    quadratic = (t * 1e-9) ** 2
    np.testing.assert_allclose(nn_kf.savgol_smooth(quadratic[:, None], 21)[:, 0], quadratic, atol=1e-9)
    assert nn_kf.savgol_smooth(np.ones((2, 1)), 21).shape == (2, 1)


def test_unknown_options_are_refused(recording_with_gap):
    path, _ = recording_with_gap
    with pytest.raises(EstimationError, match="unknown nn-kf option"):
        track(path, method="nn-kf", model=ExactSolver(GEOM), smoothin="savgol")
    with pytest.raises(EstimationError, match="smoothing"):
        nn_kf.NnKfOptions(smoothing="kalman")
    with pytest.raises(EstimationError, match="positive"):
        nn_kf.NnKfOptions(max_speed_m_s=0.0)


# -- track() --------------------------------------------------------------------------------


@pytest.mark.parametrize("smoothing", [None, "average"])
def test_track_positions_in_time_order_and_at_least_one_per_second(recording_with_gap, smoothing):
    path, reads = recording_with_gap
    options = {} if smoothing is None else {"smoothing": smoothing}
    result = track(path, method="nn-kf", model=ExactSolver(GEOM), **options)
    assert result.method == "nn-kf" and result.epc == "E1" and result.runtime_s > 0
    t, xy = result.as_arrays()
    assert np.all(np.diff(t) > 0)
    read_t = reads.t_ns + T0_NS
    for origin in (int(read_t[0]), 0):
        assert set(((read_t - origin) // NS).tolist()) <= set(((t - origin) // NS).tolist())
    assert np.all(np.isfinite(xy))
    doc = result.to_json()
    assert doc["positions"][0]["sigma_x"] > 0
    truth = far_walk((t - T0_NS) * 1e-9)
    assert np.mean(np.linalg.norm(xy - truth, axis=1)) < (0.1 if smoothing is None else 0.8)


def test_default_smoothing_follows_the_paper():
    assert nn_kf.default_smoothing(Setup(mode="fixed", extra={"simulator": "fg_rfid.sim.fixed"})) == "savgol"
    assert nn_kf.default_smoothing(Setup(mode="fixed")) == "average"


def test_track_calibrates_offsets_from_reference_tags(tmp_path):
    rng = np.random.default_rng(8)
    offsets = {(a, 866.9e6): float(rng.uniform(0, 2 * np.pi)) for a in (1, 2, 3, 4)}
    target = cycling_reads(far_walk, 12.0, rate_hz=120.0, noise=0.05, dwell_s=0.03, seed=9, offsets=offsets)
    xyz = (2.0, 2.5, GEOM.tag_height_m)
    def standing(t):
        return np.tile(xyz[:2], (t.size, 1))

    still = cycling_reads(standing, 12.0, rate_hz=40.0, noise=0.05, dwell_s=0.03, seed=10, offsets=offsets)
    errors = {}
    for name, reference in (("calibrated", (xyz, still)), ("uncalibrated", None)):
        path = tmp_path / f"{name}.mcap"
        write_recording(path, target, simulated=True, reference=reference)
        t, xy = track(path, method="nn-kf", model=ExactSolver(GEOM)).as_arrays()
        errors[name] = np.mean(np.linalg.norm(xy - far_walk((t - T0_NS) * 1e-9), axis=1))
    assert errors["calibrated"] < 0.1
    assert errors["uncalibrated"] > 0.3
