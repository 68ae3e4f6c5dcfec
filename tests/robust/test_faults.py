"""Fault injection: each kind does what it says in the core, and the chain copes."""

import numpy as np

from uchain_marl.policies.registry import make_policy
from uchain_marl.robust.harness import fault_metrics, fault_scenario_names, run_batch
from uchain_marl.runner import run_episode
from uchain_marl.sim.common import BACK, FLYING, FRONT, GONE
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.faults import FAULT_KINDS
from uchain_marl.sim.scenario import load_scenario


def fly(scenario, faults, steps=None, policy="uchain-k", dynamics="centerline", **overrides):
    """A one-environment sim with faults, stepped by a policy; yields the sim after each step."""
    scn = load_scenario(scenario).with_overrides(faults=faults, **overrides)
    pol = make_policy(policy).bind(scn.radio)
    sim = ChainSim(scn, 1, dynamics=dynamics, base_signal=pol.base_signal)
    sim.reset(0)
    pol.reset()
    for _ in range(steps or scn.n_steps):
        sim.step(pol.act(sim.observations()).reshape(1, scn.relays))
        yield sim


def test_relay_loss_neighbours_reequalise_and_a_spare_takes_off():
    # straight 30 m tunnel, head to 20.5 m: two relays suffice, one alone does not
    loss_s = 140.0
    scn = load_scenario("straight").with_overrides(
        relays=4, duration_s=230, dynamics="centerline",
        faults=[{"kind": "relay_loss", "relay": 1, "at_s": loss_s}])
    head_back = []
    trace = run_episode(scn, "uchain-k",
                        on_step=lambda sim, _result: head_back.append(sim.neighbours[0, 0, BACK]))
    t, status, links = trace["time_s"], trace["status"], trace["link_true_db"]
    before, after = t < loss_s - 1e-9, t >= loss_s + 1.0
    assert status[before][-1, 0] == FLYING and np.all(status[after, 0] == GONE)
    assert np.all(np.isnan(links[after, 1]))  # the lost relay is no chain member
    assert np.all(np.isnan(trace["link_filtered_db"][after, 1]))  # nor estimates a link
    # the head's back neighbour was relay 1, then the next relay in flight
    head_back = np.asarray(head_back)
    assert head_back[int(loss_s / 0.2) - 2] == 1 and head_back[-1] == 2
    # the links need a third relay: the base launches the spare after the loss
    launched_before = (status[before] >= FLYING).any(axis=0).sum()
    spare = np.flatnonzero((status[after] == FLYING).any(axis=0) & ~(status[before] >= FLYING).any(axis=0))
    assert launched_before == 2 and len(spare) == 1
    # and the chain re-equalises: final links within the convergence tolerance, all usable
    final = links[-1][~np.isnan(links[-1])]
    assert len(final) == 3
    assert final.max() - final.min() < 3.0
    assert final.max() < scn.radio.rssi_takeoff_db and trace["connected"][-1]


def test_link_blackout_cuts_both_directions_for_its_window():
    seen = []
    for sim in fly("paper-a", [{"kind": "link_blackout", "relay": 2, "at_s": 4, "duration_s": 4}], 60):
        t = sim.t[0] - sim.dt  # the step that just ran started at t
        seen.append((t, sim.received[0, 2].copy(), sim.received[0, 1, BACK], sim.received[0, 3, FRONT],
                     sim.blackout[0, 2]))
    during = [s for s in seen if 4.0 <= s[0] < 8.0 - 1e-9]
    after = [s for s in seen if s[0] >= 9.0]
    assert during and all(s[4] for s in during)
    assert not any(s[1].any() or s[2] or s[3] for s in during)
    assert not any(s[4] for s in after)
    assert np.mean([s[1].all() for s in after]) > 0.4  # hears both sides again (20 % packet loss)


def test_packet_loss_burst_sets_and_restores_the_loss_rate():
    scn = load_scenario("paper-a").with_overrides(
        faults=[{"kind": "packet_loss_burst", "at_s": 1.0, "duration_s": 2.0, "probability": 0.9}])
    sim = ChainSim(scn, 2, dynamics="centerline")
    sim.reset(0)
    sim.packet_loss[:] = [0.05, 0.3]  # domain randomisation set before the burst
    rates = []
    for _ in range(25):
        sim.step(np.zeros((2, scn.relays)))
        rates.append(sim.packet_loss.copy())
    rates = np.asarray(rates)
    assert np.allclose(rates[:4], [0.05, 0.3])
    assert np.allclose(rates[6:14], 0.9)
    assert np.allclose(rates[-5:], [0.05, 0.3])
    sim.reset(0)  # a reset mid-burst gives the loss rate back too
    assert np.allclose(sim.packet_loss, [0.05, 0.3])


