"""The Kalman tuning records a scenario's seeds in one batch: each seed's filter inputs are
those it records alone."""

import numpy as np

from uchain_marl.eval.tuning import record_runs, replay_errors
from uchain_marl.sim.scenario import load_scenario


def test_a_batch_records_each_seed_as_alone():
    scn = load_scenario("paper-explore").with_overrides(duration_s=12, dynamics="centerline")
    batch = record_runs((scn, "uchain-k", (3, 8)))
    assert len(batch) == 2
    for seed, run in zip((3, 8), batch, strict=True):
        alone = record_runs((scn, "uchain-k", (seed,)))[0]
        assert run.keys() == alone.keys()
        for key, value in run.items():
            if isinstance(value, np.ndarray):
                assert value.shape == (scn.n_steps,) + value.shape[1:]
                assert np.array_equal(value, alone[key], equal_nan=True), key
            else:
                assert value == alone[key], key
    # the recorded inputs replay: the preset's own filter scores a finite error
    preset = batch[0]["preset"]
    sse, count = replay_errors(batch[0], *(np.array([preset[k]]) for k in
                                           ("kalman_a_db_per_m", "kalman_q_db2", "kalman_r_db2",
                                            "kalman_p0_db2")))
    assert count > 0 and np.isfinite(sse).all()
