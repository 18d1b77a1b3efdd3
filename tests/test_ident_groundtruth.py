"""Issue 3's end-to-end check: a recording of the simulator's `linear` setting, whose own
discrete model is the ground truth, identified from the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ident import load_data, load_model, prediction_error, simulate
from ident.cli import main as ident_main
from rig.cli import main as rig_main
from rig.config import load_config
from sim_backend import linear
from sim_backend.params import SimParams


@pytest.fixture(scope="module")
def linear_recording(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("linear")
    cfg = tmp / "linear.toml"
    cfg.write_text(load_config("sim").text.replace("linear = false", "linear = true"))
    rec = tmp / "linear.mcap"
    assert rig_main(["run", "open-loop", "--level", "1.0", "--duration", "10", "--seed", "5",
                     "--config", str(cfg), "--out", str(rec), "--quiet"]) == 0
    return rec, SimParams.from_config(load_config(str(cfg)))


def test_fit_recovers_the_simulators_modes_and_beats_nfoursid(linear_recording, tmp_path,
                                                              capsys):
    rec, params = linear_recording
    assert params.is_linear
    model_path = tmp_path / "m10.json"
    assert ident_main(["fit", str(rec), "--order", "10", "--no-preprocess", "--json",
                       "--out", str(model_path)]) == 0
    fit = json.loads(capsys.readouterr().out)
    assert fit["order"] == 10 and fit["samples"] == 3000
    truth = [m for m in linear.modal_table(params) if m["freq_hz"] is not None]
    found = [m for m in fit["modes"] if m["freq_hz"] is not None]
    for mode in truth:
        best = min(found, key=lambda m: abs(m["freq_hz"] - mode["freq_hz"]))
        assert best["freq_hz"] == pytest.approx(mode["freq_hz"], rel=5e-3), mode["label"]
        assert best["zeta"] == pytest.approx(mode["zeta"], rel=0.3), mode["label"]
    assert fit["delta_mean"] < 0.02

    # the saved model reproduces the data at least as well as nfoursid on the same data
    nfoursid = pytest.importorskip("nfoursid.nfoursid")
    pd = pytest.importorskip("pandas")
    data = load_data(rec)
    u, y = data.u, data.y
    _, ours = prediction_error(y, simulate(load_model(model_path), u))
    cols = [f"y{i}" for i in range(y.shape[1])]
    frame = pd.DataFrame(np.column_stack([u, y]), columns=["u", *cols])
    nf = nfoursid.NFourSID(frame, output_columns=cols, input_columns=["u"], num_block_rows=20)
    nf.subspace_identification()
    ss, _ = nf.system_identification(rank=10)
    _, theirs = prediction_error(y, simulate((ss.a, ss.b, ss.c, ss.d), u))
    assert ours <= theirs + 1e-3, (ours, theirs)
