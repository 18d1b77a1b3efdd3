"""One pass over an MCAP file's records, collecting what a flexrig recording holds.

The file is read record by record in Python (a one-hour recording has some tens of
thousands of records besides its messages), but the ``/rig/io`` messages inside a
chunk are not: runs of identical-layout 99-byte Message records are recognised and
viewed in place with ``np.frombuffer``. Anything else (other writers' layouts,
big-endian CDR, other topics) goes through the per-record path.

Damage is contained and located (see docs/recording-format.md, "What readers do"):
the summary section, when its CRC holds, is read first (schemas, channels, the chunk
index); a record that does not decode is a :class:`Damage` stretch, and the scan
resynchronises at the next offset where a valid record begins; a chunk's end comes
from its own compressed size when its length field disagrees; every chunk that
decompresses and decodes is kept (a checksum or size fault only is noted as such);
inside a chunk the scan resynchronises from record to record too. A record that
runs past the end with nothing valid after it ends the scan: the file was cut short.
Only a file that cannot be a recording at all raises :class:`~rig.errors.RecordingError`.
"""

from __future__ import annotations

import json
import re
import struct
import zlib
from collections import Counter
from dataclasses import dataclass

import numpy as np
import zstandard

from ..errors import RecordingError
from . import chunk_batch
from . import mcap_records as rec
from .mcap_records import CorruptRecord, Fields, Op
from .schemas import (
    FORMAT,
    CDR_BIG_ENDIAN,
    CDR_LITTLE_ENDIAN,
    IO_FIELD_TYPES,
    IO_MESSAGE_ENCODING,
    IO_PAYLOAD_SIZE,
    IO_RECORD_DTYPE,
    IO_RECORD_LENGTH,
    IO_SCHEMA_ENCODING,
    IO_SCHEMA_NAME,
    IO_TOPIC,
    JSON_MESSAGE_ENCODING,
    LOG_LEVEL_NAMES,
    LOG_TOPIC,
    MESSAGE_OPCODE,
    METADATA_NAME,
    OPERATING_POINT_NAME,
    SAMPLE_FIELDS,
    STATUS_TOPIC,
)

_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_CHUNK_AT = struct.Struct("<QQ")
_DATA_END = bytes([Op.DATA_END]) + _U64.pack(4)  # a DataEnd record up to its CRC
_IO_LE = struct.Struct("<Q7d")
_IO_BE = struct.Struct(">Q7d")
_REC = IO_RECORD_DTYPE.itemsize
#: a chunk claiming more than this uncompressed is taken as damaged
_MAX_CHUNK = 1 << 32
_ZSTD_ERRORS: tuple[type[BaseException], ...] = (zstandard.ZstdError, MemoryError, ValueError)
_COMPRESSIONS = (b"", b"zstd", b"lz4")
_MAX_OP = int(max(Op))
#: where a record could begin: an opcode, then a length below 4 GiB (a lookahead,
#: so overlapping candidates are all found)
_CANDIDATE = re.compile(rb"(?=[\x01-\x0f][\x00-\xff]{4}\x00\x00\x00\x00)", re.DOTALL)
#: records whose decoding alone proves a resynchronisation point; the others must
#: also be followed by a record that decodes
_STRONG = frozenset({Op.CHUNK, Op.SCHEMA, Op.CHANNEL, Op.MESSAGE_INDEX, Op.FOOTER,
                     Op.ATTACHMENT, Op.STATISTICS, Op.CHUNK_INDEX})
#: records ``_record`` reads nothing from and never fails on
_NO_OP = frozenset({Op.CHUNK_INDEX, Op.ATTACHMENT_INDEX, Op.METADATA_INDEX, Op.SUMMARY_OFFSET})
#: the records a chunk may hold
_IN_CHUNK = frozenset({Op.SCHEMA, Op.CHANNEL, Op.MESSAGE})
#: walk the fields of a record (strict framing: they must fill it exactly)
_SKIP = {
    Op.HEADER: lambda f: (f.string(), f.string()),
    Op.SCHEMA: lambda f: (f.u16(), f.string(), f.string(), f.raw(f.u32())),
    Op.CHANNEL: lambda f: (f.u16(), f.u16(), f.string(), f.string(), f.string_map()),
    Op.METADATA: lambda f: (f.string(), f.string_map()),
    Op.ATTACHMENT: lambda f: (f.raw(16), f.string(), f.string(), f.raw(f.u64()), f.u32()),
    Op.STATISTICS: lambda f: (f.raw(42), f.raw(f.u32())),
    Op.CHUNK_INDEX: lambda f: (f.raw(32), f.raw(f.u32()), f.u64(), f.string(), f.raw(16)),
    Op.ATTACHMENT_INDEX: lambda f: (f.raw(40), f.string(), f.string()),
    Op.METADATA_INDEX: lambda f: (f.raw(16), f.string()),
}


