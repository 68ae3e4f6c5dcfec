"""The batched link Kalman filter against filterpy's reference KalmanFilter."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from uchain_marl.sim.kalman import kalman_step


def _reference_filter(a_db_per_m: float, dt_s: float, q: float, r: float) -> KalmanFilter:
    kf = KalmanFilter(dim_x=1, dim_z=1, dim_u=1)
    kf.F = np.array([[1.0]])
    kf.B = np.array([[a_db_per_m * dt_s]])
    kf.H = np.array([[1.0]])
    kf.Q = np.array([[q]])
    kf.R = np.array([[r]])
    return kf


@pytest.mark.parametrize(
    ("a_db_per_m", "dt_s", "q", "r", "p0", "loss"),
    [(1.5, 0.2, 0.1, 3.0, 0.1, 0.2), (3.0, 0.1, 0.5, 5.0, 5.0, 0.5), (0.0, 0.2, 0.01, 1.0, 2.0, 0.05)],
    ids=["paper", "firmware", "no-input"],
)
def test_batched_filter_matches_filterpy_step_by_step(a_db_per_m, dt_s, q, r, p0, loss):
    rng = np.random.default_rng(7)
    n_filters, n_steps = 24, 120
    # a random walk of true RSSI, noisy measurements, lost packets (the first steps of some
    # filters too, so initialisation happens at different steps) and varying separation speed
    measurement = 55.0 + np.cumsum(rng.normal(0, 1.0, (n_steps, n_filters)), axis=0)
    measurement += rng.normal(0, np.sqrt(r), measurement.shape)
    received = rng.random((n_steps, n_filters)) >= loss
    received[:10, :6] = False
    speed = rng.uniform(-0.6, 0.6, (n_steps, n_filters))

    est = np.zeros(n_filters)
    var = np.full(n_filters, p0)
    init = np.zeros(n_filters, dtype=bool)
    refs = [_reference_filter(a_db_per_m, dt_s, q, r) for _ in range(n_filters)]
    ref_started = [False] * n_filters
    for step in range(n_steps):
        est, var, init = kalman_step(est, var, init, measurement[step], received[step], speed[step],
                                     a_db_per_m, dt_s, q, r, p0)
        for k, kf in enumerate(refs):
            if not ref_started[k]:
                if received[step, k]:
                    kf.x = np.array([[measurement[step, k]]])
                    kf.P = np.array([[p0]])
                    ref_started[k] = True
                continue
            kf.predict(u=np.array([[speed[step, k]]]))
            if received[step, k]:
                kf.update(np.array([[measurement[step, k]]]))
        assert init.tolist() == ref_started
        started = np.flatnonzero(init)
        ref_x = np.array([refs[k].x[0, 0] for k in started])
        ref_p = np.array([refs[k].P[0, 0] for k in started])
        np.testing.assert_allclose(est[started], ref_x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(var[started], ref_p, rtol=0, atol=1e-9)
    assert init.all()


def test_any_batch_shape_and_no_measurement_means_empty_filter():
    shape = (3, 4, 2)
    est, var, init = kalman_step(np.zeros(shape), np.full(shape, 0.1), np.zeros(shape, bool),
                                 np.full(shape, 50.0), np.zeros(shape, bool), np.ones(shape),
                                 1.5, 0.2, 0.1, 3.0, 0.1)
    assert est.shape == var.shape == init.shape == shape
    assert not init.any()
    np.testing.assert_array_equal(est, 0.0)
    np.testing.assert_array_equal(var, 0.1)


def test_lost_packet_predicts_with_the_separation_speed():
    est, var, init = kalman_step(np.array([50.0]), np.array([1.0]), np.array([True]),
                                 np.array([0.0]), np.array([False]), np.array([0.25]),
                                 2.0, 0.2, 0.1, 3.0, 0.1)
    # moving apart at 0.25 m/s for 0.2 s at 2 dB/m: +0.1 dB; variance grows by Q
    np.testing.assert_allclose(est, [50.1])
    np.testing.assert_allclose(var, [1.1])
    assert init.all()
