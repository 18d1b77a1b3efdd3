"""Damaged recordings are read as far as they go: never fewer samples than the official reader.

The reference is the official ``mcap`` package: its indexed reader (``make_reader``, which
uses the summary's chunk index) and its linear ``NonSeekingReader``, each counted up to
the point where it gives up. flexrig's reader, ``rig recover`` and ``ident`` must keep at
least the distinct ticks the better of the two returns, say what was lost in words that
name the damage, and never raise anything but a one-sentence RecordingError.
"""

from __future__ import annotations

import functools
import io
import math
import struct
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer as Ros2Writer

from rig.errors import RecordingError
from rig.recording import IO_TOPIC, SAMPLE_FIELDS, RecordingWriter, read_recording, recover
from rig.recording.schemas import IO_SCHEMA_TEXT

T0_NS = 1_700_000_000_000_000_000
N_OURS, N_THEIRS = 1500, 600


def _ours(path: Path) -> bytes:
    with RecordingWriter(path, metadata={"mode": "open-loop", "sample_rate_hz": "300"},
                         config_text="[rig]\n", chunk_interval_s=0.5) as w:
        for i in range(N_OURS):
            w.write_sample(i, i / 300, math.sin(i / 9), 0.0, 0.1 * i, -0.2, 0.3, 0.4,
                           T0_NS + i * 3_333_333)
            if i % 300 == 0:
                w.write_status({"tick": i, "overruns": 0}, T0_NS + i * 3_333_333)
    return path.read_bytes()


def _theirs(path: Path) -> bytes:
    """The official writer's uncompressed chunks without CRCs: damage reaches the records."""
    with open(path, "wb") as fh:
        w = Ros2Writer(fh, chunk_size=4000, compression=CompressionType.NONE, enable_crcs=False)
        schema = w.register_msgdef("rig_msgs/msg/IoSample", IO_SCHEMA_TEXT)
        for i in range(N_THEIRS):
            msg = {name: (i if name == "tick" else float(i) / 7) for name in SAMPLE_FIELDS}
            w.write_message(IO_TOPIC, schema, msg, log_time=T0_NS + i, publish_time=T0_NS + i)
        w.finish()
    return path.read_bytes()


