"""Fuzz the command line (uchain_marl.robust.fuzz): hostile scenario files with faults, policy
files, training configs and flags, each through main() in-process, must end with exit code 0,
or 2 and one error line; never a traceback. A bounded number of cases per class here (the
whole file stays well under a minute on two cores); benchmarks/fuzz.py --examples N runs more."""

import os
from datetime import timedelta

import pytest
from hypothesis import HealthCheck, given, settings

from uchain_marl.robust.fuzz import CLASSES, STRATEGIES, CaseRunner

#: cases per class; FUZZ_CLI_EXAMPLES=1000 for a longer hunt
EXAMPLES = {"scenario": 80, "policy": 60, "config": 30, "flags": 30}
SCALE = float(os.environ.get("FUZZ_CLI_EXAMPLES", "0")) or None
#: the most one case may take
CASE_DEADLINE = timedelta(seconds=10)


@pytest.fixture(scope="module")
def runner(tmp_path_factory):
    """The case runner, with the working folder inside its temporary folder (a relative path
    in a case lands there)."""
    folder = tmp_path_factory.mktemp("fuzz")
    before = os.getcwd()
    os.chdir(folder)
    yield CaseRunner(folder)
    os.chdir(before)


@pytest.mark.parametrize("kind", CLASSES)
def test_hostile_input_gets_exit_0_or_2_and_one_line(runner, kind):
    codes = set()

    @settings(max_examples=int(SCALE or EXAMPLES[kind]), deadline=CASE_DEADLINE, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(STRATEGIES[kind])
    def case(value):
        codes.add(getattr(runner, kind)(value).code)

    case()
    assert codes <= {0, 2} and 2 in codes
