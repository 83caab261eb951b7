"""The records of an MCAP file in file order, read quickly (MCAP specification, "Records").

The mcap library's ``StreamReader`` parses every record field by field through a stream
object: several microseconds for each message and for each entry of each message index.
Recordings hold tens of thousands of small messages, and that parsing was most of the time of
``fg-rfid info`` and of opening a recording for ``track`` (issue 14). Here the framing, the
chunks and the message records are cut out of the bytes with ``struct``; the few records of
other kinds are parsed by the library. The index and statistics records, which a reader in file
order does not need, are skipped unread.

:func:`iter_items` gives the messages of a chunk as one :class:`MessageBatch` (where each
message's bytes lie in the decompressed chunk), so that a reader can decode and check them
column by column instead of building a record object per message; :func:`iter_records` gives
them as ``mcap.records.Message`` s.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from io import BytesIO
from typing import BinaryIO

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import InvalidMagic, RecordLengthLimitExceeded
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Footer, Header, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEADER = struct.Struct("<BQ")
_MESSAGE_HEADER = struct.Struct("<HIQQ")
_CHANNEL_ID = struct.Struct("<H")
#: A record's opcode and length, and, if it is a message, its channel: one unpack per message.
_MESSAGE_START = struct.Struct("<BQH")
_CHUNK_HEADER = struct.Struct("<QQQII")
_LENGTH = struct.Struct("<Q")
#: Records that describe the data (indexes, statistics, offsets): a reader in file order skips them.
_SKIPPED = frozenset({Opcode.MESSAGE_INDEX, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX,
                      Opcode.STATISTICS, Opcode.SUMMARY_OFFSET, Opcode.DATA_END})
_PARSED_BY_LIBRARY = {Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
                      Opcode.METADATA: Metadata, Opcode.ATTACHMENT: Attachment}


@dataclass(frozen=True)
class MessageBatch:
    """Consecutive message records of one chunk (or one message record outside chunks).

    Attributes:
        data: the bytes the records lie in (the decompressed chunk).
        channel_ids: each message's channel.
        offsets: where each message record's body (its header, then its data) starts in ``data``.
        payloads: each message's data.
    """

    data: bytes
    channel_ids: list[int]
    offsets: list[int]
    payloads: list[bytes]

    def __len__(self) -> int:
        return len(self.offsets)

    def messages(self) -> Iterator[Message]:
        """The batch's messages as ``mcap.records.Message`` s, in order."""
        for at, payload in zip(self.offsets, self.payloads):
            yield _message(self.data, at, _MESSAGE_HEADER.size + len(payload))


def iter_items(f: BinaryIO, record_size_limit: int) -> Iterator[McapRecord | MessageBatch]:
    """Yields the header, schema, channel, metadata and attachment records of the MCAP file
    ``f`` in file order, each run of message records as one :class:`MessageBatch`, then the
    footer.

    Args:
        f: the file, open for reading in binary mode at its start.
        record_size_limit: the longest record to read (a corrupt length must not allocate more).

    Raises:
        InvalidMagic: no MCAP magic at the start or after the footer.
        RecordLengthLimitExceeded: a record longer than ``record_size_limit``.
        EOFError: the file ends inside a record, or before its footer.
        ValueError: a chunk's content is inconsistent (a corrupt length or compression).
    """
    _read_magic(f)
    while True:
        head = f.read(_RECORD_HEADER.size)
        if len(head) < _RECORD_HEADER.size:
            raise EOFError("the file ends before its footer")
        opcode, length = _RECORD_HEADER.unpack(head)
        if length > record_size_limit:
            raise RecordLengthLimitExceeded(opcode, length, record_size_limit)
        if opcode in _SKIPPED:
            f.seek(length, 1)
            continue
        body = f.read(length)
        if len(body) < length:
            raise EOFError(f"the file ends inside a record of {length} bytes")
        if opcode == Opcode.CHUNK:
            yield from _chunk_items(_chunk(body))
        elif opcode == Opcode.MESSAGE:
            if length < _MESSAGE_HEADER.size:
                raise ValueError(f"a message record of {length} bytes is shorter than its header")
            yield MessageBatch(body, [_CHANNEL_ID.unpack_from(body, 0)[0]], [0], [body[_MESSAGE_HEADER.size:]])
        elif opcode == Opcode.FOOTER:
            yield Footer.read(ReadDataStream(BytesIO(body)))
            _read_magic(f)
            return
        elif opcode in _PARSED_BY_LIBRARY:
            yield _PARSED_BY_LIBRARY[opcode].read(ReadDataStream(BytesIO(body)))
        # other opcodes: records of later versions of the format, skipped as the specification says


