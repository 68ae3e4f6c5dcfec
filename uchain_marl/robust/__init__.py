"""Robustness: the fault table (``uchain faults``), the packet-loss and noise sweeps
(benchmarks/sweeps.py) and long flights (benchmarks/long_flight.py). Faults
themselves live in :mod:`uchain_marl.sim.faults`."""
