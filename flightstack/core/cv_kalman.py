"""The constant-velocity Kalman filter of a mocap body, per axis in closed form. Pure.

Why not a general matrix filter (``filterpy.kalman.KalmanFilter``, which this replaced): the model
is three independent axes. The state ``[x, vx, y, vy, z, vz]``, F, Q (white-noise acceleration), H
(position only) and R (isotropic) are all block diagonal per axis, and so the covariance stays
block diagonal from a diagonal start: each axis is a 2-state filter with a scalar innovation, whose
predict and update are a dozen float operations. The general 6x6 filter spent them in about twenty
numpy calls (34 us per sample measured beside this one's few, three bodies at 100 Hz on the
onboard loop) and its import pulled ``scipy.stats`` (0.8 s of start-up). Plain Python floats also
make the result the same on every machine (no BLAS kernel choice, no fused multiply-add).

The update is Joseph's form, ``P = (I - K H) P (I - K H)^T + K R K^T``, as filterpy's, so the
covariance stays symmetric and positive whatever the rounding. ``tests/unit/flightstack`` checks
this filter against filterpy's general one on the same samples.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["CvKalman"]


class CvKalman:
    """Position and velocity of one body from position fixes; ``predict(dt)`` then ``update(z)``.

    Per axis i: position ``pos[i]``, velocity ``vel[i]`` and the 2x2 covariance
    ``[[p00, p01], [p01, p11]]``. ``save()``/``restore()`` take back a predict (a rejected sample
    must not move the filter)."""

    __slots__ = ("pos", "vel", "p00", "p01", "p11", "meas_var", "accel_var", "_saved")

    def __init__(self, z: Sequence[float], meas_var: float, vel_var: float, accel_var: float) -> None:
        self.pos = [float(z[0]), float(z[1]), float(z[2])]
        self.vel = [0.0, 0.0, 0.0]
        self.p00 = [meas_var] * 3
        self.p01 = [0.0] * 3
        self.p11 = [vel_var] * 3
        self.meas_var = meas_var
        self.accel_var = accel_var
        self._saved: tuple | None = None

    def predict(self, dt: float) -> None:
        """x <- F x, P <- F P F^T + Q, with F = [[1, dt], [0, 1]] and Q the white-noise
        acceleration's ``var * [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]`` per axis."""
        d2 = dt * dt
        q00, q01, q11 = 0.25 * d2 * d2 * self.accel_var, 0.5 * d2 * dt * self.accel_var, d2 * self.accel_var
        pos, vel, p00, p01, p11 = self.pos, self.vel, self.p00, self.p01, self.p11
        for i in (0, 1, 2):
            pos[i] += dt * vel[i]
            a01 = p01[i] + dt * p11[i]
            p00[i] = p00[i] + dt * p01[i] + dt * a01 + q00
            p01[i] = a01 + q01
            p11[i] += q11

    def update(self, z: Sequence[float]) -> None:
        """One position fix: gain K = P H^T / (H P H^T + r), then Joseph's covariance update."""
        r = self.meas_var
        pos, vel, p00, p01, p11 = self.pos, self.vel, self.p00, self.p01, self.p11
        for i in (0, 1, 2):
            a, b, c = p00[i], p01[i], p11[i]
            s = a + r
            k0, k1 = a / s, b / s
            y = z[i] - pos[i]
            pos[i] += k0 * y
            vel[i] += k1 * y
            m = 1.0 - k0
            p00[i] = m * m * a + k0 * k0 * r
            p01[i] = m * (b - k1 * a) + k0 * k1 * r
            p11[i] = c - 2.0 * k1 * b + k1 * k1 * a + k1 * k1 * r

    def predicted_distance(self, z: Sequence[float]) -> float:
        """Distance of a fix from the current (predicted) position."""
        pos = self.pos
        return ((z[0] - pos[0]) ** 2 + (z[1] - pos[1]) ** 2 + (z[2] - pos[2]) ** 2) ** 0.5

    def save(self) -> None:
        self._saved = (self.pos[:], self.vel[:], self.p00[:], self.p01[:], self.p11[:])

    def restore(self) -> None:
        if self._saved is not None:
            self.pos, self.vel, self.p00, self.p01, self.p11 = self._saved
            self._saved = None

    # ---------------------------------------------------------------- the 6-state view
    @property
    def x(self) -> np.ndarray:
        """The state as the general filter holds it, ``[x, vx, y, vy, z, vz]`` (tests, logs)."""
        return np.array([self.pos[0], self.vel[0], self.pos[1], self.vel[1], self.pos[2], self.vel[2]])

    @property
    def P(self) -> np.ndarray:
        """The 6x6 covariance (block diagonal), in the order of ``x``."""
        P = np.zeros((6, 6))
        for i in (0, 1, 2):
            j = 2 * i
            P[j, j], P[j, j + 1], P[j + 1, j], P[j + 1, j + 1] = self.p00[i], self.p01[i], self.p01[i], self.p11[i]
        return P
