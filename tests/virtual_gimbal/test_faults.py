"""Each fault type behaves as documented in virtual_gimbal/faults.py (explicit clock, seeded)."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
from vg_harness import Harness, decoded

import firmware_protocol as fp
from virtual_gimbal.emulator import EmulatorConfig
from virtual_gimbal.faults import FaultConfigError, FaultSpec, FaultType, load_fault_file, parse_fault_flag


def _feedback_counters(h: Harness, node: int = 1) -> list[int]:
    return [fb.counter for _, fb in decoded(h.out, fp.Feedback, node)]


def test_frame_loss_rate_is_the_probability_and_reproducible() -> None:
    spec = FaultSpec(FaultType.FRAME_LOSS, probability=0.3, messages=("Feedback",))
    runs = []
    for seed in (1, 1, 2):
        h = Harness(faults=[spec], seed=seed)
        h.run(4.1)
        runs.append(_feedback_counters(h))
    received = len(runs[0])
    assert received == pytest.approx(0.7 * 2000, rel=0.06)
    assert runs[0] == runs[1] and runs[0] != runs[2]
    h, clean = Harness(faults=[spec], seed=1), Harness()
    h.run(4.1)
    clean.run(4.1)
    assert len(decoded(h.out, fp.Heartbeat)) == len(decoded(clean.out, fp.Heartbeat)) > 240  # other kinds untouched


def test_burst_loss_window_and_random_bursts() -> None:
    h = Harness(faults=[FaultSpec(FaultType.BURST_LOSS, start=1.0, duration=0.1)])
    h.run(2.0)
    times = [t for t, _ in decoded(h.out, fp.Feedback)]
    assert not [t for t in times if 1.0 <= t < 1.1]
    assert [t for t in times if 0.9 <= t < 1.0] and [t for t in times if 1.1 <= t < 1.2]
    h = Harness(faults=[FaultSpec(FaultType.BURST_LOSS, probability=0.01, burst_length=20, nodes=(2,),
                                  messages=("Feedback",))], seed=3)
    h.run(10.099)
    counters = _feedback_counters(h, 2)
    gaps = [(b - a) % 256 - 1 for a, b in itertools.pairwise(counters) if (b - a) % 256 != 1]
    assert gaps and all(g % 20 == 0 for g in gaps)  # whole bursts of 20 (back-to-back bursts merge)
    assert len(_feedback_counters(h, 1)) == 5000


def test_delay_shifts_frames_later() -> None:
    h = Harness(faults=[FaultSpec(FaultType.DELAY, delay=0.0125, nodes=(3,), messages=("Feedback",))])
    h.run(0.5)
    delayed = decoded(h.out, fp.Feedback, 3)
    normal = decoded(h.out, fp.Feedback, 1)
    by_counter = {fb.counter: t for t, fb in normal}
    assert delayed and all(t - by_counter[fb.counter] == pytest.approx(0.0125) for t, fb in delayed)


@pytest.mark.parametrize(("fault", "reason"), [(FaultType.CORRUPT_CRC, fp.DecodeFailure.CRC),
                                              (FaultType.WRONG_DLC, fp.DecodeFailure.LENGTH)])
def test_corrupted_frames_fail_to_decode(fault: FaultType, reason: fp.DecodeFailure) -> None:
    h = Harness(faults=[FaultSpec(fault, start=0.5, duration=0.1, nodes=(1,))])
    h.run(1.0)
    bad = []
    for frame in h.out:
        try:
            fp.decode(frame)
        except fp.DecodeError as err:
            bad.append((frame.timestamp, err.reason))
    assert bad and all(r is reason and 0.5 <= t < 0.6 for t, r in bad)
    assert len(bad) == 50 + 2  # 50 feedback + 2 heartbeats of node 1


@pytest.mark.parametrize(("lag", "verdict"), [(1, fp.Freshness.REPEATED), (5, fp.Freshness.STALE)])
def test_stale_counter_is_caught_only_by_the_counter_check(lag: int, verdict: fp.Freshness) -> None:
    h = Harness(faults=[FaultSpec(FaultType.STALE_COUNTER, start=0.5, duration=0.05, lag=lag,
                                  messages=("Feedback",))])
    h.run(1.0)
    check = fp.CounterCheck()
    verdicts = [(t, check.check(fb.node, fb.counter)) for t, fb in decoded(h.out, fp.Feedback, 2)]
    flagged = [(t, v) for t, v in verdicts if v is not fp.Freshness.FRESH]
    assert flagged[0] == (pytest.approx(0.5), verdict)  # the stream jumped back by ``lag``
    assert len(flagged) == lag and max(t for t, _ in flagged) < 0.55
    assert all(fb.counter != (prev.counter + 1) % 256 for (t, fb), (_, prev) in
               zip(decoded(h.out, fp.Feedback, 2)[1:], decoded(h.out, fp.Feedback, 2), strict=False)
               if t == pytest.approx(0.5))


def test_stuck_encoder_freezes_the_reading_not_the_joint() -> None:
    h = Harness(faults=[FaultSpec(FaultType.STUCK_ENCODER, start=0.3, duration=0.2, nodes=(3,))])
    h.boot_and_enable()
    h.run(0.8, rates=(0.0, 0.0, 1.0))
    feedback = decoded(h.out, fp.Feedback, 3)
    stuck = [fb for t, fb in feedback if 0.3 <= t < 0.5]
    assert len({fb.angle for fb in stuck}) == 1 and all(fb.velocity == 0.0 for fb in stuck)
    after = [fb for t, fb in feedback if t >= 0.5]
    assert after[-1].angle == pytest.approx(h.emu.joint_angles()[2], abs=1e-4)
    assert after[-1].angle > stuck[0].angle + 0.4


def test_motor_fault_latches_and_clears_only_once_the_cause_is_gone() -> None:
    h = Harness(faults=[FaultSpec(FaultType.MOTOR_FAULT, start=0.3, duration=0.5, nodes=(2,), bit="overtemperature")])
    h.boot_and_enable()
    h.run(0.4, rates=(0.0, 0.0, 0.0))
    hb = decoded(h.out, fp.Heartbeat, 2)[-1][1]
    assert hb.state is fp.AxisState.FAULT and hb.faults == fp.Fault.OVERTEMPERATURE
    assert h.emu.axes[1].state is fp.AxisState.ENABLED
    h.command(fp.Command.CLEAR_FAULTS, node=2)
    assert h.emu.axes[2].state is fp.AxisState.FAULT  # cause still present until 0.8 s
    h.run(0.85)
    h.command(fp.Command.CLEAR_FAULTS, node=2)
    assert h.emu.axes[2].state is fp.AxisState.DISABLED and h.emu.axes[2].faults == fp.Fault.NONE


def test_motor_fault_at_random_times_with_a_rate() -> None:
    h = Harness(faults=[FaultSpec(FaultType.MOTOR_FAULT, rate=2.0, nodes=(1,))], seed=5)
    h.run(10.0)
    assert 8 <= h.emu.fault_counts["motor_fault"] <= 35  # Poisson, mean 20


def test_disappear_silences_then_reboots_with_defaults() -> None:
    h = Harness(faults=[FaultSpec(FaultType.DISAPPEAR, start=0.5, duration=0.3)])
    h.boot_and_enable()
    h.send(fp.encode_set_motion_limits(1, 2.0, 100.0, 0.1, 0))
    h.run(0.45, rates=(0.5, 0.0, 0.0))
    angle = h.emu.joint_angles()[0]
    h.run(1.2)
    times = [f.timestamp for f in h.out]
    assert not [t for t in times if 0.5 <= t < 0.8]
    hb_after = [hb for t, hb in decoded(h.out, fp.Heartbeat, 1) if t >= 0.8]
    assert hb_after[0].state is fp.AxisState.BOOTING and hb_after[0].counter == 0
    assert hb_after[-1].state is fp.AxisState.DISABLED
    assert h.emu.axes[1].max_rate == 6.0  # defaults after reboot
    assert h.emu.joint_angles()[0] == pytest.approx(angle, abs=0.05)  # absolute encoder: angle kept
    assert decoded([f for f in h.out if f.timestamp >= 0.8], fp.Version)


def test_babbling_node_floods_foreign_ids_and_is_ignored() -> None:
    h = Harness(faults=[FaultSpec(FaultType.BABBLE, start=0.2, duration=0.5, rate_hz=4000)])
    h.run(1.0)
    babble = [f for f in h.out if fp.message_kind(f.arbitration_id) is None]
    assert len(babble) == pytest.approx(2000, abs=2)
    assert all(0x100 <= f.arbitration_id <= 0x7FF and 0.2 <= f.timestamp < 0.7 for f in babble)
    h2 = Harness()
    h2.boot_and_enable()
    for frame in babble:
        h2.send(frame)
    assert h2.emu.stats.rx_ignored == len(babble) and h2.emu.axes[1].state is fp.AxisState.ENABLED


def test_rx_loss_starves_the_watchdog() -> None:
    h = Harness(faults=[FaultSpec(FaultType.FRAME_LOSS, start=0.4, direction="rx", messages=("RateCommand",))])
    h.boot_and_enable()
    h.run(0.6, rates=(0.2, 0.2, 0.2))
    assert h.emu.axes[1].state is fp.AxisState.FAULT and h.emu.axes[1].faults & fp.Fault.WATCHDOG
    assert h.emu.stats.rx_lost > 50


def test_rx_delay_postpones_commands() -> None:
    h = Harness(faults=[FaultSpec(FaultType.DELAY, direction="rx", delay=0.05, messages=("AxisCommand",))])
    h.run(0.15)
    h.command(fp.Command.ENABLE)
    assert h.emu.axes[1].state is fp.AxisState.DISABLED
    h.run(0.21)
    assert h.emu.axes[1].state is fp.AxisState.ENABLED


def test_fault_file_and_flags(tmp_path: Path) -> None:
    path = tmp_path / "faults.yaml"
    path.write_text("faults:\n  - type: frame_loss\n    probability: 0.1\n    nodes: [1, 2]\n"
                    "  - {type: motor_fault, start: 2, bit: encoder}\n")
    specs = load_fault_file(path)
    assert specs[0] == FaultSpec(FaultType.FRAME_LOSS, probability=0.1, nodes=(1, 2))
    assert specs[1].bit == "encoder" and specs[1].start == 2.0
    flag = parse_fault_flag("babble:rate_hz=500,id_min=0x600,nodes=1/3", 1)
    assert (flag.rate_hz, flag.id_min, flag.nodes) == (500.0, 0x600, (1, 3))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("faults:\n  - type: frame_loss\n    probability: 1.5\n", "faults[0].probability: must be in [0, 1]"),
        ("faults:\n  - type: frame_loss\n    probabilty: 0.5\n", "faults[0].probabilty: unknown key"),
        ("faults:\n  - type: nonsense\n", "faults[0].type"),
        ("faults:\n  - probability: 0.5\n", "faults[0].type: missing"),
        ("faults:\n  - type: motor_fault\n    bit: smoke\n", "faults[0].bit: must be one of"),
        ("faults:\n  - type: corrupt_crc\n    direction: rx\n", "faults[0].direction: rx only"),
        ("faults:\n  - type: delay\n    delay: soon\n", "faults[0].delay: could not convert"),
        ("fautls: []\n", "fautls: unknown top-level key"),
        ("faults: {type: delay}\n", "faults: expected a list"),
    ],
)
def test_fault_file_errors_name_the_file_and_the_key(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(FaultConfigError) as err:
        load_fault_file(path)
    assert str(path) in str(err.value) and message in str(err.value)


def test_fault_flag_errors_name_the_flag() -> None:
    with pytest.raises(FaultConfigError, match=r"--fault #2\.type: unknown fault type 'lose'"):
        parse_fault_flag("lose:probability=1", 2)
    with pytest.raises(FaultConfigError, match=r"--fault #1\.lag: must be 1..255"):
        parse_fault_flag("stale_counter:lag=0", 1)


def test_fault_config_validation_of_the_emulator_config() -> None:
    with pytest.raises(ValueError):
        EmulatorConfig.default((1, 1, 2))
