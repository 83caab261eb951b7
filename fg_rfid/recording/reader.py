"""Streaming, validating reader of fg_rfid recordings (MCAP, docs/contract.md section 2).

Messages are decoded one by one in file order, and typed arrays are built only for what is
asked (the reads, the IMU yaw, ...); the reads, once decoded, are kept for the next question
(which EPCs, then one EPC's reads), and :meth:`Recording.read_chunks` streams them with bounded
memory for recordings too large to hold; :meth:`Recording.epc_slices` splits them by EPC in the
same single pass, slice by slice (:class:`EpcSplitter`, what tracking every tag reads). Every message is checked as it passes; anything that breaks the contract raises ``RecordingError``
with the topic, the message's position and what to fix.

The typed arrays are decoded a chunk at a time (issue 14: ``fg-rfid info`` under 0.5 s): each
message is parsed straight into a typed record (``msgspec``, which checks the types and the
required fields while it parses), the columns are built and range-checked with numpy, and the
time order is checked per column. A chunk where anything fails that test, or that the fast
path cannot read (text that is not ASCII), is read again message by message through the
checker, which raises the first error in file order with its message, as before; a chunk that
passes it holds nothing the checker would refuse (``tests/recording`` compares the two).

Files from other writers are read too: extra fields are ignored, schemas are not required to
be fg_rfid's own, and a file without a summary section is read by streaming alone. Topics
outside the format (a robot's camera, protobuf or CDR messages, fg_rfid's own estimates) are
skipped without decoding (docs/contract.md section 4); :meth:`Recording.foreign_topics` lists them.
"""

from __future__ import annotations

import json
import math
import os
import re
import struct
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from operator import attrgetter
from pathlib import Path
from typing import Any, Literal, Optional

import msgspec
import numpy as np
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Metadata, Schema
from numpy.typing import NDArray
from zstandard import ZstdError

from fg_rfid.errors import RecordingError
from fg_rfid.recording.mcap_records import MessageBatch, iter_items, iter_records
from fg_rfid.recording.schemas import (
    COMMAND,
    DEVICE_POSE,
    READS,
    REQUIRED_TOPICS,
    SETUP_METADATA_NAME,
    TOPICS,
    TRUTH_TAG_POSITION,
    TRUTH_USER_POSE,
    YAW,
)
from fg_rfid.recording.setup import Setup
from fg_rfid.recording.types import Commands, DevicePoses, TagPositions, TagReads, UserPoses, YawSamples, _Columns
from fg_rfid.signal import FREQUENCY_RANGE_HZ

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: What the mcap library raises on a corrupt file: its own errors, but also struct, zstd and lz4
#: errors (ZstdError, RuntimeError), and OverflowError or MemoryError for a corrupt record length.
_CORRUPT_MCAP = (McapError, EOFError, ValueError, AssertionError, KeyError, IndexError, struct.error,
                 OverflowError, MemoryError, RuntimeError, ZstdError)
DEFAULT_CHUNK_READS = 65536
PHASE_TOLERANCE_RAD = 1e-9


@dataclass(frozen=True)
class _Plan:
    """A topic's schema as :meth:`Recording._is_valid` tests it: the fields by kind."""

    required: tuple[str, ...]
    integers: tuple[str, ...]
    numbers: tuple[str, ...]
    optional_numbers: tuple[str, ...]
    strings: tuple[str, ...]
    enums: tuple[tuple[str, frozenset[str]], ...]


def _plan(topic: str) -> _Plan:
    _, properties, required = TOPICS[topic]

    def of(kind: Any) -> tuple[str, ...]:
        return tuple(key for key, spec in properties.items() if spec.get("type") == kind)

    enums = tuple((key, frozenset(spec["enum"])) for key, spec in properties.items() if "enum" in spec)
    return _Plan(tuple(required), of("integer"), of("number"), of(["number", "null"]), of("string"), enums)


_PLANS = {topic: _plan(topic) for topic in TOPICS}
#: A valid EPC: hexadecimal digits, at least one.
_HEX_EPC = re.compile(r"[0-9A-Fa-f]+")
#: The exact types of a JSON number as ``json`` decodes it (``bool`` is not one).
_NUMBER_TYPES = (int, float)
#: The integers the typed arrays hold (``t_ns``, ``antenna``: numpy int64).
_INT64_RANGE = (-(2 ** 63), 2 ** 63 - 1)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


#: The typed arrays of each topic (their fields are the schema's properties).
_TYPES: dict[str, type[_Columns]] = {READS: TagReads, YAW: YawSamples, COMMAND: Commands, DEVICE_POSE: DevicePoses,
                                     TRUTH_USER_POSE: UserPoses, TRUTH_TAG_POSITION: TagPositions}


