"""Fuzz the scenario loader: whatever it is given, it returns a Scenario or raises
the documented ScenarioError, nothing else (no TypeError, KeyError, numpy error).

Three generators: arbitrary JSON values, presets with one field replaced (or removed)
or hostile faults added (uchain_marl.robust.fuzz's strategies, which the command-line
fuzz of tests/robust/test_fuzz_cli.py also draws from), and arbitrary text written to a
file. A scenario that loads must also build its tunnel and reset and step a ChainSim (a
procedural recipe is only drawn there)."""

import os

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uchain_marl.robust.fuzz import json_values, scenario_documents
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.scenario import ScenarioError, load_scenario, parse_scenario

#: examples per property; FUZZ_EXAMPLES=3000 for a longer hunt
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "200"))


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
@given(scenario_documents())
def test_presets_with_one_field_replaced_or_hostile_faults(data):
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