def _chunks(data: bytes) -> list[tuple[int, int]]:
    """(offset, length) of each Chunk record, from the official summary."""
    summary = make_reader(io.BytesIO(data)).get_summary()
    return [(c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes]


@functools.lru_cache(maxsize=1)
def _originals() -> dict[str, tuple[bytes, list[tuple[int, int]]]]:
    # a cached function, not a fixture: hypothesis would print these bytes on failure
    with tempfile.TemporaryDirectory() as d:
        out = {}
        for name, make in (("ours", _ours), ("theirs", _theirs)):
            data = make(Path(d) / f"{name}.mcap")
            out[name] = (data, _chunks(data))
        return out


def official_ticks(data: bytes) -> set[int]:
    """Distinct ticks of the /rig/io messages the official readers return before giving up."""
    best: set[int] = set()
    for make in (lambda s: make_reader(s), lambda s: NonSeekingReader(s)):
        ticks: set[int] = set()
        try:
            for _, _channel, message in make(io.BytesIO(data)).iter_messages(topics=[IO_TOPIC]):
                payload = message.data
                # a message the ros2 decoder can decode: little-endian CDR, 68 bytes
                if len(payload) >= 68 and payload[:2] in (b"\x00\x01", b"\x00\x11"):
                    ticks.add(struct.unpack_from("<Q", payload, 4)[0])
        except Exception:  # noqa: BLE001 - any failure ends the official read there
            pass
        if len(ticks) > len(best):
            best = ticks
    return best


# --- the damage ---------------------------------------------------------------------------

flip = st.tuples(st.just("flip"), st.floats(0, 1), st.integers(1, 255))
zero = st.tuples(st.just("zero"), st.floats(0, 1), st.integers(1, 4096))
cut = st.tuples(st.just("cut"), st.floats(0.3, 1), st.just(0))
dup = st.tuples(st.just("dup"), st.floats(0, 1), st.just(0))
drop = st.tuples(st.just("drop"), st.floats(0, 1), st.just(0))
header = st.tuples(st.just("header"), st.floats(0, 1), st.integers(1, 120))
damage = st.tuples(
    st.sampled_from(["ours", "theirs"]),
    st.lists(st.one_of(flip, zero, cut, dup, drop, header), min_size=1, max_size=3),
    st.integers(0, 2**32 - 1),
)


def damaged(case) -> bytes:
    which, steps, seed = case
    original, chunks = _originals()[which]
    data = bytearray(original)
    rng = np.random.default_rng(seed)
    # chunk edits first (they rely on the original offsets), last chunk first
    edits = sorted(((chunks[min(len(chunks) - 1, int(w * len(chunks)))], kind)
                    for kind, w, _ in steps if kind in ("dup", "drop")), reverse=True)
    for (offset, length), kind in dict(edits).items():
        piece = bytes(data[offset:offset + length])
        if kind == "dup":
            data[offset + length:offset + length] = piece
        else:
            del data[offset:offset + length]
    for kind, where, size in steps:
        at = min(len(data) - 1, int(where * len(data)))
        if kind == "flip":
            data[at] ^= size
        elif kind == "zero":
            data[at:at + size] = bytes(len(data[at:at + size]))
        elif kind == "header":
            start = 8 + int(where * 40)
            data[start:start + size] = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
    for kind, where, _ in steps:
        if kind == "cut":
            del data[int(where * len(data)):]
    return bytes(data)


def _check_against_official(rec, data: bytes, which: str) -> None:
    # a sample whose tick field is damaged (out of line with the ticks and times either
    # side) is named as damage, not read as a sample at that tick
    theirs = official_ticks(data) - set(rec.damaged_ticks)
    ours = set(rec.tick.tolist())
    if rec.damaged_ticks:
        assert ("with a damaged tick dropped" in rec.lost_note
                or "with a damaged time dropped" in rec.lost_note)
    assert len(ours) == rec.n_samples  # one sample per tick
    assert len(ours) >= len(theirs), (rec.lost_note, len(ours), len(theirs))
    assert theirs <= ours, sorted(theirs - ours)[:5]
    n_original = N_OURS if which == "ours" else N_THEIRS
    lost = set(range(n_original)) - ours
    outside = {t for t in lost if not any(g.first_missing <= t <= g.last_missing
                                          for g in rec.gaps)}
    if outside:
        # samples lost at either end: the note says where
        assert not rec.complete
        assert any(words in rec.lost_note for words in ("bytes ", "cut short", "summary lists")
                   ), rec.lost_note
    assert "\n" not in rec.lost_note


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                HealthCheck.function_scoped_fixture])
@given(case=damage)
def test_random_damage_never_reads_fewer_samples_than_the_official_reader(tmp_path, case):
    data = damaged(case)
    path = tmp_path / "damaged.mcap"
    path.write_bytes(data)
    try:
        rec = read_recording(path)
    except RecordingError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
        assert not official_ticks(data), str(exc)
        return
    _check_against_official(rec, data, case[0])
    out = tmp_path / "fixed.mcap"
    out.unlink(missing_ok=True)
    result = recover(path, out)
    fixed = read_recording(out)
    assert fixed.complete and result["samples"] == fixed.n_samples == rec.n_samples
    np.testing.assert_array_equal(fixed.tick, rec.tick)


