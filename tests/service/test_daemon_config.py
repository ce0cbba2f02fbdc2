"""Daemon configuration: defaults, the shipped example, and errors naming file, key and expectation."""

from pathlib import Path

import pytest

from gimbal_ctl.service.config import Config, ConfigError, load_config, parse_config

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "gimbal-ctl.yaml"


def test_example_config_loads_and_equals_the_defaults():
    cfg = load_config(EXAMPLE)
    defaults = parse_config({}, str(EXAMPLE))
    assert cfg == defaults  # the example documents exactly the defaults
    assert cfg.loop.rate_hz == 500 and cfg.control.socket == "/run/gimbal-ctl/control.sock"
    assert cfg.control.group == "gimbal" and [a.node for a in cfg.axes] == [1, 2, 3]
    assert cfg.bus.kwargs() == {"interface": "socketcand", "channel": "vcan0", "host": "127.0.0.1", "port": 29536}


def test_values_are_read():
    cfg = parse_config({"bus": {"interface": "socketcan", "channel": "can0", "bitrate": 1000000, "options": {}},
                        "axes": {"yaw": {"node": 7, "sign": -1, "offset": 0.25}},
                        "loop": {"rate_hz": 1000}, "controller": {"law": "gradient", "atlas": "log", "kx": 3},
                        "limits": {"joint_range": {"pitch": [-1, 1], "roll": None, "yaw": None}}}, "f.yaml")
    assert cfg.bus.kwargs() == {"interface": "socketcan", "channel": "can0", "bitrate": 1000000}
    yaw = cfg.axes[2]
    assert (yaw.node, yaw.sign, yaw.offset) == (7, -1.0, 0.25)
    assert cfg.loop.period == pytest.approx(1e-3)
    assert cfg.limits.joint_range == ((-1.0, 1.0), None, None)
    assert cfg.controller.tracker().controller.kx == 3.0


@pytest.mark.parametrize(("data", "key", "expected"), [
    ({"loop": {"rate_hz": 2000}}, "loop.rate_hz", "a number in [1, 1000]"),
    ({"loop": {"rate_hz": "fast"}}, "loop.rate_hz", "a number"),
    ({"axes": {"roll": {"node": 16}}}, "axes.roll.node", "an integer in [1, 15]"),
    ({"axes": {"roll": {"sign": 2}}}, "axes.roll.sign", "1 or -1"),
    ({"axes": {"roll": {"node": 1}}}, "axes.*.node", "three distinct node ids"),
    ({"axes": {"tilt": {}}}, "axes.tilt", "one of the keys pitch, roll, yaw"),
    ({"controller": {"law": "second-order"}}, "controller.law", "one of gradient, saturated"),
    ({"controller": {"kx": 0}}, "controller.kx", "a number in (0"),
    ({"limits": {"joint_range": {"pitch": [1, -1]}}}, "limits.joint_range.pitch", "[low, high] in rad"),
    ({"limits": {"motor_rate": 20}}, "limits.motor_rate", "a number in (0, 16.38]"),
    ({"timeouts": {"feedback": 0.001}}, "timeouts.feedback", "at least two loop periods"),
    ({"timeouts": {"reconnect_initial": 3, "reconnect_max": 1}}, "timeouts.reconnect_max", ">= reconnect_initial"),
    ({"control": {"socket": "relative.sock"}}, "control.socket", "an absolute path"),
    ({"bus": {"options": [1, 2]}}, "bus.options", "a mapping of python-can bus options"),
    ({"bus": ["socketcan"]}, "bus", "a mapping"),
    ({"colour": "red"}, "colour", "one of the keys bus, axes"),
])
def test_errors_name_file_key_and_expectation(data, key, expected):
    with pytest.raises(ConfigError) as info:
        parse_config(data, "/etc/gimbal-ctl/test.yaml")
    text = str(info.value)
    assert text.startswith(f"/etc/gimbal-ctl/test.yaml: {key}: expected ")
    assert expected in text


def test_file_errors(tmp_path):
    missing = tmp_path / "missing.yaml"
    with pytest.raises(ConfigError, match=r"missing.yaml: cannot read the configuration"):
        load_config(missing)
    bad = tmp_path / "bad.yaml"
    bad.write_text("loop: [unclosed\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not valid YAML"):
        load_config(bad)
    top = tmp_path / "top.yaml"
    top.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match=r"top.yaml: <top level>: expected a mapping"):
        load_config(top)


def test_restart_required_names_the_sections():
    a = Config()
    b = parse_config({"loop": {"rate_hz": 250}, "controller": {"kx": 2}})
    assert a.restart_required(b) == []
    c = parse_config({"bus": {"channel": "can1"}, "control": {"group": "wheel"}})
    assert a.restart_required(c) == ["bus", "control"]
