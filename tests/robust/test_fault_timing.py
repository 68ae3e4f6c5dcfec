"""Fault times fall on the step that starts at them (time is the step index times the
control period, never a running sum), and relays lost on the ground never count as launched."""

import numpy as np
import pytest

from uchain_marl.eval.metrics import compute_metrics, takeoff_decision_rows
from uchain_marl.runner import run_episode
from uchain_marl.sim.common import FLYING, GONE, GROUND
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.faults import first_step_at
from uchain_marl.sim.scenario import load_scenario


@pytest.mark.parametrize("at_s", [0.6, 1.4, 2.0, 8.2, 70.0, 123.4])
def test_a_fault_time_on_a_step_start_is_that_step(at_s):
    assert first_step_at(at_s, 0.2) == round(at_s / 0.2)
    assert first_step_at(at_s + 0.05, 0.2) == round(at_s / 0.2) + 1


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_time_is_the_step_index_times_the_period(backend):
    scn = load_scenario("paper-a").with_overrides(duration_s=30, dynamics="centerline")
    sim = ChainSim(scn, 2, backend=backend)
    sim.reset(0)
    for _ in range(scn.n_steps):
        sim.step(np.zeros((2, scn.relays)))
    assert np.array_equal(sim.t, sim.step_count * scn.radio.control_dt_s)
    assert sim.t[0] == 30.0  # a sum of 150 periods of 0.2 s would not be


def test_a_relay_loss_at_2_s_lands_the_relay_during_step_10():
    # paper-a starts every relay flying; step 10 starts at 10 x 0.2 s = 2 s
    scn = load_scenario("paper-a").with_overrides(
        duration_s=4, dynamics="centerline", faults=[{"kind": "relay_loss", "relay": 1, "at_s": 2}])
    trace = run_episode(scn, "uchain-k", seed=0)
    assert np.array_equal(trace["time_s"], np.arange(trace.n_steps) * 0.2)
    status = trace["status"][:, 0]  # row k: the state after k steps
    assert np.all(status[:11] == FLYING) and np.all(status[11:] == GONE)


def test_relays_lost_on_the_ground_are_not_launched():
    trace = run_episode("faults-pool_exhausted", "uchain-k", seed=0)
    status = trace["status"]
    flew = (status == FLYING).any(axis=0)
    lost_on_ground = (status[-1] == GONE) & ~flew
    assert lost_on_ground.any() and flew.any()  # the fault took spares off the ground
    assert np.all((status[:, lost_on_ground] == GROUND) | (status[:, lost_on_ground] == GONE))
    metrics = compute_metrics(trace)
    assert metrics["relays_launched"] == int(flew.sum())
    assert metrics["excess_relays"] == int(flew.sum()) - metrics["oracle_relays"]
    # take-off decisions: one per relay that left the ground, none for the pool's losses
    assert len(takeoff_decision_rows(status)) == int(flew.sum())
    assert trace.launch_times_s() == sorted(float(trace["time_s"][np.flatnonzero(status[:, r] == FLYING)[0]])
                                            for r in np.flatnonzero(flew))
