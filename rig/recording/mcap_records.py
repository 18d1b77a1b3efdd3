"""MCAP records as bytes: the few encoders and decoders the recording module needs.

The MCAP format (https://mcap.dev/spec) is a sequence of records, each an opcode
byte, a little-endian uint64 length and that many bytes of fields. The hot path (the
``/rig/io`` messages) is built with numpy in :mod:`.chunks`; this module packs the
other, rare records and decodes records for the reader, bounds-checked so that a
damaged file raises :class:`CorruptRecord` and nothing else.
"""

from __future__ import annotations

import struct
import zlib
from enum import IntEnum

MAGIC = b"\x89MCAP0\r\n"
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_OPLEN = struct.Struct("<BQ")


class Op(IntEnum):
    """MCAP record opcodes."""

    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    CHUNK_INDEX = 0x08
    ATTACHMENT = 0x09
    ATTACHMENT_INDEX = 0x0A
    STATISTICS = 0x0B
    METADATA = 0x0C
    METADATA_INDEX = 0x0D
    SUMMARY_OFFSET = 0x0E
    DATA_END = 0x0F


class CorruptRecord(Exception):
    """A record's fields do not fit in it or do not decode (internal to the reader)."""


# --- encoding ---------------------------------------------------------------------


def record(op: int, body: bytes) -> bytes:
    """Frame ``body`` as one record with opcode ``op``."""
    return _OPLEN.pack(op, len(body)) + body


def string(value: str) -> bytes:
    """Encode an MCAP string (uint32 length + UTF-8)."""
    raw = value.encode("utf-8")
    return _U32.pack(len(raw)) + raw


def string_map(values: dict[str, str]) -> bytes:
    """Encode an MCAP Map<string, string> (uint32 byte length + pairs)."""
    body = b"".join(string(str(k)) + string(str(v)) for k, v in values.items())
    return _U32.pack(len(body)) + body


def header(profile: str, library: str) -> bytes:
    return record(Op.HEADER, string(profile) + string(library))


def schema(schema_id: int, name: str, encoding: str, data: bytes) -> bytes:
    return record(
        Op.SCHEMA,
        _U16.pack(schema_id) + string(name) + string(encoding) + _U32.pack(len(data)) + data,
    )


def channel(channel_id: int, schema_id: int, topic: str, encoding: str) -> bytes:
    return record(
        Op.CHANNEL,
        _U16.pack(channel_id) + _U16.pack(schema_id) + string(topic) + string(encoding)
        + string_map({}),
    )


def message(channel_id: int, sequence: int, log_time: int, publish_time: int, data: bytes) -> bytes:
    return record(
        Op.MESSAGE,
        struct.pack("<HIQQ", channel_id, sequence & 0xFFFFFFFF, log_time, publish_time) + data,
    )


def metadata(name: str, values: dict[str, str]) -> bytes:
    return record(Op.METADATA, string(name) + string_map(values))


def attachment(log_time: int, create_time: int, name: str, media_type: str, data: bytes) -> bytes:
    body = (
        _U64.pack(log_time) + _U64.pack(create_time) + string(name) + string(media_type)
        + _U64.pack(len(data)) + data
    )
    return record(Op.ATTACHMENT, body + _U32.pack(zlib.crc32(body)))


def chunk_header(start: int, end: int, uncompressed_size: int, crc: int, compression: str,
                 compressed_size: int) -> bytes:
    """Everything of a Chunk record before its compressed bytes."""
    fields = struct.pack("<QQQI", start, end, uncompressed_size, crc) + string(compression)
    length = len(fields) + 8 + compressed_size
    return _OPLEN.pack(Op.CHUNK, length) + fields + _U64.pack(compressed_size)


def message_index(channel_id: int, entries: bytes) -> bytes:
    """A MessageIndex record; ``entries`` is packed (uint64 log_time, uint64 offset) pairs."""
    return record(Op.MESSAGE_INDEX, _U16.pack(channel_id) + _U32.pack(len(entries)) + entries)


