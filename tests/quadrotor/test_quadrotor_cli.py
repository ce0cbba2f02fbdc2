"""``gimbal-ctl simulate quadrotor``: summary, JSON layout (the ``simulate so3`` conventions), plot, errors."""

import json

import numpy as np
import pytest

from gimbal_ctl import cli


def test_simulate_quadrotor_hover_writes_json_and_plot(tmp_path, capsys):
    out, png = tmp_path / "q.json", tmp_path / "q.png"
    code = cli.main(["simulate", "quadrotor", "--scenario", "hover", "--law", "gradient", "--duration", "12",
                     "--mass", "1.5", "--json", str(out), "--plot", str(png)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "simulate quadrotor (hover): gradient law" in printed and "final_position_error_m" in printed
    data = json.loads(out.read_text())
    n = 2400  # 12 s at the quadrotor's default dt of 5 ms
    for key in ("t", "j", "q", "error_deg", "input_norm", "position_error", "thrust", "tilt_deg", "w_bar"):
        assert len(data[key]) == n, key
    assert np.shape(data["position"]) == (n, 3) and np.shape(data["w_b"]) == (n, 3)
    s = data["summary"]
    assert data["error_deg"][0] == pytest.approx(180.0) and s["final_error_deg"] < 0.05
    assert s["final_position_error_m"] < 0.01 and s["atlas"] == "atan2" and s["dt"] == 0.005
    assert s["mass"] == 1.5 and s["thrust_range_N"][0] > 0.3 * 1.5 * 9.81 - 1e-9
    assert png.stat().st_size > 10_000


def test_unknown_quadrotor_scenario_is_an_error(capsys):
    assert cli.main(["simulate", "quadrotor", "--scenario", "loop-the-loop", "--duration", "0.1"]) == 2
    assert "unknown quadrotor scenario" in capsys.readouterr().err