def iter_records(f: BinaryIO, record_size_limit: int) -> Iterator[McapRecord]:
    """Yields the header, schema, channel, message, metadata and attachment records of the MCAP
    file ``f`` in file order, the messages of each chunk in place of the chunk, then the footer.
    Arguments and errors as :func:`iter_items`, whose batches it opens one message at a time.
    """
    for item in iter_items(f, record_size_limit):
        if isinstance(item, MessageBatch):
            yield from item.messages()
        else:
            yield item


def _read_magic(f: BinaryIO) -> None:
    magic = f.read(len(MAGIC))
    if magic != MAGIC:
        raise InvalidMagic(tuple(magic))


def _chunk(body: bytes) -> Chunk:
    """A chunk record's fields (its records still compressed)."""
    start, end, uncompressed_size, crc, compression_length = _CHUNK_HEADER.unpack_from(body, 0)
    at = _CHUNK_HEADER.size
    compression = str(body[at:at + compression_length], "utf-8")
    at += compression_length
    (data_length,) = _LENGTH.unpack_from(body, at)
    at += _LENGTH.size
    if at + data_length > len(body):
        raise ValueError(f"a chunk's records ({data_length} bytes) run past the end of the chunk")
    return Chunk(message_start_time=start, message_end_time=end, uncompressed_size=uncompressed_size,
                 uncompressed_crc=crc, compression=compression, data=body[at:at + data_length])


def _chunk_items(chunk: Chunk) -> Iterator[Schema | Channel | MessageBatch]:
    """The schema and channel records of a chunk, and its runs of messages as batches, in
    order; other record types inside a chunk are skipped, as the mcap library does. The
    messages before a corrupt record are given out before the error."""
    if chunk.compression == "zstd":
        raw = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "":
        raw = chunk.data
    else:  # lz4, or a compression the library reports as unsupported
        stream, size = get_chunk_data_stream(chunk)
        raw = stream.read(size)
    end, at = len(raw), 0
    # Two bytes more, so that the last record's header unpacks with a message's channel id
    # whatever its length (bytes: their slices cost less than views of a memoryview).
    data = bytes(raw) + b"\0\0"
    channel_ids: list[int] = []
    offsets: list[int] = []
    payloads: list[bytes] = []
    # This loop runs once per message (tens of thousands a recording): local names only.
    unpack, message = _MESSAGE_START.unpack_from, int(Opcode.MESSAGE)
    header, shortest = _RECORD_HEADER.size, _MESSAGE_HEADER.size
    try:
        while at < end:
            opcode, length, channel_id = unpack(data, at)
            body = at + header
            at = body + length
            if at > end:
                raise ValueError(f"a record of {length} bytes runs past the end of its chunk")
            if opcode == message:
                if length < shortest:
                    raise ValueError(f"a message record of {length} bytes is shorter than its header")
                channel_ids.append(channel_id)
                offsets.append(body)
                payloads.append(data[body + shortest:at])
            elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
                if offsets:
                    yield MessageBatch(data, channel_ids, offsets, payloads)
                    channel_ids, offsets, payloads = [], [], []
                stream = ReadDataStream(BytesIO(data[body:at]))
                yield Channel.read(stream) if opcode == Opcode.CHANNEL else Schema.read(stream)
    except (ValueError, struct.error):
        # what came before a corrupt record is read first, as a record-by-record reader reads it
        if offsets:
            yield MessageBatch(data, channel_ids, offsets, payloads)
        raise
    if offsets:
        yield MessageBatch(data, channel_ids, offsets, payloads)


def _message(data: bytes, at: int, length: int) -> Message:
    channel_id, sequence, log_time, publish_time = _MESSAGE_HEADER.unpack_from(data, at)
    return Message(channel_id=channel_id, log_time=log_time, publish_time=publish_time, sequence=sequence,
                   data=bytes(data[at + _MESSAGE_HEADER.size:at + length]))