def _record_type(topic: str) -> tuple[type[msgspec.Struct], tuple[tuple[str, type], ...]]:
    """The ``msgspec`` record a topic's messages decode into, and its columns' (field, dtype).

    The record's types are the schema's: ``msgspec`` refuses a bool or a float for an integer,
    null for a number, a value outside an enum, a missing required field, and any text that is
    not JSON (NaN and Infinity included), so what it accepts the checker accepts too, short of
    the ranges, the EPC's digits and the time order, which the columns are tested for. A number
    that may be absent and not null (``/device/pose`` ``yaw_rad``) is NaN when absent, as the
    typed arrays hold it; JSON has no NaN, so a NaN there can only mean absent.
    """
    name, properties, required = TOPICS[topic]
    fields: list[tuple[Any, ...]] = []
    columns: list[tuple[str, type]] = []
    for key, spec in properties.items():
        kind = spec.get("type")
        if "enum" in spec:
            kind_type, dtype = Literal[tuple(spec["enum"])], str
        elif kind == ["number", "null"]:
            kind_type, dtype = Optional[float], float
        else:
            kind_type, dtype = {"integer": (int, np.int64), "number": (float, float), "string": (str, str)}[kind]
        if key in required:
            fields.append((key, kind_type))
        else:
            fields.append((key, kind_type, math.nan if kind == "number" else None))
        columns.append((key, dtype))
    return msgspec.defstruct(name.replace(".", "_"), fields, kw_only=True), tuple(columns)


_RECORDS = {topic: _record_type(topic) for topic in _TYPES}
_DECODERS = {topic: msgspec.json.Decoder(record).decode for topic, (record, _) in _RECORDS.items()}
#: The fields that must be finite numbers (required, not nullable).
_FINITE = {topic: tuple(key for key, spec in TOPICS[topic][1].items()
                        if spec.get("type") == "number" and key in TOPICS[topic][2]) for topic in _TYPES}


@dataclass
class _Order:
    """Where a pass over the messages is: per topic, the next message's index and the last
    ``t_ns`` (each topic must be in time order across chunks too)."""

    index: Counter[str] = field(default_factory=Counter)
    last_t: dict[str, int] = field(default_factory=dict)


