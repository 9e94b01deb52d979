"""The per-axis constant-velocity filter against filterpy's general Kalman filter on the same model."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from flightstack.core.cv_kalman import CvKalman

SIG, VEL_VAR, ACC_VAR = 0.0005, 4.0, 64.0


def general_filter(z0: np.ndarray) -> KalmanFilter:
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.x = np.array([z0[0], 0.0, z0[1], 0.0, z0[2], 0.0])
    kf.H = np.zeros((3, 6))
    kf.H[0, 0] = kf.H[1, 2] = kf.H[2, 4] = 1.0
    kf.R = np.eye(3) * SIG ** 2
    kf.P = np.diag([SIG ** 2, VEL_VAR] * 3)
    return kf


@pytest.mark.parametrize("seed", [0, 1])
def test_the_closed_form_is_the_general_filter(seed):
    """Variable intervals (jitter, dropouts, a 240 Hz step), a moving and turning body: state and
    covariance agree with filterpy's 6-state filter (F and Q from filterpy's own white-noise model)
    to rounding, every sample."""
    rng = np.random.default_rng(seed)
    z0 = np.array([2.0, -0.3, 3.15])
    ref, cv = general_filter(z0), CvKalman(z0, SIG ** 2, VEL_VAR, ACC_VAR)
    t = 0.0
    for k in range(2000):
        dt = rng.choice([0.01, 0.02, 1 / 240, 0.0371]) + 1e-9 * rng.standard_normal()
        t += dt
        z = z0 + np.array([2.0 * t, 0.5 * np.sin(3 * t), -0.2 * t * t]) + SIG * rng.standard_normal(3)
        F = np.kron(np.eye(3), np.array([[1.0, dt], [0.0, 1.0]]))
        ref.predict(F=F, Q=Q_discrete_white_noise(dim=2, dt=dt, var=ACC_VAR, block_size=3))
        cv.predict(dt)
        np.testing.assert_allclose(cv.x, ref.x, rtol=1e-9, atol=1e-12)
        assert cv.predicted_distance(z) == pytest.approx(float(np.linalg.norm(z - ref.x[[0, 2, 4]])), rel=1e-9, abs=1e-12)
        ref.update(z)
        cv.update(tuple(z))
        np.testing.assert_allclose(cv.x, ref.x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(cv.P, ref.P, rtol=1e-7, atol=1e-18)


def test_restore_takes_back_a_predict():
    cv = CvKalman((1.0, 2.0, 3.0), SIG ** 2, VEL_VAR, ACC_VAR)
    for k in range(1, 5):  # moving at 1 m/s in x
        cv.predict(0.01)
        cv.update((1.0 + 0.01 * k, 2.0, 3.0))
    before = (cv.x.tobytes(), cv.P.tobytes())
    cv.save()
    cv.predict(0.05)
    assert cv.x.tobytes() != before[0] and cv.P.tobytes() != before[1]
    cv.restore()
    assert (cv.x.tobytes(), cv.P.tobytes()) == before
