"""``gimbal-ctl simulate se3`` and ``montecarlo se3``: summary, JSON layout, plots, exit codes."""

import json

import numpy as np
import pytest

from gimbal_ctl import cli


def test_simulate_se3_from_pi_with_noise_writes_json_and_plot(tmp_path, capsys):
    out, png = tmp_path / "s.json", tmp_path / "s.png"
    code = cli.main(["simulate", "se3", "--scenario", "noisy", "--law", "second-order", "--axis", "1", "1", "1",
                     "--duration", "15", "--json", str(out), "--plot", str(png)])
    assert code == 0
    assert "simulate se3 (noisy): second-order law, cayley atlas" in capsys.readouterr().out
    data = json.loads(out.read_text())
    n = 1500  # 15 s at the se3 default dt of 10 ms
    for key in ("t", "j", "q", "error_deg", "input_norm", "position_error", "body_rate", "body_speed"):
        assert len(data[key]) == n, key
    assert np.shape(data["position"]) == (n, 3)
    s = data["summary"]
    assert data["error_deg"][0] == pytest.approx(180.0) and s["initial_offset_m"] == pytest.approx(np.sqrt(116))
    assert s["noise_std_m"] == 0.01 and s["jumps"] >= 1
    assert s["final_error_deg"] < 0.5 and s["final_position_error_m"] < 0.05
    assert png.stat().st_size > 10_000


def test_montecarlo_se3_table_json_and_exit_code(tmp_path, capsys):
    out = tmp_path / "mc.json"
    code = cli.main(["montecarlo", "se3", "--samples", "30", "--duration", "12", "--max-offset", "3",
                     "--chunk", "15", "--json", str(out)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "montecarlo se3: saturated law, cayley atlas, 30 samples" in printed
    data = json.loads(out.read_text())
    assert len(data["final_error_deg"]) == 30 and len(data["final_position_error_m"]) == 30
    s = data["summary"]
    assert s["fraction_converged"] == 1.0 and s["worst_final_position_error_m"] < 1e-2 and s["max_jumps"] >= 1


def test_se3_errors(capsys):
    assert cli.main(["simulate", "se3", "--scenario", "warp", "--duration", "0.1"]) == 2
    assert "unknown se3 scenario" in capsys.readouterr().err
