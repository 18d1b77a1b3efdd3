"""The batched chunk reader (rig/recording/chunk_batch.py) against the official mcap reader.

Recordings with many chunks, other topics interleaved inside the chunks (between the
``/rig/io`` records, not only after them) and one damaged chunk are read by
``read_recording`` (the fast path) and by ``mcap.reader.make_reader`` with the ROS 2
decoder of ``mcap-ros2-support``; the samples must be the same, and the fast path must
really have read the chunks in batches (a test that the reference path alone passed would
prove nothing).
"""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from mcap_ros2.decoder import DecoderFactory

import rig.recording.chunk_batch as chunk_batch
from rig.recording import RecordingWriter, SampleStream, read_recording
from rig.recording.scan import Scan
from rig.recording.schemas import IO_SCHEMA_TEXT, IO_TOPIC, SAMPLE_FIELDS

T0 = 1_700_000_000_000_000_000
PERIOD = round(1e9 / 300)
FIELDS = SAMPLE_FIELDS  # tick, t, command_v, reference_v and the four sensors


def _official(path) -> dict[str, np.ndarray]:
    """Every /rig/io sample as the official reader decodes it (ROS 2 CDR decoder)."""
    rows = []
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, message, msg in reader.iter_decoded_messages(topics=[IO_TOPIC]):
            rows.append((message.log_time, *(getattr(msg, name) for name in FIELDS)))
    cols = list(zip(*rows, strict=True))
    out = {"log_time_ns": np.array(cols[0], dtype=np.int64)}
    out.update({name: np.array(cols[i + 1]) for i, name in enumerate(FIELDS)})
    return out


def _same(rec, ref, keep=None) -> None:
    keep = slice(None) if keep is None else keep
    assert rec.n_samples == len(ref["tick"][keep])
    assert np.array_equal(rec.tick, ref["tick"][keep].astype(np.uint64))
    assert np.array_equal(rec.log_time_ns, ref["log_time_ns"][keep])
    for name in FIELDS[1:]:
        assert np.array_equal(getattr(rec, name), ref[name][keep], equal_nan=True), name


@pytest.fixture
def count_paths(monkeypatch):
    """Counts of chunks read by the batched path and by the per-chunk (reference) path."""
    counts = {"batched": 0, "reference": 0}
    decode, chunk = chunk_batch.Batches._decode, Scan._chunk

    def counted_decode(self, jobs, work):
        before = self.scan.chunks
        ref = counts["reference"]
        decode(self, jobs, work)
        counts["batched"] += self.scan.chunks - before - (counts["reference"] - ref)

    def counted_chunk(self, *args):
        counts["reference"] += 1
        return chunk(self, *args)

    monkeypatch.setattr(chunk_batch.Batches, "_decode", counted_decode)
    monkeypatch.setattr(Scan, "_chunk", counted_chunk)
    return counts


def _rig_recording(path, n=6000, seed=0):
    """A RecordingWriter file: statuses and logs at ticks that fall inside the chunks."""
    rng = np.random.default_rng(seed)
    values = rng.standard_normal((n, 5))
    nan = float("nan")
    with RecordingWriter(path, metadata={"sample_rate_hz": "300"}, start_time_ns=T0) as w:
        for i in range(n):
            w.write_sample(i, i / 300, float(values[i, 0]), nan, *map(float, values[i, 1:]),
                           T0 + i * PERIOD)
            if i % 97 == 41:
                w.write_status({"tick": i}, T0 + i * PERIOD)
            if i % 500 == 250:
                w.write_log("info", f"at {i}", log_time_ns=T0 + i * PERIOD)
            if i % 331 == 330:
                w.flush()  # chunk ends that the statuses do not line up with
    return path


def _official_writer_recording(path, n=3000, every=7, index=True):
    """The official mcap writer: small zstd chunks, another topic between every few samples
    (with ``index=False`` no MessageIndex records: the layout is guessed from the size)."""
    rng = np.random.default_rng(1)
    values = rng.standard_normal((n, 5))
    with open(path, "wb") as fh:
        kwargs = {} if index else {"index_types": IndexType.NONE}
        w = McapWriter(fh, chunk_size=6000, compression=CompressionType.ZSTD, **kwargs)
        w.start()
        sid = w.register_schema("rig_msgs/msg/IoSample", "ros2msg", IO_SCHEMA_TEXT.encode())
        jid = w.register_schema("other", "jsonschema", b'{"type": "object"}')
        io = w.register_channel(IO_TOPIC, "cdr", sid)
        other = w.register_channel("/other/topic", "json", jid)
        for i in range(n):
            data = b"\x00\x01\x00\x00" + struct.pack("<Q7d", i, i / 300, values[i, 0],
                                                     float("nan"), *values[i, 1:])
            w.add_message(io, T0 + i * PERIOD, data, T0 + i * PERIOD, sequence=i)
            if i % every == 3:
                w.add_message(other, T0 + i * PERIOD, json.dumps({"i": i, "pad": "x" * (i % 50)})
                              .encode(), T0 + i * PERIOD)
        w.finish()
    return path


