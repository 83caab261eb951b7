"""The tracker on reads a crowded reader leaves each tag, and on installations of several readers."""

import json

import numpy as np
import pytest

from fg_rfid.fixed.factor_graph import FactorGraphTracker
from fg_rfid.recording import READS
from fg_rfid.recording.types import TagReads
from fg_rfid.sim.fixed import simulate_fixed
from tests.fixed.synthetic import smoothed_errors




@pytest.fixture(scope="module")
def sparse_walk():
    """20 s of a museum visitor read 12 times a second in all (3 per antenna, about one read
    every third dwell): what a reader shared by a dozen visitors leaves each tag."""
    return simulate_fixed("human", 1, None, read_rate_hz=12.0, duration_s=20.0)


def test_a_sparsely_read_tag_is_tracked(sparse_walk):
    sim = sparse_walk
    tracker = FactorGraphTracker(sim.setup, sim.truth.target_epc)
    tracker.push(TagReads.from_messages(sim.messages[READS]))
    tracker.flush()
    # the tracker measured the reads as sparse (few reads follow their antenna's previous one
    # within a dwell) without being told
    assert not tracker.pattern.several_per_dwell
    t, errors = smoothed_errors(tracker, sim)
    walk_ns = sim.truth.tracks[sim.truth.target_epc]["t_ns"]
    assert t.size and (t[-1] - t[0]) > 0.9 * (walk_ns[-1] - walk_ns[0])
    assert errors.mean() < 0.2 and np.percentile(errors, 90) < 0.35


def _two_readers(sim):
    """The simulation's setup as the first of two readers, the second one's two pairs in the
    next room (installation-wide antenna ids 5-8), where this tag is never read."""
    meta = sim.setup.to_metadata()
    antennas, area = json.loads(meta["antennas"]), json.loads(meta["area"])
    width = area["x_max"] - area["x_min"] + 1.0
    second = [{**a, "port": a["port"] + 4, "x": a["x"] + width, "reader": "reader-2"} for a in antennas]
    return {
        **meta,
        "antennas": json.dumps([{**a, "reader": "reader-1"} for a in antennas] + second),
        "antenna_pairs": json.dumps([[1, 2], [3, 4], [5, 6], [7, 8]]),
        "area": json.dumps({**area, "x_max": area["x_max"] + width}),
    }


@pytest.mark.parametrize("read_rate_hz, mean_m", [(120.0, 0.03), (12.0, 0.2)])
def test_a_tag_read_by_one_reader_of_two_is_tracked_from_that_readers_pairs(read_rate_hz, mean_m):
    sim = simulate_fixed("human", 1, None, read_rate_hz=read_rate_hz, duration_s=15.0)
    tracker = FactorGraphTracker(_two_readers(sim), sim.truth.target_epc)
    tracker.push(TagReads.from_messages(sim.messages[READS]))
    tracker.flush()
    _, errors = smoothed_errors(tracker, sim)
    assert errors.size and errors.mean() < mean_m
