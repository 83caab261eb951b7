"""Every tag at once: identical tracks on every engine, one calibration for all, retirement."""

import json

import numpy as np
import pytest

from fg_rfid.errors import EngineError, EstimationError, RecordingError
from fg_rfid.fixed.all_tags import Fleet, track_all_tags
from fg_rfid.fixed.all_tags.routing import CALIBRATION_EVERY_S, Router, worker_of
from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.recording import open_recording
from fg_rfid.recording.reader import EpcSplitter
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import wavelength_m, wrap_phase
from fg_rfid.sim.fixed import simulate_fixed
from tests.cli_helpers import assert_clean_error, run_cli


@pytest.fixture(scope="module")
def two_visitors(tmp_path_factory):
    """9 s of two visitors and one reference tag, ETSI hopping, uncalibrated antennas."""
    path = tmp_path_factory.mktemp("alltags") / "two.mcap"
    simulate_fixed("human", 5, path, duration_s=9.0, keep_messages=False, second_tag=True, reference_tags=1,
                   channel_plan="etsi", random_offsets=True)
    return path


@pytest.fixture(scope="module")
def inline_tracks(two_visitors):
    return track_all_tags(two_visitors, engine="inline")


def test_every_tag_but_the_reference_tags(two_visitors, inline_tracks):
    rec = open_recording(two_visitors)
    references = {t["epc"] for t in rec.setup.reference_tags}
    tags = set(rec.epc_counts()) - references
    assert len(tags) == 2 and len(references) == 1
    assert {t.epc for t in inline_tracks.tracks} == tags
    truth = rec.truth_tag_positions()
    for t in inline_tracks.tracks:
        assert t.track == 0 and t.error is None and t.reads == rec.epc_counts()[t.epc]
        mine = truth.select(truth.epc == t.epc)
        times = np.array([p.t_ns for p in t.positions], dtype=float)
        xy = np.array([[p.x, p.y] for p in t.positions])
        true = np.stack([np.interp(times, mine.t_ns, mine.x), np.interp(times, mine.t_ns, mine.y)], axis=1)
        # calibrated from the reference tag as the reads arrive: a visitor to within 0.35 m
        assert np.mean(np.linalg.norm(xy - true, axis=1)) < 0.35


def _documents(result):
    return [t.to_json() for t in result.tracks]


@pytest.mark.parametrize("workers", [1, 2])
def test_local_pool_gives_the_inline_tracks(two_visitors, inline_tracks, workers):
    result = track_all_tags(two_visitors, engine="local", workers=workers)
    assert (result.engine, result.workers) == ("local", workers)
    assert _documents(result) == _documents(inline_tracks)


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray cluster of two CPUs for this module's tests."""
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'fg-rfid[ray]')")
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    except Exception as exc:  # noqa: BLE001 - any reason Ray cannot start here skips, with it
        pytest.skip(f"a local Ray cannot start on this machine: {exc}")
    yield ray
    ray.shutdown()


def test_ray_tasks_give_the_inline_tracks(two_visitors, inline_tracks, local_ray):
    # a recording: one Ray task per tag and stay
    result = track_all_tags(two_visitors, engine="ray", workers=2)
    assert result.engine == "ray"
    assert _documents(result) == _documents(inline_tracks)
    # the run used the cluster it found and left it running
    assert local_ray.is_initialized()


def test_live_positions_are_the_same_on_every_engine_and_push_size(two_visitors, local_ray):
    rec = open_recording(two_visitors)
    reads = rec.reads()

    def stream(engine, workers, push):
        out = []
        with Fleet(rec.setup, engine=engine, workers=workers) as fleet:
            for lo in range(0, len(reads), push):
                out += fleet.push(reads.select(slice(lo, lo + push)))
            out += fleet.flush()
            tracks = fleet.tracks()
        return [(p.epc, p.track, p.point.to_json()) for p in out], [t.to_json() for t in tracks]

    inline = stream("inline", 1, 500)
    assert len(inline[0]) > 100
    # each tag's positions come in time order, as estimated
    for epc in {e for e, _, _ in inline[0]}:
        times = [p["t_ns"] for e, _, p in inline[0] if e == epc]
        assert times == sorted(times)
    assert stream("local", 2, 37) == inline
    # a live stream on Ray: actors holding the trackers
    assert stream("ray", 2, 2000) == inline


