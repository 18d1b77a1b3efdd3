"""The ``ident`` command line: JSON shapes (``docs/cli-json.md``), files, plots, errors."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest
from test_ident_support import DT, rig_data, save_npz, save_recording, varying_square

from ident.cli import main
from ident.model_file import load_model

FIT_KEYS = ["order", "block_rows", "samples", "delta", "delta_mean", "stable", "n_real",
            "singular_values", "modes", "innovation", "focus"]
MODE_KEYS = ["label", "lambda_re", "lambda_im", "abs", "freq_hz", "zeta", "freq_std",
             "zeta_std"]
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    u, y, _ = rig_data(3000, noise=0.01)
    return save_npz(tmp_path_factory.mktemp("d") / "set1.npz", u, y)


@pytest.fixture(scope="module")
def model_file(data_file, tmp_path_factory):
    path = tmp_path_factory.mktemp("m") / "m13.json"
    assert main(["fit", data_file, "--order", "13", "--duration", "5", "--out", str(path)]) == 0
    return str(path)


def modes_order(modes):
    """Sort key: a label's position in the model's mode list."""
    labels = [m["label"] for m in modes]
    return labels.index


def run_json(capsys, argv):
    capsys.readouterr()
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1  # exactly one JSON object on stdout
    return json.loads(out)


def fails(capsys, argv, *words):
    capsys.readouterr()
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert captured.out == ""
    assert re.match(r"ident( [a-z]+)?: error: ", err) and "Traceback" not in err
    assert err.count("\n") == 0
    for word in words:
        assert word.lower() in err.lower(), err
    return err


def test_fit_json_is_the_spec_object(capsys, data_file):
    obj = run_json(capsys, ["fit", data_file, "--order", "13", "--duration", "5", "--json"])
    assert list(obj) == FIT_KEYS
    assert obj["order"] == 13 and obj["block_rows"] == 65 and obj["samples"] == 1500
    assert len(obj["delta"]) == 4 and np.isclose(obj["delta_mean"], np.mean(obj["delta"]))
    assert len(obj["singular_values"]) == 50 and isinstance(obj["stable"], bool)
    assert all(list(m) == MODE_KEYS for m in obj["modes"])
    reals = [m for m in obj["modes"] if m["lambda_im"] == 0]
    assert len(reals) == obj["n_real"] and all(m["freq_hz"] is None for m in reals)
    pairs = [m for m in obj["modes"] if m["lambda_im"] != 0]
    assert [m["label"] for m in pairs][:2] == ["1/2", "3/4"]
    assert any(abs(m["freq_hz"] - 8.9) < 0.05 for m in pairs)


def test_fit_text_and_model_file(capsys, data_file, model_file):
    capsys.readouterr()
    assert main(["fit", data_file, "--order", "10", "--block-rows", "40", "--duration", "4"]) == 0
    text = capsys.readouterr().out
    assert "order 10, block rows 40, 1200 samples" in text and "hub_angle_v" in text
    model = load_model(model_file)
    src = model.source
    assert model.n == 13 and src["block_rows"] == 65 and src["duration"] == 5.0
    assert src["recording"].endswith("set1.npz") and len(src["preprocess"]["scales"]) == 4


def test_sweep_rows_equal_individual_fits(capsys, data_file):
    # the paper's q = 5n per order, on request
    sweep = run_json(capsys, ["sweep", data_file, "--orders", "10-12", "--duration", "5",
                              "--block-rows", "5n", "--json"])
    assert list(sweep) == ["rows"] and [r["order"] for r in sweep["rows"]] == [10, 11, 12]
    for row in sweep["rows"]:
        assert list(row) == FIT_KEYS and row["block_rows"] == 5 * row["order"]
        single = run_json(capsys, ["fit", data_file, "--order", str(row["order"]),
                                   "--duration", "5", "--json"])
        assert np.allclose(row["delta"], single["delta"], rtol=1e-8)
    # by default one q = 5 max(n) for all orders (one R, one decomposition)
    default = run_json(capsys, ["sweep", data_file, "--orders", "10-12", "--duration", "5",
                                "--json"])
    assert [r["block_rows"] for r in default["rows"]] == [60, 60, 60]
    single = run_json(capsys, ["fit", data_file, "--order", "10", "--block-rows", "60",
                               "--duration", "5", "--json"])
    assert np.allclose(default["rows"][0]["delta"], single["delta"], rtol=1e-8)
    shared = run_json(capsys, ["sweep", data_file, "--orders", "10,12", "--block-rows", "60",
                               "--duration", "5", "--json"])
    assert [r["block_rows"] for r in shared["rows"]] == [60, 60]
    capsys.readouterr()
    assert main(["sweep", data_file, "--orders", "10-11", "--duration", "5"]) == 0
    assert "real/stable" in capsys.readouterr().out


def test_svd_json_and_plot(capsys, data_file, tmp_path):
    png = tmp_path / "sv.png"
    obj = run_json(capsys, ["svd", data_file, "--duration", "5", "--count", "30", "--plot",
                            str(png), "--json"])
    assert obj["block_rows"] == 100 and len(obj["singular_values"]) == 30
    assert obj["singular_values"] == sorted(obj["singular_values"], reverse=True)
    assert png.read_bytes().startswith(PNG) and png.stat().st_size > 5000


def test_modes_json(capsys, data_file, model_file):
    obj = run_json(capsys, ["modes", model_file, "--data", data_file, "--json"])
    rows = obj["modes"]
    assert list(obj) == ["modes"]
    assert all(list(r) == ["label", "freq_hz", "zeta", "abs", "mrm", "mrm_rank", "msv",
                           "msv_rank", "freq_std", "zeta_std"] for r in rows)
    assert sorted(r["mrm_rank"] for r in rows) == list(range(1, len(rows) + 1))
    assert sorted(r["msv_rank"] for r in rows) == list(range(1, len(rows) + 1))
    capsys.readouterr()
    assert main(["modes", model_file, "--data", data_file, "--stabilize"]) == 0
    assert "MRM/rank" in capsys.readouterr().out


def test_reduce_by_label_and_by_rank(capsys, data_file, model_file, tmp_path):
    modes = run_json(capsys, ["modes", model_file, "--data", data_file, "--json"])["modes"]
    pairs = [m["label"] for m in modes if m["freq_hz"] is not None][:2]
    keep = ",".join(pairs)
    out = tmp_path / "r.json"
    obj = run_json(capsys, ["reduce", model_file, "--data", data_file, "--keep", keep,
                            "--update", "C", "--out", str(out), "--json"])
    assert list(obj) == ["kept", "order", "update", "rows", "reasons", "clusters"]
    assert obj["clusters"] is None  # only --by auto clusters the poles
    assert obj["kept"] == pairs and obj["order"] == 4 and obj["update"] == "C"
    assert [r["label"] for r in obj["reasons"] if r["kept"]] == sorted(pairs, key=modes_order(
        modes))
    assert [r["model"] for r in obj["rows"]] == ["original", "reduced", "updated"]
    assert [r["order"] for r in obj["rows"]] == [13, 4, 4]
    assert obj["rows"][2]["delta_mean"] <= obj["rows"][1]["delta_mean"]
    reduced = load_model(out)
    assert reduced.n == 4 and reduced.source["kept"] == pairs
    png = tmp_path / "f11.png"
    by = run_json(capsys, ["reduce", model_file, "--data", data_file, "--by", "mrm", "--order",
                           "7", "--stabilize", "--plot", str(png), "--json"])
    assert by["order"] <= 7 and by["update"] == "B"
    assert png.read_bytes().startswith(PNG) and png.stat().st_size > 5000
    none = run_json(capsys, ["reduce", model_file, "--data", data_file, "--by", "msv",
                             "--order", "6", "--update", "none", "--json"])
    assert [r["model"] for r in none["rows"]] == ["original", "reduced"]


def test_validate_projection_and_plot(capsys, data_file, model_file, tmp_path):
    png = tmp_path / "v.png"
    obj = run_json(capsys, ["validate", model_file, "--data", data_file, "--duration", "10",
                            "--plot", str(png), "--json"])
    assert list(obj) == ["samples", "delta", "delta_mean", "fit_percent", "horizon"]
    assert obj["samples"] == 3000 and len(obj["fit_percent"]) == 4
    assert obj["delta_mean"] < 0.5
    assert png.read_bytes().startswith(PNG) and png.stat().st_size > 5000
    raw = run_json(capsys, ["validate", model_file, "--data", data_file, "--no-preprocess",
                            "--json"])
    assert raw["delta_mean"] != obj["delta_mean"]


def test_bode_plot(capsys, model_file, tmp_path):
    png = tmp_path / "b.png"
    assert main(["bode", model_file, model_file, "--plot", str(png)]) == 0
    assert png.read_bytes().startswith(PNG) and png.stat().st_size > 5000


def test_help_exits_zero(capsys):
    assert main(["--help"]) == 0
    assert "fit" in capsys.readouterr().out


def test_bad_inputs_end_with_one_sentence_and_exit_2(capsys, data_file, model_file, tmp_path):
    fails(capsys, ["fit", str(tmp_path / "none.npz"), "--order", "5"], "does not exist")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file at all")
    fails(capsys, ["fit", str(junk), "--order", "5"], "not a readable .npz")
    fails(capsys, ["fit", str(tmp_path), "--order", "5"], "directory")
    fails(capsys, ["fit", data_file, "--order", "5", "--block-rows", "5"], "greater than")
    fails(capsys, ["fit", data_file, "--order", "0"], "positive")
    fails(capsys, ["fit", data_file, "--order", "20", "--start", "0.8", "--duration", "0.4"],
          "at least")
    fails(capsys, ["fit", data_file, "--order", "5", "--start", "20"], "past its end")
    fails(capsys, ["fit", data_file, "--order", "5", "--duration", "20"], "past its end")
    u, y, _ = rig_data(600)
    nan = y.copy()
    nan[100, 3] = np.nan
    fails(capsys, ["fit", save_npz(tmp_path / "nan.npz", u, nan), "--order", "5"],
          "mid_strain_v", "NaN")
    flat = save_npz(tmp_path / "flat.npz", np.full_like(u, 2.0), y)
    fails(capsys, ["fit", flat, "--order", "5"], "constant")
    fails(capsys, ["fit", save_npz(tmp_path / "zero.npz", 0 * u, y), "--order", "5"],
          "constant")
    fails(capsys, ["sweep", data_file, "--orders", "20-13"], "backwards")
    fails(capsys, ["sweep", data_file, "--orders", "a-b"], "cannot read orders")
    fails(capsys, ["reduce", model_file, "--data", data_file, "--keep", "1/2,99"],
          "no mode labelled '99'", "valid labels are 1/2")
    fails(capsys, ["reduce", model_file, "--data", data_file, "--by", "mrm", "--order", "99"],
          "within 1..13")
    fails(capsys, ["reduce", model_file, "--data", data_file], "either")
    bad_model = tmp_path / "bad.json"
    bad_model.write_text("{not json")
    fails(capsys, ["modes", str(bad_model), "--data", data_file], "not valid JSON")
    fails(capsys, ["validate", str(tmp_path / "none.json"), "--data", data_file],
          "does not exist")
    fails(capsys, ["svd", data_file, "--plot", str(tmp_path / "no" / "dir" / "x.png")],
          "cannot write the plot")
    other = tmp_path / "other.xyz"
    other.write_text("1 2 3")
    fails(capsys, ["fit", str(other), "--order", "3"], "unknown data file type")
    err = fails(capsys, ["fit", data_file, "--order", "x"])
    assert "invalid int value" in err


def test_python_dash_m_ident(data_file):
    proc = subprocess.run([sys.executable, "-m", "ident", "fit", data_file, "--order", "8",
                           "--duration", "3", "--json"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["order"] == 8
    bad = subprocess.run([sys.executable, "-m", "ident", "fit", "missing.npz", "--order", "8"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr.startswith("ident: ") and "Traceback" not in bad.stderr


def test_recordings(capsys, tmp_path):
    pytest.importorskip("rig.recording")
    u, y, _ = rig_data(1200, noise=0.01)
    path = save_recording(tmp_path / "run.mcap", u, y)
    obj = run_json(capsys, ["fit", path, "--order", "10", "--start", "0", "--duration", "3",
                            "--json"])
    assert obj["samples"] == 900 and obj["order"] == 10
    model = tmp_path / "m.json"
    assert main(["fit", path, "--order", "10", "--duration", "3", "--out", str(model)]) == 0
    val = run_json(capsys, ["validate", str(model), "--data", path, "--json"])
    assert val["samples"] == 1200
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"\x89MCAP0\r\n" + bytes(50))
    fails(capsys, ["fit", str(broken), "--order", "5"])
    fails(capsys, ["fit", str(tmp_path / "none.mcap"), "--order", "5"], "does not exist")


def test_generic_sizes_through_npz(capsys, tmp_path):
    rng = np.random.default_rng(2)
    u = np.column_stack([varying_square(800, seed=3)[:, 0], rng.standard_normal(800)])
    a = np.diag([0.9, 0.6, -0.2])
    b, c = rng.standard_normal((3, 2)), rng.standard_normal((2, 3))
    x, y = np.zeros(3), np.empty((800, 2))
    for k in range(800):
        y[k] = c @ x
        x = a @ x + b @ u[k]
    path = save_npz(tmp_path / "mimo.npz", u, y, dt=0.01)
    obj = run_json(capsys, ["fit", path, "--order", "3", "--block-rows", "6", "--no-preprocess",
                            "--json"])
    assert len(obj["delta"]) == 2 and obj["delta_mean"] < 1e-6
    assert sorted(round(m["lambda_re"], 6) for m in obj["modes"]) == [-0.2, 0.6, 0.9]
    assert DT != 0.01  # the file's own dt is used