def test_a_crc_failing_chunk_that_decodes_to_nonsense_times_is_damage(tmp_path):
    """One flipped byte in a compressed chunk that still decompresses: the CRC fails, the
    records decode, and some samples carry times like 3e255 s. Those are dropped as damage
    (their t is out of line with their tick), so gaps are stated in real seconds, and the
    recovered file reads complete with the same samples (found by the random test)."""
    data = damaged(("ours", [("flip", 0.8602563480729402, 1)], 0))
    path = tmp_path / "damaged.mcap"
    path.write_bytes(data)
    rec = read_recording(path)
    assert "fails its CRC" in rec.lost_note and "with a damaged time dropped" in rec.lost_note
    assert rec.damaged_ticks
    _check_against_official(rec, data, "ours")
    ticks = rec.tick.astype(np.float64)
    np.testing.assert_allclose(rec.t * 300.0 - ticks, 0.0, atol=0.5)
    assert all(0 <= g.from_s <= g.to_s <= 10 for g in rec.gaps)
    out = tmp_path / "fixed.mcap"
    result = recover(path, out)
    fixed = read_recording(out)
    assert fixed.complete and result["samples"] == fixed.n_samples == rec.n_samples
    np.testing.assert_array_equal(fixed.tick, rec.tick)


def test_a_summary_moved_by_a_copied_and_a_lost_chunk_is_found_and_used(tmp_path):
    """The first chunk written twice and the last one cut out move the summary section away
    from where the footer points; the reader finds it after the DataEnd record (its CRC
    holds there), so the note can say how many samples the summary lists and which ticks
    are missing at the end (found by the random test)."""
    data = damaged(("ours", [("dup", 0.0, 0), ("drop", 1.0, 0)], 0))
    path = tmp_path / "damaged.mcap"
    path.write_bytes(data)
    rec = read_recording(path)
    _check_against_official(rec, data, "ours")
    assert "where the footer points" in rec.lost_note and "its CRC holds" in rec.lost_note
    assert f"the summary lists {N_OURS} samples" in rec.lost_note
    assert "duplicated samples dropped" in rec.lost_note and not rec.complete


def test_times_out_of_line_with_their_ticks():
    from rig.recording.reader import implausible_times
    tick = np.arange(20)
    t = tick / 300.0
    none = np.zeros(20, dtype=bool)
    assert not implausible_times(tick, t, none).any()
    t2 = t.copy()
    t2[[4, 11]] = [3e255, -1.0]
    assert np.flatnonzero(implausible_times(tick, t2, none)).tolist() == [4, 11]
    # a sample already dropped for its tick is not counted again
    bad = none.copy()
    bad[4] = True
    assert np.flatnonzero(implausible_times(tick, t2, bad)).tolist() == [11]
    # a file whose times follow another clock than its ticks is left alone
    assert not implausible_times(tick, np.sqrt(tick) / 300.0, none).any()


# --- the cases of the issue, one by one ---------------------------------------------------


def _write(tmp_path, data: bytes) -> Path:
    path = tmp_path / "damaged.mcap"
    path.write_bytes(data)
    return path


def test_a_flipped_byte_in_a_chunk_length_loses_nothing(tmp_path):
    original, chunks = _originals()["ours"]
    data = bytearray(original)
    offset = chunks[0][0]
    data[offset + 3] ^= 0x40  # the length field's third byte
    rec = read_recording(_write(tmp_path, bytes(data)))
    assert rec.n_samples == N_OURS == len(official_ticks(bytes(data)))
    assert not rec.complete and "cut short" not in rec.lost_note
    assert f"bytes {offset}.." in rec.lost_note and "wrong record length" in rec.lost_note


def test_random_bytes_in_the_header_lose_nothing(tmp_path):
    original, _ = _originals()["ours"]
    data = bytearray(original)
    data[8:100] = np.random.default_rng(3).integers(0, 256, 92, dtype=np.uint8).tobytes()
    rec = read_recording(_write(tmp_path, bytes(data)))
    assert rec.n_samples == N_OURS == len(official_ticks(bytes(data)))
    assert "cut short" not in rec.lost_note and "bytes 8.." in rec.lost_note


