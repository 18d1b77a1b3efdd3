"""Streamed fits (ident.stream): a recording read piece by piece gives the in-memory fit.

The recording is written in several MCAP chunks and read back with a tiny piece
budget, so the lag sums, the least-squares statistics and each order's sums all cross
piece boundaries; the streamed model must equal ``ident.orse`` on the whole record to
rounding.
"""

from __future__ import annotations

import numpy as np
import pytest
from ident_plants import add_noise, modal_plant, random_input

import ident
from ident import moments as mom
from ident.data import recording_chunks
from ident.stream import fit_stream, reblock, sweep_stream
from rig.recording import RecordingError, RecordingWriter, SampleStream, read_recording

RATE = 300.0


def _write(path, u, y):
    nan = float("nan")
    t0 = 1_700_000_000_000_000_000
    period = round(1e9 / RATE)
    with RecordingWriter(str(path), metadata={"sample_rate_hz": "300"},
                         start_time_ns=t0) as w:
        for i in range(u.shape[0]):
            w.write_sample(i, i / RATE, float(u[i, 0]), nan, *map(float, y[i]), t0 + i * period)
            if i % 997 == 996:
                w.flush()  # close the MCAP chunk: the file holds several
    return path


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    plant = modal_plant([(4.0, 0.02), (17.0, 0.05)], reals=(-3.0,), r=1, m=4, rate=RATE,
                        seed=2)
    u = random_input(9000, 1, seed=3, hold=5)
    y = add_noise(plant.simulate(u), 0.01, seed=4)
    path = _write(tmp_path_factory.mktemp("stream") / "rec.mcap", u, y)
    rec = read_recording(path)
    assert rec.chunks > 5
    return path, rec.inputs[:, None], rec.outputs, plant


def test_sample_stream_pieces_equal_the_whole_read(record):
    path, u, y, _ = record
    stream = SampleStream(path, chunk_samples=100)
    pieces = list(stream)
    assert len(pieces) > 5  # it really was read in pieces
    whole = np.vstack(pieces)
    assert np.array_equal(whole, np.column_stack([u, y]))
    assert stream.n_samples == u.shape[0] and stream.sample_rate_hz == RATE
    assert stream.lost_note == ""


def test_sample_stream_rejects_a_missing_file(tmp_path):
    with pytest.raises(RecordingError):
        list(SampleStream(tmp_path / "none.mcap"))


@pytest.mark.parametrize("estimate_d, estimate_x0", [(False, False), (True, True)])
def test_streamed_fit_equals_the_in_memory_fit(record, estimate_d, estimate_x0):
    path, u, y, plant = record
    chunks, _ = recording_chunks(path, chunk_samples=mom.BLOCK * 3)  # 192-sample pieces
    assert sum(1 for _ in chunks()) > 40
    streamed = fit_stream(chunks, 1 / RATE, 7, 40, estimate_d=estimate_d,
                          estimate_x0=estimate_x0)
    whole = ident.orse(u, y, 7, 40, dt=1 / RATE, estimate_d=estimate_d,
                       estimate_x0=estimate_x0)
    scale = np.abs(whole.singular_values).max()
    assert np.allclose(streamed.singular_values, whole.singular_values, rtol=1e-9,
                       atol=1e-12 * scale)
    assert np.allclose(np.sort_complex(streamed.modal.lam), np.sort_complex(whole.modal.lam),
                       rtol=1e-9, atol=1e-12)
    assert np.allclose(streamed.A, whole.A, atol=1e-9) and np.allclose(streamed.C, whole.C,
                                                                        atol=1e-9)
    assert np.allclose(streamed.B, whole.B, rtol=1e-7, atol=1e-9 * np.abs(whole.B).max())
    assert np.allclose(streamed.D, whole.D, atol=1e-9 * max(np.abs(whole.D).max(), 1.0))
    delta_whole = ident.prediction_error(y, whole.y_hat)[0]
    assert np.allclose(streamed.delta, delta_whole, rtol=1e-6)


def test_streamed_sweep_equals_streamed_fits(record):
    path, u, y, _ = record
    chunks = reblock(mom.in_memory(u, y, 500), 640)
    rows = sweep_stream(chunks, 1 / RATE, [5, 7], 40)
    for row in rows:
        single = ident.orse(u, y, row.order, 40, dt=1 / RATE)
        assert np.allclose(row.delta, ident.prediction_error(y, single.y_hat)[0], rtol=1e-6)


def test_streamed_sweep_reads_the_record_twice_whatever_the_orders(record):
    """One pass for the statistics and lag sums, one more for every order's least
    squares together (not one per order: a day-long file would be read once per order)."""
    path, u, y, _ = record
    passes = []

    def chunks():
        passes.append(1)
        yield from mom.in_memory(u, y, 500)()

    sweep_stream(chunks, 1 / RATE, [5], 40)
    one = len(passes)
    passes.clear()
    rows = sweep_stream(chunks, 1 / RATE, [4, 5, 6, 7], 40)
    assert len(passes) == one <= 3 and [r.order for r in rows] == [4, 5, 6, 7]


