"""``ident reduce --by auto`` on the simulated rig's own recordings (backlash, Coulomb
friction, end stops, the paper's preprocessing): the modes kept are those of ``rig sim
modes`` and nothing else (issue 16)."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import run_rig

import ident
from ident.cli import main
from ident.modal import modal_form

RECORDINGS = Path(__file__).resolve().parent.parent / "recordings"


def table(capsys):
    code, out, _ = run_rig(capsys, "sim", "modes", "--json")
    assert code == 0
    return json.loads(out)["modes"]


def auto_kept(capsys, tmp_path, data, order, duration=None, reduce_args=()):
    """Fit ``order`` with the paper's preprocessing, reduce by auto; the kept modes."""
    model, reduced = tmp_path / "m.json", tmp_path / "auto.json"
    window = ["--duration", str(duration)] if duration else []
    assert main(["fit", str(data), "--order", str(order), "--no-uncertainty", *window,
                 "--out", str(model)]) == 0
    capsys.readouterr()
    assert main(["reduce", str(model), "--data", str(data), "--by", "auto", "--out",
                 str(reduced), "--json", *reduce_args]) == 0
    obj = json.loads(capsys.readouterr().out)
    m = ident.load_model(reduced)
    modes = modal_form(m.A, m.B, m.C, m.D, m.dt).modes
    assert len(modes) == len(obj["kept"])
    return modes, obj


def check_against_the_table(modes, rows, rigid: bool):
    """The first two bending modes within 2 %, each once; the rigid-body pole when asked;
    nothing else."""
    bending = sorted(r["freq_hz"] for r in rows if r["kind"] == "bending")[:2]
    pairs = sorted(m.freq_hz for m in modes if m.is_pair)
    reals = [m.lam.real for m in modes if not m.is_pair]
    assert len(pairs) == 2, pairs
    for found, true in zip(pairs, bending, strict=True):
        assert abs(found - true) <= 0.02 * true, (pairs, bending)
    # a kept real pole is the rigid-body one (the table's integrator at 1): time constant
    # longer than 1 s
    assert all(abs(1 - lam) < 2 * np.pi * 0.16 / 300 for lam in reals), reals
    assert len(reals) == (1 if rigid else 0), reals


def test_auto_on_a_recorded_data_set_keeps_the_bending_modes(capsys, tmp_path):
    """The paper's data set 1 (10 s, nonlinear rig): a fast check of the picking."""
    modes, obj = auto_kept(capsys, tmp_path, RECORDINGS / "set1-open-loop-1.5V.mcap", 20)
    check_against_the_table(modes, table(capsys), rigid=True)
    kept = [r for r in obj["reasons"] if r["kept"]]
    assert sum(r["why"].startswith("kept: stable at") for r in kept) == 2
    # the order-20 model has no slow real pole (a heavily damped 0.19 Hz pair instead):
    # the rigid-body pole is borrowed from another order of the same diagram, and says so
    (rigid,) = [r for r in kept if r["freq_hz"] is None]
    assert rigid["label"] == "21" and obj["kept"][-1] == "21"
    assert "rigid-body pole" in rigid["why"] and "not among the order-20 model's" in rigid["why"]
    assert obj["clusters"][rigid["cluster"]]["real"]
    assert rigid["from_order"] in obj["clusters"][rigid["cluster"]]["orders"]
    assert f"taken from the order-{rigid['from_order']} model" in rigid["why"]
    assert all(r["from_order"] is None for r in obj["reasons"] if r is not rigid)
    assert ident.load_model(tmp_path / "auto.json").source["borrowed"] == {
        "21": rigid["from_order"]}
    # the spurious poles of the nonlinear data are each dropped with a reason
    dropped = [r for r in obj["reasons"] if not r["kept"]]
    assert len(dropped) >= 6
    assert all("not in a physical cluster" in r["why"] or "MRM" in r["why"]
               or "another mode" in r["why"] for r in dropped)


def record(capsys, out, seed, config=None):
    """60 s of open-loop data of the simulated rig (``config``: a TOML file's text)."""
    extra = []
    if config is not None:
        path = out.with_suffix(".toml")
        path.write_text(config)
        extra = ["--config", str(path)]
    code, _, err = run_rig(capsys, "run", "open-loop", "--level", "1.5", "--duration", "60",
                           "--seed", str(seed), "--out", out, "--quiet", *extra)
    assert code == 0, err
    return out


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(1, 11))
def test_auto_on_a_minute_of_the_simulated_rig(capsys, tmp_path, seed):
    """The issue's target: 60 s open loop at the defaults, an order-30 fit, --by auto.

    Seeds 2 and 3 used to keep a drifting 17 Hz artefact (and seed 2 a 1.2 Hz pair)
    under a linkage cut inflated by the lower tail of the distances; seeds 3, 5, 9 and
    10 have no slow real pole in the order-30 model, and the rigid-body pole is
    borrowed from the diagram (README, "What --by auto still gets wrong")."""
    rec = record(capsys, tmp_path / f"ol60-{seed}.mcap", seed)
    modes, obj = auto_kept(capsys, tmp_path, rec, 30)
    check_against_the_table(modes, table(capsys), rigid=True)
    assert obj["order"] == 5