def test_4_kib_zeroed_mid_file_loses_only_the_chunks_it_hits(tmp_path):
    original, chunks = _originals()["ours"]
    data = bytearray(original)
    mid = len(data) // 2
    data[mid:mid + 4096] = bytes(4096)
    rec = read_recording(_write(tmp_path, bytes(data)))
    hit = [(o, n) for o, n in chunks if o < mid + 4096 and o + n > mid]
    assert rec.n_samples >= N_OURS - 150 * (len(hit) + 1)
    assert rec.n_samples >= len(official_ticks(bytes(data)))
    lost = sorted(set(range(N_OURS)) - set(rec.tick.tolist()))
    assert lost and f"ticks {lost[0]}..{lost[-1]}" in rec.lost_note
    assert f"bytes {mid}.." in rec.lost_note or any(f"bytes {o}.." in rec.lost_note
                                                    for o, _ in hit)


def test_a_chunk_whose_only_fault_is_its_crc_is_kept_with_a_note(tmp_path):
    original, chunks = _originals()["ours"]
    data = bytearray(original)
    offset = chunks[2][0]
    data[offset + 9 + 24] ^= 0xFF  # the uncompressed CRC field
    rec = read_recording(_write(tmp_path, bytes(data)))
    assert rec.n_samples == N_OURS
    assert not rec.complete and "CRC checksum" in rec.lost_note and "kept" in rec.lost_note


def test_a_duplicated_chunk_is_read_once_with_a_note(tmp_path):
    original, chunks = _originals()["ours"]
    offset, length = chunks[3]
    data = original[:offset + length] + original[offset:]
    rec = read_recording(_write(tmp_path, data))
    assert rec.n_samples == N_OURS and rec.duplicates > 0
    np.testing.assert_array_equal(rec.tick, np.arange(N_OURS))
    assert not rec.complete and "duplicated samples dropped (ticks" in rec.lost_note
    assert rec.gaps == []


def test_a_removed_chunk_is_a_gap(tmp_path):
    original, chunks = _originals()["ours"]
    offset, length = chunks[3]
    data = original[:offset] + original[offset + length:]
    rec = read_recording(_write(tmp_path, data))
    assert len(rec.gaps) == 1
    gap = rec.gaps[0]
    assert gap.count == N_OURS - rec.n_samples > 0
    assert f"ticks {gap.first_missing}..{gap.last_missing}" in rec.lost_note


def test_real_truncation_still_says_cut_short(tmp_path):
    original, chunks = _originals()["ours"]
    rec = read_recording(_write(tmp_path, original[: chunks[4][0] + 100]))
    assert rec.lost_note.startswith("file cut short: read 4 complete chunks (600 samples)")


@pytest.mark.parametrize("kind", ["flip", "zero"])
def test_ident_and_rig_info_read_as_much_as_the_reader(tmp_path, kind, capsys):
    from ident.data import load_data
    from rig.cli import main as rig_main

    original, chunks = _originals()["ours"]
    data = bytearray(original)
    offset = chunks[0][0]
    if kind == "flip":
        data[offset + 3] ^= 0x40
    else:
        data[8:200] = bytes(192)
    path = _write(tmp_path, bytes(data))
    ds = load_data(path)
    assert ds.samples == N_OURS and ds.note
    assert rig_main(["info", str(path)]) == 0
    text = capsys.readouterr().out
    assert f"samples     {N_OURS} " in text and "cut short" not in text


def _flip_a_tick(tmp_path, k: int, xor: int, byte: int) -> tuple[Path, int]:
    """The official writer's file (uncompressed, no CRCs) with one byte of tick k's field
    flipped; returns the path and the damaged value."""
    original, _ = _originals()["theirs"]
    data = bytearray(original)
    at = data.find(b"\x00\x01\x00\x00" + struct.pack("<Q", k) + struct.pack("<d", k / 7))
    assert at > 0
    data[at + 4 + byte] ^= xor
    return _write(tmp_path, bytes(data)), k ^ (xor << (8 * byte))


@pytest.mark.parametrize("k", [0, 250, N_THEIRS - 1])
def test_a_flipped_tick_is_damage_not_a_sample(tmp_path, k):
    path, value = _flip_a_tick(tmp_path, k, 0x80, 5)
    assert value in official_ticks(path.read_bytes())  # the official reader takes it as a tick
    rec = read_recording(path)
    assert rec.damaged_ticks == [value] and value not in rec.tick.tolist()
    assert rec.n_samples == N_THEIRS - 1 and int(rec.tick[-1]) <= N_THEIRS - 1
    assert not rec.complete
    assert f"1 sample with a damaged tick dropped (tick {value} at t = " in rec.lost_note
    if 0 < k < N_THEIRS - 1:
        assert [(g.first_missing, g.last_missing) for g in rec.gaps] == [(k, k)]


