"""Reading a flexrig recording into numpy arrays.

Any file that meets ``docs/recording-format.md`` is read, whoever wrote it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import RecordingError
from . import mcap_records as rec
from .scan import Damage, Scan
from .schemas import OUTPUT_FIELDS, SAMPLE_FIELDS

DEFAULT_SAMPLE_RATE_HZ = 300.0


@dataclass
class LogEntry:
    """One ``/rig/log`` entry (foxglove.Log)."""

    time_ns: int
    level: str  # unknown, debug, info, warning, error or fatal
    name: str
    message: str
    file: str = ""
    line: int = 0


@dataclass
class Recording:
    """A recording's samples as arrays, plus its metadata, statuses, logs and attachments.

    The sample arrays are sorted by ``tick``, one sample per tick (a repeated tick
    is dropped, ``duplicates`` counts them). ``complete`` is False when the file is
    not as its writer left it (cut short, damaged, repeated ticks); ``lost_note``
    then says what (byte ranges, tick ranges), and is ``""`` for a complete file.
    ``gaps`` lists the ticks missing between samples, whatever the cause (see
    docs/recording-format.md).
    """

    path: str
    tick: np.ndarray
    t: np.ndarray
    command_v: np.ndarray
    reference_v: np.ndarray
    hub_angle_v: np.ndarray
    motor_speed_v: np.ndarray
    base_strain_v: np.ndarray
    mid_strain_v: np.ndarray
    publish_time_ns: np.ndarray
    log_time_ns: np.ndarray
    metadata: dict[str, str]
    statuses: list[dict]
    logs: list[LogEntry]
    attachments: dict[str, bytes]
    complete: bool
    lost_note: str
    #: chunks read whole
    chunks: int = 0
    #: bytes that could not be read (a cut-short tail, damaged chunks)
    bytes_lost: int = 0
    #: messages read per topic, including topics this format does not define
    topic_counts: dict[str, int] = field(default_factory=dict)
    #: log_time of each entry of ``statuses``
    status_log_time_ns: list[int] = field(default_factory=list)
    attachment_media_types: dict[str, str] = field(default_factory=dict)
    #: ticks missing between recorded samples (a lost chunk, a missed real-time tick)
    gaps: list[Gap] = field(default_factory=list)
    #: samples dropped because their tick had been read already
    duplicates: int = 0
    #: the tick values of samples dropped as damage (a tick out of line with its neighbours)
    damaged_ticks: list[int] = field(default_factory=list)

    @property
    def n_samples(self) -> int:
        return int(len(self.tick))

    @property
    def sample_rate_hz(self) -> float:
        """From the metadata (``sample_rate_hz``); 300 when absent or unusable."""
        return _rate(self.metadata)

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sample_rate_hz

    def gap_note(self, limit: int = 3) -> str:
        """The gaps in words (``""`` without any): "2 gaps: ticks 300..301 missing (...), ..."."""
        if not self.gaps:
            return ""
        shown = ", ".join(g.describe() for g in self.gaps[:limit])
        more = f", and {len(self.gaps) - limit} more" if len(self.gaps) > limit else ""
        count = "1 gap" if len(self.gaps) == 1 else f"{len(self.gaps)} gaps"
        return f"{count} in its ticks: {shown}{more}"

    @property
    def ends_with_unread_stop(self) -> bool:
        """True when the last sample is the 0 V stop written after a failed read: its four
        sensors are all NaN (docs/recording-format.md, "The last sample is the stop")."""
        if self.n_samples < 2 or self.command_v[-1] != 0.0:
            return False
        return bool(np.isnan([getattr(self, name)[-1] for name in OUTPUT_FIELDS]).all())

    def longest_gap_free(self) -> tuple[int, int]:
        """``(first tick, last tick)`` of the longest run of samples without a gap (the
        earliest of equal ones), leaving out a final unread stop (an identification window
        ends before it)."""
        tick = self.tick[:-1] if self.ends_with_unread_stop else self.tick
        tick = tick.astype(np.int64)
        breaks = np.flatnonzero(np.diff(tick) > 1)
        starts = np.concatenate([[0], breaks + 1])
        stops = np.concatenate([breaks, [len(tick) - 1]])
        best = int(np.argmax(tick[stops] - tick[starts]))
        return int(tick[starts[best]]), int(tick[stops[best]])

    @property
    def outputs(self) -> np.ndarray:
        """(K, 4) array: hub angle, motor speed, base strain, middle strain (V)."""
        return np.column_stack([getattr(self, name) for name in OUTPUT_FIELDS])

    @property
    def inputs(self) -> np.ndarray:
        """(K,) array: the command (V)."""
        return self.command_v


@dataclass(frozen=True)
class Gap:
    """Ticks missing between two recorded samples.

    ``first_missing..last_missing`` are the ticks absent; ``from_s`` and ``to_s`` the
    recorded times ``t`` of the samples either side of the gap.
    """

    first_missing: int
    last_missing: int
    from_s: float
    to_s: float

    @property
    def count(self) -> int:
        return self.last_missing - self.first_missing + 1

    def describe(self) -> str:
        ticks = (f"tick {self.first_missing}" if self.count == 1
                 else f"ticks {self.first_missing}..{self.last_missing}")
        return f"{ticks} missing (between t = {self.from_s:.3f} s and {self.to_s:.3f} s)"

    def to_json(self) -> dict:
        return {"first_missing_tick": self.first_missing, "last_missing_tick": self.last_missing,
                "missing": self.count, "from_s": self.from_s, "to_s": self.to_s}


def find_gaps(tick: np.ndarray, t: np.ndarray) -> list[Gap]:
    """The gaps of sorted, distinct ``tick`` (``t`` the samples' recorded times)."""
    if len(tick) < 2:
        return []
    jumps = np.flatnonzero(np.diff(tick.astype(np.int64)) > 1)
    return [Gap(int(tick[i]) + 1, int(tick[i + 1]) - 1, float(t[i]), float(t[i + 1]))
            for i in jumps.tolist()]


def _ranges(values: np.ndarray, limit: int = 4) -> str:
    """``3..7, 20`` for sorted distinct integers (at most ``limit`` ranges, then "...")."""
    values = values.astype(np.int64)
    breaks = np.flatnonzero(np.diff(values) != 1)
    starts = np.concatenate([[0], breaks + 1])
    stops = np.concatenate([breaks, [len(values) - 1]])
    parts = [f"{values[a]}" if a == b else f"{values[a]}..{values[b]}"
             for a, b in zip(starts[:limit].tolist(), stops[:limit].tolist(), strict=True)]
    return ", ".join(parts) + (", ..." if len(starts) > limit else "")


def implausible_ticks(tick: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Mask of the samples (file order) whose tick is damage rather than a tick.

    A writer records ticks in increasing order, with ``t`` following them. A sample whose
    tick breaks that order while its neighbours keep it (the tick before it is below the
    tick after it) and whose ``t`` lies between theirs is a damaged tick field - a flipped
    byte in a chunk that has no CRC - not a sample at that tick. At either end of the file,
    where only one neighbour exists, a tick is damage when its step from that neighbour
    disagrees with the step of ``t`` by the file's own ticks-per-second (its median), e.g.
    a last sample whose tick jumped by 2**40 while its ``t`` moved by one period.
    See docs/recording-format.md ("Ticks are the truth").
    """
    n = len(tick)
    bad = np.zeros(n, dtype=bool)
    if n < 3:
        return bad
    k = tick.astype(np.float64)
    t = np.asarray(t, dtype=np.float64)
    prev, cur, nxt = k[:-2], k[1:-1], k[2:]
    with np.errstate(invalid="ignore"):
        in_order = (prev < cur) & (cur < nxt)
        t_between = (t[:-2] <= t[1:-1]) & (t[1:-1] <= t[2:])
    bad[1:-1] = (prev < nxt) & ~in_order & t_between
    dk, dt = np.diff(k), np.diff(t)
    with np.errstate(invalid="ignore", divide="ignore"):
        usable = (dk > 0) & (dt > 0) & np.isfinite(dt)
    if not usable.any():
        return bad
    per_s = float(np.median(dk[usable] / dt[usable]))

    def off(step_k: float, step_t: float) -> bool:
        expected = step_t * per_s
        return bool(np.isfinite(expected)) and abs(step_k - expected) > max(2.0, expected)

    # the first sample: out of order, or its step to the second disagrees with t's
    if k[1] < k[2] and t[0] <= t[1] and (k[0] >= k[1] or off(k[1] - k[0], t[1] - t[0])):
        bad[0] = True
    if k[-3] < k[-2] and t[-2] <= t[-1] and (k[-1] <= k[-2] or off(k[-1] - k[-2],
                                                                  t[-1] - t[-2])):
        bad[-1] = True
    if bad.any() and not bad.all():
        # a good sample next to a damaged one looks out of order too (249, [251], 251, 252):
        # it keeps ``tick - t x ticks-per-second`` where the other samples have it
        with np.errstate(invalid="ignore"):
            residual = k - per_s * t
            usual = float(np.nanmedian(residual[~bad]))
            bad &= ~(np.abs(residual - usual) <= 0.5)
    return bad


def implausible_times(tick: np.ndarray, t: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """Mask of the samples (file order), besides ``bad``, whose ``t`` its tick does not bear out.

    ``t`` is the tick over the rate (docs/recording-format.md), so ``tick - t x
    ticks-per-second`` is the same for every sample to rounding. A sample more than half
    a tick away from the others' median is damage in its tick or its time - typically a
    chunk that fails its CRC but still decompresses, whose records decode to nonsense
    (t = 3e255 s) - not a sample: kept, it would make every time-based result (gaps,
    windows, replay) wrong. Only a minority of the samples can be flagged this way.
    """
    far = np.zeros(len(tick), dtype=bool)
    good = ~bad
    if int(good.sum()) < 3:
        return far
    k = tick.astype(np.float64)
    t = np.asarray(t, dtype=np.float64)
    kg, tg = k[good], t[good]
    dk, dt = np.diff(kg), np.diff(tg)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        usable = (dk > 0) & (dt > 0) & np.isfinite(dt)
        if not usable.any():
            return far
        per_s = float(np.median(dk[usable] / dt[usable]))
        residual = k - per_s * t
        usual = float(np.nanmedian(residual[good]))
        far = good & ~(np.abs(residual - usual) <= 0.5)
    if 2 * int(far.sum()) >= int(good.sum()):
        return np.zeros(len(tick), dtype=bool)
    return far


def _rate(metadata: dict[str, str]) -> float:
    try:
        rate = float(metadata.get("sample_rate_hz", DEFAULT_SAMPLE_RATE_HZ))
    except ValueError:
        return DEFAULT_SAMPLE_RATE_HZ
    return rate if np.isfinite(rate) and rate > 0 else DEFAULT_SAMPLE_RATE_HZ


def _load(path: str) -> tuple[bytes, str]:
    if not os.path.exists(path):
        raise RecordingError(f"The recording {path} does not exist.")
    if os.path.isdir(path):
        raise RecordingError(f"The recording {path} is a directory, not a file.")
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise RecordingError(f"Cannot read the recording {path}: {exc.strerror or exc}.") from None
    if not data:
        raise RecordingError(f"The recording {path} is empty.")
    if not data.startswith(rec.MAGIC):
        if len(data) > 2 * len(rec.MAGIC) and data.endswith(rec.MAGIC):
            # a damaged start; the end says MCAP, so read what can be read
            return data, "the magic bytes at the start are damaged"
        raise RecordingError(
            f"{path} is not an MCAP file (it does not start with the MCAP magic bytes)."
        )
    return data, ""


def _ticks_lost(ticks: np.ndarray, at: int, rate: float) -> str:
    """Which ticks a damaged stretch met after ``at`` samples (file order) took away."""
    before = int(ticks[at - 1]) if at > 0 else None
    after = int(ticks[at]) if at < len(ticks) else None
    if before is not None and after is not None:
        if after <= before + 1:
            return "no samples lost"
        return (f"ticks {before + 1}..{after - 1} ({(before + 1) / rate:.3f}.."
                f"{(after - 1) / rate:.3f} s) lost")
    if before is not None:
        return f"any samples after tick {before} lost"
    if after is not None:
        return f"any samples before tick {after} lost" if after > 0 else "no samples lost"
    return "no samples could be read"


def _lost_note(scan: Scan, ticks: np.ndarray, rate: float, duplicates: str,
               gaps: list[Gap], kept: np.ndarray | None = None) -> str:
    """What was lost, in file order: damaged stretches (bytes, ticks), then truncation."""
    notes = []
    damage: list[Damage] = []
    for d in scan.damage:
        last = damage[-1] if damage else None
        if (last is not None and not d.kept and not last.kept and last.end == d.start
                and last.at_sample == d.at_sample):
            # one damaged stretch met as several records: one entry, one tick range
            damage[-1] = Damage(last.start, d.end, f"{last.what}, then {d.what}",
                                last.at_sample)
        else:
            damage.append(d)
    for d in damage:
        text = f"bytes {d.start}..{d.end - 1} {d.what}" if d.end > d.start else d.what
        if not d.kept:
            text += "; " + _ticks_lost(ticks, d.at_sample, rate)
        notes.append(text)
    n_samples = len(ticks)
    if scan.truncated_at is not None:
        tail = (
            f"{scan.trailing} trailing bytes unreadable" if scan.trailing
            else "it ends without a summary or footer"
        )
        notes.append(
            f"file cut short: read {scan.chunks} complete chunks ({n_samples} samples); {tail}"
        )
    elif scan.footer and scan.trailing:
        notes.append(f"{scan.trailing} bytes after the footer ignored")
    if scan.undecodable:
        notes.append(f"{scan.undecodable} messages could not be decoded")
    if duplicates:
        notes.append(duplicates)
    if scan.footer and scan.summary_counts is not None:
        expected = sum(scan.summary_counts.get(cid, 0) for cid in scan.io_ids)
        # the samples kept, one per tick: a chunk copied twice does not make up for one lost
        read = n_samples if kept is None else len(kept)
        if expected > read:
            where = "".join(f", {g.describe()}" for g in gaps[:3]) + (", ..." if len(gaps) > 3
                                                                       else "")
            first = int(ticks.min()) if len(ticks) else 0
            if first > 0:
                # a run's ticks start at 0 (t = tick / rate, docs/recording-format.md)
                lead = "tick 0" if first == 1 else f"ticks 0..{first - 1}"
                where = f", {lead} missing before the first sample (t < {first / rate:.3f} s)" \
                    + where
            last = int(kept[-1]) if kept is not None and len(kept) else None
            if last is not None and last + 1 < expected and not gaps and first == 0:
                # every tick up to the last is there, so the missing ones come after it
                tail = f"tick {last + 1}" if last + 2 == expected else \
                    f"ticks {last + 1}..{expected - 1}"
                where += f", {tail} missing after the last sample (t > {last / rate:.3f} s)"
            notes.append(f"the summary lists {expected} samples but {read} were read"
                         + where)
    return "; ".join(notes)


def read_recording(path: str | os.PathLike, *, fast: bool = True) -> Recording:
    """Read a recording into arrays.

    Parameters
    ----------
    path
        An MCAP file meeting ``docs/recording-format.md``, whoever wrote it (chunked or not, any
        compression, other topics interleaved), complete or cut short.
    fast
        Slice uniform ``/rig/io`` records with numpy (default); False decodes every
        message one by one (the reference path).

    Raises
    ------
    RecordingError
        The file is missing, empty, not MCAP, has a wrong ``/rig/io`` schema, holds
        no samples, was cut short before its first complete chunk, or is so damaged
        that no sample can be read (the message names the first damaged bytes).
        Any lesser damage is read past and described in ``lost_note``.
    """
    path = os.fspath(path)
    data, header_note = _load(path)
    scan = Scan(path, fast)
    if header_note:
        scan.damage.append(Damage(0, len(rec.MAGIC), header_note, 0, kept=True))
    scan.run(data)
    del data
    # one contiguous array per field, straight from the record bytes
    raw = scan.columns()
    n = len(raw["tick"])
    if n == 0:
        lost = [d for d in scan.damage if not d.kept]
        if lost:
            d = lost[0]
            raise RecordingError(
                f"{path} is damaged (bytes {d.start}..{d.end - 1}: {d.what}); no samples "
                "could be read."
            )
        if scan.truncated_at is not None and (not scan.channels or scan.io_ids):
            raise RecordingError(
                f"{path} was cut short before its first complete chunk; no samples could be read."
            )
        if not scan.io_ids:
            raise RecordingError(
                f"{path} has no /rig/io channel, so it is not a flexrig recording."
            )
        raise RecordingError(f"{path} has no samples on /rig/io.")

    rate = _rate(scan.metadata)
    damaged_ticks, bad_values = "", []
    bad = implausible_ticks(raw["tick"], raw["t"])
    bad_time = implausible_times(raw["tick"], raw["t"], bad)
    # the damage notes count samples in file order: they keep a slot for a dropped one
    # (holding the tick before it), so their positions stay right
    note_ticks = raw["tick"].astype(np.uint64)
    drop = bad | bad_time
    if drop.any():
        # a damaged tick field (no CRC caught it), or a time its tick does not bear out:
        # damage, not a sample at that tick
        parts = []
        for mask, what, why in (
                (bad, "tick", "out of line with the ticks and times either side"),
                (bad_time, "time", "t out of line with its tick")):
            where = np.flatnonzero(mask)
            if not len(where):
                continue
            shown = ", ".join(f"{int(raw['tick'][i])} at t = {float(raw['t'][i]):.3f} s"
                              if abs(float(raw['t'][i])) < 1e9 else
                              f"{int(raw['tick'][i])} at t = {float(raw['t'][i]):.3g} s"
                              for i in where[:3].tolist())
            more = f", and {len(where) - 3} more" if len(where) > 3 else ""
            parts.append(f"{len(where)} sample{'s' if len(where) > 1 else ''} with a damaged "
                         f"{what} dropped (tick {shown}{more}: {why})")
        damaged_ticks = "; ".join(parts)
        bad_values = [int(v) for v in raw["tick"][drop].tolist()]
        keep_at = np.maximum.accumulate(np.where(drop, 0, np.arange(len(drop))))
        note_ticks = note_ticks[keep_at]
        if drop[0]:
            note_ticks[: int(np.argmin(drop))] = note_ticks[int(np.argmin(drop))]
        raw = {name: values[~drop] for name, values in raw.items()}
        n = len(raw["tick"])
    tick = raw["tick"]
    order = None
    if n > 1 and bool(np.any(tick[1:] < tick[:-1])):
        order = np.argsort(tick, kind="stable")
        tick = tick[order]
    duplicates = ""
    if n > 1:
        repeated = tick[1:] == tick[:-1]
        if repeated.any():
            # the same tick twice (a chunk written or copied twice): keep the first
            dup_ticks = tick[1:][repeated]
            keep = np.concatenate([[True], ~repeated])
            order = np.flatnonzero(keep) if order is None else order[keep]
            tick = tick[keep]
            duplicates = (f"{len(dup_ticks)} duplicated samples dropped (ticks "
                          f"{_ranges(np.unique(dup_ticks))})")

    columns: dict[str, np.ndarray] = {}
    for name, dtype in [(n, np.float64) for n in SAMPLE_FIELDS[1:]] + [
        ("publish_time", np.int64),
        ("log_time", np.int64),
    ]:
        values = raw.pop(name) if order is None else raw.pop(name)[order]
        # the times are uint64 in the record: the same bits as int64 (no copy)
        columns[name] = values.view(dtype) if values.dtype.itemsize == 8 and \
            values.dtype.kind in "iu" else np.ascontiguousarray(values, dtype=dtype)
    publish = columns.pop("publish_time")
    log = columns.pop("log_time")
    raw = None  # the decompressed chunks can go now

    statuses = sorted(scan.statuses, key=lambda item: item[0])
    logs = []
    for log_time, obj in sorted(scan.logs, key=lambda item: item[0]):
        fields = scan.log_entry_fields(log_time, obj)
        if fields is None:
            scan.undecodable += 1
        else:
            logs.append(LogEntry(**fields))
    gaps = find_gaps(tick, columns["t"])
    note = _lost_note(scan, note_ticks, rate, duplicates, gaps, kept=tick)
    if damaged_ticks:
        note = f"{note}; {damaged_ticks}" if note else damaged_ticks
    lost = sum(d.end - d.start for d in scan.damage if not d.kept)
    if scan.truncated_at is not None:
        lost += scan.trailing
    topic_counts: dict[str, int] = {}
    for cid, count in scan.counts.items():
        topic = scan.channels.get(cid, (f"<channel {cid}>", "", 0))[0]
        topic_counts[topic] = topic_counts.get(topic, 0) + count
    return Recording(
        path=path,
        tick=tick,
        publish_time_ns=publish,
        log_time_ns=log,
        metadata=dict(scan.metadata),
        statuses=[obj for _, obj in statuses],
        logs=logs,
        attachments={name: data for name, (_, data) in scan.attachments.items()},
        complete=not note,
        lost_note=note,
        chunks=scan.chunks,
        bytes_lost=lost,
        gaps=gaps,
        duplicates=int(n - len(tick)),
        damaged_ticks=bad_values,
        topic_counts=topic_counts,
        status_log_time_ns=[t for t, _ in statuses],
        attachment_media_types={name: mt for name, (mt, _) in scan.attachments.items()},
        **columns,
    )