@pytest.mark.parametrize("threaded", [True, False])
def test_fast_path_equals_the_official_reader(tmp_path, count_paths, monkeypatch, threaded):
    monkeypatch.setattr(chunk_batch, "THREADED", threaded)
    path = _rig_recording(tmp_path / "rig.mcap")
    rec = read_recording(path)
    ref = _official(path)
    _same(rec, ref)
    assert rec.complete and rec.chunks > 15 and rec.chunks == count_paths["batched"]
    assert count_paths["reference"] == 0
    assert rec.statuses == [{"tick": i} for i in range(41, 6000, 97)]
    assert [e.message for e in rec.logs] == [f"at {i}" for i in range(250, 6000, 500)]
    slow = read_recording(path, fast=False)
    assert slow.statuses == rec.statuses and slow.topic_counts == rec.topic_counts


def test_fast_path_with_other_topics_inside_the_chunks(tmp_path, count_paths):
    path = _official_writer_recording(tmp_path / "official.mcap")
    rec = read_recording(path)
    _same(rec, _official(path))
    assert rec.topic_counts == {IO_TOPIC: 3000, "/other/topic": len(range(3, 3000, 7))}
    # chunks holding the schema and channel records go the reference way; the rest, with
    # their interleaved messages, are batched
    assert count_paths["batched"] > 10 and rec.chunks == sum(count_paths.values())


@pytest.mark.parametrize("every", [7, 61, 10_000])
def test_fast_path_without_message_indexes(tmp_path, count_paths, every):
    path = _official_writer_recording(tmp_path / "noindex.mcap", every=every, index=False)
    rec = read_recording(path)
    _same(rec, _official(path))
    assert rec.topic_counts[IO_TOPIC] == 3000
    assert rec.chunks == sum(count_paths.values())
    if every == 10_000:  # one other message in all: chunks of /rig/io records alone
        assert count_paths["batched"] > 10


def _chunk_spans(path):
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    return sorted((c.chunk_start_offset, c.chunk_start_offset + c.chunk_length,
                   c.message_start_time, c.message_end_time) for c in summary.chunk_indexes)


@pytest.mark.parametrize("damage", ["compressed", "crc"])
def test_a_damaged_chunk_goes_the_reference_way(tmp_path, count_paths, damage):
    path = _rig_recording(tmp_path / "rig.mcap")
    ref = _official(path)
    spans = _chunk_spans(path)
    start, end, t_first, t_last = spans[len(spans) // 2]
    data = bytearray(path.read_bytes())
    if damage == "compressed":
        for i in range(end - 40, end - 20):
            data[i] ^= 0xFF  # the zstd frame no longer decodes: the chunk is lost
    else:
        data[start + 9 + 24] ^= 0x01  # the CRC field: the records decode and are kept
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    rec = read_recording(bad)
    assert not rec.complete
    assert count_paths["reference"] >= 1 and count_paths["batched"] >= len(spans) - 2
    slow = read_recording(bad, fast=False)
    assert rec.lost_note == slow.lost_note and rec.gaps == slow.gaps
    assert np.array_equal(rec.tick, slow.tick)
    if damage == "compressed":
        lost = (ref["log_time_ns"] >= t_first) & (ref["log_time_ns"] <= t_last)
        assert lost.sum() > 100
        _same(rec, ref, ~lost)
        assert "cannot be read" in rec.lost_note and len(rec.gaps) == 1
    else:
        _same(rec, ref)
        assert "CRC" in rec.lost_note and not rec.gaps


def test_stream_pieces_equal_the_official_reader(tmp_path, count_paths):
    path = _rig_recording(tmp_path / "rig.mcap")
    ref = _official(path)
    pieces = list(SampleStream(path, chunk_samples=700))
    assert len(pieces) > 5 and count_paths["batched"] > 15
    whole = np.vstack(pieces)
    expected = np.column_stack([ref["command_v"]] + [ref[n] for n in FIELDS[4:]])
    assert np.array_equal(whole, expected)


def test_a_stream_left_early_stops_its_worker(tmp_path):
    import threading

    path = _rig_recording(tmp_path / "rig.mcap")
    pieces = iter(SampleStream(path, chunk_samples=300))
    first = [next(pieces) for _ in range(3)]
    assert all(len(p) for p in first)
    assert any(t.name.startswith("flexrig-chunks") for t in threading.enumerate())
    pieces.close()  # the map closes; the worker must have let go of it
    assert not any(t.name.startswith("flexrig-chunks") and t.is_alive()
                   for t in threading.enumerate())