def test_a_small_flip_in_a_tick_is_damage_too(tmp_path):
    # tick 250 read as 251 (a duplicate of the next) or 254: out of line either way
    for xor in (0x01, 0x04):
        path, value = _flip_a_tick(tmp_path, 250, xor, 0)
        rec = read_recording(path)
        assert rec.damaged_ticks == [value]
        np.testing.assert_array_equal(rec.tick, np.setdiff1d(np.arange(N_THEIRS), [250]))


def test_gaps_and_duplicated_chunks_are_not_damaged_ticks(tmp_path):
    from rig.recording.reader import implausible_ticks
    for ticks in ([0, 1, 5, 6, 7], [0, 4, 5, 9, 10], [0, 1, 2, 1, 2, 3], [3, 4, 5, 300],
                  [0, 200, 201, 202]):
        tick = np.array(ticks, dtype=np.uint64)
        assert not implausible_ticks(tick, tick / 300.0).any(), ticks


def test_replay_of_a_flipped_tick_replays_the_file(tmp_path, capsys):
    # fails without the fix: the tick 2**47 + 599 asked _command_by_tick for 1 PiB
    from rig.cli import main as rig_main
    src = tmp_path / "quiet.mcap"
    with open(src, "wb") as fh:
        w = Ros2Writer(fh, chunk_size=4000, compression=CompressionType.NONE, enable_crcs=False)
        schema = w.register_msgdef("rig_msgs/msg/IoSample", IO_SCHEMA_TEXT)
        for i in range(N_THEIRS):
            msg = {name: 0.0 for name in SAMPLE_FIELDS} | {"tick": i, "t": i / 300}
            w.write_message(IO_TOPIC, schema, msg, log_time=T0_NS + i, publish_time=T0_NS + i)
        w.finish()
    data = bytearray(src.read_bytes())
    k = N_THEIRS - 1
    at = data.find(b"\x00\x01\x00\x00" + struct.pack("<Q", k) + struct.pack("<d", k / 300))
    data[at + 9] ^= 0x80
    path, value = _write(tmp_path, bytes(data)), k + 2**47
    out = tmp_path / "replayed.mcap"
    assert rig_main(["replay", str(path), "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "internal error" not in err and f"damaged tick dropped (tick {value}" in err
    assert read_recording(out).n_samples == N_THEIRS - 1


def test_the_replay_never_allocates_from_an_unchecked_tick_range():
    from rig.commands import _command_by_tick
    from rig.recording.reader import Recording
    tick = np.array([0, 1, 2**46], dtype=np.uint64)
    t = np.array([0.0, 1 / 300, 2 / 300])
    zeros = np.zeros(3)
    rec = Recording("x.mcap", tick, t, zeros, zeros, zeros, zeros, zeros, zeros,
                    np.zeros(3, np.int64), np.zeros(3, np.int64), {"sample_rate_hz": "300"},
                    [], [], {}, True, "")
    with pytest.raises(RecordingError, match=r"x.mcap: its last tick 70368744177664 does not "
                                             r"match its last sample time t = 0.007 s"):
        _command_by_tick(rec)
    rec.tick = np.array([0, 1, 2], dtype=np.uint64)
    np.testing.assert_array_equal(_command_by_tick(rec), zeros)


def test_a_removed_first_chunk_names_the_ticks_before_the_first_sample(tmp_path):
    original, chunks = _originals()["ours"]
    offset, length = chunks[0]
    rec = read_recording(_write(tmp_path, original[:offset] + original[offset + length:]))
    first = int(rec.tick[0])
    assert first > 0 and rec.gaps == []
    assert f"ticks 0..{first - 1} missing before the first sample" in rec.lost_note
