"""Reading a recording's samples piece by piece, for records larger than memory.

``SampleStream`` walks the file as :func:`rig.recording.read_recording` does (the
same :class:`~rig.recording.scan.Scan`, the same damage handling), but through a
memory map and handing over the ``/rig/io`` samples every ``chunk_samples`` or so,
so memory is bounded by the piece, not by the file. The whole-file reader is
unchanged; this is an iterator beside it (``docs/recording-format.md``).
"""

from __future__ import annotations

import mmap
import os
from contextlib import closing
from collections.abc import Iterator

import numpy as np

from ..errors import RecordingError
from . import mcap_records as rec
from .reader import DEFAULT_SAMPLE_RATE_HZ, _lost_note, _rate
from .scan import _REC, _U64, MESSAGE_OPCODE, CorruptRecord, IO_RECORD_LENGTH, Op, Scan
from .schemas import IO_RECORD_DTYPE, OUTPUT_FIELDS

#: samples per piece by default (about 5 MB of arrays)
CHUNK_SAMPLES = 1 << 17

__all__ = ["CHUNK_SAMPLES", "SampleStream"]


def _records(scan: Scan, data, chunk_samples: int, fields: tuple[str, ...]
             ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """The top-level loop of ``Scan.run``, yielding the samples read so far now and then.

    Chunks of the common kind go to the scan's batched path (``Scan.defer``); the
    batches are drained before any other record and before a piece is handed over.
    """
    n = len(data)
    pos = len(rec.MAGIC)
    # batches of chunks no larger than a piece, so a piece is handed over in time
    scan.batch_bytes = max(1, min(scan.batch_bytes, chunk_samples * _REC))
    read_at = scan.n_read  # samples read when the last piece was handed over
    released = 0
    try:
        while pos < n:
            if pos - released >= RELEASE_BYTES:
                undecoded = scan.undecoded_from  # deferred chunks still read their pages
                released = _release(data, released,
                                    pos if undecoded is None else min(pos, undecoded))
            if pos + 9 > n:
                break
            op = data[pos]
            length = _U64.unpack_from(data, pos + 1)[0]
            end = pos + 9 + length
            if op == 0 or end > n:
                break
            if scan.defer(data, op, pos, end):
                pos = end
                # every sample read since the last piece counts (n_read, not a sum over
                # the parts held: that sum grew with the piece)
                if scan.n_read - read_at >= chunk_samples:
                    yield _take(scan, fields)
                    read_at = scan.n_read
                continue
            scan.drain()
            if op == Op.FOOTER:
                if data[end:end + 8] == rec.MAGIC:
                    scan.footer = True
                    pos = end + 8
                break
            if op == MESSAGE_OPCODE and length == IO_RECORD_LENGTH and scan._fast_here(data, pos):
                k = scan._io_run(data, pos, n)
                if k:
                    pos += k * _REC
                    if scan.n_read - read_at >= chunk_samples:
                        yield _take(scan, fields)
                        read_at = scan.n_read
                    continue
            try:
                scan._record(op, data, pos, end, in_chunk=False)
            except CorruptRecord:
                scan.damaged_records += 1
            pos = end
            if scan.n_read - read_at >= chunk_samples:
                yield _take(scan, fields)
                read_at = scan.n_read
        scan.close_batches()
        scan.trailing = n - pos
        yield _take(scan, fields)
    finally:
        scan.abandon_batches()  # stopped early or failed: the map must be free to close


#: bytes of the map read and handed over before they are released from memory
RELEASE_BYTES = 1 << 25


def _release(data, released: int, pos: int) -> int:
    """Drop the map's pages before ``pos`` from this process (the samples were copied).

    A mapped page once read counts as resident memory until released; without this a
    pass over a file larger than memory would hold the whole file.
    """
    if pos - released < RELEASE_BYTES or not hasattr(data, "madvise"):
        return released
    end = pos - pos % mmap.PAGESIZE
    try:
        data.madvise(mmap.MADV_DONTNEED, released, end - released)
    except (OSError, ValueError, AttributeError):
        return pos
    return end


def _take(scan: Scan, fields: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The samples read so far: their ticks and a ``(k, len(fields))`` float array, copied
    out of the records (so the decompressed chunks or the map can go)."""
    scan._flush_slow()
    views = [p.view(IO_RECORD_DTYPE) for p in scan.parts]
    scan.parts = []
    total = sum(len(v) for v in views)
    tick = np.empty(total, np.uint64)
    piece = np.empty((total, len(fields)))
    at = 0
    for v in views:
        k = len(v)
        tick[at:at + k] = v["tick"]
        for j, name in enumerate(fields):
            piece[at:at + k, j] = v[name]
        at += k
    return tick, piece


class SampleStream:
    """A recording's ``/rig/io`` samples in pieces; iterate it once per pass.

    Each iteration yields ``(k, len(fields))`` float arrays in tick order. After a
    complete pass, :attr:`metadata`, :attr:`n_samples`, :attr:`sample_rate_hz` and
    :attr:`lost_note` describe the file (as :class:`~rig.recording.Recording` does).

    Parameters
    ----------
    path
        A recording (``docs/recording-format.md``).
    chunk_samples
        About how many samples each piece holds (a piece ends at an MCAP chunk's end,
        so pieces may be a little larger; empty pieces are not yielded).
    fields
        The sample fields, in the order of the columns; by default the command and
        the four outputs.

    Raises
    ------
    RecordingError
        While iterating: the file is missing or not MCAP, its ``/rig/io`` schema is
        wrong, it holds no samples, or its samples are not in tick order (read such a
        file whole with :func:`rig.recording.read_recording`, which sorts them).
    """

    def __init__(self, path: str | os.PathLike, chunk_samples: int = CHUNK_SAMPLES, *,
                 fields: tuple[str, ...] = ("command_v",) + OUTPUT_FIELDS) -> None:
        self.path = os.fspath(path)
        self.chunk_samples = max(1, int(chunk_samples))
        self.fields = tuple(fields)
        self.metadata: dict[str, str] = {}
        self.n_samples = 0
        self.lost_note = ""

    @property
    def sample_rate_hz(self) -> float:
        """From the metadata (``sample_rate_hz``); 300 when absent or unusable."""
        try:
            rate = float(self.metadata.get("sample_rate_hz", DEFAULT_SAMPLE_RATE_HZ))
        except ValueError:
            return DEFAULT_SAMPLE_RATE_HZ
        return rate if np.isfinite(rate) and rate > 0 else DEFAULT_SAMPLE_RATE_HZ

    def __iter__(self) -> Iterator[np.ndarray]:
        path = self.path
        if not os.path.isfile(path):
            raise RecordingError(f"The recording {path} does not exist.")
        with open(path, "rb") as fh:
            if os.fstat(fh.fileno()).st_size == 0:
                raise RecordingError(f"The recording {path} is empty.")
            with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
                if data[: len(rec.MAGIC)] != rec.MAGIC:
                    raise RecordingError(f"{path} is not an MCAP file (it does not start with "
                                         "the MCAP magic bytes).")
                scan = Scan(path, True)
                last_tick = None
                first_tick = None
                total = 0
                # closed before the map is: the worker thread lets go of it first
                with closing(_records(scan, data, self.chunk_samples, self.fields)) as pieces:
                    for tick, piece in pieces:
                        if not len(tick):
                            continue
                        if ((last_tick is not None and tick[0] <= last_tick)
                                or np.any(tick[1:] <= tick[:-1])):
                            raise RecordingError(f"{path}: its samples are not in tick order; read "
                                                 "it whole (it is sorted then).")
                        # a stream is one contiguous segment: identification never splices
                        # across a gap (docs/recording-format.md)
                        jump = np.flatnonzero(np.diff(tick) != 1)
                        if last_tick is not None and tick[0] != last_tick + 1:
                            before, after = int(last_tick), int(tick[0])
                        elif len(jump):
                            before, after = int(tick[jump[0]]), int(tick[jump[0] + 1])
                        else:
                            before = None
                        if before is not None:
                            rate = _rate(scan.metadata)
                            first_s, last_s = (before + 1) / rate, (after - 1) / rate
                            raise RecordingError(
                                f"{path}: ticks {before + 1}..{after - 1} ({first_s:.3f}"
                                f"..{last_s:.3f} s) are missing; a streamed pass "
                                "takes one contiguous record, so read it whole and choose a window "
                                "without the gap")
                        if first_tick is None:
                            first_tick = int(tick[0])
                        last_tick = tick[-1]
                        total += len(tick)
                        yield piece
        if total == 0:
            raise RecordingError(f"{path} has no samples on /rig/io.")
        self.metadata = dict(scan.metadata)
        self.n_samples = total
        self.lost_note = _lost_note(scan, _Consecutive(first_tick, total), self.sample_rate_hz,
                                    "", [])


class _Consecutive:
    """The ticks of a gap-free stream, ``first .. first + n - 1``, without an array."""

    def __init__(self, first: int | None, n: int) -> None:
        self.first, self.n = int(first or 0), int(n)

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> int:
        return self.first + int(i)
