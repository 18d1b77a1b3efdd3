"""`rig info` on recordings with NaN samples: counted per channel, with the first time."""

import math

from rig.cli import main
from rig.recording import RecordingWriter, summarize


def test_nan_samples_are_counted_and_shown(tmp_path, capsys):
    path = tmp_path / "nan.mcap"
    with RecordingWriter(path, metadata={"mode": "open-loop", "sample_rate_hz": "300"}) as w:
        for k in range(600):
            angle = math.nan if 300 <= k < 310 else 0.01 * k
            w.write_sample(k, k / 300, 0.5, math.nan, angle, 0.1, 0.2, 0.3, 10**18 + k)
    s = summarize(path)
    assert s["non_finite"] == {"hub_angle_v": {"count": 10, "first_tick": 300,
                                               "first_t_s": 1.0}}
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "NaN samples hub_angle_v: 10, the first at t = 1.000 s (tick 300)" in out


def test_clean_recording_has_no_nan_line(tmp_path, capsys):
    path = tmp_path / "ok.mcap"
    with RecordingWriter(path, metadata={"mode": "open-loop"}) as w:
        for k in range(30):
            w.write_sample(k, k / 300, 0.5, math.nan, 0.0, 0.1, 0.2, 0.3, 10**18 + k)
    assert summarize(path)["non_finite"] == {}  # reference_v NaN in open loop is by design
    assert main(["info", str(path)]) == 0
    assert "NaN samples" not in capsys.readouterr().out
