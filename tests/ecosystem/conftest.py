"""Ray, when a test starts it, listens on loopback only: its environment is set before any import."""

import os

from uchain_marl.eval.ray_exec import LOOPBACK_ENV

for _key, _value in LOOPBACK_ENV.items():
    os.environ.setdefault(_key, _value)
