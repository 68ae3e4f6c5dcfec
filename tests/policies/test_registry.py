"""The policy registry: every name makes its policy, learned policies load on first use."""

import subprocess
import sys

import pytest

from uchain_marl.policies.base import Policy
from uchain_marl.policies.registry import POLICIES, PolicyError, make_policy, policy_names


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_every_registered_name_makes_its_policy(name):
    policy = make_policy(name)
    assert isinstance(policy, Policy)
    assert policy.name == name
    assert policy_names()[name] == POLICIES[name].description


def test_listing_names_imports_no_learned_policy_module():
    code = ("import sys; from uchain_marl.policies.registry import policy_names; policy_names(); "
            "print('uchain_marl.policies.learned' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_an_unknown_name_suggests_the_closest():
    with pytest.raises(PolicyError, match="did you mean 'uchain-k'"):
        make_policy("uchain-kk")
