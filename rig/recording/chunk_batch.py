"""The fast path of reading chunks: decompressed in batches off the reading thread, decoded
with numpy.

A flexrig chunk (``docs/recording-format.md``, "Chunking and durability") is zstd
compressed and holds runs of fixed 99-byte ``/rig/io`` Message records with a few status
and log messages between them. :class:`~rig.recording.scan.Scan` defers such chunks
here as it walks the file: a batch of them is decompressed (and its CRCs computed) in a
worker thread while the previous batch is decoded (zstd and zlib release the GIL, so on
two cores the two overlap), and the decoded batch is checked as a whole:

* the layout of each chunk is *predicted* from the MessageIndex records that follow it
  in the file (the offsets of its non-``/rig/io`` messages) or, without them, from its
  size (``/rig/io`` records first, then messages shorter than one of them);
* the prediction is *verified* on the bytes: the predicted records must tile the chunk
  exactly, every predicted ``/rig/io`` record must have the IoSample layout (opcode,
  length 90, the channel id, little-endian CDR: the same test as the per-record path),
  checked for the whole batch in one numpy comparison, and every other record must be
  a Message of another channel whose fields fit.

A chunk whose decompression, size, CRC or layout is anything else goes through the
per-chunk path of :class:`Scan` (the reference, which also says what is wrong), so the
damage handling is the per-chunk path's, exactly; this module only makes the common
case cheap.
"""

from __future__ import annotations

import struct
import zlib
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
import zstandard

from .schemas import IO_RECORD_DTYPE, IO_RECORD_LENGTH, MESSAGE_OPCODE

_REC = IO_RECORD_DTYPE.itemsize
#: chunks per batch (about 1 MB of records for 0.5 s chunks at 300 Hz)
BATCH_CHUNKS = 64
#: a batch is handed to the worker once its uncompressed bytes reach this too
BATCH_BYTES = 1 << 21
#: decompress in a worker thread (False: in the reading thread, for comparison)
THREADED = True
_OPLEN = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQII")  # message start, end, uncompressed size, crc, name length
_U64 = struct.Struct("<Q")
_ZSTD_ERRORS: tuple[type[BaseException], ...] = (zstandard.ZstdError, MemoryError, ValueError)
_MAX_CHUNK = 1 << 32


@dataclass
class Job:
    """One deferred chunk: where it is, what its header declares, and the offsets of its
    messages on channels other than ``/rig/io`` (from the MessageIndex records after it)."""

    pos: int
    end: int
    at: int  # first byte of the compressed records
    size: int
    crc: int
    others: list[int] = field(default_factory=list)
    indexed: bool = False  # a MessageIndex record followed the chunk


def chunk_job(data, pos: int, end: int) -> Job | None:
    """A :class:`Job` for the Chunk ``data[pos:end]`` when it is the common kind (zstd,
    every size field consistent, the frame declaring the chunk's uncompressed size),
    else None (the per-chunk path reads it)."""
    if end - pos < 53:
        return None
    length = _U64.unpack_from(data, pos + 1)[0]
    _start, _stop, size, crc, name_length = _CHUNK_HEAD.unpack_from(data, pos + 9)
    if pos + 9 + length != end or name_length != 4 or data[pos + 41:pos + 45] != b"zstd":
        return None
    at = pos + 53
    if at + _U64.unpack_from(data, pos + 45)[0] != end or not 0 < size <= _MAX_CHUNK:
        return None
    try:
        declared = zstandard.frame_content_size(data[at:min(end, at + 18)])
    except _ZSTD_ERRORS:
        return None
    if declared != size:
        return None
    return Job(pos, end, at, size, crc)