def test_a_tag_that_leaves_retires_and_comes_back_as_a_new_track(two_visitors):
    rec = open_recording(two_visitors)
    reads = rec.reads()
    references = {t["epc"] for t in rec.setup.reference_tags}
    gone, stays = sorted(set(rec.epc_counts()) - references)
    t0 = int(reads.t_ns[0])
    away = (reads.epc == gone) & (reads.t_ns > t0 + 3e9) & (reads.t_ns < t0 + 6e9)
    reads = reads.select(~away)
    live = []
    with Fleet(rec.setup, retire_after_s=2.0) as fleet:
        for lo in range(0, len(reads), 200):
            fleet.push(reads.select(slice(lo, lo + 200)))
            live.append((int(reads.t_ns[min(lo + 199, len(reads) - 1)]) - t0, fleet.live_tags, fleet._engine._group.live_tags))
        fleet.flush()
        tracks = fleet.tracks()
    # 2 s after its last read the tag's tracker is gone (and its memory with it), then back
    assert any(5.2e9 < t < 5.9e9 and n == 1 and held == 1 for t, n, held in live)
    assert live[-1][1:] == (2, 2)
    by_tag = {(t.epc, t.track): t for t in tracks}
    assert set(by_tag) == {(gone, 0), (gone, 1), (stays, 0)}
    assert by_tag[(gone, 0)].positions[-1].t_ns < t0 + 3.5e9
    assert by_tag[(gone, 1)].positions[0].t_ns > t0 + 6e9
    assert by_tag[(gone, 0)].reads + by_tag[(gone, 1)].reads == int(np.sum(reads.epc == gone))


def test_the_clock_retires_trackers_when_no_read_comes(two_visitors):
    """A quiet stream: ``advance`` retires every tracker on time, and the tracks are the ones
    the reads alone give (cut at the same gap, the same reads in each)."""
    rec = open_recording(two_visitors)
    reads = rec.reads()
    t0 = int(reads.t_ns[0])
    quiet = (reads.t_ns > t0 + 3e9) & (reads.t_ns < t0 + 6e9)
    before, after = reads.select((reads.t_ns <= t0 + 3e9)), reads.select(reads.t_ns >= t0 + 6e9)

    def run(ticks: bool) -> tuple[list, list[int], list]:
        live, retired = [], []
        with Fleet(rec.setup, retire_after_s=2.0) as fleet:
            fleet.push(before)
            if ticks:
                for t in range(int(3.5e9), int(6e9), int(0.5e9)):
                    retired.extend(fleet.advance(t0 + t))
                    live.append(fleet.live_tags)
            fleet.push(after)
            fleet.flush()
            return fleet.tracks(), live, retired

    untold, _, _ = run(False)
    tracks, live, retired = run(True)
    assert live[0] == 2 and live[-1] == 0  # both tags were read until ~3 s: gone 2 s later
    assert {p.epc for p in retired} <= {t.epc for t in tracks}
    assert all(p.point.t_ns <= t0 + 3.1e9 for p in retired)
    assert [(t.epc, t.track, t.reads) for t in tracks] == [(t.epc, t.track, t.reads) for t in untold]
    own = ~np.isin(reads.epc, [r["epc"] for r in rec.setup.reference_tags])
    assert {t.track for t in tracks} == {0, 1} and sum(t.reads for t in tracks) == int(np.sum(own & ~quiet))
    # a read older than the clock is refused, not silently split into the past
    splitter = EpcSplitter(100_000_000)
    splitter.push(before)
    splitter.advance(t0 + int(4e9))
    with pytest.raises(RecordingError, match="time order"):
        splitter.push(before.select(slice(-1, None)))