def test_streamed_fit_keeps_no_model_output(record):
    path, u, y, _ = record
    res = fit_stream(reblock(mom.in_memory(u, y, 1000)), 1 / RATE, 5, 30)
    with pytest.raises(ident.DataError):
        res.input_fit.y_hat  # noqa: B018


def test_cli_stream_equals_the_in_memory_cli(record, capsys):
    import json

    from ident.cli import main

    path, *_ = record
    assert main(["fit", str(path), "--order", "7", "--block-rows", "40", "--stream",
                 "--preprocess", "none", "--json"]) == 0
    streamed = json.loads(capsys.readouterr().out)
    assert main(["fit", str(path), "--order", "7", "--block-rows", "40", "--preprocess",
                 "none", "--json"]) == 0
    whole = json.loads(capsys.readouterr().out)
    assert streamed["samples"] == whole["samples"]
    assert np.allclose(streamed["delta"], whole["delta"], rtol=1e-6)
    assert np.allclose([m["freq_hz"] or 0 for m in streamed["modes"]],
                       [m["freq_hz"] or 0 for m in whole["modes"]], rtol=1e-9)
    assert main(["fit", str(path), "--order", "7", "--stream", "--preprocess", "paper"]) == 2
    assert "--preprocess none" in capsys.readouterr().err


@pytest.mark.parametrize("options", [
    ident.PreprocessOptions.for_outputs(("a", "b", "c_strain", "d_strain"), mode="causal"),
    ident.PreprocessOptions.preset_named("mean"),
    ident.PreprocessOptions.for_outputs(("a", "b", "c", "d"), lowpass=False),
], ids=["paper-causal", "mean", "paper-no-filter"])
def test_streamed_preprocessing_equals_preprocess(record, options):
    from ident.stream import preprocessed

    path, u, y, _ = record
    y = y + np.array([0.3, -0.2, 0.1, 0.05])  # sensor offsets for the bias step to find
    source, scales, offsets = preprocessed(reblock(mom.in_memory(u, y, 500), 192), 1 / RATE,
                                           options)
    whole = ident.preprocess(u, y, 1 / RATE, options)
    pieces = list(source())
    assert len(pieces) > 10
    got_u = np.vstack([p[0] for p in pieces])
    got_y = np.vstack([p[1] for p in pieces])
    assert np.allclose(got_u, whole.u, atol=1e-12)
    assert np.allclose(got_y, whole.y, rtol=1e-9, atol=1e-12 * np.abs(whole.y).max())
    assert np.allclose(scales, whole.scales) and np.allclose(offsets, whole.offsets)


def test_streamed_zero_phase_filter_is_refused(record):
    from ident.stream import preprocessed

    path, u, y, _ = record
    with pytest.raises(ident.DataError, match="causal"):
        preprocessed(reblock(mom.in_memory(u, y)), 1 / RATE,
                     ident.PreprocessOptions.for_outputs(("a", "b", "c", "d")))


def test_cli_stream_with_the_papers_steps_equals_the_in_memory_fit(record, capsys, tmp_path):
    import json

    from ident.cli import main

    path, *_ = record
    args = ["--order", "7", "--block-rows", "40", "--filter-mode", "causal", "--json"]
    assert main(["fit", str(path), "--stream", "--out", str(tmp_path / "m.json"), *args]) == 0
    streamed = json.loads(capsys.readouterr().out)
    assert main(["fit", str(path), *args]) == 0
    whole = json.loads(capsys.readouterr().out)
    assert np.allclose(streamed["delta"], whole["delta"], rtol=1e-6)
    assert np.allclose([m["abs"] for m in streamed["modes"]], [m["abs"] for m in whole["modes"]],
                       rtol=1e-9)
    model = ident.load_model(tmp_path / "m.json")
    assert model.source["streamed"] and model.source["preprocess"]["lowpass"]["mode"] == "causal"