def add_index_hint(job: Job, data, pos: int, end: int, io_ids: list[int]) -> None:
    """Take the offsets of a MessageIndex record ``data[pos:end]`` (one of ``job``'s)."""
    job.indexed = True
    cid = data[pos + 9] | (data[pos + 10] << 8)
    if cid in io_ids or end - pos < 15:
        return
    entries = np.frombuffer(data, "<u8", count=(end - pos - 15) // 8, offset=pos + 15)
    job.others.extend(entries[1::2].tolist())


def _decompress(data, jobs: list[Job]) -> list[bytes | None]:
    """Every job's records (None for a chunk that does not decompress to its declared size
    and CRC)."""
    dctx = zstandard.ZstdDecompressor()
    raws: list[bytes | None] = []
    with memoryview(data) as view:
        for job in jobs:
            try:
                # the same call as the per-chunk path (the frame's own size decides)
                raw = dctx.decompress(view[job.at:job.end], max_output_size=job.size)
            except _ZSTD_ERRORS:
                raws.append(None)
                continue
            if len(raw) != job.size or (job.crc and zlib.crc32(raw) != job.crc):
                raws.append(None)
                continue
            raws.append(raw)
    return raws


class Batches:
    """Deferred chunks of one :class:`~rig.recording.scan.Scan`, decoded in file order.

    :meth:`add` defers a chunk, :meth:`drain` decodes everything deferred (the scan
    calls it before any record that is not a chunk or a MessageIndex, before noting
    damage, and at the end, so samples and notes stay in file order).
    """

    def __init__(self, scan) -> None:
        self.scan = scan
        self.pending: list[Job] = []
        self.pending_bytes = 0
        self.inflight: tuple[list[Job], Future | tuple] | None = None
        self.data = None
        self._pool: ThreadPoolExecutor | None = None
        #: uncompressed bytes per batch (a stream of small pieces asks for less)
        self.limit_bytes = BATCH_BYTES

    @property
    def first_pos(self) -> int | None:
        """File offset of the first chunk not decoded yet (None when there is none)."""
        if self.inflight is not None:
            return self.inflight[0][0].pos
        return self.pending[0].pos if self.pending else None

    def add(self, data, job: Job) -> None:
        self.data = data
        self.pending.append(job)
        self.pending_bytes += job.size
        if len(self.pending) >= BATCH_CHUNKS or self.pending_bytes >= self.limit_bytes:
            self._submit()

    def _submit(self) -> None:
        jobs, self.pending, self.pending_bytes = self.pending, [], 0
        if jobs:
            if THREADED:
                if self._pool is None:
                    self._pool = ThreadPoolExecutor(1, thread_name_prefix="flexrig-chunks")
                work: Future | tuple = self._pool.submit(_decompress, self.data, jobs)
            else:
                work = _decompress(self.data, jobs)
        previous, self.inflight = self.inflight, ((jobs, work) if jobs else None)
        if previous is not None:
            self._decode(*previous)

    def drain(self) -> None:
        """Decode every deferred chunk now."""
        if self.pending or self.inflight is not None:
            self._submit()
            if self.inflight is not None:
                previous, self.inflight = self.inflight, None
                self._decode(*previous)

    def abandon(self) -> None:
        """Drop what is deferred without decoding it (the read stopped early or failed);
        waits for the worker so that nothing uses the file's buffer any more."""
        if self.inflight is not None and isinstance(self.inflight[1], Future):
            try:
                self.inflight[1].result()
            except Exception:  # noqa: BLE001 - nothing of it is used
                pass
        self.inflight, self.pending, self.pending_bytes = None, [], 0
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self.data = None

    def close(self) -> None:
        self.drain()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self.data = None

    # -- decoding -----------------------------------------------------------------

    def _decode(self, jobs: list[Job], work) -> None:
        scan = self.scan
        raws = work.result() if isinstance(work, Future) else work
        plans: list[list[tuple[int, int, int]] | None] = []
        runs: list[np.ndarray] = []
        rows = 0
        row_of: list[int] = []  # first row of each chunk's /rig/io records in ``io``
        for job, raw in zip(jobs, raws, strict=True):
            plan = None if raw is None else self._plan(raw, job)
            plans.append(plan)
            row_of.append(rows)
            if plan is None:
                continue
            arr = np.frombuffer(raw, np.uint8)
            for kind, a, b in plan:
                if kind:
                    runs.append(arr[a:b])
                    rows += (b - a) // _REC
        # one copy of the batch's /rig/io records (the decompressed buffer can then go)
        io = (np.concatenate(runs) if len(runs) > 1 else runs[0].copy()) if runs else \
            np.zeros(0, np.uint8)
        del runs
        records = io.view(IO_RECORD_DTYPE)
        failed: set[int] = set()
        cid = scan.io_ids[0]
        checks = ((records["opcode"], MESSAGE_OPCODE), (records["length"], IO_RECORD_LENGTH),
                  (records["channel_id"], cid),
                  # representation 00 01 or 00 11 (little-endian CDR or XCDR2)
                  (records["encapsulation"] | 0x10, 0x11))
        if rows and not all(bool((values == want).all()) for values, want in checks):
            ok = np.ones(rows, bool)
            for values, want in checks:
                ok &= values == want
            bad_rows = np.flatnonzero(~ok)
            failed = set((np.searchsorted(np.asarray(row_of), bad_rows, side="right") - 1
                          ).tolist())
        # the batch's samples go to the scan as few parts as possible: one view of ``io``
        # per stretch of consecutive chunks read here (only a chunk left to the per-chunk
        # path breaks a stretch; other messages add no samples)
        first = 0  # first row of the open stretch

        def close_stretch(upto: int) -> None:
            if upto > first:
                scan._flush_slow()
                scan.parts.append(io[first * _REC:upto * _REC])

        for i, (job, raw, plan) in enumerate(zip(jobs, raws, plans, strict=True)):
            if plan is None or i in failed:
                close_stretch(row_of[i])
                first = row_of[i + 1] if i + 1 < len(row_of) else rows
                scan._chunk(self.data, job.pos, job.end)  # the reference path
                continue
            for kind, a, b in plan:
                if kind:
                    k = (b - a) // _REC
                    scan.n_read += k
                    scan.counts[cid] += k
                else:
                    scan._record(MESSAGE_OPCODE, raw, a, b, in_chunk=True)
            scan.chunks += 1
        close_stretch(rows)

    def _plan(self, buf: bytes, job: Job) -> list[tuple[int, int, int]] | None:
        """The predicted records of the chunk whose records are ``buf``.

        ``(1, a, b)`` is a run of /rig/io records at ``buf[a:b]``, ``(0, a, b)`` another
        message there. None when the prediction does not tile the chunk (the per-chunk
        path reads it). The /rig/io rows are verified afterwards, for the whole batch.
        """
        n = job.size
        others = sorted(set(job.others)) if job.others else []
        if not others and not job.indexed and n % _REC:
            # no index: /rig/io records first, then messages shorter than one of them
            others = [n - n % _REC]
        plan = []
        p = 0
        io_ids = self.scan.io_ids
        for o in others:
            if o < p or (o - p) % _REC or o + 31 > n:
                return None
            if o > p:
                plan.append((1, p, o))
            op, length = _OPLEN.unpack_from(buf, o)
            end = o + 9 + length
            if op != MESSAGE_OPCODE or length < 22 or end > n:
                return None
            if (buf[o + 9] | (buf[o + 10] << 8)) in io_ids:
                return None
            plan.append((0, o, end))
            p = end
        if (n - p) % _REC:
            return None
        if n > p:
            plan.append((1, p, n))
        return plan