def chunk_index(start: int, end: int, chunk_offset: int, chunk_length: int,
                index_offsets: dict[int, int], index_length: int, compression: str,
                compressed_size: int, uncompressed_size: int) -> bytes:
    offsets = b"".join(struct.pack("<HQ", cid, off) for cid, off in index_offsets.items())
    return record(
        Op.CHUNK_INDEX,
        struct.pack("<QQQQ", start, end, chunk_offset, chunk_length) + _U32.pack(len(offsets))
        + offsets + _U64.pack(index_length) + string(compression)
        + struct.pack("<QQ", compressed_size, uncompressed_size),
    )


def statistics(message_count: int, schema_count: int, channel_count: int, attachment_count: int,
               metadata_count: int, chunk_count: int, start: int, end: int,
               channel_counts: dict[int, int]) -> bytes:
    counts = b"".join(struct.pack("<HQ", cid, n) for cid, n in channel_counts.items())
    return record(
        Op.STATISTICS,
        struct.pack("<QHIIIIQQ", message_count, schema_count, channel_count, attachment_count,
                    metadata_count, chunk_count, start, end)
        + _U32.pack(len(counts)) + counts,
    )


def metadata_index(offset: int, length: int, name: str) -> bytes:
    return record(Op.METADATA_INDEX, struct.pack("<QQ", offset, length) + string(name))


def attachment_index(offset: int, length: int, log_time: int, create_time: int, data_size: int,
                     name: str, media_type: str) -> bytes:
    return record(
        Op.ATTACHMENT_INDEX,
        struct.pack("<QQQQQ", offset, length, log_time, create_time, data_size) + string(name)
        + string(media_type),
    )


def summary_offset(group_opcode: int, group_start: int, group_length: int) -> bytes:
    return record(Op.SUMMARY_OFFSET, struct.pack("<BQQ", group_opcode, group_start, group_length))


def data_end(crc: int) -> bytes:
    return record(Op.DATA_END, _U32.pack(crc))


def footer_prefix(summary_start: int, summary_offset_start: int) -> bytes:
    """The Footer record without its CRC field (the summary CRC covers these bytes)."""
    return _OPLEN.pack(Op.FOOTER, 20) + _U64.pack(summary_start) + _U64.pack(summary_offset_start)


# --- decoding ---------------------------------------------------------------------


class Fields:
    """Bounds-checked reader of one record's fields in ``buf[pos:end]``."""

    __slots__ = ("buf", "pos", "end")

    def __init__(self, buf: bytes | memoryview, pos: int, end: int) -> None:
        self.buf = buf
        self.pos = pos
        self.end = end

    def _take(self, n: int) -> int:
        start = self.pos
        if n < 0 or start + n > self.end:
            raise CorruptRecord(f"a field runs past the end of its record at byte {start}")
        self.pos = start + n
        return start

    def u8(self) -> int:
        return self.buf[self._take(1)]

    def u16(self) -> int:
        return _U16.unpack_from(self.buf, self._take(2))[0]

    def u32(self) -> int:
        return _U32.unpack_from(self.buf, self._take(4))[0]

    def u64(self) -> int:
        return _U64.unpack_from(self.buf, self._take(8))[0]

    def raw(self, n: int) -> bytes:
        start = self._take(n)
        return bytes(self.buf[start:start + n])

    def view(self, n: int) -> memoryview:
        start = self._take(n)
        return memoryview(self.buf)[start:start + n]

    def string(self) -> str:
        try:
            return self.raw(self.u32()).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise CorruptRecord(f"a string is not UTF-8 ({exc.reason})") from None

    def string_map(self) -> dict[str, str]:
        size = self.u32()
        stop = self._take(size) + size
        inner = Fields(self.buf, stop - size, stop)
        out: dict[str, str] = {}
        while inner.pos < stop:
            key = inner.string()
            out[key] = inner.string()
        return out


def crc32(data: bytes | memoryview, value: int = 0) -> int:
    return zlib.crc32(data, value)
