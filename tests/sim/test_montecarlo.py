"""The Monte-Carlo runner: any concurrent.futures.Executor, deterministic by chunk seed; the Dask example."""

from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np
import pytest

from gimbal_ctl.sim.hybrid import SolverConfig
from gimbal_ctl.sim.montecarlo import KinematicTask, format_table, run_montecarlo, statistics
from gimbal_ctl.sim.scenarios import hard_set, initial_attitudes, special_axes

TASK = KinematicTask("so3", "saturated", "cayley", config=SolverConfig(dt=1e-2, duration=12.0))


@pytest.fixture(scope="module")
def starts():
    return initial_attitudes(120, np.random.default_rng(5))


@pytest.fixture(scope="module")
def inline(starts):
    return run_montecarlo(TASK, starts, None, chunk_size=40, progress=False)


def test_initial_set_contains_the_hard_set():
    axes = special_axes()
    assert axes.shape == (13, 3)
    np.testing.assert_allclose(np.linalg.norm(axes, axis=1), 1.0)
    assert len({tuple(np.round(a, 6)) for a in np.abs(axes)}) == 7  # e_i, |face diagonals|, |body diagonal|
    R = hard_set(20, np.random.default_rng(0))
    np.testing.assert_allclose(np.trace(R, axis1=1, axis2=2), -1.0, atol=1e-15)  # angle exactly pi


def test_results_do_not_depend_on_the_executor(starts, inline):
    with ProcessPoolExecutor(2) as pool:
        procs = run_montecarlo(TASK, starts, pool, chunk_size=40, progress=False)
    with ThreadPoolExecutor(3) as pool:
        threads = run_montecarlo(TASK, starts, pool, chunk_size=40, progress=False)
    for other in (procs, threads):
        np.testing.assert_array_equal(other.final_error_deg, inline.final_error_deg)
        np.testing.assert_array_equal(other.jumps, inline.jumps)


def test_statistics_table(inline):
    stats = statistics(inline)
    assert stats["samples"] == 120
    assert stats["fraction_converged"] == 1.0
    assert stats["max_jumps"] == int(inline.jumps.max()) >= 1
    assert 0 < stats["t_5deg_p50_s"] <= stats["t_5deg_p99_s"] <= stats["t_0.1deg_p99_s"] < 12.0
    text = format_table(stats, "title")
    assert text.splitlines()[0] == "title" and "fraction_converged" in text


def test_second_order_task_draws_xi0_from_the_chunk_seed():
    task = KinematicTask("so3", "second-order", "cayley", config=SolverConfig(dt=1e-2, duration=0.5), xi0_std=1.0)
    x0 = initial_attitudes(26, np.random.default_rng(1))
    a = task(x0, seed=3)
    b = task(x0, seed=3)
    c = task(x0, seed=4)
    np.testing.assert_array_equal(a.final_error_deg, b.final_error_deg)
    assert not np.array_equal(a.final_error_deg, c.final_error_deg)


def test_dask_executor_example(starts, inline):
    """The documented example: a Dask cluster's Client.get_executor() is a concurrent.futures Executor."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        result = run_montecarlo(TASK, starts, client.get_executor(), chunk_size=40, progress=False)
    np.testing.assert_array_equal(result.final_error_deg, inline.final_error_deg)
