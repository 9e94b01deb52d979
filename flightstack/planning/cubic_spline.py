"""The optimiser's geometric path: a cubic spline through the waypoints, in numpy alone.

Why not ``scipy.interpolate.CubicSpline``: importing ``scipy.interpolate`` pulls in most of scipy
(special, optimize, sparse, linalg: about 0.6 s and its share of memory on a 2-core machine,
the largest part of the flight stack's start-up), for one spline of 20 or so waypoints per plan.

This is the same computation as scipy's (1.17) for the two end conditions the optimiser uses,
operation for operation, so the numbers are the same to the last bit (tested against scipy's on
random and policy paths, ``tests/unit/flightstack/test_cubic_spline.py``):

* ``CubicSpline.__init__``: the tridiagonal system for the first derivatives at the knots, with
  the ``not-a-knot`` or ``natural`` rows at the ends, and the Hermite coefficients from them
  (``CubicHermiteSpline``);
* ``scipy.linalg.solve_banded((1, 1), ...)``, which hands a tridiagonal system to LAPACK's
  ``dgtsv`` (Gaussian elimination with partial pivoting, then the back substitution), written
  out here row by row as LAPACK's reference code does it, each row a vector over the columns;
* ``PPoly.__call__``: the knot interval of each point, closed on the right at the last knot and
  extrapolated beyond the ends, and the local polynomial summed from the constant term up with
  the derivative's factorial prefactor (``_ppoly.evaluate_poly1``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["CubicSpline"]

BC_TYPES = ("not-a-knot", "natural")


def _gtsv(dl: np.ndarray, d: np.ndarray, du: np.ndarray, b: np.ndarray) -> np.ndarray:
    """LAPACK ``dgtsv`` (reference implementation, more than two right-hand sides): solve the
    tridiagonal system with sub-diagonal ``dl`` (n-1), diagonal ``d`` (n) and super-diagonal ``du``
    (n-1) for the rows of ``b`` (n, k). The arrays are worked on in place, as LAPACK does."""
    n = d.shape[0]
    dl = [float(v) for v in dl]
    d = [float(v) for v in d]
    du = [float(v) for v in du]
    rows = [b[i].copy() for i in range(n)]
    for i in range(n - 1):
        if abs(d[i]) >= abs(dl[i]):
            if d[i] == 0.0:
                raise np.linalg.LinAlgError("singular matrix")
            fact = dl[i] / d[i]
            d[i + 1] = d[i + 1] - fact * du[i]
            rows[i + 1] = rows[i + 1] - fact * rows[i]
            if i < n - 2:
                dl[i] = 0.0
        else:
            fact = d[i] / dl[i]
            d[i] = dl[i]
            temp = d[i + 1]
            d[i + 1] = du[i] - fact * temp
            if i < n - 2:
                dl[i] = du[i + 1]
                du[i + 1] = -fact * dl[i]
            du[i] = temp
            temp_row = rows[i]
            rows[i] = rows[i + 1]
            rows[i + 1] = temp_row - fact * rows[i + 1]
    if d[n - 1] == 0.0:
        raise np.linalg.LinAlgError("singular matrix")
    rows[n - 1] = rows[n - 1] / d[n - 1]
    if n > 1:
        rows[n - 2] = (rows[n - 2] - du[n - 2] * rows[n - 1]) / d[n - 2]
    for i in range(n - 3, -1, -1):
        rows[i] = (rows[i] - du[i] * rows[i + 1] - dl[i] * rows[i + 2]) / d[i]
    return np.array(rows)


class CubicSpline:
    """``scipy.interpolate.CubicSpline(x, y, bc_type=...)`` for 1-D increasing ``x``, ``y`` of
    shape (n, k) along axis 0, ``bc_type`` ``not-a-knot`` (n > 3) or ``natural``, extrapolating;
    call it as ``spline(u)``, ``spline(u, 1)``, ``spline(u, 2)``."""

    def __init__(self, x, y, bc_type: str = "not-a-knot") -> None:
        if bc_type not in BC_TYPES:
            raise ValueError(f"bc_type {bc_type!r}: one of {', '.join(BC_TYPES)}")
        x = np.asarray(x).astype(np.float64)
        y = np.asarray(y).astype(np.float64, copy=False)
        if x.ndim != 1 or x.shape[0] < 2 or y.ndim != 2 or y.shape[0] != x.shape[0]:
            raise ValueError(f"x must be (n,) with n >= 2 and y (n, k): got {x.shape} and {y.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError("x and y must contain only finite values")
        dx = np.diff(x)
        if np.any(dx <= 0):
            raise ValueError("x must be strictly increasing")
        n = len(x)
        if bc_type == "not-a-knot" and n <= 3:
            raise ValueError("not-a-knot needs more than three points here (scipy solves n = 3 otherwise)")
        dxr = dx.reshape([dx.shape[0], 1])
        slope = np.diff(y, axis=0) / dxr
        A = np.zeros((3, n))  # banded: A[0] the upper diagonal (from column 1), A[1] the diagonal, A[2] the lower
        b = np.empty((n,) + y.shape[1:], dtype=y.dtype)
        A[1, 1:-1] = 2 * (dx[:-1] + dx[1:])
        A[0, 2:] = dx[:-1]
        A[-1, :-2] = dx[1:]
        b[1:-1] = 3 * (dxr[1:] * slope[:-1] + dxr[:-1] * slope[1:])
        if bc_type == "not-a-knot":
            A[1, 0] = dx[1]
            A[0, 1] = x[2] - x[0]
            d = x[2] - x[0]
            b[0] = ((dxr[0] + 2 * d) * dxr[1] * slope[0] + dxr[0] ** 2 * slope[1]) / d
            A[1, -1] = dx[-2]
            A[-1, -2] = x[-1] - x[-3]
            d = x[-1] - x[-3]
            b[-1] = ((dxr[-1] ** 2 * slope[-2] + (2 * d + dxr[-1]) * dxr[-2] * slope[-1]) / d)
        else:  # natural: the second derivative 0 at both ends (scipy's (2, 0.0) condition)
            zero = np.zeros(y.shape[1:])
            A[1, 0] = 2 * dx[0]
            A[0, 1] = dx[0]
            b[0] = -0.5 * zero * dx[0] ** 2 + 3 * (y[1] - y[0])
            A[1, -1] = 2 * dx[-1]
            A[-1, -2] = dx[-1]
            b[-1] = 0.5 * zero * dx[-1] ** 2 + 3 * (y[-1] - y[-2])
        s = _gtsv(A[2, :-1], A[1, :], A[0, 1:], b)
        # CubicHermiteSpline's coefficients, highest power first
        t = (s[:-1] + s[1:] - 2 * slope) / dxr
        self.c = np.stack((t / dxr, (slope - s[:-1]) / dxr - t, s[:-1], y[:-1]))
        self.x = x

    def __call__(self, u, nu: int = 0) -> np.ndarray:
        """The spline (``nu`` 0) or its ``nu``-th derivative at the points ``u`` (m,): (m, k)."""
        u = np.asarray(u, dtype=np.float64)
        x, c = self.x, self.c
        i = np.clip(np.searchsorted(x, u, side="right") - 1, 0, len(x) - 2)
        s = (u - x[i])[:, None]
        k = c.shape[0]
        res = np.zeros((u.shape[0], c.shape[2]))
        z = np.ones_like(s)
        for kp in range(k):
            if kp < nu:
                continue
            prefactor = 1.0
            for j in range(kp, kp - nu, -1):
                prefactor *= j
            res = res + c[k - kp - 1][i] * z * prefactor
            if kp < k - 1 and kp >= nu:
                z = z * s
        return res