class Recording:
    """An fg_rfid recording opened for reading.

    Opening checks that the file is MCAP, complete, and carries a valid ``fg_rfid.setup``
    record; the messages are checked as they are read.

    Args:
        path: the ``.mcap`` file.

    Raises:
        RecordingError: the file is missing, not MCAP, truncated, or has no valid setup.
    """

    def __init__(self, path: str | os.PathLike[str]):
        self.path = Path(path)
        self._check_envelope()
        self._summary: Any = None  # the file's summary section (mcap Summary), read once at opening
        self._summary_counts: dict[str, int] | None = None
        self._valid_epcs: set[str] = set()  # EPCs already checked, in reads that passed
        self._typed: dict[str, _Columns] = {}  # topic -> its typed arrays, decoded once (see _topics)
        self._reads: tuple[TagReads, list[str], NDArray[np.int64]] | None = None  # see _every_read
        self._first_read: dict[str, int] = {}  # EPC -> index of its first read
        self.setup = Setup.from_metadata(self._load_setup())

    # -- opening -------------------------------------------------------------------------

    def _check_envelope(self) -> None:
        try:
            size = self.path.stat().st_size
            with open(self.path, "rb") as f:
                head = f.read(len(MCAP_MAGIC))
                f.seek(max(0, size - len(MCAP_MAGIC)))
                tail = f.read(len(MCAP_MAGIC))
        except FileNotFoundError:
            raise RecordingError(f"{self.path}: no such file") from None
        except IsADirectoryError:
            raise RecordingError(f"{self.path} is a directory, not a recording") from None
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot read ({exc.strerror})") from None
        if head != MCAP_MAGIC:
            raise RecordingError(f"{self.path} is not an MCAP file (it does not start with the MCAP magic)")
        if size < 2 * len(MCAP_MAGIC) or tail != MCAP_MAGIC:
            raise RecordingError(
                f"{self.path} is truncated (no MCAP footer): the recording was cut off while being "
                "written; re-export it, or recover the readable part with `mcap recover`"
            )

    def _load_setup(self) -> dict[str, str]:
        # The summary's metadata index finds the record without a pass over the data; files
        # from writers that skip the summary are streamed instead.
        try:
            with open(self.path, "rb") as f:
                reader = SeekingReader(f)
                summary = self._summary = reader.get_summary()
                if summary is not None and summary.statistics is not None:
                    names = {ch.id: ch.topic for ch in summary.channels.values()}
                    counts: Counter[str] = Counter()
                    for channel_id, n in summary.statistics.channel_message_counts.items():
                        counts[names.get(channel_id, "?")] += n
                    self._summary_counts = dict(counts)
                for record in reader.iter_metadata():
                    if record.name == SETUP_METADATA_NAME:
                        return dict(record.metadata)
        except (*_CORRUPT_MCAP, OSError):
            self._summary, self._summary_counts = None, None
        for record in self._records():
            if isinstance(record, Metadata) and record.name == SETUP_METADATA_NAME:
                return dict(record.metadata)
        raise RecordingError(
            f"{self.path} has no '{SETUP_METADATA_NAME}' metadata record: it was not written for fg_rfid "
            "(see docs/contract.md section 2; `fg-rfid import` turns reader logs into recordings)"
        )

    def _records(self, items: bool = False) -> Iterator[Any]:
        """The file's records (``items``: with each run of messages as one ``MessageBatch``)."""
        try:
            with open(self.path, "rb") as f:
                # No record is longer than the file: a corrupt length must not allocate more.
                limit = max(self.path.stat().st_size, 1 << 12)
                yield from (iter_items if items else iter_records)(f, record_size_limit=limit)
        except _CORRUPT_MCAP as exc:
            raise RecordingError(f"{self.path} is corrupt or truncated ({type(exc).__name__}: {exc})") from None

    def _batches(self) -> Iterator[tuple[MessageBatch, dict[int, str]]]:
        """Every run of messages with the channels defined before it (channel id -> topic; the
        same dictionary each time, which grows as the file defines channels)."""
        channels: dict[int, str] = {}
        for item in self._records(items=True):
            if isinstance(item, MessageBatch):
                yield item, channels
            elif isinstance(item, Channel):
                channels[item.id] = item.topic

    def raw_records(self) -> Iterator[Any]:
        """Every MCAP record of the file in file order, undecoded (``mcap.records`` types), for
        tools that copy a recording.

        Raises:
            RecordingError: the file is corrupt or truncated.
        """
        return self._records()

    # -- messages ------------------------------------------------------------------------

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, dict[str, Any]]]:
        """Yields ``(topic, message)`` of the format's topics in file order, each message checked
        against the contract; messages of other topics are skipped without being decoded.

        Args:
            topics: the format's topics to read (default: all of them).

        Raises:
            RecordingError: a message is not JSON, lacks a field, has a value out of range, or
                comes earlier than the one before it on its topic.
        """
        wanted = set(TOPICS) if topics is None else set(topics) & set(TOPICS)
        order = _Order()
        for batch, channels in self._batches():
            yield from self._checked(batch, channels, wanted, order)

    def _checked(self, batch: MessageBatch, channels: dict[int, str], wanted: set[str],
                 order: _Order) -> Iterator[tuple[str, dict[str, Any]]]:
        """The batch's messages of ``wanted`` topics, decoded and checked one by one in file order."""
        for record in batch.messages():
            topic = channels.get(record.channel_id)
            if topic is None:
                raise RecordingError(f"{self.path}: a message refers to channel {record.channel_id}, which is never defined")
            if topic not in wanted:
                continue
            i = order.index[topic]
            order.index[topic] += 1
            message = self._decode(record.data, topic, i)
            if not self._is_valid(topic, message):
                self._check_message(topic, i, message)
            t = message["t_ns"]
            last = order.last_t.get(topic, t)
            if t < last:
                raise RecordingError(
                    f"{self.path}: timestamps out of order on {topic}: message {i} has t_ns={t}, "
                    f"earlier than the message before it (t_ns={last}); sort the recording by time"
                )
            order.last_t[topic] = t
            yield topic, message

    def _typed_batches(self, wanted: tuple[str, ...]) -> Iterator[dict[str, _Columns]]:
        """Per run of messages, the typed arrays of its messages of the ``wanted`` topics (the
        topics it has), every message checked (see the module doc)."""
        order = _Order()
        for batch, channels in self._batches():
            typed = self._fast_batch(batch, channels, wanted, order)
            if typed is None:  # message by message: raises the first error, in file order
                found: dict[str, list[dict[str, Any]]] = {topic: [] for topic in wanted}
                for topic, message in self._checked(batch, channels, set(wanted), order):
                    found[topic].append(message)
                typed = {topic: _TYPES[topic].from_messages(ms) for topic, ms in found.items() if ms}
            yield typed

    def _fast_batch(self, batch: MessageBatch, channels: dict[int, str], wanted: tuple[str, ...],
                    order: _Order) -> dict[str, _Columns] | None:
        """The batch's typed arrays when every message passes the column test, else ``None``
        (then nothing is taken from the batch, and ``order`` is as it was)."""
        ids = np.array(batch.channel_ids)
        # sorted(set()), not np.unique: np.unique without counts or indices imports numpy.ma
        # (tens of ms, a fifth of what `fg-rfid info` may take, issue 14)
        present = sorted(set(batch.channel_ids))
        if any(channel not in channels for channel in present):
            return None
        typed: dict[str, _Columns] = {}
        for topic in wanted:
            mine = [channel for channel in present if channels[channel] == topic]
            if not mine:
                continue
            if len(mine) == len(present):
                taken = batch.payloads
            else:
                taken = [batch.payloads[i] for i in np.flatnonzero(np.isin(ids, mine)).tolist()]
            columns = self._columns(topic, taken)
            if columns is None:
                return None
            t = columns["t_ns"]
            if t[0] < order.last_t.get(topic, t[0]) or bool(np.any(t[1:] < t[:-1])):
                return None
            typed[topic] = _TYPES[topic](**columns)
        for topic, columns in typed.items():
            order.index[topic] += len(columns)
            order.last_t[topic] = int(columns.t_ns[-1])
        return typed

    def _columns(self, topic: str, payloads: list[bytes]) -> dict[str, NDArray[Any]] | None:
        """The columns of one topic's messages, or ``None`` when one of them may break the contract."""
        # json's own rules for text that is not ASCII (encodings, surrogates) are the checker's to apply
        if not b"".join(payloads).isascii():
            return None
        try:
            records = list(map(_DECODERS[topic], payloads))
            columns = {key: np.array(list(map(attrgetter(key), records)), dtype=dtype)
                       for key, dtype in _RECORDS[topic][1]}
        except (msgspec.DecodeError, OverflowError):  # OverflowError: an integer beyond int64
            return None
        for key in _FINITE[topic]:
            if not np.isfinite(columns[key]).all():
                return None
        if topic == READS and not self._reads_in_range(columns):
            return None
        return columns

    def _reads_in_range(self, columns: dict[str, NDArray[Any]]) -> bool:
        """The checks of :meth:`_check_read` on columns (types already checked)."""
        for epc in set(columns["epc"].tolist()) - self._valid_epcs:
            if not _HEX_EPC.fullmatch(epc):
                return False
            self._valid_epcs.add(epc)
        phase, frequency = columns["phase_rad"], columns["frequency_hz"]
        return bool(columns["antenna"].min() >= 1 and phase.min() >= 0.0
                    and phase.max() <= self.setup.phase_wrap_rad + PHASE_TOLERANCE_RAD
                    and frequency.min() >= FREQUENCY_RANGE_HZ[0] and frequency.max() <= FREQUENCY_RANGE_HZ[1])

    def _decode(self, data: bytes, topic: str, i: int) -> Any:
        try:
            # UTF-8 text, as MCAP's json encoding is written; json.loads on bytes would first
            # detect the encoding (UTF-16 and 32, a BOM), which the fallback still does.
            return json.loads(data.decode())
        except (json.JSONDecodeError, UnicodeDecodeError):
            pass
        try:
            return json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise RecordingError(f"{self.path}: message {i} on {topic} is not JSON") from None

    def _is_valid(self, topic: str, m: Any) -> bool:
        """Whether a message surely passes :meth:`_check_message`: a fast test of the common
        case (tens of thousands of messages a recording); any other message goes to the
        checker, which finds and names what is wrong."""
        if type(m) is not dict:
            return False
        plan = _PLANS[topic]
        for key in plan.required:
            if key not in m:
                return False
        for key in plan.integers:
            if key in m and not (type(m[key]) is int and _INT64_RANGE[0] <= m[key] <= _INT64_RANGE[1]):
                return False
        for key in plan.numbers:
            value = m.get(key, 0.0)
            if type(value) not in _NUMBER_TYPES or not math.isfinite(value):
                return False
        for key in plan.optional_numbers:
            value = m.get(key)
            if value is not None and (type(value) not in _NUMBER_TYPES or not math.isfinite(value)):
                return False
        for key in plan.strings:
            if key in m and type(m[key]) is not str:
                return False
        for key, allowed in plan.enums:
            if key in m and not (type(m[key]) is str and m[key] in allowed):
                return False
        return topic != READS or self._read_in_range(m)

    def _read_in_range(self, m: dict[str, Any]) -> bool:
        """The checks of :meth:`_check_read`, as a test (types already checked)."""
        epc = m["epc"]
        if epc not in self._valid_epcs:
            if not _HEX_EPC.fullmatch(epc):
                return False
            self._valid_epcs.add(epc)
        return (m["antenna"] >= 1 and 0.0 <= m["phase_rad"] <= self.setup.phase_wrap_rad + PHASE_TOLERANCE_RAD
                and FREQUENCY_RANGE_HZ[0] <= m["frequency_hz"] <= FREQUENCY_RANGE_HZ[1])

    def _check_message(self, topic: str, i: int, m: Any) -> None:
        where = f"{self.path}: message {i} on {topic}"
        if not isinstance(m, dict):
            raise RecordingError(f"{where} is not a JSON object")
        _, properties, required = TOPICS[topic]
        for key in required:
            if key not in m:
                raise RecordingError(f"{where} lacks the field {key!r}")
        for key, spec in properties.items():
            if key not in m:
                continue
            value, kind = m[key], spec.get("type")
            if kind == "integer" and not (isinstance(value, int) and not isinstance(value, bool)):
                raise RecordingError(f"{where}: {key} must be an integer, not {value!r}")
            if kind == "integer" and not _INT64_RANGE[0] <= value <= _INT64_RANGE[1]:
                raise RecordingError(f"{where}: {key} {value} does not fit in a 64-bit integer")
            if kind == "number" and not (_is_number(value) and math.isfinite(value)):
                raise RecordingError(f"{where}: {key} must be a finite number, not {value!r}")
            if kind == ["number", "null"] and value is not None and not (_is_number(value) and math.isfinite(value)):
                raise RecordingError(f"{where}: {key} must be a finite number or null, not {value!r}")
            if kind == "string" and not isinstance(value, str):
                raise RecordingError(f"{where}: {key} must be a string, not {value!r}")
            if "enum" in spec and value not in spec["enum"]:
                raise RecordingError(f"{where}: {key} is {value!r}, not one of {', '.join(spec['enum'])}")
        if topic == READS:
            self._check_read(where, m)

    def _check_read(self, where: str, m: dict[str, Any]) -> None:
        epc = m["epc"]
        if not epc or any(c not in "0123456789abcdefABCDEF" for c in epc):
            raise RecordingError(f"{where}: epc {epc!r} is not a hex string")
        if m["antenna"] < 1:
            raise RecordingError(f"{where}: antenna {m['antenna']} is not a 1-based port")
        phase, wrap = m["phase_rad"], self.setup.phase_wrap_rad
        # Writers that round to text may report the wrap itself (2 pi for 0); that is in range.
        if not 0.0 <= phase <= wrap + PHASE_TOLERANCE_RAD:
            raise RecordingError(
                f"{where}: phase_rad {phase!r} is outside [0, {wrap:.6f}] (the setup's phase_wrap_rad); "
                "raw reader units (0..4095) must be converted to radians"
            )
        f = m["frequency_hz"]
        if not FREQUENCY_RANGE_HZ[0] <= f <= FREQUENCY_RANGE_HZ[1]:
            raise RecordingError(f"{where}: frequency_hz {f!r} is outside 840-960 MHz (is it in hertz?)")

    # -- typed arrays --------------------------------------------------------------------

    def read_chunks(self, epc: str | None = None, chunk_size: int = DEFAULT_CHUNK_READS) -> Iterator[TagReads]:
        """Yields the reads (of one EPC, or all) as typed arrays of ``chunk_size`` reads (the last
        one shorter): streamed from the file, or cut from the kept reads once :meth:`reads` has
        decoded them."""
        want = None if epc is None else epc.lower()
        if READS in self._typed:
            parts: Iterable[TagReads] = [self._typed[READS]]
        else:
            parts = (typed[READS] for typed in self._typed_batches((READS,)) if READS in typed)
        held: list[TagReads] = []
        for part in parts:
            if want is not None:
                part = part.select(np.char.lower(part.epc) == want)
            held.append(part)
            if sum(map(len, held)) < chunk_size:
                continue
            every = TagReads.concatenate(held)
            cut = len(every) - len(every) % chunk_size
            for start in range(0, cut, chunk_size):
                yield every.select(slice(start, start + chunk_size))
            held = [every.select(slice(cut, None))]
        rest = TagReads.concatenate(held) if held else TagReads.empty()
        if len(rest):
            yield rest

    def epc_slices(self, slice_ns: int, chunk_size: int = DEFAULT_CHUNK_READS) -> Iterator[EpcSlice]:
        """Every read of the file in one streaming pass, cut into time slices and split by EPC
        (:class:`EpcSplitter`): memory holds one chunk of ``chunk_size`` reads and one slice,
        whatever the file's length, and the slices do not depend on ``chunk_size``.

        Raises:
            RecordingError: a message breaks the contract.
        """
        splitter = EpcSplitter(slice_ns)
        for chunk in self.read_chunks(chunk_size=chunk_size):
            yield from splitter.push(chunk)
        yield from splitter.flush()

    def reads(self, epc: str | None = None) -> TagReads:
        """All reads of ``epc`` (all EPCs when ``None``; EPCs compare without case), in time order.

        The first call decodes every read of the file and keeps them (about 150 bytes a read):
        resolving the tag and taking its reads, the start of every estimator, is then one pass
        over the file, not two. :meth:`read_chunks` streams with bounded memory instead.

        Raises:
            RecordingError: ``epc`` is given but never read in this recording.
        """
        every, epcs, which = self._every_read()
        if epc is None:
            return every
        wanted = [i for i, e in enumerate(epcs) if e.lower() == epc.lower()]
        if not wanted:
            known = sorted(epcs)
            hint = f"; EPCs read: {', '.join(known[:10])}" if known else "; the recording has no reads"
            raise RecordingError(f"{self.path}: EPC {epc} is never read{hint}")
        return every.select(np.isin(which, wanted))

    def epc_counts(self) -> dict[str, int]:
        """EPC -> number of reads, in the order the EPCs are first read."""
        _, epcs, which = self._every_read()
        counts = np.bincount(which, minlength=len(epcs))
        return {epcs[i]: int(counts[i]) for i in np.argsort([self._first_read[e] for e in epcs], kind="stable")}

    def _every_read(self) -> tuple[TagReads, list[str], NDArray[np.int64]]:
        """Every read, the distinct EPCs and each read's index into them (decoded once)."""
        if self._reads is None:
            every = self._topic(READS)
            epcs, first, which = np.unique(every.epc, return_index=True, return_inverse=True)
            self._first_read = {str(e): int(i) for e, i in zip(epcs, first)}
            self._reads = (every, [str(e) for e in epcs], which.astype(np.int64).ravel())
        return self._reads

    def _topic(self, topic: str) -> Any:
        """A topic's typed arrays. The topics the recording's mode needs are decoded together,
        in one pass, the first time one of them is asked for (a handheld session takes the
        reads, the yaw and the commands); any other topic in a pass of its own."""
        needed = REQUIRED_TOPICS[self.setup.mode]
        return self._topics(needed if topic in needed else (topic,))[topic]

    def _topics(self, topics: Iterable[str]) -> dict[str, Any]:
        """The typed arrays of ``topics``, those not yet decoded decoded in one pass and kept."""
        topics = tuple(topics)
        missing = tuple(topic for topic in topics if topic not in self._typed)
        if missing:
            parts: dict[str, list[_Columns]] = {topic: [] for topic in missing}
            for typed in self._typed_batches(missing):
                for topic, columns in typed.items():
                    parts[topic].append(columns)
            for topic, found in parts.items():
                kind = _TYPES[topic]
                self._typed[topic] = kind.concatenate(found) if found else kind.from_messages([])
        return {topic: self._typed[topic] for topic in topics}

    def yaw(self) -> YawSamples:
        return self._topic(YAW)

    def commands(self) -> Commands:
        return self._topic(COMMAND)

    def device_poses(self) -> DevicePoses:
        return self._topic(DEVICE_POSE)

    def truth_user_poses(self) -> UserPoses:
        return self._topic(TRUTH_USER_POSE)

    def truth_tag_positions(self) -> TagPositions:
        return self._topic(TRUTH_TAG_POSITION)

    # -- requirements ----------------------------------------------------------------------

    def topic_counts(self) -> dict[str, int]:
        """Topic -> message count, from the summary when the file has one, else by streaming."""
        if self._summary_counts is not None:
            return dict(self._summary_counts)
        counts: Counter[str] = Counter()
        for batch, channels in self._batches():
            for channel, n in Counter(batch.channel_ids).items():
                counts[channels.get(channel, "?")] += n
        return dict(counts)

    def foreign_topics(self) -> dict[str, ForeignTopic]:
        """The topics outside the recording format, which readers skip: topic -> what it holds.

        Read from the summary's schema and channel records when the file has them, else by
        streaming the records; no message is decoded either way.
        """
        schemas: dict[int, Schema] = {}
        channels: list[Channel] = []
        summary = self._summary
        if summary is not None and summary.channels:
            schemas, channels = dict(summary.schemas), list(summary.channels.values())
        else:
            for record in self._records(items=True):
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels.append(record)
        counts = self.topic_counts()
        foreign: dict[str, ForeignTopic] = {}
        for channel in channels:
            if channel.topic in TOPICS or channel.topic in foreign:
                continue
            schema = schemas.get(channel.schema_id)
            foreign[channel.topic] = ForeignTopic(
                message_encoding=channel.message_encoding,
                schema=None if schema is None else schema.name,
                messages=counts.get(channel.topic, 0),
            )
        return dict(sorted(foreign.items()))

    def require_mode(self, *modes: str) -> None:
        """Checks that the recording is of one of ``modes`` and has the topics that mode needs.

        Raises:
            RecordingError: wrong mode, or a required topic is missing or empty.
        """
        if self.setup.mode not in modes:
            raise RecordingError(
                f"{self.path} is a {self.setup.mode} recording; this needs a {' or '.join(modes)} recording"
            )
        counts = self.topic_counts()
        missing = [t for t in REQUIRED_TOPICS[self.setup.mode] if counts.get(t, 0) == 0]
        if missing:
            raise RecordingError(
                f"{self.path}: a {self.setup.mode} recording needs the topic(s) {', '.join(missing)}, "
                "which it lacks or which hold no messages"
            )

    def resolve_epc(self, epc: str | None) -> str:
        """The EPC to work on: ``epc``, else the setup's ``target_epc``, else the only EPC read.

        Raises:
            RecordingError: the EPC is never read, or there are several EPCs and none is chosen.
        """
        counts = self.epc_counts()
        lower = {e.lower(): e for e in counts}
        chosen = epc or self.setup.target_epc
        if chosen is not None:
            if chosen.lower() not in lower:
                known = ", ".join(sorted(counts)[:10]) or "none"
                raise RecordingError(f"{self.path}: EPC {chosen} is never read (EPCs read: {known})")
            return lower[chosen.lower()]
        if not counts:
            raise RecordingError(f"{self.path} holds no tag reads")
        if len(counts) > 1:
            raise RecordingError(
                f"{self.path} reads {len(counts)} EPCs and its setup names no target_epc: choose one with --epc "
                f"({', '.join(sorted(counts)[:10])})"
            )
        return next(iter(counts))


