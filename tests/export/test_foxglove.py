"""``locate --out`` / ``track --out``: the input's records plus estimates in Foxglove's schemas."""

import json
from collections import defaultdict

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from fg_rfid.export.foxglove import ESTIMATE_SCHEMAS, export_track, track_messages
from fg_rfid.export.schemas import foxglove_json_schema
from fg_rfid.estimate import TrackPoint, TrackResult
from fg_rfid.recording import open_recording
from fg_rfid.sim.fixed import simulate_fixed
from tests.cli_helpers import assert_clean_error, run_cli

HANDHELD = "data/handheld-exp2a-seed1.mcap"
FOXGLOVE_TYPES = ("foxglove.PoseInFrame", "foxglove.PosesInFrame", "foxglove.SceneUpdate")


@pytest.fixture(scope="module")
def fixed_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "straight.mcap"
    simulate_fixed("straight", 3, out=path, duration_s=6.0)
    return path


@pytest.fixture(scope="module")
def tracked(fixed_recording, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "est.mcap"
    proc = run_cli("track", fixed_recording, "--out", out, "--json")
    assert proc.returncode == 0, proc.stderr
    return out, json.loads(proc.stdout)


@pytest.fixture(scope="module")
def located(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "walk-est.mcap"
    proc = run_cli("locate", HANDHELD, "--out", out, "--json")
    assert proc.returncode == 0, proc.stderr
    return out, json.loads(proc.stdout)


def _read(path):
    """topic -> [(schema name, schema encoding, schema data, message encoding, log time, data)], metadata."""
    topics = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            topics[channel.topic].append((schema.name if schema else None, schema.encoding if schema else None,
                                          schema.data if schema else None, channel.message_encoding,
                                          message.log_time, message.data))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return topics, metadata


def _check_estimates_validate(topics):
    """Every estimate message is JSON and validates against the schema its channel names."""
    checked = 0
    for topic, schema_name in ESTIMATE_SCHEMAS.items():
        for name, encoding, data, message_encoding, _, payload in topics.get(topic, []):
            assert (name, encoding, message_encoding) == (schema_name, "jsonschema", "json")
            schema = json.loads(data)
            jsonschema.Draft202012Validator.check_schema(schema)
            jsonschema.validate(json.loads(payload), schema)
            checked += 1
    return checked


def test_schemas_are_the_sdk_types_and_reject_incomplete_messages():
    for name in FOXGLOVE_TYPES:
        schema = foxglove_json_schema(name)
        assert schema["title"] == name
        jsonschema.Draft202012Validator.check_schema(schema)
    pose = foxglove_json_schema("foxglove.PoseInFrame")
    assert set(pose["properties"]) == {"timestamp", "frame_id", "pose"}
    good = {"timestamp": {"sec": 1, "nsec": 5}, "frame_id": "world",
            "pose": {"position": {"x": 1.0, "y": 2.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}
    jsonschema.validate(good, pose)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**good, "timestamp": 1.0}, pose)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"timestamp": good["timestamp"], "frame_id": "world"}, pose)


def test_track_out_copies_the_input_and_adds_valid_estimates(fixed_recording, tracked):
    out, doc = tracked
    src, src_meta = _read(fixed_recording)
    got, got_meta = _read(out)
    for topic, messages in src.items():
        assert got[topic] == messages, topic  # byte for byte, schema and times included
    assert got_meta["fg_rfid.setup"] == src_meta["fg_rfid.setup"]
    assert _check_estimates_validate(got) > 3 * len(doc["positions"])
    poses = [json.loads(m[-1]) for m in got["/estimate/tag"]]
    assert len(poses) == len(doc["positions"])
    for pose, p in zip(poses, doc["positions"]):
        assert pose["frame_id"] == "world"
        assert pose["timestamp"]["sec"] * 10**9 + pose["timestamp"]["nsec"] == p["t_ns"]
        assert pose["pose"]["position"]["x"] == pytest.approx(p["x"]) and pose["pose"]["position"]["y"] == pytest.approx(p["y"])
    antennas = json.loads(got["/setup/antennas"][0][-1])["entities"][0]
    setup = open_recording(fixed_recording).setup.antenna_positions()
    assert [(s["pose"]["position"]["x"], s["pose"]["position"]["y"]) for s in antennas["spheres"]] == [xyz[:2] for xyz in setup.values()]
    errors = [json.loads(m[-1])["error_m"] for m in got["/estimate/error"]]
    assert errors and max(errors) < 0.5  # the truth is in the file, and the track follows it
    # the output is itself a recording: the tracker reads it and skips the estimate topics
    assert open_recording(out).reads().t_ns.tolist() == open_recording(fixed_recording).reads().t_ns.tolist()


def test_ellipse_is_the_one_sigma_outline_of_the_covariance():
    from fg_rfid.export.messages import ellipse_entity

    cov = np.array([[0.09, 0.0], [0.0, 0.01]])
    rot = np.array([[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]])
    sphere = ellipse_entity(0, "world", "tag", 1.0, 2.0, 0.0, rot @ cov @ rot.T)["spheres"][0]
    assert sphere["size"]["x"] == pytest.approx(0.6) and sphere["size"]["y"] == pytest.approx(0.2)
    q = sphere["pose"]["orientation"]
    assert 2 * np.arctan2(q["z"], q["w"]) == pytest.approx(0.5)


