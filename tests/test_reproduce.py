"""``rig reproduce``: the paper's campaign as a report (tables, figures, results.json, verdicts)."""

import contextlib
import copy
import io
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from ident.cli import main as ident_main
from reproduce import modes as reproduce_modes
from reproduce import paper as reproduce_paper
from reproduce import verdicts as reproduce_verdicts
from reproduce.control import without_second_mode_keep
from rig.cli import main
from rig.config import load_config
from rig.recording import read_recording
from reproduce.datasets import DATA_SETS, record

RECORDINGS = Path(__file__).resolve().parent.parent / "recordings"
PNG = b"\x89PNG\r\n\x1a\n"
FIGURES = [str(k) for k in range(2, 13)]
FIT_KEYS = {"order", "block_rows", "samples", "delta", "delta_mean", "stable", "n_real",
            "singular_values", "modes"}
FIT_MODE_KEYS = {"label", "lambda_re", "lambda_im", "abs", "freq_hz", "zeta"}
MODE_KEYS = {"label", "freq_hz", "zeta", "abs", "mrm", "mrm_rank", "msv", "msv_rank"}
ROW_KEYS = {"model", "order", "delta", "delta_mean", "kept"}
MODELS = {"6": ["I", "II"], "8": ["I", "II", "III"], "10": ["I", "II"]}
SAMPLE_FIELDS = ["tick", "t", "command_v", "reference_v", "hub_angle_v", "motor_speed_v",
                 "base_strain_v", "mid_strain_v"]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """A --quick campaign from the committed recordings, progress captured."""
    out = tmp_path_factory.mktemp("reproduce")
    err, stdout = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(stdout):
        code = main(["reproduce", "--from", str(RECORDINGS), "--out", str(out), "--quick"])
    assert code == 0, err.getvalue()
    results = json.loads((out / "results.json").read_text(encoding="utf-8"))
    report = (out / "report.md").read_text(encoding="utf-8")
    return out, results, report, err.getvalue()


def _rows(results, table):
    return {row["model"]: row for row in results["tables"][table]["rows"]}