@dataclass(frozen=True)
class EpcSlice:
    """The reads of one time slice ``[start_ns, start_ns + slice_ns)``, split by EPC.

    Attributes:
        start_ns: the slice's start, a whole multiple of the splitter's ``slice_ns``.
        reads: EPC (spelt as first read; EPCs compare without case) -> its reads in the
            slice, in time order; the EPCs in the order of their lower-case spelling.
    """

    start_ns: int
    reads: dict[str, TagReads]

    def __len__(self) -> int:
        return sum(len(r) for r in self.reads.values())


class EpcSplitter:
    """Cuts a time-ordered stream of reads (any EPCs, in chunks of any size) into time slices
    split by EPC, without holding more than the open slice.

    Slices start at whole multiples of ``slice_ns`` (of the recording's clock, not of the
    stream's first read), and a slice is given out only when a later read closes it, so the
    same reads give the same slices however the stream is chunked: what makes a tracker fed
    slice by slice give the same track from a file, from a live stream or on another machine.
    Slices without a read are skipped.

    Args:
        slice_ns: the slices' length.

    Raises:
        RecordingError: ``slice_ns`` is not positive.
    """

    def __init__(self, slice_ns: int):
        if int(slice_ns) <= 0:
            raise RecordingError(f"the slices of an EPC split must be positive, not {slice_ns} ns")
        self.slice_ns = int(slice_ns)
        self._open: TagReads | None = None  # the reads of the slice not yet closed
        self._names: dict[str, str] = {}  # lower case -> the EPC as first read
        self._now_ns: int | None = None  # the stream's clock, as :meth:`advance` last set it

    def push(self, reads: TagReads) -> list[EpcSlice]:
        """Adds reads (later than those pushed before) and returns the slices they closed.

        Raises:
            RecordingError: the reads are out of time order, or older than reads pushed before.
        """
        if len(reads) == 0:
            return []
        if np.any(np.diff(reads.t_ns) < 0) or (self._open is not None and reads.t_ns[0] < self._open.t_ns[-1]):
            raise RecordingError("reads to split by EPC must come in time order (sort them by t_ns)")
        if self._now_ns is not None and reads.t_ns[0] < self._now_ns:
            raise RecordingError(f"reads at {int(reads.t_ns[0])} ns came after the stream's clock reached "
                                 f"{self._now_ns} ns: a live stream's reads must come in time order")
        if self._open is not None:
            reads = TagReads.concatenate([self._open, reads])
        bins = reads.t_ns // self.slice_ns
        last = int(np.searchsorted(bins, bins[-1], "left"))
        self._open = reads.select(slice(last, None))
        return self._split(reads.select(slice(0, last)), bins[:last])

    @property
    def held(self) -> int:
        """Reads held back in the open slice (all the splitter keeps between pushes)."""
        return 0 if self._open is None else len(self._open)

    def advance(self, t_ns: int) -> list[EpcSlice]:
        """The stream's clock reached ``t_ns`` with no read since the last push: returns the open
        slice when ``t_ns`` lies past its end (no later read can join it), else nothing. The
        slices are those the reads alone would give; reads older than ``t_ns`` may not follow."""
        t_ns = int(t_ns)
        self._now_ns = t_ns if self._now_ns is None else max(self._now_ns, t_ns)
        if self._open is None or t_ns // self.slice_ns == int(self._open.t_ns[-1]) // self.slice_ns:
            return []
        return self.flush()

    def flush(self) -> list[EpcSlice]:
        """Ends the stream: the open slice, if any."""
        if self._open is None:
            return []
        reads, self._open = self._open, None
        return self._split(reads, reads.t_ns // self.slice_ns)

    def _split(self, reads: TagReads, bins: NDArray[np.int64]) -> list[EpcSlice]:
        if len(reads) == 0:
            return []
        lower = np.char.lower(reads.epc.astype(str))
        keys, codes = np.unique(lower, return_inverse=True)
        codes = codes.ravel()
        for key, i in zip(keys.tolist(), np.unique(codes, return_index=True)[1].tolist()):
            self._names.setdefault(key, str(reads.epc[i]))
        # each (slice, EPC) group in time order: sorted by slice, then EPC, stable
        order = np.lexsort((codes, bins))
        b, c = bins[order], codes[order]
        cuts = np.flatnonzero((np.diff(b) != 0) | (np.diff(c) != 0)) + 1
        slices: list[EpcSlice] = []
        for lo, hi in zip(np.r_[0, cuts].tolist(), np.r_[cuts, order.size].tolist()):
            start = int(b[lo]) * self.slice_ns
            if not slices or slices[-1].start_ns != start:
                slices.append(EpcSlice(start, {}))
            slices[-1].reads[self._names[str(keys[c[lo]])]] = reads.select(order[lo:hi])
        return slices


def open_recording(path: str | os.PathLike[str]) -> Recording:
    """Opens ``path`` as a recording (see :class:`Recording`)."""
    return Recording(path)


@dataclass(frozen=True)
class ForeignTopic:
    """A topic outside the recording format (skipped by readers), as ``fg-rfid info`` lists it."""

    message_encoding: str
    schema: str | None
    messages: int

    def to_json(self) -> dict[str, Any]:
        return {"message_encoding": self.message_encoding, "schema": self.schema, "messages": self.messages}


@dataclass
class RecordingSummary:
    """What ``fg-rfid info`` shows."""

    path: str
    mode: str
    phase_wrap_rad: float
    duration_s: float
    start_t_ns: int | None
    end_t_ns: int | None
    topics: dict[str, int]
    epcs: dict[str, int]
    frequencies_hz: list[float]
    antennas: list[int]
    target_epc: str | None
    foreign_topics: dict[str, ForeignTopic]

    def to_json(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "mode": self.mode,
            "phase_wrap_rad": self.phase_wrap_rad,
            "duration_s": self.duration_s,
            "start_t_ns": self.start_t_ns,
            "end_t_ns": self.end_t_ns,
            "topics": self.topics,
            "epcs": self.epcs,
            "frequencies_hz": self.frequencies_hz,
            "antennas": self.antennas,
            "target_epc": self.target_epc,
            "foreign_topics": {topic: f.to_json() for topic, f in self.foreign_topics.items()},
        }


def summarize(path: str | os.PathLike[str]) -> RecordingSummary:
    """Summarises a recording in one pass, which decodes and checks every message of the
    format's topics into typed arrays; the other topics are listed as ``foreign_topics``,
    undecoded."""
    rec = Recording(path)
    typed = {topic: columns for topic, columns in rec._topics(TOPICS).items() if len(columns)}
    topics: Counter[str] = Counter({topic: len(columns) for topic, columns in typed.items()})
    t_min = min((int(c.t_ns.min()) for c in typed.values()), default=None)
    t_max = max((int(c.t_ns.max()) for c in typed.values()), default=None)
    reads = rec._topics((READS,))[READS]
    epc, counts = np.unique(reads.epc, return_counts=True)
    epcs = dict(zip(epc.tolist(), counts.tolist()))
    duration = 0.0 if t_min is None else (t_max - t_min) * 1e-9
    foreign = rec.foreign_topics()
    topics.update({topic: f.messages for topic, f in foreign.items()})
    return RecordingSummary(
        path=str(rec.path),
        mode=rec.setup.mode,
        phase_wrap_rad=rec.setup.phase_wrap_rad,
        duration_s=duration,
        start_t_ns=t_min,
        end_t_ns=t_max,
        topics=dict(sorted(topics.items())),
        epcs=dict(sorted(epcs.items(), key=lambda kv: (-kv[1], kv[0]))),
        frequencies_hz=sorted(set(reads.frequency_hz.tolist())),
        antennas=sorted(set(reads.antenna.tolist())),
        target_epc=rec.setup.target_epc,
        foreign_topics=foreign,
    )


