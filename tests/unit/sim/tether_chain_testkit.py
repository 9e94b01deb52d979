"""What the solver-level tether tests share (``test_tether_physics.py``,
``test_tether_self_contact.py``): the nominal chain's constants, points at exact chord lengths
along a curve, the cord's energy, and ``tether_chain.chain_step``'s arguments packed."""

from __future__ import annotations

from typing import Callable

import numpy as np

G = 9.81
DT = 1.0 / 240.0
SEG = 0.02
EA = 5000.0  # N, the config's axial stiffness
BAR_R = 0.01
CORD_R = 0.004
WEIGHT_R = 0.01
AXIS = np.array([0.0, 1.0, 0.0])


def chord_points(curve: Callable[[float], np.ndarray], seg: float, n: int | None = None,
                 s_max: float | None = None) -> np.ndarray:
    """Points along ``curve(s)`` (s the arc length) with consecutive chords exactly ``seg``
    (bisection on s): ``n`` + 1 of them, or as many as fit within ``s_max``."""
    pts = [curve(0.0)]
    s = 0.0
    while n is None or len(pts) <= n:
        lo, hi = s, s + 2.0 * seg
        if s_max is not None and hi > s_max:
            break
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if np.linalg.norm(curve(mid) - pts[-1]) < seg:
                lo = mid
            else:
                hi = mid
        s = 0.5 * (lo + hi)
        pts.append(curve(s))
    return np.array(pts)


def polyline_points(way: list[tuple[float, float, float]], seg: float) -> np.ndarray:
    """``chord_points`` along the polyline ``way``, as many as fit."""
    w = np.array(way, dtype=float)
    lens = np.linalg.norm(np.diff(w, axis=0), axis=1)
    cum = np.concatenate(([0.0], np.cumsum(lens)))

    def at(s: float) -> np.ndarray:
        i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(lens) - 1)
        return w[i] + (w[i + 1] - w[i]) * (s - cum[i]) / lens[i]

    return chord_points(at, seg, s_max=float(cum[-1]))


def cord_energy(x: np.ndarray, v: np.ndarray, inv_m: np.ndarray) -> float:
    """Kinetic plus potential energy of the nodes after the attach point (J)."""
    m = 1.0 / inv_m[1:]
    return float(np.sum(0.5 * m * np.sum(v[1:] ** 2, axis=1) + m * G * x[1:, 2]))


def step_args(x, v, inv_m, stuck, tension, out, a0, a1, *, m_drone: float = 1e12,
              bar_c=(0.0, 0.0, 2.7), mu: float = 0.3, mu_kin: float = 0.3, damp: float = 0.0,
              static: int = 1) -> tuple:
    """``chain_step``'s arguments up to the damping for the nominal chain: 10 substeps, 2 Newton
    steps, the cord's radius on every node but the weight, no drag, a level drone with no
    inertia about the attach point, a bar of ``BAR_R`` along y through ``bar_c``, no drone box."""
    rad = np.full(len(x), CORD_R)
    rad[-1] = WEIGHT_R
    return (x, v, inv_m, rad, np.zeros(len(x)), stuck, tension, SEG, SEG / EA, 10, 2, DT, G, a0, a1, m_drone,
            np.zeros((3, 3)), np.zeros(3), np.asarray(bar_c, dtype=float), AXIS, BAR_R, 1.0, mu, 0.5, static, out,
            np.eye(3), np.zeros(3), 0, mu_kin, damp)
