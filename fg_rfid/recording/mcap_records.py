"""The records of an MCAP file in file order, read quickly (MCAP specification, "Records").

The mcap library's ``StreamReader`` parses every record field by field through a stream
object: several microseconds for each message and for each entry of each message index.
Recordings hold tens of thousands of small messages, and that parsing was most of the time of
``fg-rfid info`` and of opening a recording for ``track`` (issue 14). Here the framing, the
chunks and the message records are cut out of the bytes with ``struct``; the few records of
other kinds are parsed by the library. The index and statistics records, which a reader in file
order does not need, are skipped unread.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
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
_CHUNK_HEADER = struct.Struct("<QQQII")
_LENGTH = struct.Struct("<Q")
#: Records that describe the data (indexes, statistics, offsets): a reader in file order skips them.
_SKIPPED = frozenset({Opcode.MESSAGE_INDEX, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX,
                      Opcode.STATISTICS, Opcode.SUMMARY_OFFSET, Opcode.DATA_END})
_PARSED_BY_LIBRARY = {Opcode.HEADER: Header, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
                      Opcode.METADATA: Metadata, Opcode.ATTACHMENT: Attachment}


def iter_records(f: BinaryIO, record_size_limit: int) -> Iterator[McapRecord]:
    """Yields the header, schema, channel, message, metadata and attachment records of the MCAP
    file ``f`` in file order, the messages of each chunk in place of the chunk, then the footer.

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
            yield from _chunk_records(_chunk(body))
        elif opcode == Opcode.MESSAGE:
            yield _message(memoryview(body), 0, length)
        elif opcode == Opcode.FOOTER:
            yield Footer.read(ReadDataStream(BytesIO(body)))
            _read_magic(f)
            return
        elif opcode in _PARSED_BY_LIBRARY:
            yield _PARSED_BY_LIBRARY[opcode].read(ReadDataStream(BytesIO(body)))
        # other opcodes: records of later versions of the format, skipped as the specification says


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


def _chunk_records(chunk: Chunk) -> Iterator[Schema | Channel | Message]:
    """The schema, channel and message records of a chunk, in order; other record types inside
    a chunk are skipped, as the mcap library does."""
    if chunk.compression == "zstd":
        raw = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "":
        raw = chunk.data
    else:  # lz4, or a compression the library reports as unsupported
        stream, size = get_chunk_data_stream(chunk)
        raw = stream.read(size)
    data = memoryview(raw)
    end, at = len(data), 0
    while at < end:
        opcode, length = _RECORD_HEADER.unpack_from(data, at)
        at += _RECORD_HEADER.size
        if at + length > end:
            raise ValueError(f"a record of {length} bytes runs past the end of its chunk")
        if opcode == Opcode.MESSAGE:
            yield _message(data, at, length)
        elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
            stream = ReadDataStream(BytesIO(data[at:at + length]))
            yield Channel.read(stream) if opcode == Opcode.CHANNEL else Schema.read(stream)
        at += length


def _message(data: memoryview, at: int, length: int) -> Message:
    if length < _MESSAGE_HEADER.size:
        raise ValueError(f"a message record of {length} bytes is shorter than its header")
    channel_id, sequence, log_time, publish_time = _MESSAGE_HEADER.unpack_from(data, at)
    return Message(channel_id=channel_id, log_time=log_time, publish_time=publish_time, sequence=sequence,
                   data=bytes(data[at + _MESSAGE_HEADER.size:at + length]))
