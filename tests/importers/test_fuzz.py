"""Fuzzing: importers and the recording reader either succeed or raise their typed error.

Whatever an input holds (malformed rows, wrong types, truncation, random bytes), an import
either writes a recording that passes the reader's validation and accounts for every row, or
raises ImportFormatError; the reader either reads a file or raises RecordingError.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.writer import Writer

from fg_rfid.errors import ImportFormatError, RecordingError
from fg_rfid.importers import import_logs, parse_mapping
from fg_rfid.recording import READS, Setup, open_recording, summarize, write_recording
from fg_rfid.recording.schemas import SETUP_METADATA_NAME, TOPICS, schema_bytes
from tests.importers.logs import DATA

SETUP = {
    "mode": "fixed",
    "antennas": [{"port": 1, "x": 0.0, "y": 0.0, "z": 1.0}],
    "hop_table_hz": [865.7e6, 866.3e6, 866.9e6, 867.5e6],
}
MAP = "t=time_s:s,epc=tag,antenna=ant,phase=phase_deg:deg,frequency=freq_mhz:mhz,rssi=rssi"
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

SLLURP_KEYS = [
    "EPC",
    "EPC-96",
    "AntennaID",
    "ChannelIndex",
    "ImpinjRFPhaseAngle",
    "ImpinjPeakRSSI",
    "ImpinjRFDopplerFrequency",
    "FirstSeenTimestampUTC",
    "LastSeenTimestampUTC",
    "TagSeenCount",
    "PeakRSSI",
    "frequency_hz",
]
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=30),
    st.binary(max_size=16),
    st.sampled_from([0, 1, 4095, 4096, 1_700_000_000_000_000, "300833B2DDD9014000000000", b"e2801160"]),
)
values = st.one_of(scalars, st.tuples(scalars), st.lists(scalars, max_size=3))
cells = st.one_of(
    st.text(alphabet=st.characters(blacklist_categories=["Cs"]), max_size=12),
    st.sampled_from(["", "NaN", "inf", "-1", "0", "1", "866.9", "902.75", "3.14", "E280", "1716200000000000", '"', ";"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)
def import_or_refuse(fmt: str, files: dict[str, bytes], **kwargs) -> None:
    """Writes ``files`` into a temporary folder and imports them (reader log first)."""
    with tempfile.TemporaryDirectory() as tmp:
        paths = {}
        for name, content in files.items():
            paths[name] = Path(tmp) / name
            paths[name].write_bytes(content)
        for key in ("imu", "commands"):
            if key in paths:
                kwargs[key] = paths.pop(key)
        out = Path(tmp) / "out.mcap"
        try:
            report = import_logs(fmt, list(paths.values()), out, **kwargs)
        except ImportFormatError:
            assert not out.exists()
            return
        assert sum(report.rows_in.values()) == sum(report.rows_out.values()) + len(report.rejected)
        json.dumps(report.to_json(), allow_nan=False)
        summary = summarize(out)
        assert summary.topics.get(READS, 0) == report.rows_out[READS] > 0
        assert len(open_recording(out).reads()) == report.rows_out[READS]


def sllurp_line(report: dict, as_python: bool) -> str:
    if as_python:
        return repr(report)
    return json.dumps({k: (v.hex() if isinstance(v, bytes) else v) for k, v in report.items()}, default=repr)


VALID_REPORT = {
    "EPC-96": b"300833b2ddd9014000000000",
    "AntennaID": (1,),
    "ChannelIndex": (2,),
    "ImpinjRFPhaseAngle": (1234,),
    "ImpinjPeakRSSI": (-5150,),
    "ImpinjRFDopplerFrequency": (32,),
    "FirstSeenTimestampUTC": (1_700_000_000_000_000,),
    "TagSeenCount": (1,),
}


@st.composite
def sllurp_reports(draw) -> dict:
    """A valid report with some keys dropped and some values replaced by anything."""
    report = dict(VALID_REPORT)
    report["FirstSeenTimestampUTC"] = (1_700_000_000_000_000 + draw(st.integers(0, 10**7)),)
    for key in draw(st.lists(st.sampled_from(SLLURP_KEYS), max_size=3)):
        if draw(st.booleans()):
            report.pop(key, None)
        else:
            report[key] = draw(values)
    return report


@FUZZ
@given(
    reports=st.lists(sllurp_reports(), max_size=8),
    as_python=st.booleans(),
    per_line=st.integers(min_value=1, max_value=3),
    junk=st.lists(st.text(max_size=40), max_size=3),
)
def test_sllurp_random_reports(reports: list[dict], as_python: bool, per_line: int, junk: list[str]) -> None:
    lines = [sllurp_line(r, as_python) for r in reports]
    if per_line > 1 and as_python:
        lines = [repr(reports[i : i + per_line]) for i in range(0, len(reports), per_line)]
    import_or_refuse("sllurp", {"log.txt": "\n".join(lines + junk).encode("utf-8", "surrogatepass")}, setup=SETUP)


@st.composite
def csv_rows(draw, template: list[str], time_column: int, time_step: float, time_start: float = 0.0) -> list[str]:
    """Rows from ``template`` (increasing time) with some cells replaced, dropped or added."""
    rows = []
    for k in range(draw(st.integers(min_value=0, max_value=10))):
        row = list(template)
        row[time_column] = repr(time_start + k * time_step) if time_start == 0 else str(int(time_start + k * time_step))
        for _ in range(draw(st.integers(min_value=0, max_value=2))):
            what = draw(st.sampled_from(["replace", "replace", "drop", "add"]))
            i = draw(st.integers(min_value=0, max_value=len(row) - 1))
            if what == "replace":
                row[i] = draw(cells)
            elif what == "drop":
                del row[i]
            else:
                row.insert(i, draw(cells))
        rows.append(row)
    return rows


def _mutate(content: bytes, data: st.DataObject) -> bytes:
    """A truncated copy of ``content`` with a few bytes replaced or inserted."""
    cut = data.draw(st.integers(min_value=0, max_value=len(content)))
    out = bytearray(content[:cut])
    for _ in range(data.draw(st.integers(min_value=0, max_value=4))):
        if not out:
            break
        i = data.draw(st.integers(min_value=0, max_value=len(out) - 1))
        if data.draw(st.booleans()):
            out[i] = data.draw(st.integers(min_value=0, max_value=255))
        else:
            out[i:i] = data.draw(st.binary(min_size=1, max_size=4))
    return bytes(out)


SAMPLES = {
    "sllurp": [("sllurp_reads.jsonl", {}), ("sllurp_tuples.log", {})],
    "octane-csv": [("octane.csv", {}), ("itemtest.csv", {})],
    "csv": [("handheld_reads.csv", {"mapping": MAP})],
}


@FUZZ
@given(
    fmt_sample=st.sampled_from([(fmt, s) for fmt, samples in SAMPLES.items() for s in samples]), data=st.data()
)
def test_truncated_and_corrupted_reader_logs(fmt_sample, data: st.DataObject) -> None:
    fmt, (name, kwargs) = fmt_sample
    content = _mutate((DATA / name).read_bytes(), data)
    import_or_refuse(fmt, {name: content}, setup=SETUP, **kwargs)


OCTANE_HEADER = ",".join(
    ["Epc", "AntennaPortNumber", "ChannelInMhz", "FirstSeenTime", "LastSeenTime", "PeakRssiInDbm"]
    + ["PhaseAngleInRadians", "RfDopplerFrequency", "TagSeenCount"]
)
OCTANE_ROW = ["E2801160600002054E8B3C1A", "1", "902.75", "0", "0", "-52.5", "1.5708", "0.5", "1"]


@FUZZ
@given(rows=csv_rows(OCTANE_ROW, 4, 15_000, 1_716_200_000_000_000), delimiter=st.sampled_from([",", ";"]))
def test_octane_random_rows(rows: list[list[str]], delimiter: str) -> None:
    text = "\n".join([OCTANE_HEADER.replace(",", delimiter)] + [delimiter.join(r) for r in rows])
    import_or_refuse("octane-csv", {"tags.csv": text.encode("utf-8", "surrogatepass")}, setup=SETUP)


@FUZZ
@given(
    rows=csv_rows(["0", "E2801160600002054E8B3C1A", "1", "12.3", "866.9", "-61.0"], 0, 0.25),
    mapping=st.sampled_from([MAP, MAP.replace("phase_deg:deg", "phase_deg:impinj")]),
)
def test_generic_csv_random_rows(rows: list[list[str]], mapping: str) -> None:
    text = "\n".join(["time_s,tag,ant,phase_deg,freq_mhz,rssi"] + [",".join(r) for r in rows])
    import_or_refuse("csv", {"reads.csv": text.encode("utf-8", "surrogatepass")}, setup=SETUP, mapping=mapping)


@FUZZ
@given(text=st.text(max_size=80))
def test_parse_mapping_random_text(text: str) -> None:
    try:
        mapping = parse_mapping(text)
    except ImportFormatError:
        return
    assert {"t", "epc", "phase"} <= set(mapping)


IMU_LOGS = [
    ("t,yaw_rad", ["0", "0.5"]),
    ("t_ms,yaw_deg", ["0", "30.0"]),
    ("t,gx,gy,gz,ax,ay,az", ["0", "0", "0", "0.5", "0", "0", "9.81"]),
    ("t,gx,gy,gz,ax,ay,az,mx,my,mz", ["0", "0", "0", "0.5", "0", "0", "9.81", "0.2", "0", "-0.4"]),
]


@FUZZ
@given(log=st.sampled_from(IMU_LOGS), data=st.data())
def test_imu_random_rows(log: tuple[str, list[str]], data: st.DataObject) -> None:
    header, template = log
    rows = data.draw(csv_rows(template, 0, 0.02))
    text = "\n".join([header] + [",".join(r) for r in rows])
    files = {"reads.csv": (DATA / "handheld_reads.csv").read_bytes(), "imu": text.encode("utf-8", "surrogatepass")}
    import_or_refuse("csv", files, mapping=MAP)


@FUZZ
@given(
    rows=st.lists(
        st.tuples(
            st.one_of(st.floats(min_value=-1e3, max_value=1e3).map(repr), cells),
            st.sampled_from(["SCAN", "TURN", "MOVE", "scan", "JUMP", ""]),
            st.sampled_from(["start", "end", "END", "begin", ""]),
        ),
        max_size=12,
    )
)
def test_commands_random_rows(rows: list[tuple[str, str, str]]) -> None:
    text = "\n".join(["t,command,event"] + [",".join(r) for r in rows])
    files = {"reads.csv": (DATA / "handheld_reads.csv").read_bytes(), "commands": text.encode("utf-8", "surrogatepass")}
    import_or_refuse("csv", files, mapping=MAP)


@FUZZ
@given(
    fmt_kwargs=st.sampled_from([("sllurp", {}), ("octane-csv", {}), ("csv", {"mapping": MAP})]),
    content=st.binary(max_size=300),
)
def test_random_bytes_as_reader_log(fmt_kwargs, content: bytes) -> None:
    fmt, kwargs = fmt_kwargs
    import_or_refuse(fmt, {"log": content}, setup=SETUP, **kwargs)


# -- the recording reader -------------------------------------------------------------------


def read_or_refuse(path: Path) -> None:
    try:
        summarize(path)
        rec = open_recording(path)
        rec.reads()
        rec.yaw()
        rec.commands()
    except RecordingError:
        pass


def _valid_recording(path: Path) -> None:
    reads = [
        {
            "t_ns": k * 1_000_000,
            "epc": "AB12",
            "antenna": 1 + k % 2,
            "phase_rad": (0.3 * k) % (2 * math.pi),
            "frequency_hz": 866.9e6,
            "rssi_dbm": -50.0,
            "doppler_hz": None,
        }
        for k in range(40)
    ]
    yaw = [{"t_ns": k * 5_000_000, "yaw_rad": 0.01 * k} for k in range(10)]
    write_recording(path, Setup(mode="fixed"), {READS: reads, "/imu/yaw": yaw})


@FUZZ
@given(content=st.binary(max_size=400), with_magic=st.booleans())
def test_reader_random_bytes(content: bytes, with_magic: bool) -> None:
    magic = b"\x89MCAP0\r\n"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "random.mcap"
        path.write_bytes(magic + content + magic if with_magic else content)
        read_or_refuse(path)


@FUZZ
@given(data=st.data())
def test_reader_truncated_and_corrupted_recording(data: st.DataObject) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "valid.mcap"
        _valid_recording(path)
        content = path.read_bytes()
        path.write_bytes(_mutate(content, data))
        read_or_refuse(path)
        # Keep the footer magic, so the reader gets past its envelope check into the records.
        mutated = bytearray(content)
        for _ in range(data.draw(st.integers(min_value=1, max_value=6))):
            i = data.draw(st.integers(min_value=8, max_value=len(content) - 9))
            mutated[i] = data.draw(st.integers(min_value=0, max_value=255))
        path.write_bytes(bytes(mutated))
        read_or_refuse(path)


@FUZZ
@given(
    payload=st.one_of(
        st.binary(max_size=60),
        st.text(max_size=60).map(lambda s: s.encode("utf-8", "surrogatepass")),
        st.dictionaries(
            st.sampled_from([*TOPICS[READS][1], "yaw_rad", "command", "event", "x"]),
            scalars.filter(lambda v: not isinstance(v, bytes)),
        ).map(lambda d: json.dumps(d).encode()),
    ),
    topic=st.sampled_from([READS, "/imu/yaw", "/handheld/command"]),
)
def test_reader_corrupted_message_json(payload: bytes, topic: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bad_message.mcap"
        with open(path, "wb") as f:
            writer = Writer(f)
            writer.start(profile="", library="fuzz")
            schema = writer.register_schema(TOPICS[topic][0], "jsonschema", schema_bytes(topic))
            channel = writer.register_channel(topic, "json", schema)
            writer.add_message(channel, log_time=0, data=payload, publish_time=0)
            writer.add_metadata(SETUP_METADATA_NAME, Setup(mode="fixed").to_metadata())
            writer.finish()
        read_or_refuse(path)
