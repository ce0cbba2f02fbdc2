"""Hybrid-equations semantics of the solver: (t, j), priority, termination causes, group integration."""

import numpy as np
import pytest

from gimbal_ctl.control import so3
from gimbal_ctl.sim.hybrid import HybridSystem, SolverConfig, solve
from gimbal_ctl.sim.run import simulate_batch
from gimbal_ctl.sim.scenarios import make_controller


class BouncingBall(HybridSystem):
    """x = (height, velocity); C = {h >= 0}, D = {h <= 0, v <= 0}, G: v+ = -e v. Exact flow (constant g)."""

    def __init__(self, restitution=0.8):
        self.e = restitution

    def sets(self, t, x):
        return x[:, 0] >= 0, (x[:, 0] <= 0) & (x[:, 1] <= 0), None

    def jump(self, t, x, mask, cache):
        x = x.copy()
        x[mask, 0] = 0.0
        x[mask, 1] = -self.e * x[mask, 1]
        return (x, *self.sets(t, x)[:2], None)

    def flow(self, t, x, dt, cache):
        h = x[:, 0] + x[:, 1] * dt - 4.905 * dt**2
        return np.column_stack((h, x[:, 1] - 9.81 * dt)), {"h": x[:, 0]}


def test_jumps_are_recorded_as_t_j_rows_and_counted():
    arc = solve(BouncingBall(), np.array([[1.0, 0.0]]), SolverConfig(dt=1e-4, duration=1.5, max_jumps_per_window=50))
    times = [t for t, _, _ in arc.jumps]
    assert [j for _, _, j in arc.jumps] == list(range(1, len(arc.jumps) + 1))
    assert times[0] == pytest.approx(np.sqrt(2 / 9.81), abs=2e-4)  # first impact
    # second impact: flight time 2 e v1 / g after the first
    assert times[1] - times[0] == pytest.approx(2 * 0.8 * np.sqrt(2 * 9.81) / 9.81, abs=5e-4)


def test_priority_rule_decides_on_the_intersection_of_C_and_D():
    x0 = np.array([[0.0, 0.0]])  # h = 0, v = 0: in C and in D
    jump_first = solve(BouncingBall(), x0, SolverConfig(dt=1e-3, duration=1e-3, max_consecutive_jumps=3))
    flow_first = solve(BouncingBall(), x0, SolverConfig(dt=1e-3, duration=1e-3, priority="flow"))
    assert jump_first.jumps[0][0] == 0.0  # jumped at t = 0
    assert flow_first.jumps[0][0] == pytest.approx(1e-3)  # flowed first, jumped once h < 0 left C


def test_leaving_C_and_D_terminates():
    arc = solve(BouncingBall(), np.array([[-1.0, 1.0], [1.0, 0.0]]), SolverConfig(dt=1e-3, duration=0.1))
    assert arc.termination.tolist() == ["left C u D", ""]
    assert arc.cause == "left C u D"


def test_jump_limit_terminates():
    arc = solve(BouncingBall(), np.array([[1.0, 0.0]]), SolverConfig(dt=1e-4, duration=3.0, max_jumps=2))
    assert arc.j[0] == 2 and arc.termination[0] == "jump limit"


def test_rotation_stays_in_so3_over_60_s():
    """Lie-Euler keeps R on SO(3): |R^T R - I| < 1e-10 and det R = 1 after 60 s at dt = 1 ms."""
    x0 = so3.random_uniform(np.random.default_rng(0), 20)
    _, arc, _ = simulate_batch(make_controller("so3", "saturated", "cayley"), "so3", x0,
                                 SolverConfig(dt=1e-3, duration=60.0))
    R = arc.x.x
    assert np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max() < 1e-10
    assert np.abs(np.linalg.det(R) - 1).max() < 1e-10


def test_solver_config_is_validated():
    with pytest.raises(ValueError, match="dt"):
        SolverConfig(dt=0.0)
    with pytest.raises(ValueError, match="priority"):
        SolverConfig(priority="both")
