"""Tests of the museum simulator (fg_rfid.sim.museum): installation, Gen2 sharing, truth, logs."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from fg_rfid.cli import main
from fg_rfid.geometry import Area
from fg_rfid.importers.sllurp import read_sllurp
from fg_rfid.recording import READS, TRUTH_TAG_POSITION, open_recording
from fg_rfid.sim import SimulationError, simulate_fixed, simulate_museum
from fg_rfid.sim.installation import MAX_AXIS_CHORD_M, MIN_AXIS_CROSSING_DEG, axis_chord_m
from fg_rfid.sim.museum import MARGIN_M, ROOM_DEPTH_M, ROOM_LENGTH_M

#: Seconds of each read-rate run.
RATE_RUN_S = 30.0


@pytest.fixture(scope="module")
def hall(tmp_path_factory):
    folder = tmp_path_factory.mktemp("museum")
    sim = simulate_museum(
        6, 4, folder / "hall.mcap", readers=3, duration_s=12.0, reference_tags=2, channel_plan="etsi",
        random_offsets=True, scatterers=2, reader_logs=folder / "logs", keep_messages=True,
    )
    return sim, folder


def test_setup_names_every_antenna_s_reader_and_port(hall):
    sim, folder = hall
    setup = open_recording(folder / "hall.mcap").setup
    assert setup.mode == "fixed" and setup.target_epc is None
    assert [e["port"] for e in setup.antennas] == list(range(1, 13))
    assert [(e["reader"], e["reader_port"]) for e in setup.antennas] == [
        (f"reader-{r}", p) for r in (1, 2, 3) for p in (1, 2, 3, 4)
    ]
    assert setup.antenna_pairs == [[1, 2], [3, 4], [5, 6], [7, 8], [9, 10], [11, 12]]
    assert setup.area == {"x_min": 0.0, "x_max": 3 * ROOM_LENGTH_M, "y_min": 0.0, "y_max": ROOM_DEPTH_M}
    assert [t["epc"] for t in setup.reference_tags] == list(sim.truth.reference_tags)
    reads = sim.messages[READS]
    by_reader = {(m["reader"], m["antenna"]) for m in reads}
    assert {r for r, _ in by_reader} == {"reader-1", "reader-2", "reader-3"}
    assert all(4 * (int(r[-1]) - 1) < a <= 4 * int(r[-1]) for r, a in by_reader)


def test_pairs_keep_the_installation_rules(hall):
    sim, _ = hall
    g = sim.truth.geometry
    walked = [Area(k * ROOM_LENGTH_M + MARGIN_M, (k + 1) * ROOM_LENGTH_M - MARGIN_M, MARGIN_M, ROOM_DEPTH_M - MARGIN_M) for k in range(3)]
    axes = []
    for a, b in g.pairs:
        p, q = g.antenna_position(a), g.antenna_position(b)
        axis = math.atan2(q[1] - p[1], q[0] - p[0])
        axes.append(axis)
        for area in walked:
            assert axis_chord_m(0.5 * (p + q)[:2], axis, area) <= MAX_AXIS_CHORD_M + 1e-9
    for first, second in zip(axes[::2], axes[1::2]):
        crossing = abs(math.degrees(first - second)) % 180.0
        assert min(crossing, 180.0 - crossing) >= MIN_AXIS_CROSSING_DEG


def test_truth_per_epc_at_the_truth_rate(hall):
    sim, folder = hall
    truth = sim.messages[TRUTH_TAG_POSITION]
    moving = [m for m in truth if m["epc"] in sim.truth.visitors]
    counts = Counter(m["epc"] for m in moving)
    assert set(counts) == set(sim.truth.visitors)
    assert set(counts.values()) == {int(12.0 * 20)}
    statics = [m for m in truth if m["epc"] in sim.truth.reference_tags]
    assert {m["epc"]: (m["x"], m["y"], m["z"]) for m in statics} == sim.truth.reference_tags
    rec = open_recording(folder / "hall.mcap")
    assert [m for _, m in rec.messages([TRUTH_TAG_POSITION])] == truth
    assert [m for _, m in rec.messages([READS])] == sim.messages[READS]
    t = np.array([m["t_ns"] for m in sim.messages[READS]])
    assert np.all(np.diff(t) >= 0)
    for m in moving[:50]:
        assert 0.0 < m["x"] < 3 * ROOM_LENGTH_M and 0.0 < m["y"] < ROOM_DEPTH_M


def test_phase_follows_the_model_per_reader(hall):
    """Clean recording within a reader's offsets: phase = 4 pi d / lambda + offset (+ multipath)."""
    sim = simulate_museum(3, 8, readers=2, duration_s=5.0, random_offsets=True, keep_messages=True)
    reads = sim.messages[READS]
    t = np.array([m["t_ns"] for m in reads])
    residuals = []
    for epc in sim.truth.visitors:
        mine = [k for k, m in enumerate(reads) if m["epc"] == epc]
        xyz = sim.truth.position_at(epc, t[mine])
        for k, p in zip(mine, xyz):
            m = reads[k]
            d = np.linalg.norm(p - sim.truth.geometry.antenna_position(m["antenna"]))
            model = 4 * math.pi * d * m["frequency_hz"] / 299_792_458.0 + sim.truth.offsets_rad[(m["antenna"], m["frequency_hz"])]
            residuals.append(math.remainder(m["phase_rad"] - model, 2 * math.pi))
    # Truth is sampled at 20 Hz and interpolated: a few cm of walk between samples at most.
    assert np.median(np.abs(residuals)) < 0.3


