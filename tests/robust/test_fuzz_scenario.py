"""Fuzz the scenario loader: whatever it is given, it returns a Scenario or raises
the documented ScenarioError, nothing else (no TypeError, KeyError, numpy error).

Three generators: arbitrary JSON values, valid presets with one field replaced
by an arbitrary value, and arbitrary text written to a file. A scenario that
loads must also build its tunnel and reset a ChainSim (a procedural recipe is
only drawn there)."""

import json
import os

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.scenario import (
    HEAD_KEYS,
    PROCEDURAL_KEYS,
    SCENARIO_KEYS,
    TUNNEL_KEYS,
    ScenarioError,
    load_scenario,
    parse_scenario,
    preset_names,
)

#: examples per property; FUZZ_EXAMPLES=3000 for a longer hunt
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "300"))
KEYS = sorted(SCENARIO_KEYS | TUNNEL_KEYS | HEAD_KEYS | PROCEDURAL_KEYS | {"kind", "relay", "at_s"})

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.sampled_from(["static", "explore", "back_and_forth", "random", "base", "paper", "2d",
                     "relay_loss", "link_blackout"]),
)
json_values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.one_of(st.sampled_from(KEYS), st.text(max_size=6)), inner, max_size=6),
    ),
    max_leaves=20,
)
PRESETS = {name: load_scenario(name).raw for name in preset_names()}


def paths(node, prefix=()):
    """Every (path) into a JSON tree, the root excluded."""
    if isinstance(node, dict):
        items = node.items()
    elif isinstance(node, list):
        items = enumerate(node)
    else:
        return
    for key, child in items:
        yield prefix + (key,)
        yield from paths(child, prefix + (key,))


@st.composite
def mutated_presets(draw):
    data = json.loads(json.dumps(PRESETS[draw(st.sampled_from(sorted(PRESETS)))]))
    where = draw(st.sampled_from(list(paths(data))))
    node = data
    for key in where[:-1]:
        node = node[key]
    if draw(st.booleans()):
        node[where[-1]] = draw(json_values)
    elif isinstance(node, dict):
        del node[where[-1]]
    else:
        node.pop(where[-1])
    return data


def load_or_scenario_error(data):
    try:
        scn = parse_scenario(data, "fuzz.json")
    except ScenarioError:
        return
    try:
        sim = ChainSim(scn, 1, dynamics="centerline")
        sim.reset(0)
        sim.step(np.zeros((1, scn.relays)))
    except ScenarioError:
        return


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(json_values)
def test_arbitrary_json(data):
    load_or_scenario_error(data)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_presets())
def test_presets_with_one_field_replaced(data):
    load_or_scenario_error(data)


@settings(max_examples=EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.one_of(st.text(max_size=200), st.binary(max_size=200).map(lambda b: b.decode("latin-1"))))
def test_arbitrary_file_text(tmp_path, text):
    path = tmp_path / "fuzz.json"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        load_scenario(path)
    except ScenarioError:
        pass