def test_reexporting_an_export_replaces_its_estimates(fixed_recording, tracked, tmp_path):
    out, doc = tracked
    result = TrackResult(method="fg", epc=doc["epc"], runtime_s=0.0,
                         positions=[TrackPoint(t_ns=p["t_ns"], x=p["x"], y=p["y"], sigma_x=p["sigma_x"], sigma_y=p["sigma_y"])
                                    for p in doc["positions"][:5]])
    again = tmp_path / "again.mcap"
    counts = export_track(out, result, again)
    topics, _ = _read(again)
    assert len(topics["/estimate/tag"]) == counts["/estimate/tag"] == 5
    assert len(track_messages(open_recording(out), result)) == sum(counts.values())


def test_locate_out_handheld_frames_and_user_poses(located):
    out, doc = located
    topics, _ = _read(out)
    assert _check_estimates_validate(topics) > 0
    users = [json.loads(m[-1]) for m in topics["/estimate/user"]]
    assert len(users) == len(doc["estimates"])
    tag = json.loads(topics["/estimate/tag"][-1][-1])
    assert {u["frame_id"] for u in users} == {tag["frame_id"]} == {"first_scan"}
    assert tag["pose"]["position"]["x"] == pytest.approx(doc["target"]["x"])
    # each user pose is where its SCAN's estimate puts the user relative to the located tag
    for u, e in zip(users, doc["estimates"]):
        p, q = u["pose"]["position"], u["pose"]["orientation"]
        heading = 2 * np.arctan2(q["z"], q["w"]) + np.radians(e["bearing_deg"])
        reach = np.array([p["x"], p["y"]]) + e["distance_m"] * np.array([np.cos(heading), np.sin(heading)])
        assert reach == pytest.approx([doc["target"]["x"], doc["target"]["y"]], abs=1e-6)


def test_out_onto_the_input_is_a_clean_error(fixed_recording):
    line = assert_clean_error(run_cli("track", fixed_recording, "--out", fixed_recording))
    assert "is the input recording" in line


def test_the_layout_in_docs_is_the_generated_one_and_names_written_topics():
    from pathlib import Path

    from fg_rfid.export.layout import foxglove_layout

    text = foxglove_layout()
    assert Path("docs/foxglove-layout.json").read_text() == text
    layout = json.loads(text)
    scene = layout["content"]["items"][0]["content"]
    assert scene["panelType"] == "ThreeDee" and set(scene["config"]["topics"]) <= set(ESTIMATE_SCHEMAS)
    plots = [item["content"] for item in layout["content"]["items"][1]["content"]["items"]]
    series = [path["value"] for plot in plots for path in plot["config"]["paths"]]
    assert all(plot["panelType"] == "Plot" for plot in plots) and "/estimate/error.error_m" in series
    assert {s.split(".")[0] for s in series} <= set(ESTIMATE_SCHEMAS)


def test_locate_out_known_trajectory_in_the_world_frame(tmp_path):
    from fg_rfid.export.foxglove import export_locate
    from fg_rfid.handheld.locate import locate
    from fg_rfid.recording import Setup, write_recording
    from tests.known_trajectory.test_graph import AREA, rail_recording

    tag = np.array([0.3, 0.8])
    reads, poses = rail_recording(7, tag)
    path = tmp_path / "rail.mcap"
    write_recording(path, Setup(mode="known_trajectory", area=AREA, target_epc="E200"), {
        "/rfid/reads": reads.to_messages(),
        "/device/pose": [{"t_ns": int(t), "x": float(x), "y": float(y), "z": float(z)}
                         for t, x, y, z in zip(poses.t_ns, poses.x, poses.y, poses.z)],
        "/truth/tag_position": [{"t_ns": 0, "epc": "E200", "x": float(tag[0]), "y": float(tag[1]), "z": 0.0}],
    })
    result = locate(path)
    counts = export_locate(path, result, tmp_path / "est.mcap")
    topics, _ = _read(tmp_path / "est.mcap")
    assert _check_estimates_validate(topics) == sum(counts.values())
    pose = json.loads(topics["/estimate/tag"][0][-1])
    assert pose["frame_id"] == "world" and topics["/estimate/tag"][0][4] == int(poses.t_ns[-1])
    assert (pose["pose"]["position"]["x"], pose["pose"]["position"]["y"]) == pytest.approx((result.target.x, result.target.y))
    path_line = json.loads(topics["/setup/antennas"][0][-1])["entities"][0]["lines"][0]
    assert len(path_line["points"]) == len(poses.t_ns)
    error = json.loads(topics["/estimate/error"][0][-1])
    assert error["error_m"] == pytest.approx(np.hypot(result.target.x - tag[0], result.target.y - tag[1])) and error["error_m"] < 0.01