def test_report_has_every_table_and_figure(campaign):
    out, results, report, _ = campaign
    for k in range(1, 11):
        assert re.search(rf"^## Table {k}\. ", report, re.M), f"Table {k} missing"
    for k in FIGURES:
        name = results["figures"][k]["file"]
        assert f"![Figure {k}]({name})" in report
        data = (out / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 5000
    # the paper's numbers sit beside ours
    assert "0.3343" in report and "0-0880" not in report and "0.0880" in report
    assert report.count("| paper |") >= 8 + 3 * 5


def test_progress_is_one_line_per_step(campaign):
    lines = campaign[3].strip().splitlines()
    assert len(lines) >= 15
    assert all(line.startswith("rig reproduce [") for line in lines)
    assert any("Table 8" in line for line in lines) and "done" in lines[-1]


def test_table1_describes_the_data_sets(campaign):
    rows = campaign[1]["tables"]["1"]["rows"]
    assert [r["set"] for r in rows] == [1, 2, 3, 4]
    assert [r["mode"] for r in rows] == ["open-loop"] * 2 + ["closed-loop"] * 2
    assert [r["level_v"] for r in rows[:2]] == [1.5, 2.0]
    assert [r["gain"] for r in rows[2:]] == [0.7, 1.0]
    assert all(r["samples"] == 3000 and r["matches_paper"] for r in rows)
    assert all(Path(r["file"]).name.startswith(f"set{r['set']}") for r in rows)


def test_sweep_tables_are_ident_fit_objects(campaign):
    results = campaign[1]
    for table, data_set in (("2", 1), ("3", 2), ("4", 4)):
        t = results["tables"][table]
        assert t["set"] == data_set and t["rows"]
        assert results["campaign"]["orders"][str(data_set)] == [r["order"] for r in t["rows"]]
        for row in t["rows"]:
            assert FIT_KEYS <= set(row)
            assert row["block_rows"] == 5 * row["order"] and row["samples"] == 1500
            assert len(row["delta"]) == 4
            assert sum(2 if m["freq_hz"] else 1 for m in row["modes"]) == row["order"]
            assert all(FIT_MODE_KEYS <= set(m) for m in row["modes"])
            assert row["stable"] == (not row["unstable"])


def test_sweep_row_equals_ident_fit(campaign, capsys):
    row = next(r for r in campaign[1]["tables"]["3"]["rows"] if r["order"] == 13)
    capsys.readouterr()
    assert ident_main(["fit", str(RECORDINGS / "set2-open-loop-2V.mcap"), "--order", "13",
                       "--duration", "5", "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(row["delta"], fit["delta"], rtol=1e-9)
    assert row["n_real"] == fit["n_real"] and row["stable"] == fit["stable"]


def test_mode_tables_are_ident_modes_objects(campaign):
    results = campaign[1]
    for table, order in (("5", 13), ("7", 19), ("9", 15)):
        t = results["tables"][table]
        assert t["order"] == order
        modes = t["modes"]
        assert all(MODE_KEYS <= set(m) for m in modes)
        assert sum(2 if m["freq_hz"] else 1 for m in modes) == order
        for key in ("mrm_rank", "msv_rank"):
            assert sorted(m[key] for m in modes) == list(range(1, len(modes) + 1))
    assert results["tables"]["5"]["stabilized"]
    assert all(m["abs"] <= 1.0 + 1e-12 for m in results["tables"]["5"]["modes"])


def test_table6_equals_ident_reduce(campaign, capsys):
    out, results = campaign[0], campaign[1]
    capsys.readouterr()
    assert ident_main(["reduce", str(out / "models" / "set2-n13.json"), "--data",
                       str(RECORDINGS / "set2-open-loop-2V.mcap"), "--by", "mrm", "--order",
                       "7", "--stabilize", "--json"]) == 0
    red = json.loads(capsys.readouterr().out)
    rows = _rows(results, "6")
    assert rows["I, reduced"]["kept"] == red["kept"]
    for ours, theirs in zip(("Original", "I, reduced", "I, updated"), red["rows"], strict=True):
        np.testing.assert_allclose(rows[ours]["delta"], theirs["delta"], rtol=1e-9)


def test_reduction_tables_shapes(campaign):
    results = campaign[1]
    for table, romans in MODELS.items():
        rows = results["tables"][table]["rows"]
        names = ["Original"] + [f"{r}, {k}" for r in romans for k in ("reduced", "updated")]
        assert [row["model"] for row in rows] == names
        for row in rows:
            assert ROW_KEYS <= set(row) and len(row["delta"]) == 4
        by_name = _rows(results, table)
        for roman in romans:
            kept = by_name[f"{roman}, reduced"]["kept"]
            assert kept == by_name[f"{roman}, updated"]["kept"]
            assert by_name[f"{roman}, reduced"]["order"] == sum(
                2 if "/" in label else 1 for label in kept)
    assert _rows(results, "6")["I, reduced"]["order"] <= 7
    assert _rows(results, "8")["I, reduced"]["order"] <= 11
    assert _rows(results, "10")["II, reduced"]["order"] <= 8


def test_mrm_updated_models_fit_no_worse_than_their_truncations(campaign):
    results = campaign[1]
    for table in MODELS:
        rows = _rows(results, table)
        assert rows["I, updated"]["delta_mean"] <= rows["I, reduced"]["delta_mean"] + 1e-9
    rows = _rows(results, "8")  # model II: MRM plus modal knowledge
    assert rows["II, updated"]["delta_mean"] <= rows["II, reduced"]["delta_mean"] + 1e-9


def test_figure_numbers(campaign):
    figs = campaign[1]["figures"]
    for k in ("5", "6", "8", "9"):
        assert figs[k]["kind"] == "projection" and figs[k]["samples"] == 3000
        assert len(figs[k]["beyond"]["delta"]) == 4
    assert figs["7"]["kind"] == figs["10"]["kind"] == "matching"
    assert (figs["7"]["data_set"], figs["7"]["model_set"]) == (1, 2)
    assert len(figs["4"]["singular_values"]) == 50
    assert 0.25 - 1e-9 <= figs["2"]["pulse_min_s"] <= figs["2"]["pulse_max_s"] <= 1.5 + 1e-9


def test_conclusions_are_computed_from_the_tables(campaign):
    results, report = campaign[1], campaign[2]
    again = reproduce_verdicts.conclusions(results["tables"], results["campaign"]["bending_hz"],
                                           reproduce_paper.tables(), reproduce_paper.BENDING_HZ)
    assert [c["verdict"] for c in again] == [c["verdict"] for c in results["conclusions"]]
    assert len(again) == len(reproduce_verdicts.RULES)
    for c in results["conclusions"]:
        assert c["verdict"] in ("holds", "partly", "does not hold", "not testable")
        assert f"| **{c['verdict']}** | {c['evidence']} |" in report


def test_the_papers_case_leaves_out_the_second_vibratory_mode():
    """The MRM ranking with the second vibratory mode left out, up to 7 states (pairs
    whole): on the paper's Table 7 (19th order) that is its 7th-order MRM model."""
    modes = [{"label": lab, "mrm_rank": r} for lab, r in
             (("1/2", 4), ("3/4", 5), ("5/6", 3), ("7/8", 7), ("9/10", 6), ("11/12", 1),
              ("13", 2))]
    roles = {"5/6": "arm mode 1", "1/2": "arm mode 2 (24.6 Hz)", "11/12": "motor",
             "13": "rigid body"}
    assert without_second_mode_keep(modes, roles, 7) == ["11/12", "13", "5/6", "3/4"]
    # a mode that no longer fits is passed over (pairs stay whole), the rest still tried
    assert without_second_mode_keep(modes, roles, 4) == ["11/12", "13"]
    assert without_second_mode_keep(modes, roles, 6) == ["11/12", "13", "5/6"]
    assert without_second_mode_keep(modes, {"5/6": "arm mode 1"}, 7) is None


def test_rules_give_the_papers_conclusions_on_its_numbers():
    verdicts = reproduce_verdicts.conclusions(reproduce_paper.tables(), reproduce_paper.BENDING_HZ,
                                              reproduce_paper.tables(), reproduce_paper.BENDING_HZ)
    assert [c["verdict"] for c in verdicts] == ["holds"] * len(verdicts)


def test_rules_follow_the_numbers():
    tables = copy.deepcopy(reproduce_paper.tables())
    tables["2"], tables["4"] = tables["4"], tables["2"]  # open-loop fits now the better ones
    for table, roman in reproduce_verdicts.MSV_MODEL.items():  # MSV models as good as MRM's
        rows = {r["model"]: r for r in tables[table]["rows"]}
        rows[f"{roman}, updated"]["delta_mean"] = rows["I, updated"]["delta_mean"]
    rows = {r["model"]: r for r in tables["6"]["rows"]}
    rows["II, reduced"]["kept"].append("9/10")  # MSV keeps the motor pair too
    verdicts = {c["key"]: c["verdict"] for c in reproduce_verdicts.conclusions(
        tables, reproduce_paper.BENDING_HZ, tables, reproduce_paper.BENDING_HZ)}
    assert verdicts["closed_loop_fits_better"] == "does not hold"
    assert verdicts["closed_loop_more_stable"] == "does not hold"
    assert verdicts["mrm_updated_close"] == "does not hold"
    assert verdicts["mrm_keeps_motor_mode"] == "does not hold"
    assert verdicts["updating_improves"] == "holds"


def test_modal_knowledge_rule_picks_the_papers_model_ii():
    modes = reproduce_paper.mode_table("7")["modes"]
    kept, notes = reproduce_modes.modal_knowledge_selection(modes, reproduce_paper.BENDING_HZ)
    assert kept == ["15/16", "19", "11/12", "5/6"]  # the paper's model II, in MRM order
    assert len(notes) == 4
    assert reproduce_modes.motor_mode(reproduce_paper.mode_table("5")["modes"], 8.9)["label"] \
        == "9/10"


def test_paper_tables_transcribed_in_shape():
    paper = reproduce_paper.tables()
    assert sorted(paper, key=int) == [str(k) for k in range(1, 11)]
    for k in ("2", "3", "4"):
        assert [r["order"] for r in paper[k]["rows"]] == list(range(13, 21))
        for r in paper[k]["rows"]:  # the mean column is the mean of the four ratios
            assert abs(sum(r["delta"]) / 4 - r["delta_mean"]) < 6e-4
    for k, order in (("5", 13), ("7", 19), ("9", 15)):
        assert sum(2 if m["freq_hz"] else 1 for m in paper[k]["modes"]) == order


@pytest.mark.parametrize("number", [1, 4])
def test_recorded_data_set_equals_the_committed_file(tmp_path, number):
    ds = DATA_SETS[number - 1]
    path = record(ds, "sim", load_config("sim"), tmp_path)
    ours, committed = read_recording(path), read_recording(RECORDINGS / ds.file_name)
    for name in SAMPLE_FIELDS:
        assert np.array_equal(getattr(ours, name), getattr(committed, name), equal_nan=True), name
    assert ours.metadata["data_set"] == str(number)


def test_from_a_folder_missing_a_data_set(tmp_path, capsys):
    for ds in DATA_SETS[:3]:
        (tmp_path / ds.file_name).write_bytes((RECORDINGS / ds.file_name).read_bytes())
    code = main(["reproduce", "--from", str(tmp_path), "--out", str(tmp_path / "out"),
                 "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "set4*.mcap" in err and "Traceback" not in err


@pytest.mark.slow
def test_full_campaign_on_the_simulator(tmp_path):
    out = tmp_path / "full"
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        assert main(["reproduce", "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text(encoding="utf-8"))
    for ds in DATA_SETS:  # the simulator is deterministic: the committed files come back
        ours, committed = read_recording(out / "data" / ds.file_name), \
            read_recording(RECORDINGS / ds.file_name)
        for name in SAMPLE_FIELDS:
            assert np.array_equal(getattr(ours, name), getattr(committed, name), equal_nan=True)
    for table in ("2", "3", "4"):
        assert [r["order"] for r in results["tables"][table]["rows"]] == list(range(13, 21))
    assert all((out / f["file"]).stat().st_size > 5000 for f in results["figures"].values())
    assert results["campaign"]["seconds"]["total"] < 120


def test_console_summary_shows_ours_beside_the_papers_numbers():
    from reproduce import paper as reproduce_paper
    from reproduce.report import console_summary

    paper = reproduce_paper.tables()
    ours = {"tables": {k: {"rows": [dict(r, delta_mean=0.5) for r in paper[k]["rows"]]}
                       for k in ("2", "3", "4", "6", "8", "10")},
            "conclusions": [{"verdict": "partly", "claim": "A claim."}]}
    text = console_summary(ours, paper)
    assert "set 1: n=13 0.5000 [0.3343]" in text
    assert "I, updated (n=7) 0.5000 [0.3005]" in text
    assert "partly          A claim." in text


def test_run_campaign_is_a_library_call(tmp_path, capsys, campaign):
    """No printing, steps through the callback, the numbers in the result; same as the CLI."""
    from reproduce import CampaignResult, run_campaign

    steps = []
    result = run_campaign(tmp_path / "lib", from_dir=RECORDINGS, quick=True,
                          progress=steps.append)
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == ""
    assert isinstance(result, CampaignResult)
    assert result.report_path == tmp_path / "lib" / "report.md" and result.report_path.is_file()
    assert json.loads(result.results_path.read_text(encoding="utf-8")) == result.results
    assert result.results["tables"] == campaign[1]["tables"]
    assert result.verdicts == {c["key"]: c["verdict"] for c in campaign[1]["conclusions"]}
    assert result.conclusions_held == sum(v == "holds" for v in result.verdicts.values())
    assert result.figures == len(FIGURES)
    assert len(steps) >= 15 and steps[-1].startswith("done: ")
    # what the CLI printed is the campaign's steps with a time stamp
    cli_steps = [re.sub(r"^rig reproduce \[ *[0-9.]+ s\] ", "", line)
                 for line in campaign[3].strip().splitlines()]
    assert [s.split(" (")[0] for s in cli_steps[1:-1]] == \
        [s.split(" (")[0] for s in steps[1:-1]]


def test_run_campaign_errors_name_the_parameter_and_the_cli_the_flag(tmp_path, capsys):
    from reproduce import run_campaign
    from rig.errors import ConfigError

    with pytest.raises(ConfigError) as exc:
        run_campaign(tmp_path / "out", from_dir=tmp_path / "nowhere")
    assert exc.value.parameter == "from_dir" and str(exc.value).startswith("from_dir ")
    assert main(["reproduce", "--from", str(tmp_path / "nowhere"), "--out",
                 str(tmp_path / "out"), "--quiet"]) == 2
    assert capsys.readouterr().err == (f"rig: error: --from {tmp_path / 'nowhere'}: no such "
                                       f"directory\n")


def test_the_campaign_builds_its_experiments_as_rig_run_does(tmp_path):
    """One builder: the data set's experiment equals what `rig run` records."""
    from reproduce.datasets import experiment
    from rig.recording import read_recording

    for ds in DATA_SETS:
        exp = experiment(ds, "sim", load_config("sim"), tmp_path / "x.mcap")
        out = tmp_path / f"cli-{ds.number}.mcap"
        argv = ds.command.split()[1:] + ["--out", str(out), "--duration", "0.1", "--quiet"]
        assert main(argv) == 0
        meta = read_recording(out).metadata
        for key, value in exp.describe.items():
            if key not in ("campaign", "data_set"):
                assert meta[key] == value, (ds.number, key)
        assert exp.backend_options.get("seed") == (ds.seed if ds.mode == "closed-loop" else None)


def test_the_control_section(campaign):
    """P (Kp 0.7, 1) and LQG from the full, MRM- and MSV-reduced models, same reference;
    a table, a figure and a verdict decided from the numbers (reproduce.control)."""
    out, results, report, _ = campaign
    section = results["control"]
    keys = [r["key"] for r in section["runs"]]
    runs = {r["key"]: r for r in section["runs"]}
    # the paper's case, a 7th-order MRM model without the second vibratory mode, is run
    # too when Table 6's MRM model kept that mode (section 6's warning is about it)
    second = results["tables"]["5"]["roles"]
    label2 = next(k for k, v in second.items() if v.startswith("arm mode 2"))
    kept2 = label2 in runs["lqg-mrm"]["kept"]
    assert keys == ["p0.7", "p1", "lqg-full", "lqg-mrm", "lqg-msv"] + (
        ["lqg-mrm-no2"] if kept2 else [])
    if kept2:
        no2 = runs["lqg-mrm-no2"]
        assert label2 not in no2["kept"] and no2["order"] == 7
        assert no2["kept"] == without_second_mode_keep(results["tables"]["5"]["modes"],
                                                       second, 7)
    assert section["reference"] == {"reference_signal": "square", "reference_v": "3",
                                    "period_s": "12"}
    body = report.split("## Control:")[1].split("## Files")[0]
    for r in section["runs"]:
        assert f"| {r['name']} |" in body
        if r["refused"]:
            assert "design refused" in body
            continue
        rec = read_recording(out / r["recording"])
        assert rec.metadata["reference_signal"] == "square"
        if r["kind"] == "lqg":
            assert rec.metadata["mode"] == "controller"
            assert (out / r["controller_file"]).read_bytes() == \
                rec.attachments[Path(r["controller_file"]).name]
        else:
            assert rec.metadata["gain"] in ("0.7", "1")
        # the table's numbers are the recordings' judgements
        from rig.judging import judge_recording
        again = judge_recording(rec)["summary"]
        assert again["residual_rms_v"] == pytest.approx(r["summary"]["residual_rms_v"])
        if r["trip"]:
            assert "safety trip" in body
        # what the residual is made of: the bands share all of its variance; the common
        # window's residual is the recording's, computed here again
        b = r["breakdown"]
        if b is not None:
            assert sum(b["bands"].values()) == pytest.approx(1.0)
            t, ref, base = rec.t, rec.reference_v, rec.base_strain_v
            edges = [k for k in range(1, t.size)
                     if np.isfinite(ref[k]) and ref[k] != ref[k - 1]]
            ss, n = 0.0, 0
            for k0, k1 in zip(edges, edges[1:] + [t.size], strict=True):
                if k0 == edges[0] and not np.isfinite(ref[k0 - 1]):
                    continue  # the step from rest
                w = base[(t >= t[k0] + b["common_from_s"] - 1e-9) & (np.arange(t.size) < k1)
                         & (np.arange(t.size) >= k0)]
                if w.size > 1:
                    ss, n = ss + float(np.sum((w - w.mean()) ** 2)), n + w.size
            assert b["common_rms_v"] == pytest.approx(math.sqrt(ss / n), rel=1e-9)
    floor = section["noise_floor_v"]
    rec = read_recording(out / runs["lqg-full"]["recording"])
    rest = int(np.argmax(np.isfinite(rec.reference_v)))
    assert rest > 10 and floor is not None
    assert floor == pytest.approx(float(np.std(rec.base_strain_v[:rest])), rel=0.5)
    assert "noise at rest" in body and "common-window residual" in body
    assert (out / "control.png").read_bytes().startswith(PNG)
    assert "![Control](control.png)" in report
    v = section["verdict"]
    assert v["verdict"] in ("holds", "does not hold here", "undecided")
    assert v["text"].startswith(v["verdict"]) and v["text"] in " ".join(body.split())
    # the verdict follows its rule on the table's numbers
    case = runs["lqg-mrm-no2" if kept2 else "lqg-mrm"]
    assert v["case"] == case["key"]
    mrm, full = case, runs["lqg-full"]
    if v["verdict"] != "undecided" and not (mrm["refused"] or mrm["trip"]):
        worse = 20 * math.log10(mrm["summary"]["residual_rms_v"]["base_strain_v"]
                                / full["summary"]["residual_rms_v"]["base_strain_v"])
        slow = mrm["summary"]["settling_s"] > 1.5 * full["summary"]["settling_s"]
        unsettled = mrm["summary"]["settled"] < mrm["summary"]["switches"]
        assert (v["verdict"] == "holds") == (worse > 3.0 or slow or unsettled)
    comp = section["comparison"]
    assert comp["met"] == (comp["reduction_db"] >= 10 and comp["settling_ok"]
                           and comp["trip"] is None)
    # beside the target (each run's own window, as judged), the reduction over the common
    # window, from the two runs' common-window residuals
    p1b, fullb = runs["p1"]["breakdown"], full["breakdown"]
    if p1b is not None and fullb is not None:
        assert comp["common_window_db"] == pytest.approx(
            20 * math.log10(p1b["common_rms_v"] / fullb["common_rms_v"]))
        assert comp["common_from_s"] == fullb["common_from_s"]
        assert f"{comp['common_window_db']:.1f} dB)" in comp["text"]
    # the report says which design the LQG runs are (ident design's defaults)
    from ident import choices

    assert (f"{choices.DEFAULT_INTEGRAL_LEAK_S:g} s time constant" in body
            and f"{choices.DEFAULT_Q_ANGLE:g} on the hub angle" in body)