def sim_config(**switches):
    """The shipped simulator configuration with some ``[sim]`` switches set."""
    text = (Path(__file__).resolve().parent.parent / "rig" / "configs" / "sim.toml").read_text()
    lines = "\n".join(f"{k} = {str(v).lower()}" for k, v in switches.items())
    return text.replace("[sim]\n", f"[sim]\n{lines}\n", 1)


@pytest.mark.slow
@pytest.mark.parametrize("switch", ["backlash", "tach_filter"])
def test_the_damped_17_hz_pair_needs_backlash_and_the_tachometer_filter(capsys, tmp_path,
                                                                        switch):
    """Seed 2's spurious pair (17.4 Hz, zeta 0.53) is neither a linear mode of the rig nor
    the preprocessing filter: with the backlash or the tachometer's analog filter off, the
    same seed keeps exactly the first two bending modes (and no heavily damped pair)."""
    rec = record(capsys, tmp_path / "ol60.mcap", 2, sim_config(**{switch: False}))
    modes, _ = auto_kept(capsys, tmp_path, rec, 30)
    bending = sorted(r["freq_hz"] for r in table(capsys) if r["kind"] == "bending")[:2]
    pairs = sorted(m.freq_hz for m in modes if m.is_pair)
    assert len(pairs) == 2, pairs
    for found, true in zip(pairs, bending, strict=True):
        assert abs(found - true) <= 0.02 * true, (pairs, bending)


@pytest.mark.slow
def test_the_damped_17_hz_pair_is_held_together_by_a_loose_cut(capsys, tmp_path):
    """On seed 2 the robust data-derived linkage cut is below 0.02 and the target is met;
    at 0.044 (what the plain ``mean + 2 std`` of the log distances gave, its standard
    deviation inflated by their lower tail) the 17 Hz pair's members, drifting with the
    order, form one cluster and the pair is kept again."""
    rec = record(capsys, tmp_path / "ol60.mcap", 2)
    modes, obj = auto_kept(capsys, tmp_path, rec, 30)
    check_against_the_table(modes, table(capsys), rigid=True)
    assert obj["order"] == 5
    loose, _ = auto_kept(capsys, tmp_path, rec, 30, reduce_args=("--cluster-distance", "0.044"))
    damped = [m for m in loose if m.is_pair and m.zeta > 0.3]
    assert [round(m.freq_hz) for m in damped] == [17], [(m.freq_hz, m.zeta) for m in loose]


@pytest.mark.slow
def test_the_spread_of_the_rigs_bending_modes(capsys, tmp_path):
    """The segment spread of the modes ``--by auto`` keeps (``ident modes --json``) on ten
    seeds of the 60 s recording, against ``rig sim modes`` and against the scatter of
    the estimates from seed to seed.

    The first bending mode's table frequency lies within 3 sd in every case. The
    second's estimate sits about 0.17 % (0.04 Hz) below the linearised table on every
    seed, several times its scatter: a bias of the nonlinear rig against its
    linearisation, which a standard deviation (random error) does not cover (README,
    "What --by auto still gets wrong"); its sd is checked against the scatter only."""
    rows = table(capsys)
    true = sorted(r["freq_hz"] for r in rows if r["kind"] == "bending")[:2]
    found = {0: [], 1: []}
    for seed in range(1, 11):
        rec = record(capsys, tmp_path / f"ol60-{seed}.mcap", seed)
        auto_kept(capsys, tmp_path, rec, 30)
        assert main(["modes", str(tmp_path / "auto.json"), "--data", str(rec), "--json"]) == 0
        modes = [m for m in json.loads(capsys.readouterr().out)["modes"] if m["zeta"]]
        for k, f in enumerate(true):
            m = min(modes, key=lambda m: abs(m["freq_hz"] - f))
            found[k].append((m["freq_hz"], m["freq_std"]))
    for k, f in enumerate(true):
        est, sd = np.array(found[k]).T
        assert np.all(sd > 0)
        # honest: the reported sd is about the seed-to-seed scatter (measured: 1.0 and 1.6)
        assert 0.5 <= sd.mean() / est.std(ddof=1) <= 2.5, (k, sd.mean(), est.std(ddof=1))
        if k == 0:
            assert np.all(np.abs(est - f) <= 3 * sd), (est, sd)
        else:  # the bias: every estimate below the table, by more than the scatter
            assert np.all(est < f) and f - est.mean() > 2 * est.std(ddof=1), (est, f)