def test_same_seed_same_bytes(tmp_path):
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    options = dict(readers=2, duration_s=6.0, channel_plan="fcc", scatterers=2, reference_tags=1, random_offsets=True)
    simulate_museum(5, 3, a, reader_logs=tmp_path / "la", **options)
    simulate_museum(5, 3, b, reader_logs=tmp_path / "lb", **options)
    simulate_museum(5, 4, c, **options)
    assert a.read_bytes() == b.read_bytes() != c.read_bytes()
    assert (tmp_path / "la" / "reader-2.log").read_bytes() == (tmp_path / "lb" / "reader-2.log").read_bytes()


def _rates(visitors: int, seed: int = 11) -> dict[str, float]:
    """Reads per visitor's tag per second (all antennas, and per antenna) with one reader, and
    the share of (tag, dwell) with more than one read."""
    sim = simulate_museum(visitors, seed, readers=1, duration_s=RATE_RUN_S, keep_messages=True)
    reads = [m for m in sim.messages[READS] if m["epc"] in sim.truth.visitors]
    dwells = sim.truth.dwells["reader-1"]
    t = np.array([m["t_ns"] for m in reads])
    dwell = np.searchsorted(dwells["start_ns"], t, side="right") - 1
    assert np.all(t < dwells["end_ns"][dwell])
    assert np.all(dwells["antenna"][dwell] == [m["antenna"] for m in reads])
    per_dwell = Counter(zip((m["epc"] for m in reads), dwell))
    return {
        "per_tag": len(reads) / visitors / RATE_RUN_S,
        "per_antenna": len(reads) / visitors / RATE_RUN_S / 4,
        "twice_in_a_dwell": sum(n > 1 for n in per_dwell.values()) / len(per_dwell),
    }


def test_gen2_inventory_shares_the_read_rate_among_the_tags():
    single_fixed = np.mean([len(simulate_fixed("human", s, duration_s=RATE_RUN_S).messages[READS]) / RATE_RUN_S for s in (1, 2)])
    rates = {n: _rates(n) for n in (1, 4, 12, 24)}
    for n, r in rates.items():
        print(f"{n:3d} visitors: {r['per_tag']:6.1f} reads/s per tag, {r['per_antenna']:5.1f} per antenna, "
              f"{100 * r['twice_in_a_dwell']:.1f} % of (tag, dwell) read twice")
    print(f"single-tag fixed simulator: {single_fixed:.1f} reads/s")
    # One tag alone is read back to back, about as often as the fixed simulator reads its tag.
    assert 0.8 * single_fixed <= rates[1]["per_tag"] <= 1.3 * single_fixed
    assert rates[1]["twice_in_a_dwell"] > 0.9
    # The rate falls as visitors crowd in; the reader's total stays about the same.
    per_tag = [rates[n]["per_tag"] for n in (1, 4, 12, 24)]
    assert all(a > 1.6 * b for a, b in zip(per_tag, per_tag[1:]))
    totals = [rates[n]["per_tag"] * n for n in (1, 4, 12, 24)]
    assert max(totals) < 1.4 * min(totals)
    # Twelve visitors: about 12 reads/s per tag, about 3 per antenna, (almost) never twice a dwell.
    assert 9.0 <= rates[12]["per_tag"] <= 15.0
    assert 2.2 <= rates[12]["per_antenna"] <= 3.8
    assert rates[12]["twice_in_a_dwell"] < 0.02
    assert rates[24]["twice_in_a_dwell"] < 0.005


def test_own_body_hides_the_tag_from_a_pair():
    sim = simulate_museum(2, 5, readers=1, duration_s=40.0, dropouts_per_min=6.0, other_bodies_block=False, keep_messages=True)
    assert sim.truth.dropouts
    reads = sim.messages[READS]
    for epc, start, end, ids in sim.truth.dropouts:
        hidden = [m for m in reads if m["epc"] == epc and start <= m["t_ns"] < end and m["antenna"] in ids]
        assert not hidden
        assert 1.5e9 <= end - start <= 4.0e9


def test_reader_logs_are_each_reader_s_reads_on_its_own_clock(hall):
    sim, folder = hall
    reads = sim.messages[READS]
    for reader in sim.truth.readers:
        parsed = read_sllurp(folder / "logs" / f"{reader.name}.log", [865.7e6, 866.3e6, 866.9e6, 867.5e6])
        assert not parsed.rejected
        mine = [m for m in reads if m["reader"] == reader.name]
        rows = sorted(parsed.rows, key=lambda r: r.t_ns)
        assert len(rows) == len(mine)
        expected = reader.reader_time_ns(np.array([m["t_ns"] for m in mine]), sim.truth.t0_ns) // 1000 * 1000
        assert np.array_equal([r.t_ns for r in rows], np.sort(expected))
        port_to_id = reader.antennas
        assert sorted((port_to_id[r.antenna], r.epc) for r in rows) == sorted((m["antenna"], m["epc"]) for m in mine)
        assert abs(reader.clock_drift) <= 50e-6 and 2e9 <= abs(reader.clock_offset_ns) <= 3 * 3600e9


@pytest.mark.parametrize(
    "overrides", [dict(readers=0), dict(channel_plan="gsm"), dict(duration_s=-1.0), dict(antenna_dwell_s=(0.05, 0.02)), dict(nonsense=1)]
)
def test_bad_options_are_simulation_errors(overrides):
    with pytest.raises(SimulationError):
        simulate_museum(2, 1, **overrides)


def test_cli_writes_the_recording_and_refuses_bad_input(tmp_path, capsys):
    out = tmp_path / "m.mcap"
    assert main(["simulate", "museum", "--visitors", "2", "--seed", "1", "--out", str(out), "--duration", "3", "--readers", "1"]) == 0
    assert "reader-1" in {e["reader"] for e in open_recording(out).setup.antennas}
    assert main(["simulate", "museum", "--visitors", "-2", "--seed", "1", "--out", str(out)]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "visitors" in err[0]