def test_the_reference_tags_calibrate_once_for_every_worker_with_tags():
    epcs = ["E2000001", "E2000002", "E2000003", "E2000004", "E2AAAAAA"]
    n = 400
    t = np.arange(n, dtype=np.int64) * 20_000_000  # every 100 ms slice reads each EPC once
    antennas = {1: (0.0, 0.0, 1.0), 2: (1.0, 0.0, 1.0)}
    reference = {"epc": "E2AAAAAA", "x": 0.5, "y": 2.0, "z": 1.0}
    port = np.where(np.arange(n) % 10 < 5, 1, 2)
    offset = np.where(port == 1, 0.5, 2.0)  # what the reference tag's reads must give
    d = np.linalg.norm(np.array([reference["x"], reference["y"], reference["z"]]) - np.array([antennas[p] for p in port]),
                       axis=1)
    reads = TagReads(t_ns=t, epc=np.array([epcs[i % 5] for i in range(n)]), antenna=port,
                     phase_rad=wrap_phase(offset + 4 * np.pi * d / wavelength_m(866.9e6)),
                     frequency_hz=np.full(n, 866.9e6), rssi_dbm=np.zeros(n), doppler_hz=np.zeros(n))
    router = Router(PhaseOffsetCalibration([reference], antennas), retire_after_s=10.0)
    splitter = EpcSplitter(100_000_000)
    routed = [router.route(s) for s in splitter.push(reads) + splitter.flush()]
    assert not any("E2AAAAAA" in s.reads or "E2AAAAAA" in s.born for s in routed)
    assert sorted(e for s in routed for e in s.born) == epcs[:4]
    handed = [(s.start_ns, s.calibration) for s in routed if s.calibration is not None]
    # at once for each new channel (antenna 1 in the first slice, antenna 2 in the second), then
    # once a second: 8 s of reads
    assert [start for start, _ in handed][:2] == [0, 100_000_000]
    assert all(b - a >= CALIBRATION_EVERY_S * 1e9 for (a, _), (b, _) in zip(handed[1:], handed[2:]))
    assert 8 <= len(handed) <= 10
    last = handed[-1][1]
    assert set(last) == {(1, 866_900_000), (2, 866_900_000)}
    assert [last[k][0] for k in sorted(last)] == pytest.approx([0.5, 2.0], abs=1e-9)
    for w in range(3):
        parts = [s.part(w, 3) for s in routed]
        assert all(p.calibration is s.calibration for p, s in zip(parts, routed) if s.calibration is not None)
        assert all(worker_of(e, 3) == w for p in parts if p is not None for e in p.reads)
    # a tag born later starts from the offsets handed over last, and its tracker uses them
    late = Router(PhaseOffsetCalibration([reference], antennas))
    slices = splitter.push(reads.select(np.array([e != "E2000004" or i > 200 for i, e in enumerate(reads.epc)])))
    slices += splitter.flush()
    births = [s.born["E2000004"] for s in map(late.route, slices) if "E2000004" in s.born]
    (born,) = births
    assert born.calibration is not None and set(born.calibration) == set(last)
    tracker = PhaseOffsetCalibration([reference], antennas)
    tracker.use(born.calibration)
    tracker.add(reads)  # ignored: the driver calibrates
    assert tracker.offset(2, 866.9e6) == born.calibration[(2, 866_900_000)][0]
    assert Router(None).route(slices[0]).calibration is None  # no reference tags: nothing to hand over


def test_bad_engines_and_options():
    from fg_rfid.fixed.all_tags.engines import make_engine
    from fg_rfid.fixed.all_tags.fleet import method_options

    group = (None, None, "fg", None)
    with pytest.raises(EngineError, match="unknown engine"):
        make_engine("spark", group)
    with pytest.raises(EngineError, match="at least 1"):
        make_engine("local", group, workers=0)
    with pytest.raises(EngineError, match="cannot reach the Ray cluster"):
        make_engine("ray", group, workers=1, ray_address="127.0.0.1:1")
    with pytest.raises(EngineError, match="not HOST:PORT"):
        make_engine("ray", group, workers=1, ray_address="nowhere")
    with pytest.raises(EstimationError, match="unknown tracking method"):
        method_options("pf", {})


