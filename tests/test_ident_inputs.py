"""ident on data as people write and send them: text quirks, degenerate data, big work."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ident import fit, hankel
from ident.cli import main as ident_main
from ident.data import load_data
from ident.errors import DataError, ResourceError
from ident.preprocess import PreprocessOptions


def _plant(n=600, seed=0):
    k = np.arange(n)
    u = np.sign(np.sin(k / 7.0))
    y = np.zeros((n, 2))
    x = np.zeros(2)
    for i in range(n):
        y[i] = [x[0], 0.5 * x[1]]
        x = np.array([[0.95, 0.1], [-0.1, 0.9]]) @ x + np.array([0.0, 0.1]) * u[i]
    return u, y + 1e-6 * np.random.default_rng(seed).standard_normal(y.shape)


def _one_line_error(capsys, argv, *words):
    code = ident_main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    # one error sentence (notes on what was read may come before it)
    assert err.count("error:") == 1 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1].startswith("ident: error:"), err
    for w in words:
        assert w in err, err
    return err


# --- text files (issue 12, item 9) --------------------------------------------------------


@pytest.mark.parametrize("sep", [" ", "\t", ",", ";"])
def test_a_trailing_separator_and_crlf_as_in_daisy_files(tmp_path, sep):
    u, y = _plant(200)
    rows = [sep.join(f"{v:.6g}" for v in (u[i], *y[i])) + sep for i in range(200)]
    path = tmp_path / "daisy.dat"
    path.write_bytes(("\r\n".join(rows) + "\r\n").encode())
    ds = load_data(path, rate=10.0)
    assert ds.u.shape == (200, 1) and ds.y.shape == (200, 2)
    np.testing.assert_allclose(ds.y, y, rtol=1e-5, atol=1e-6)


def test_quoted_csv_fields_and_header(tmp_path):
    u, y = _plant(50)
    lines = ['"time","drive","tip","base"'] + [
        f'"{i / 10:g}","{u[i]:.6g}","{y[i, 0]:.6g}","{y[i, 1]:.6g}"' for i in range(50)]
    path = tmp_path / "export.csv"
    path.write_text("\n".join(lines) + "\n")
    ds = load_data(path, inputs="drive")
    assert ds.inputs == ("drive",) and ds.outputs == ("tip", "base") and ds.dt == pytest.approx(0.1)


def test_a_mixed_separator_is_named_in_full_with_its_1_based_line(tmp_path, capsys):
    path = tmp_path / "mixed.csv"
    path.write_text("# comment\nu,y\n1,2\n3,4\n5;6\n7,8\n")
    _one_line_error(capsys, ["fit", str(path), "--rate", "10", "--order", "1"],
                    "line 5 separates its fields with semicolons, but line 3 with commas")


def test_a_bad_cell_names_its_1_based_line_and_its_column_as_written(tmp_path, capsys):
    path = tmp_path / "bad.csv"
    path.write_text("u,Tip\n1,2\n3,x\n")
    _one_line_error(capsys, ["fit", str(path), "--rate", "10", "--order", "1"],
                    "line 3, column 'Tip': 'x' is not a number")
    path.write_text("u,y\n1,2\n3,4,5\n")
    _one_line_error(capsys, ["fit", str(path), "--rate", "10", "--order", "1"],
                    "line 2 holds 2, line 3 holds 3")


def test_names_keep_their_case_in_messages(tmp_path, capsys):
    u, y = _plant(100)
    path = tmp_path / "d.csv"
    np.savetxt(path, np.column_stack([u, y]), delimiter=",", header="u,y1,y2", comments="")
    _one_line_error(capsys, ["fit", str(path), "--rate", "10", "--order", "2", "--inputs", "u",
                             "--outputs", "u"], "Column 'u' is both an input and an output")


def test_the_unknown_type_message_lists_every_text_suffix(tmp_path, capsys):
    path = tmp_path / "d.xyz"
    path.write_text("1 2\n")
    _one_line_error(capsys, ["fit", str(path), "--order", "1"], ".dat", ".tsv", ".asc")


# --- options without effect (item 10) --------------------------------------------------------


def test_the_time_column_is_not_also_an_input(tmp_path, capsys):
    u, y = _plant(100)
    path = tmp_path / "d.csv"
    np.savetxt(path, np.column_stack([u, y[:, 0]]), delimiter=",", header="u,y", comments="")
    _one_line_error(capsys, ["fit", str(path), "--time", "u", "--rate", "100", "--order", "1",
                             "--inputs", "u"], "'u' is the --time column")
    # without --inputs, the u/y default does not pick the time column either
    code = ident_main(["fit", str(path), "--time", "u", "--rate", "100", "--order", "1"])
    err = capsys.readouterr().err
    assert code == 2 and "'u'" not in err.split("error:")[0]


@pytest.mark.parametrize("extra", [["--preprocess", "none"], ["--no-preprocess"], []])
def test_a_paper_only_option_without_the_paper_steps_is_refused(tmp_path, capsys, extra):
    u, y = _plant(300)
    path = tmp_path / "d.csv"  # not rig data: no preprocessing by default
    np.savetxt(path, np.column_stack([u, y]), delimiter=",", header="u,a,b", comments="")
    _one_line_error(capsys, ["fit", str(path), "--rate", "100", "--order", "2", "--cutoff",
                             "10", *extra], "--cutoff", "--preprocess paper")


# --- degenerate data (item 8) ------------------------------------------------------------------


def test_a_constant_output_is_refused_like_a_constant_input():
    u, y = _plant(300)
    y[:, 1] = 2.5
    with pytest.raises(DataError, match="output 2 is constant"):
        fit(u, y, 0.01, 2)


@pytest.mark.parametrize("which", ["input", "output"])
def test_an_almost_constant_channel_is_refused_as_constant(which):
    # 1 +- 1e-12: a range far below any converter's resolution is no signal
    u, y = _plant(300)
    rng = np.random.default_rng(3)
    wobble = 1.0 + 1e-12 * rng.standard_normal(len(u))
    if which == "input":
        u = wobble
    else:
        y[:, 0] = wobble
    with pytest.raises(DataError, match=rf"{which} 1 is constant \(0\.99.* a range of "):
        fit(u, y, 0.01, 2)


def test_a_small_signal_on_a_large_offset_is_not_constant():
    # a strain of a few microvolts on a 2.5 V bridge offset is a signal
    u, y = _plant(300)
    y[:, 1] = 2.5 + 1e-6 * y[:, 1] / np.abs(y[:, 1]).max()
    opts = PreprocessOptions(lowpass=False, bias=False, zero_initial=False)
    result = fit(u, y, 0.01, 2, preprocess_options=opts)
    assert result.model.n == 2


def test_huge_values_are_refused_without_a_python_warning(tmp_path, capsys):
    u, y = _plant(300)
    path = tmp_path / "big.csv"
    np.savetxt(path, np.column_stack([u, y * 1e300]), delimiter=",", header="u,a,b",
               comments="")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _one_line_error(capsys, ["fit", str(path), "--rate", "100", "--order", "2"],
                        "reaches", "rescale")


def test_non_finite_after_scaling_is_refused_in_words():
    from ident.preprocess import preprocess

    u, y = _plant(300)
    y[:, 1] = np.where(np.arange(300) % 2, 5e-324, 0.0)  # a denormal peak: scaling overflows
    opts = PreprocessOptions(lowpass=False, bias=False, zero_initial=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(DataError, match="output 2 is not finite after preprocessing"):
            preprocess(u, y, 0.01, opts)


# --- memory (item 7) ---------------------------------------------------------------------------


def test_work_that_cannot_fit_in_memory_is_refused_before_allocating(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(hankel, "available_memory", lambda: 100 * 2**20)
    rng = np.random.default_rng(1)
    u = np.sign(np.sin(np.arange(2000) / 7.0))
    y = rng.standard_normal((2000, 40))
    with pytest.raises(ResourceError, match=r"100 block rows of 41 signals need about 0\.8 GiB"):
        fit(u, y, 0.01, 20, preprocess_options=PreprocessOptions.off())
    path = tmp_path / "wide.npz"
    np.savez(path, u=u, y=y, dt=0.01)
    _one_line_error(capsys, ["fit", str(path), "--order", "20"], "GiB of memory", "available")