def test_optic_flow_failure_reads_zero():
    flows = [(sim.t[0], sim.flow[0].copy(), sim.v_body[0, :, 0].copy())
             for sim in fly("paper-explore", [{"kind": "optic_flow_failure", "relay": 1, "at_s": 55}], 400)]
    after = [f for t, f, v in flows if t > 56]
    head_moving = [abs(f[0]) > 0 for t, f, v in flows]
    assert all(f[1] == 0.0 for f in after)
    relay1_moved = [abs(v[1]) > 0.01 for t, f, v in flows if t > 56]
    assert any(relay1_moved), "the relay must still move, only its sensor reads 0"
    assert any(head_moving)


def test_tof_failure_reads_max_range_and_stops_centering():
    faults = [{"kind": "tof_failure", "relay": 1, "at_s": 0.4, "duration_s": 1.0}]
    steps = list((sim.t[0], sim.tof[0, 1].copy(), sim._centering()[0][0, 1])
                 for sim in fly("paper-a", faults, 12, dynamics="2d"))
    max_range = load_scenario("paper-a").radio.tof_range_m
    during = [s for s in steps if 0.6 <= s[0] <= 1.4]
    assert during and all(np.all(s[1] == max_range) and s[2] == 0.0 for s in during)
    assert np.any(steps[-1][1] < max_range)  # the deck works again after the window


def test_head_too_fast_drives_the_head_past_the_relays_top_speed():
    faults = [{"kind": "head_too_fast", "at_s": 2.0, "duration_s": 5.0, "speed_mps": 0.6}]
    positions = [(sim.t[0], sim.s[0, 0]) for sim in fly("paper-explore", faults, 60)]
    t, s = np.asarray(positions).T
    speed = np.diff(s) / np.diff(t)
    top = load_scenario("paper-explore").radio.max_speed_mps
    assert speed.max() > 1.8 * top
    assert np.all(speed[t[1:] > 8.0] <= top + 1e-9)


def test_head_too_fast_moves_even_a_static_head():
    faults = [{"kind": "head_too_fast", "at_s": 1.0, "duration_s": 2.0, "speed_mps": 0.5}]
    heads = [sim.s[0, 0] for sim in fly("paper-a", faults, 25)]
    assert heads[-1] > heads[0] + 0.5 and heads[-1] == heads[-2]


def test_pool_exhausted_removes_every_relay_on_the_ground():
    sims = list(fly("paper-explore", [{"kind": "pool_exhausted", "at_s": 1.0}], 400))
    sim = sims[-1]
    assert np.all(sim.status[0] == GONE) and sim.launches[0] == 0
    assert np.all(np.isnan(sim.link_true_db()[0, 1:]))
    assert sim.neighbours[0, 0, BACK] == sim.n_slots - 1  # head talks straight to the base


def test_reset_ends_every_fault():
    scn = load_scenario("paper-a").with_overrides(
        faults=[{"kind": "relay_loss", "relay": 2, "at_s": 0.2},
                {"kind": "link_blackout", "relay": 1, "at_s": 0.0, "duration_s": 100}])
    sim = ChainSim(scn, 1, dynamics="centerline")
    sim.reset(0)
    for _ in range(3):
        sim.step(np.zeros((1, 3)))
    assert sim.status[0, 1] == GONE and sim.blackout[0, 1]
    sim.reset(0)
    assert not (sim.status == GONE).any() and not sim.blackout.any()
    assert sim.neighbours[0, 1, FRONT] == 0


def test_no_faults_no_injector():
    assert ChainSim(load_scenario("paper-a"), 1).faults is None


def test_every_kind_has_a_scenario_and_its_metrics():
    names = fault_scenario_names()
    assert [load_scenario(n).faults[0].kind for n in names] == list(FAULT_KINDS)
    scn = load_scenario("faults-relay_loss").with_overrides(duration_s=160)
    batch = run_batch(scn, "uchain-k", [0, 1])
    m = [fault_metrics(tr, batch.member_blackout[k], scn.faults[0]) for k, tr in enumerate(batch.traces)]
    assert all(r["relays_lost"] >= 1 for r in m)
    assert all(r["connected_fraction"] < 1.0 for r in m)  # the gap across the turn breaks the chain
    assert all(r["worst_bottleneck_db"] > scn.radio.rssi_lost_db for r in m)