def test_cli_json_of_every_tag(two_visitors):
    proc = run_cli("track", two_visitors, "--all-tags", "--workers", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert {"method", "engine", "runtime_s", "tracks"} <= set(doc)
    assert (doc["method"], doc["engine"]) == ("fg", "local")
    assert len(doc["tracks"]) == 2
    for track in doc["tracks"]:
        assert {"epc", "track", "positions"} <= set(track)
        assert {"t_ns", "x", "y", "sigma_x", "sigma_y"} <= set(track["positions"][0])
    refs = {t["epc"] for t in open_recording(two_visitors).setup.reference_tags}
    assert not refs & {t["epc"] for t in doc["tracks"]}


def test_cli_live_json_lines(two_visitors):
    proc = run_cli("track", two_visitors, "--all-tags", "--live", "--speed", "1000", "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    lines = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len({line["epc"] for line in lines}) == 2
    assert all({"epc", "track", "t_ns", "x", "y", "sigma_x", "sigma_y"} <= set(line) for line in lines)


@pytest.mark.parametrize("args, message", [
    (["--all-tags", "--engine", "spark"], "invalid choice: 'spark'"),
    (["--all-tags", "--epc", "E2"], "--epc is for one tag"),
    (["--engine", "ray"], "--engine goes with --all-tags"),
    (["--all-tags", "--engine", "ray", "--ray-address", "127.0.0.1:1"], "cannot reach the Ray cluster at 127.0.0.1:1"),
    (["--all-tags", "--ray-address", "127.0.0.1:1"], "goes with --engine ray"),
    (["--all-tags", "--workers", "0"], "at least 1"),
])
def test_cli_errors(two_visitors, args, message):
    line = assert_clean_error(run_cli("track", two_visitors, *args, timeout=120))
    assert message in line


def test_nn_kf_per_tag_is_the_single_tag_pipeline(two_visitors):
    from fg_rfid.fixed.track import track

    result = track_all_tags(two_visitors, "nn-kf", engine="inline")
    assert len(result.tracks) == 2
    for t in result.tracks:
        alone = track(two_visitors, method="nn-kf", epc=t.epc)
        assert [p.to_json() for p in t.positions] == [p.to_json() for p in alone.positions]


def test_a_tracker_that_raises_stops_only_its_own_tag(two_visitors, inline_tracks, monkeypatch):
    from fg_rfid.fixed.factor_graph import FactorGraphTracker

    broken = inline_tracks.tracks[0].epc
    push = FactorGraphTracker.push

    def failing(self, reads):
        if self.epc == broken.lower() and np.any(np.char.lower(reads.epc.astype(str)) == self.epc):
            raise RuntimeError("Indeterminate linear system detected")
        return push(self, reads)

    monkeypatch.setattr(FactorGraphTracker, "push", failing)
    result = track_all_tags(two_visitors, engine="inline")
    by_epc = {t.epc: t for t in result.tracks}
    assert by_epc[broken].positions == [] and "RuntimeError: Indeterminate" in by_epc[broken].error
    other = next(t for t in inline_tracks.tracks if t.epc != broken)
    assert by_epc[other.epc].to_json() == other.to_json()


def test_without_reference_tags_each_track_is_the_single_tag_track(tmp_path):
    from fg_rfid.fixed.track import track

    path = tmp_path / "two-calibrated.mcap"
    simulate_fixed("human", 8, path, duration_s=8.0, keep_messages=False, second_tag=True)
    result = track_all_tags(path, engine="inline")
    assert len(result.tracks) == 2
    # pushed slice by slice or all at once, a tracker sees the same intervals; only the
    # reference tags' calibration could tell the two apart, and there are none here
    for t in result.tracks:
        assert [p.to_json() for p in t.positions] == [p.to_json() for p in track(path, epc=t.epc).positions]


def test_ctrl_c_ends_a_live_run_on_the_pool_cleanly(two_visitors):
    import os
    import signal
    import subprocess
    import sys

    args = [sys.executable, "-m", "fg_rfid", "track", str(two_visitors), "--all-tags", "--live", "--workers", "1"]
    # a session of its own: Ctrl-C at a terminal reaches the driver and its workers at once
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        first = json.loads(proc.stdout.readline())
        assert {"epc", "track", "t_ns"} <= set(first)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130
    assert "Traceback" not in err
    assert err.splitlines()[-1].startswith("fg-rfid track: interrupted after")


def test_out_writes_one_scene_entity_per_tag(two_visitors, inline_tracks, tmp_path):
    from collections import defaultdict

    import jsonschema
    from mcap.reader import make_reader

    from fg_rfid.export.foxglove import TAG, TAGS, UNCERTAINTY, export_all_tags

    out = tmp_path / "est.mcap"
    export_all_tags(two_visitors, inline_tracks.tracks, out)
    entities, deleted, poses = defaultdict(int), set(), 0
    with open(out, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic == TAG:
                # the contract's /estimate/tag: one pose per estimate
                jsonschema.validate(json.loads(message.data), json.loads(schema.data))
                poses += 1
            if channel.topic not in (TAGS, UNCERTAINTY):
                continue
            doc = json.loads(message.data)
            jsonschema.validate(doc, json.loads(schema.data))
            for entity in doc["entities"]:
                entities[(channel.topic, entity["id"])] += 1
            deleted |= {(channel.topic, d["id"]) for d in doc["deletions"]}
    epcs = {t.epc for t in inline_tracks.tracks}
    for t in inline_tracks.tracks:
        # a sphere per position, an ellipse per position, a trail about once a second
        assert entities[(TAGS, t.epc)] == len(t.positions) == entities[(UNCERTAINTY, t.epc)]
        assert 0 < entities[(TAGS, f"{t.epc}/trail")] <= len(t.positions)
    assert {e for _, e in entities} == epcs | {f"{e}/trail" for e in epcs}
    assert deleted == {(TAGS, e) for e in epcs} | {(TAGS, f"{e}/trail") for e in epcs} | {(UNCERTAINTY, e) for e in epcs}
    assert poses == sum(len(t.positions) for t in inline_tracks.tracks)
    # the recording is copied too: the output is itself a recording with every tag's reads
    assert open_recording(out).epc_counts() == open_recording(two_visitors).epc_counts()