def _same_diagram(streamed, whole):
    """Two stabilisation diagrams equal to rounding: every order's poles and classes, the
    physical clusters and their support."""
    assert streamed.orders == whole.orders and streamed.block_rows == whole.block_rows
    assert streamed.samples == whole.samples
    assert np.allclose(streamed.singular_values, whole.singular_values, rtol=1e-8)
    for a_poles, b_poles in zip(streamed.poles, whole.poles, strict=True):
        assert len(a_poles) == len(b_poles)
        assert np.allclose([p.lam for p in a_poles], [p.lam for p in b_poles], rtol=1e-7,
                           atol=1e-9)
        assert [p.cls for p in a_poles] == [p.cls for p in b_poles]
        assert [p.cluster for p in a_poles] == [p.cluster for p in b_poles]
    assert len(streamed.clusters) == len(whole.clusters) > 0
    for a, b in zip(streamed.clusters, whole.clusters, strict=True):
        assert a.count == b.count and a.orders == b.orders
        assert np.isclose(a.freq_hz, b.freq_hz, rtol=1e-7)
        assert np.isclose(a.zeta, b.zeta, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("significance", [True, False])
def test_streamed_stabilization_equals_the_in_memory_diagram(record, significance):
    from ident.stream import stabilization_stream

    path, u, y, plant = record
    chunks, stream = recording_chunks(path, chunk_samples=640)
    streamed = stabilization_stream(chunks, lambda: 1.0 / stream.sample_rate_hz, range(2, 13),
                                    40, significance=significance)
    whole = ident.stabilization(u, y, 1 / RATE, range(2, 13), 40, significance=significance)
    _same_diagram(streamed, whole)
    # the plant's three modes are found, as in memory
    freqs = sorted(c.freq_hz for c in streamed.clusters if not c.is_real)
    assert np.allclose(freqs, [4.0, 17.0], rtol=0.02)


def test_streamed_mrm_equals_mrm(record):
    from ident.ranking import mrm
    from ident.stream import _mrm_stream

    _, u, y, _ = record
    modal = ident.fit(u, y, 1 / RATE, 7, 40, preprocess_options=None).modal
    assert np.allclose(_mrm_stream(modal, reblock(mom.in_memory(u, y, 640), 192)),
                       mrm(modal, u), rtol=1e-9)


def test_cli_stabilization_stream_equals_the_in_memory_cli(record, capsys):
    import json

    from ident.cli import main

    path, *_ = record
    args = ["stabilization", str(path), "--orders", "2-12", "--block-rows", "40", "--json"]
    assert main([*args, "--stream", "--preprocess", "none"]) == 0
    streamed = json.loads(capsys.readouterr().out)
    assert main([*args, "--preprocess", "none"]) == 0
    whole = json.loads(capsys.readouterr().out)
    assert len(streamed["clusters"]) == len(whole["clusters"]) > 0
    for a, b in zip(streamed["clusters"], whole["clusters"], strict=True):
        assert a["count"] == b["count"]
        assert np.isclose(a["freq_hz"], b["freq_hz"], rtol=1e-7)
    # the paper's steps, causally filtered: still the in-memory diagram of the same steps
    causal = [*args, "--filter-mode", "causal"]
    assert main([*causal, "--stream"]) == 0
    streamed = json.loads(capsys.readouterr().out)
    assert main(causal) == 0
    whole = json.loads(capsys.readouterr().out)
    assert [c["count"] for c in streamed["clusters"]] == [c["count"] for c in whole["clusters"]]
    assert np.allclose([c["freq_hz"] for c in streamed["clusters"]],
                       [c["freq_hz"] for c in whole["clusters"]], rtol=1e-6)
    # and the zero-phase filter is refused with one sentence
    assert main(["stabilization", str(path), "--orders", "2-12", "--stream"]) == 2
    assert "--filter-mode causal" in capsys.readouterr().err


@pytest.mark.parametrize("method", ["gemm", "fft"])
@pytest.mark.parametrize("q", [1, 40, 130])
def test_streamed_lag_sums_equal_the_in_memory_sums(method, q):
    """Pieces of every size (empty, shorter than a block, many blocks) by both methods."""
    from ident.hankel import lag_sums
    from ident.stream import _LagPass

    rng = np.random.default_rng(q)
    u, y = rng.standard_normal((5000, 1)), rng.standard_normal((5000, 4)) + 1.0
    z = np.hstack([y, u])
    lp = _LagPass(q, method=method)
    cuts = np.sort(rng.integers(0, 5000, 30))
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, 5000], strict=True):
        lp(u[a:b], y[a:b])
    halfway = lp.lags  # asking for them mid-record changes nothing after
    assert halfway.shape == (q, 5, 5)
    want = np.array([z[: 5000 - lag].T @ z[lag:] for lag in range(q)])
    assert np.abs(lp.lags - want).max() <= 1e-14 * (z * z).sum()
    assert np.array_equal(lp.end, z[5000 - (q - 1):]) and np.array_equal(lp.head, z[: q - 1])
    assert np.abs(lp.lags - lag_sums(z, q, method=method)).max() <= 1e-14 * (z * z).sum()


def test_streamed_fit_by_fft_lag_sums_equals_the_in_memory_fit(record, monkeypatch):
    """The stream's FFT lag sums against the in-memory dense ones (q = 40 picks those)."""
    import ident.stream as stream

    path, u, y, _ = record
    assert ident.hankel.lag_method(u.shape[0], 40, 5) == "gemm"
    monkeypatch.setattr(stream, "lag_method", lambda *args: "fft")
    chunks, _ = recording_chunks(path, chunk_samples=mom.BLOCK * 3)
    streamed = fit_stream(chunks, 1 / RATE, 7, 40)
    whole = ident.orse(u, y, 7, 40, dt=1 / RATE)
    scale = np.abs(whole.singular_values).max()
    assert np.allclose(streamed.singular_values, whole.singular_values, rtol=1e-9,
                       atol=1e-12 * scale)
    assert np.allclose(np.sort_complex(streamed.modal.lam), np.sort_complex(whole.modal.lam),
                       rtol=1e-9, atol=1e-12)
