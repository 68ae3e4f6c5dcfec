"""Batched 1-D Kalman filter of link RSSI (paper Eq. 16-19).

Model: ``r_k = r_(k-1) + A u_k + e``, ``z_k = r_k + d`` with ``e ~ N(0, Q)`` and
``d ~ N(0, R)``. ``u_k`` is the separation speed of the link (front drone's
ground speed minus back drone's, m/s), so ``A u_k dt`` is the RSSI change the
motion predicts; ``A`` is in dB per metre of separation.

Every array has the same shape (any batch shape); ``initialised`` marks filters
that have seen their first measurement. A filter that has not is initialised by
its first measurement with variance ``p0``; a missing measurement (lost packet)
means predict only.
"""

from __future__ import annotations

import numpy as np


def kalman_step(
    estimate_db: np.ndarray,
    variance_db2: np.ndarray,
    initialised: np.ndarray,
    measurement_db: np.ndarray,
    received: np.ndarray,
    separation_speed_mps: np.ndarray,
    a_db_per_m: float,
    dt_s: float,
    q_db2: float,
    r_db2: float,
    p0_db2: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One predict (+ update where a packet arrived) step; returns new arrays."""
    predicted = estimate_db + a_db_per_m * separation_speed_mps * dt_s
    predicted_var = variance_db2 + q_db2
    gain = predicted_var / (predicted_var + r_db2)
    updated = predicted + gain * (measurement_db - predicted)
    updated_var = (1.0 - gain) * predicted_var
    fresh = received & ~initialised
    new_estimate = np.where(received, updated, predicted)
    new_variance = np.where(received, updated_var, predicted_var)
    new_estimate = np.where(fresh, measurement_db, new_estimate)
    new_variance = np.where(fresh, p0_db2, new_variance)
    # filters never initialised stay empty (estimate meaningless, kept at 0)
    new_initialised = initialised | received
    new_estimate = np.where(new_initialised, new_estimate, 0.0)
    new_variance = np.where(new_initialised, new_variance, p0_db2)
    return new_estimate, new_variance, new_initialised