@dataclass(frozen=True)
class Damage:
    """One stretch of the file that could not be read as written."""

    start: int  # first byte (file offset)
    end: int  # one past the last byte
    what: str
    at_sample: int  # /rig/io samples read before it, in file order
    kept: bool = False  # its content was kept (a fault of a checksum or size field only)


def io_schema_matches(text: bytes) -> bool:
    """True when a ros2msg text declares exactly IoSample's fields, in order."""
    try:
        lines = text.decode("utf-8").splitlines()
    except UnicodeDecodeError:
        return False
    fields = []
    for line in lines:
        line = line.split("#", 1)[0].strip()
        if line.startswith("==="):
            break  # definitions of nested types follow; IoSample has none
        parts = line.split()
        if len(parts) < 2 or "=" in parts[1] or (len(parts) > 2 and parts[2].startswith("=")):
            continue  # blank line or a constant
        fields.append((parts[0], parts[1]))
    return tuple(fields) == IO_FIELD_TYPES


class Scan:
    """Accumulates the content of one file; :meth:`run` does the pass."""

    def __init__(self, path: str, fast: bool) -> None:
        self.path = path
        self.fast = fast
        self.schemas: dict[int, tuple[str, str, bytes]] = {}
        self.channels: dict[int, tuple[str, str, int]] = {}
        self.kind: dict[int, str] = {}
        self.io_ids: list[int] = []
        self.parts: list[np.ndarray] = []  # raw /rig/io record bytes, in file order
        self._slow: list[tuple] = []
        self.statuses: list[tuple[int, dict]] = []
        self.logs: list[tuple[int, dict]] = []
        self.metadata: dict[str, str] = {}
        self.attachments: dict[str, tuple[str, bytes]] = {}
        self.counts: Counter[int] = Counter()
        self.summary_counts: dict[int, int] | None = None
        self.chunks = 0
        self.damaged_chunks = 0
        self.damaged_bytes = 0
        self.damaged_records = 0
        self.undecodable = 0
        self.unsupported: set[str] = set()
        self.footer = False
        self.trailing = 0
        #: the damage met, in file order
        self.damage: list[Damage] = []
        #: where the file was cut short (None when it was not)
        self.truncated_at: int | None = None
        #: chunks read although a checksum or size field was wrong
        self.kept_chunks = 0
        #: /rig/io messages inside chunks read by their layout (length field damaged)
        self.kept_records = 0
        #: /rig/io samples read so far
        self.n_read = 0
        #: where a summary whose CRC holds begins (the data section ends there)
        self.summary_start: int | None = None
        #: chunk offset -> record length, from the summary's chunk index
        self.index_chunks: dict[int, int] = {}
        self._dctx = zstandard.ZstdDecompressor()
        self._short_runs = 0
        self._heads = np.zeros((0, 11), np.uint8)  # first 11 bytes of an io record
        self._long_runs = 0
        self._batches: chunk_batch.Batches | None = None
        #: uncompressed chunk bytes decoded together at most (see chunk_batch.py)
        self.batch_bytes = chunk_batch.BATCH_BYTES
        self._hint: chunk_batch.Job | None = None  # the chunk a MessageIndex would follow

    # -- the top level ------------------------------------------------------------

    def run(self, data: bytes) -> None:
        """Read every record of ``data``, resynchronising past damage."""
        try:
            self._run(data)
            self.close_batches()
        finally:
            self.abandon_batches()  # after an error: stop the worker, decode nothing more

    def _run(self, data: bytes) -> None:
        n = len(data)
        self._read_summary(data)
        pos = len(rec.MAGIC)
        while pos < n:
            if pos == self.summary_start:
                # the summary was read already, and the footer after it checked
                self.drain()
                self.footer = True
                if not data.endswith(rec.MAGIC):
                    self._damage(n - 8, n, "the closing magic bytes are damaged", kept=True)
                pos = n
                break
            end = self._frame(data, pos, n, strict=False)
            if end is None:
                self.drain()
                pos = self._damaged_at(data, pos, n)
                if pos < 0:
                    pos = n if self.truncated_at is None else self.truncated_at
                    break
                continue
            op = data[pos]
            if self.defer(data, op, pos, end):
                pos = end
                continue
            self.drain()
            if op == Op.FOOTER:
                self.footer = True
                if data[end:end + 8] != rec.MAGIC:
                    self._damage(end, end + 8, "the closing magic bytes are damaged",
                                 kept=True)
                pos = end + len(rec.MAGIC)
                break
            if op == MESSAGE_OPCODE and end - pos == _REC and self._fast_here(data, pos):
                k = self._io_run(data, pos, n)
                if k:
                    pos += k * _REC
                    continue
            try:
                self._record(op, data, pos, end, in_chunk=False)
            except CorruptRecord as exc:
                self.damaged_records += 1
                self._damage(pos, end, f"a damaged record ({exc})")
            pos = end
        self.drain()
        self.trailing = n - pos
        ends_damaged = bool(self.damage) and self.damage[-1].end == n
        if not self.footer and self.truncated_at is None and not ends_damaged:
            self.truncated_at = pos  # it ends without a summary or footer
        self._flush_slow()

    # -- the fast path of chunks (rig/recording/chunk_batch.py) ---------------------

    def defer(self, data, op: int, pos: int, end: int) -> bool:
        """Leave the framed record ``data[pos:end]`` to the batched chunk path when it is a
        chunk of the common kind (or a MessageIndex after one); True when taken.

        The caller :meth:`drain` s the batches before any other record, so samples,
        statuses and damage notes stay in file order.
        """
        if op == Op.MESSAGE_INDEX:
            # a MessageIndex carries nothing the recording needs (``_record`` skips it);
            # after a deferred chunk it tells where that chunk's other messages are
            if self._hint is not None:
                chunk_batch.add_index_hint(self._hint, data, pos, end, self.io_ids)
            return True
        self._hint = None
        if op in _NO_OP:
            return True  # nothing to read, nothing that could fail (a stream walks the summary)
        if op != Op.CHUNK or not self.fast or len(self.io_ids) != 1:
            return False
        job = chunk_batch.chunk_job(data, pos, end)
        if job is None:
            return False
        if self._batches is None:
            self._batches = chunk_batch.Batches(self)
            self._batches.limit_bytes = self.batch_bytes
        self._batches.add(data, job)
        self._hint = job
        return True

    def drain(self) -> None:
        """Decode every chunk deferred so far."""
        self._hint = None
        if self._batches is not None:
            self._batches.drain()

    def close_batches(self) -> None:
        """Decode what is deferred and stop the batches' worker thread."""
        self._hint = None
        if self._batches is not None:
            batches, self._batches = self._batches, None
            batches.close()

    def abandon_batches(self) -> None:
        """Stop the batches' worker thread and drop what is not decoded yet."""
        self._hint = None
        if self._batches is not None:
            batches, self._batches = self._batches, None
            batches.abandon()

    @property
    def undecoded_from(self) -> int | None:
        """File offset of the first deferred chunk not decoded yet (None if none)."""
        return None if self._batches is None else self._batches.first_pos

    def _io_by_layout(self, buf, pos: int, n: int, base: int | None = None) -> bool:
        """Read a /rig/io message whose length field alone is damaged.

        The message is taken when its 99 bytes have the IoSample record's layout
        (opcode, a /rig/io channel, little-endian CDR) and a record that decodes (or
        the end) follows them. ``base`` is the file offset of ``buf`` (None inside a
        compressed chunk).
        """
        end = pos + _REC
        if end > n or buf[pos] != MESSAGE_OPCODE:
            return False
        cid = buf[pos + 9] | (buf[pos + 10] << 8)
        if cid not in self.io_ids or (buf[pos + 32] | 0x10) != 0x11 or buf[pos + 31]:
            return False
        if end != n and not self._valid_start(buf, end, n):
            return False
        if base is not None:
            self._damage(base + pos, base + end, "a /rig/io message whose length field is "
                         "wrong; read by its fixed layout", kept=True)
        else:
            self.kept_records += 1
        log_time, publish_time = struct.unpack_from("<QQ", buf, pos + 15)
        self._message(cid, log_time, publish_time, buf, pos + 31, end)
        return True

    def _damage(self, start: int, end: int, what: str, kept: bool = False) -> None:
        self.damage.append(Damage(start, end, what, self.n_read, kept))

    def _damaged_at(self, data: bytes, pos: int, n: int) -> int:
        """Handle unreadable bytes at ``pos``: the offset to go on from, -1 to stop."""
        if not any(memoryview(data)[pos:]):
            # zero-filled blocks to the end of the file: what a crash leaves behind
            self.truncated_at = pos
            return -1
        if self._io_by_layout(data, pos, n, base=0):
            return pos + _REC
        nxt = self._resync(data, pos + 1, n)
        if nxt is None:
            if data.endswith(rec.MAGIC) and n - pos > len(rec.MAGIC):
                # the file is whole (it ends with the magic) but nothing after pos reads
                self._damage(pos, n, "unreadable to the end of the file")
                return -1
            self.truncated_at = pos
            return -1
        self._damage(pos, nxt, self._why(data, pos, n))
        return nxt

    def _why(self, data: bytes, pos: int, n: int) -> str:
        """Words for what is wrong with the record at ``pos`` (which does not frame)."""
        head = data[pos:pos + 9]
        if len(head) < 9:
            return "not a record"
        op = head[0]
        length = _U64.unpack_from(head, 1)[0]
        if op == 0 or op > _MAX_OP:
            return f"not a record (opcode 0x{op:02x})"
        name = Op(op).name.lower().replace("_", " ")
        if pos + 9 + length > n:
            return f"a {name} record whose length ({length}) runs past the end of the file"
        return f"a damaged {name} record"

    def _resync(self, data: bytes, start: int, n: int) -> int | None:
        """The next offset from ``start`` at which a valid record begins (None if none).

        Candidates are the chunk offsets of the summary's chunk index and every byte
        that could open a record (an opcode, then a length below 4 GiB); a candidate
        must decode as its record type, and a weakly checked one must be followed by
        another record (or the end of the file).
        """
        indexed = sorted(o for o in self.index_chunks if o >= start)
        pos = start
        while pos < n:
            limit = indexed[0] if indexed else n
            for m in _CANDIDATE.finditer(data, pos, limit):
                c = m.start()
                if self._valid_start(data, c, n):
                    return c
            if not indexed:
                return None
            c = indexed.pop(0)
            if self._valid_start(data, c, n):
                return c
            pos = c + 1
        return None

    def _valid_start(self, data: bytes, c: int, n: int) -> bool:
        end = self._frame(data, c, n, strict=True)
        if end is None:
            return False
        if data[c] in _STRONG:
            return True
        return end == n or self._frame(data, end, n, strict=True) is not None

    def _frame(self, data: bytes, pos: int, n: int, strict: bool) -> int | None:
        """The end of the record at ``pos`` if it frames (and, ``strict``, decodes)."""
        if pos + 9 > n:
            return None
        op = data[pos]
        if op == 0 or op > _MAX_OP:
            return None
        length = _U64.unpack_from(data, pos + 1)[0]
        end = pos + 9 + length
        if op == Op.CHUNK:
            if not strict and end <= n and length >= 41:
                # the common case: the chunk's compressed size agrees with its length
                name = _U32.unpack_from(data, pos + 37)[0]
                if name <= 16 and pos + 49 + name <= end and data[pos + 41:pos + 41 + name] \
                        in _COMPRESSIONS and pos + 49 + name + _U64.unpack_from(
                            data, pos + 41 + name)[0] == end:
                    return end
            return self._chunk_end(data, pos, n, strict)
        if end > n:
            return None
        if op == Op.MESSAGE_INDEX and length >= 6:
            size = _U32.unpack_from(data, pos + 11)[0]
            ok = size % 16 == 0 and length == 6 + size
            if ok and strict:
                ok = (data[pos + 9] | (data[pos + 10] << 8)) in self.channels
            return end if ok else None
        if op == Op.FOOTER:
            # the closing magic, or (damaged) at least its eight bytes to the end
            ok = length == 20 and (data[end:end + 8] == rec.MAGIC or end + 8 == n)
            return end if ok else None
        try:
            f = Fields(data, pos + 9, end)
            if op == Op.MESSAGE:
                ok = length >= 22 and (not strict or f.u16() in self.channels)
            elif op == Op.MESSAGE_INDEX:
                cid = f.u16()
                size = f.u32()
                ok = size % 16 == 0 and length == 6 + size and (not strict
                                                                or cid in self.channels)
            elif op == Op.DATA_END:
                ok = length == 4
            elif op == Op.SUMMARY_OFFSET:
                ok = length == 17 and 0 < data[pos + 9] <= _MAX_OP
            else:
                # every other record is checked field by field (they are few): a
                # damaged length must not swallow the records after it
                _SKIP[op](f)
                ok = f.pos == end
        except CorruptRecord:
            return None
        return end if ok else None

    def _chunk_end(self, data: bytes, pos: int, n: int, strict: bool) -> int | None:
        """End of the Chunk at ``pos`` from its own sizes (or the summary's chunk index).

        The record's length field is not trusted alone: the chunk's fields give its
        end too, so one damaged length does not lose the chunk.
        """
        ends = []
        length = _U64.unpack_from(data, pos + 1)[0]
        try:
            f = Fields(data, pos + 9, n)
            f.raw(28)  # message start and end time, uncompressed size and CRC
            name_length = f.u32()
            if name_length > 16 or f.raw(name_length) not in _COMPRESSIONS:
                raise CorruptRecord("not a compression this reader knows")
            size = f.u64()
            if f.pos + size <= n:
                ends.append(f.pos + size)
        except CorruptRecord:
            pass
        if pos + 9 + length <= n and (not ends or ends[0] != pos + 9 + length):
            ends.append(pos + 9 + length)
        if pos in self.index_chunks:
            ends.append(pos + self.index_chunks[pos])
        for end in dict.fromkeys(ends):
            if end <= n and (not strict or self._chunk_reads(data, pos, end)):
                return end
        return None

    def _chunk_reads(self, data: bytes, pos: int, end: int) -> bool:
        """Whether the chunk ``data[pos:end]`` decompresses (a strong check)."""
        try:
            self._chunk_bytes(data, pos, end)
        except CorruptRecord:
            return False
        return True

    def _read_summary(self, data: bytes) -> None:
        """Take schemas, channels, statistics and chunk offsets from the summary section.

        The channels are then known before the data section is read, so a damaged
        channel record there loses nothing; the chunk offsets let the scan find
        chunks whose own framing is damaged.
        """
        n = len(data)
        fpos = n - len(rec.MAGIC) - 29
        if fpos < len(rec.MAGIC):
            return
        if data[fpos] != Op.FOOTER or _U64.unpack_from(data, fpos + 1)[0] != 20:
            return
        start, _offsets, crc = struct.unpack_from("<QQI", data, fpos + 9)
        if not len(rec.MAGIC) < start <= fpos:
            return
        moved = False
        if crc and zlib.crc32(memoryview(data)[start:fpos + 25]) != crc:
            found = self._moved_summary(data, fpos, crc)
            if found is None:
                self._damage(start, start, f"the summary section the footer points to (byte "
                             f"{start}) fails its CRC, so it was not used", kept=True)
                return
            self._damage(found, found, f"the summary section is at byte {found}, not at byte "
                         f"{start} where the footer points (bytes were added or removed "
                         "before it); its CRC holds, so it was used", kept=True)
            start, moved = found, True
        pos = start
        while pos + 9 <= fpos:
            op = data[pos]
            end = pos + 9 + _U64.unpack_from(data, pos + 1)[0]
            if end > fpos:
                return
            if op == Op.CHUNK_INDEX and not moved:
                # message start and end time, then the chunk's offset and record length
                # (not of a moved summary: the offsets after the change are off)
                if end - pos < 41:
                    return  # a field would run past the record (as Fields would say)
                offset, chunk_length = _CHUNK_AT.unpack_from(data, pos + 25)
                self.index_chunks[offset] = chunk_length
            elif op in (Op.SCHEMA, Op.CHANNEL, Op.STATISTICS):
                try:
                    self._record(op, data, pos, end, in_chunk=False)
                except CorruptRecord:
                    return
            pos = end
        # the summary holds together: the linear scan can stop where it begins
        self.summary_start = start

    @staticmethod
    def _moved_summary(data: bytes, fpos: int, crc: int) -> int | None:
        """Where the summary section really begins when the footer's offset is off (a chunk
        copied twice or cut out before it): right after the last DataEnd record, if the
        footer's CRC holds from there."""
        at = data.rfind(_DATA_END, len(rec.MAGIC), fpos)
        if at < 0:
            return None
        start = at + len(_DATA_END) + 4
        if start <= fpos and zlib.crc32(memoryview(data)[start:fpos + 25]) == crc:
            return start
        return None

    def _record(self, op: int, buf, pos: int, end: int, in_chunk: bool) -> None:
        f = Fields(buf, pos + 9, end)
        if op == Op.MESSAGE:
            cid = f.u16()
            f.u32()  # sequence
            log_time = f.u64()
            publish_time = f.u64()
            self._message(cid, log_time, publish_time, buf, f.pos, end)
        elif op == Op.SCHEMA:
            sid = f.u16()
            name = f.string()
            encoding = f.string()
            self.schemas.setdefault(sid, (name, encoding, f.raw(f.u32())))
        elif op == Op.CHANNEL:
            cid = f.u16()
            sid = f.u16()
            topic = f.string()
            encoding = f.string()
            f.string_map()
            self._channel(cid, sid, topic, encoding)
        elif in_chunk:
            return  # only schemas, channels and messages belong in a chunk
        elif op == Op.CHUNK:
            self._chunk(buf, pos, end)
        elif op == Op.METADATA:
            name = f.string()
            values = f.string_map()
            if name == METADATA_NAME:
                self.metadata.update(values)
            elif name == OPERATING_POINT_NAME:
                self.metadata.update({f"operating_point.{k}": v for k, v in values.items()})
        elif op == Op.ATTACHMENT:
            log_time = f.u64()
            f.u64()  # create time
            name = f.string()
            media_type = f.string()
            data = f.raw(f.u64())
            body_end = f.pos
            crc = f.u32()
            if crc and crc != zlib.crc32(memoryview(buf)[pos + 9:body_end]):
                raise CorruptRecord(f"attachment {name!r} fails its CRC")
            self.attachments[name] = (media_type, data)
        elif op == Op.STATISTICS:
            f.raw(8 + 2 + 4 * 4 + 16)
            size = f.u32()
            inner = Fields(buf, f.pos, f.pos + size)
            f.raw(size)
            counts = {}
            while inner.pos < inner.end:
                cid = inner.u16()
                counts[cid] = inner.u64()
            self.summary_counts = counts
        # everything else (indexes, summary offsets, header, data end, records of
        # future versions) carries nothing the recording needs

    def _channel(self, cid: int, sid: int, topic: str, encoding: str) -> None:
        if cid in self.channels:
            return  # the summary section repeats the channels
        self.channels[cid] = (topic, encoding, sid)
        if topic == IO_TOPIC:
            name, schema_encoding, text = self.schemas.get(sid, ("", "", b""))
            problem = ""
            if encoding != IO_MESSAGE_ENCODING:
                problem = f"message encoding {encoding!r}"
            elif sid not in self.schemas and sid != 0:
                # it names a schema the file does not hold (any more): a damaged schema
                # record; the messages still have the IoSample layout, which is checked
                # record by record
                self._damage(0, 0, f"the /rig/io channel's schema (id {sid}) is missing; its "
                             f"messages were read as {IO_SCHEMA_NAME}", kept=True)
            elif sid not in self.schemas:
                problem = "no schema"
            elif name != IO_SCHEMA_NAME or schema_encoding != IO_SCHEMA_ENCODING:
                problem = f"schema {name!r} ({schema_encoding or 'no encoding'})"
            elif not io_schema_matches(text):
                problem = f"a {IO_SCHEMA_NAME} schema whose fields differ from {FORMAT}"
            if not problem:
                self.kind[cid] = "io"
                self.io_ids.append(cid)
                self._heads = np.array(
                    [list(struct.pack("<BQH", MESSAGE_OPCODE, IO_RECORD_LENGTH, c))
                     for c in self.io_ids], dtype=np.uint8,
                )
                return
            if self.io_ids:
                raise CorruptRecord(f"a second /rig/io channel with {problem}")
            raise RecordingError(
                f"{self.path}: its /rig/io channel has {problem}, not {IO_SCHEMA_NAME} "
                f"({IO_SCHEMA_ENCODING}) with cdr messages."
            )
        if encoding == JSON_MESSAGE_ENCODING and topic in (STATUS_TOPIC, LOG_TOPIC):
            self.kind[cid] = "status" if topic == STATUS_TOPIC else "log"

    # -- messages -----------------------------------------------------------------

    def _message(self, cid: int, log_time: int, publish_time: int, buf, start: int,
                 end: int) -> None:
        self.counts[cid] += 1
        kind = self.kind.get(cid)
        if kind == "io":
            if end - start < IO_PAYLOAD_SIZE:
                self.undecodable += 1
                return
            representation = (buf[start] << 8) | buf[start + 1]
            if representation in CDR_LITTLE_ENDIAN:
                values = _IO_LE.unpack_from(buf, start + 4)
            elif representation in CDR_BIG_ENDIAN:
                values = _IO_BE.unpack_from(buf, start + 4)
            else:
                self.undecodable += 1
                return
            self._slow.append(values + (log_time, publish_time))
            self.n_read += 1
        elif kind in ("status", "log"):
            try:
                obj = json.loads(bytes(buf[start:end]))
            except (ValueError, RecursionError):
                obj = None
            if not isinstance(obj, dict):
                self.undecodable += 1
                return
            (self.statuses if kind == "status" else self.logs).append((log_time, obj))

    def _fast_here(self, buf, pos: int) -> bool:
        """Whether to try the vectorised path for the /rig/io-sized record at ``pos``."""
        return self.fast and (buf[pos + 9] | (buf[pos + 10] << 8)) in self.io_ids

    def _io_run(self, buf, pos: int, end: int) -> int:
        """Count the uniform /rig/io records at ``pos`` and keep them as one array view.

        A record qualifies when its first 11 bytes (opcode, length 90, channel id)
        and its CDR representation are those of a little-endian IoSample message;
        the check runs on a growing window of the bytes seen as a (k, 99) matrix.
        """
        avail = (end - pos) // _REC
        k = 0
        window = 256
        while k < avail:
            m = min(window, avail - k)
            rows = np.frombuffer(buf, np.uint8, count=m * _REC, offset=pos + k * _REC)
            rows = rows.reshape(m, _REC)
            # representation 00 01 or 00 11 (little-endian CDR or XCDR2)
            rep_ok = (rows[:, 32] | 0x10) == 0x11
            if len(self.io_ids) == 1:
                head = rows[:, :11] == self._heads[0]
                if head.all() and rep_ok.all() and not rows[:, 31].any():
                    k += m  # the common case, decided without per-row reductions
                    window *= 4
                    continue
                ok = head.all(axis=1)
            else:
                ok = (rows[:, None, :11] == self._heads[None, :, :]).all(axis=2).any(axis=1)
            ok &= rep_ok & (rows[:, 31] == 0)
            if ok.all():
                k += m
                window *= 4
            else:
                k += int(ok.argmin())
                break
        if k < 8:
            # records of other layouts interleaved one by one: numpy costs more
            # than it saves, so after many short runs go per record
            self._short_runs += 1
            if self._short_runs > 64 and self._short_runs > 4 * self._long_runs:
                self.fast = False
        else:
            self._long_runs += 1
        if k:
            self._flush_slow()
            self.n_read += k
            part = np.frombuffer(buf, np.uint8, count=k * _REC, offset=pos)
            self.parts.append(part)
            if len(self.io_ids) == 1:
                self.counts[self.io_ids[0]] += k
            else:
                cids = part.reshape(k, _REC)[:, 9:11].copy().view("<u2").ravel()
                ids, n = np.unique(cids, return_counts=True)
                for cid, c in zip(ids.tolist(), n.tolist(), strict=True):
                    self.counts[cid] += c
        return k

    def _flush_slow(self) -> None:
        if not self._slow:
            return
        cols = list(zip(*self._slow, strict=True))
        part = np.zeros(len(self._slow), IO_RECORD_DTYPE)
        part["tick"] = np.array(cols[0], dtype=np.uint64)
        for i, name in enumerate(SAMPLE_FIELDS[1:], start=1):
            part[name] = np.array(cols[i], dtype=np.float64)
        part["log_time"] = np.array(cols[8], dtype=np.uint64)
        part["publish_time"] = np.array(cols[9], dtype=np.uint64)
        self.parts.append(part.view(np.uint8))
        self._slow = []

    # -- chunks -------------------------------------------------------------------

    def _chunk_bytes(self, buf, pos: int, end: int):
        """Decompress the Chunk ``buf[pos:end]``: (records, declared size, CRC, compression,
        offset of its compressed bytes); raises CorruptRecord when it cannot be read."""
        f = Fields(buf, pos + 9, end)
        f.raw(16)  # message start and end time
        size = f.u64()
        crc = f.u32()
        compression = f.string()
        f.u64()  # length of the compressed records: the chunk's end decides
        at = f.pos
        raw = self._decompress(compression, f.view(end - at))
        if raw is None:
            self.unsupported.add(compression)
            raise CorruptRecord(f"unsupported compression {compression!r}")
        return raw, size, crc, compression, at

    def _chunk(self, buf, pos: int, end: int) -> None:
        try:
            raw, size, crc, compression, at = self._chunk_bytes(buf, pos, end)
        except CorruptRecord as exc:
            self.damaged_chunks += 1
            self.damaged_bytes += end - pos
            self._damage(pos, end, f"a chunk that cannot be read ({exc})")
            return
        faults = []
        length = _U64.unpack_from(buf, pos + 1)[0]
        if pos + 9 + length != end:
            faults.append(f"has a wrong record length ({length})")
        if len(raw) != size:
            faults.append(f"declares {size} bytes uncompressed but holds {len(raw)}")
        if crc and zlib.crc32(raw) != crc:
            faults.append(f"fails its CRC checksum (stored 0x{crc:08x}, computed "
                          f"0x{zlib.crc32(raw):08x})")
        if faults:
            self.kept_chunks += 1
            self._damage(pos, end, "a chunk that " + " and ".join(faults)
                         + "; its records decode and were kept", kept=True)
        by_layout = self.kept_records
        skipped = self._scan_chunk(raw)
        by_layout = self.kept_records - by_layout
        if by_layout:
            self._damage(pos, end, f"a chunk holding {by_layout} /rig/io messages whose length "
                         "field is wrong; read by their fixed layout", kept=True)
        for a, b, at_sample in skipped:
            where = (at + a, at + b) if compression == "" else (pos, end)
            self.damage.append(Damage(
                where[0], where[1],
                f"{b - a} bytes of damaged records inside a chunk (bytes {a}..{b - 1} of its "
                f"{len(raw)} uncompressed bytes)", at_sample))
        self.chunks += 1

    def _decompress(self, compression: str, data: memoryview):
        if compression == "":
            return data
        if compression == "zstd":
            try:
                declared = zstandard.frame_content_size(data)
                if declared > _MAX_CHUNK:
                    raise CorruptRecord("chunk claims an impossible size")
                if declared == 0:
                    return b""
                if declared < 0:
                    return self._dctx.decompressobj().decompress(data)
                # the frame's own size decides (as for the official reader), not the
                # chunk's uncompressed size field
                return self._dctx.decompress(data, max_output_size=declared)
            except _ZSTD_ERRORS as exc:
                raise CorruptRecord(f"zstd: {exc}") from None
        if compression == "lz4":
            try:
                import lz4.frame
            except ImportError:
                return None
            try:
                return lz4.frame.decompress(bytes(data))
            except (RuntimeError, MemoryError, ValueError) as exc:
                raise CorruptRecord(f"lz4: {exc}") from None
        return None

    def _scan_chunk(self, buf) -> list[tuple[int, int, int]]:
        """Read a chunk's records; returns the damaged spans skipped (start, end, samples
        read before them), each ended at the next record that decodes."""
        pos = 0
        n = len(buf)
        skipped = []
        while pos < n:
            try:
                if pos + 9 > n:
                    raise CorruptRecord("a record in a chunk is cut short")
                op = buf[pos]
                length = _U64.unpack_from(buf, pos + 1)[0]
                end = pos + 9 + length
                if end > n:
                    raise CorruptRecord("a record runs past the end of its chunk")
                if op == MESSAGE_OPCODE and end - pos == _REC and self._fast_here(buf, pos):
                    k = self._io_run(buf, pos, n)
                    if k:
                        pos += k * _REC
                        continue
                self._record(op, buf, pos, end, in_chunk=True)
                pos = end
            except CorruptRecord:
                if self._io_by_layout(buf, pos, n):
                    pos += _REC
                    continue
                self.damaged_records += 1
                nxt = n
                for m in _CANDIDATE.finditer(buf, pos + 1):
                    c = m.start()
                    if buf[c] in _IN_CHUNK and self._valid_start(buf, c, n):
                        nxt = c
                        break
                skipped.append((pos, nxt, self.n_read))
                pos = nxt
        return skipped

    # -- results ------------------------------------------------------------------

    def columns(self, names: tuple[str, ...] | None = None,
                dtype: np.dtype | None = None) -> dict[str, np.ndarray]:
        """The /rig/io samples read, one contiguous array per field, in file order.

        Filled part by part straight from the record bytes (no joined copy of the
        records first); ``dtype`` (e.g. float64) for every field, else each field's own.
        """
        names = IO_RECORD_DTYPE.names if names is None else names
        self._flush_slow()
        views = [p.view(IO_RECORD_DTYPE) for p in self.parts]
        total = sum(len(v) for v in views)
        out = {name: np.empty(total, dtype or IO_RECORD_DTYPE.fields[name][0])
               for name in names}
        at = 0
        for v in views:
            k = len(v)
            for name in names:
                out[name][at:at + k] = v[name]
            at += k
        return out

    def samples(self) -> np.ndarray:
        """Every /rig/io sample read, as one IO_RECORD_DTYPE array in file order."""
        if not self.parts:
            return np.zeros(0, IO_RECORD_DTYPE)
        # the parts are raw record bytes: one plain byte concatenation, then a view
        return np.concatenate(self.parts).view(IO_RECORD_DTYPE)

    def log_entry_fields(self, log_time: int, obj: dict) -> dict | None:
        """The LogEntry fields of a decoded foxglove.Log message (None if malformed)."""
        try:
            stamp = obj.get("timestamp")
            if isinstance(stamp, dict):
                time_ns = int(stamp.get("sec", 0)) * 1_000_000_000 + int(stamp.get("nsec", 0))
            else:
                time_ns = log_time
            level = obj.get("level", 0)
            return {
                "time_ns": time_ns,
                "level": LOG_LEVEL_NAMES.get(level, "unknown") if isinstance(level, int)
                else str(level).lower(),
                "name": str(obj.get("name", "")),
                "message": str(obj.get("message", "")),
                "file": str(obj.get("file", "")),
                "line": int(obj.get("line", 0) or 0),
            }
        except (TypeError, ValueError, OverflowError):
            return None
