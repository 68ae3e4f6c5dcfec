"""The batched rollout: environment k of a batch flies exactly the episode its seed flies
alone, on every kind of scenario and dynamics, for stateless and stateful policies."""

import numpy as np
import pytest

from uchain_marl.rollout import rollout
from uchain_marl.runner import run_episode
from uchain_marl.sim.scenario import load_scenario
from uchain_marl.trace import TRACE_ARRAYS

#: short versions: a static head from a random start, an exploring head, a procedural map
CASES = {
    "paper-a": {"duration_s": 10},
    "paper-explore": {"duration_s": 24},
    "random": {"duration_s": 30},
}
SEEDS = [6, 1, 13]


def assert_bit_identical(a, b):
    assert set(a.arrays) == set(b.arrays) == set(TRACE_ARRAYS)
    for key in TRACE_ARRAYS:
        x, y = a[key], b[key]
        assert x.dtype == y.dtype and x.shape == y.shape, key
        assert np.array_equal(x.view(np.uint8), y.view(np.uint8)), key
    assert a.meta == b.meta


@pytest.mark.parametrize("dynamics", ["2d", "centerline"])
@pytest.mark.parametrize("name", sorted(CASES))
def test_each_environment_of_a_batch_flies_its_own_single_run(name, dynamics):
    scn = load_scenario(name).with_overrides(**CASES[name])
    # uchain-t0 keeps the last raw reading per relay: state shaped like the batch
    batch = rollout(scn, "uchain-t0", SEEDS, dynamics=dynamics)
    assert len(batch.traces) == len(SEEDS)
    for seed, trace in zip(SEEDS, batch.traces, strict=True):
        assert trace.meta["seed"] == seed
        assert_bit_identical(trace, run_episode(scn, "uchain-t0", seed=seed, dynamics=dynamics))


def test_a_network_policy_in_a_batch_acts_as_alone():
    scn = load_scenario("paper-explore").with_overrides(duration_s=20)
    batch = rollout(scn, "ppo", SEEDS[:2], dynamics="centerline")
    for seed, trace in zip(SEEDS[:2], batch.traces, strict=True):
        assert_bit_identical(trace, run_episode(scn, "ppo", seed=seed, dynamics="centerline"))


def test_procedural_maps_differ_per_environment():
    scn = load_scenario("random").with_overrides(duration_s=2)
    batch = rollout(scn, "uchain-k", [0, 1])
    assert batch.traces[0].meta["tunnel"] != batch.traces[1].meta["tunnel"]


def test_observer_sees_every_step_and_nothing_is_kept_unrecorded():
    scn = load_scenario("paper-a").with_overrides(duration_s=4)
    steps = []
    flown = rollout(scn, "uchain-k", [0, 1], record=False,
                    on_step=lambda sim, result: steps.append(result.bottleneck_db.shape))
    assert flown.traces == [] and steps == [(2,)] * scn.n_steps
    assert np.array_equal(flown.sim.step_count, [scn.n_steps] * 2)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"seeds": []}, "seeds"),
    ({"seeds": [0, 1], "packet_loss": [0.1]}, "packet_loss"),
    ({"seeds": [0], "noise_var_db2": [float("nan")]}, "noise_var_db2"),
    ({"seeds": [0], "packet_loss": [1.5]}, "packet_loss"),
])
def test_bad_arguments_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        rollout("paper-a", "uchain-k", **kwargs)
