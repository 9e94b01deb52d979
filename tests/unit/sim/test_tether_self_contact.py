"""The cord against itself and the weight against the cord (``[sim] tether_self_contact``), on the
solver directly (``tether_chain.chain_step``): a weight dropped onto a stretch of its own cord
stops on it, two crossing stretches do not pass through each other, neither makes energy, and
with the switch off the solver is the one without the contact, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from sim_px4_bridge.world.tether_chain import PARAMS, chain_step
from tether_chain_testkit import CORD_R, DT, SEG, WEIGHT_R, cord_energy, polyline_points, step_args

SKIP = 2  # what _build_chain packs for these radii and segments


def _step(x, v, inv_m, stuck, tension, out, a, self_contact=None):
    args = step_args(x, v, inv_m, stuck, tension, out, a, a)
    if self_contact is None:  # the solver's signature before the self-contact
        return chain_step(*args)
    return chain_step(*args, self_contact, SKIP)


def _chain(x):
    n = len(x) - 1
    inv_m = np.full(n + 1, n / 0.003)
    inv_m[n] = 1.0 / 0.010
    return np.zeros_like(x), inv_m, np.zeros(n + 1, np.int64), np.zeros(n), np.zeros((6, 3))


def _folded() -> np.ndarray:
    """A cord on the floor along +x from the attach point, rising 6 cm at its end and coming back
    over itself: the upper stretch and the weight at its end 6 cm above the lower stretch."""
    h = 0.06
    x = polyline_points([(0.0, 0.0, CORD_R), (0.3, 0.0, CORD_R), (0.3, 0.0, CORD_R + h), (0.02, 0.0, CORD_R + h)], SEG)
    x[:, 1] += 5.0  # far from the bar (its end at y = 1)
    return x


def _drop(self_contact):
    x = _folded()
    v, inv_m, stuck, tension, out = _chain(x)
    a = x[0].copy()
    e0 = cord_energy(x, v, inv_m)
    rise = 0.0
    for _ in range(240):
        _step(x, v, inv_m, stuck, tension, out, a, self_contact)
        rise = max(rise, cord_energy(x, v, inv_m) - e0)
    return x, v, rise


@pytest.mark.parametrize("contact", [0, 1])
def test_a_weight_dropped_onto_its_own_cord_stops_on_it(contact):
    x, v, rise = _drop(contact)
    n = len(x) - 1
    upper = [i for i in range(n) if x[i, 0] < 0.26 and i > n // 2]  # the returning stretch
    assert rise < 1e-6, rise  # never makes energy
    if contact:
        # at rest on the lower stretch: the weight's centre its radius plus the cord's above the
        # lower cord's centre (0.004 + 0.014), the upper cord two cord radii above it (measured:
        # 0.01793 and 0.01200 m)
        assert x[n, 2] == pytest.approx(CORD_R + WEIGHT_R + CORD_R, abs=5e-4)
        assert x[upper, 2].min() == pytest.approx(3 * CORD_R, abs=5e-4)
        assert np.abs(v[n]).max() < 0.02
    else:  # it passes through its cord to the floor
        assert x[n, 2] == pytest.approx(WEIGHT_R, abs=1e-6)
        assert x[upper, 2].min() == pytest.approx(CORD_R, abs=1e-6)


def _crossing_dz(x, lower, upper):
    """Where the two stretches cross seen from above, the upper one's height over the lower one's
    (m); None where they do not cross."""
    for i in range(len(lower) - 1):
        p, d = x[lower[i]], x[lower[i + 1]] - x[lower[i]]
        for j in range(len(upper) - 1):
            q, e = x[upper[j]], x[upper[j + 1]] - x[upper[j]]
            m = np.array([[d[0], -e[0]], [d[1], -e[1]]])
            if abs(np.linalg.det(m)) < 1e-12:
                continue
            s, t = np.linalg.solve(m, (q - p)[:2])
            if 0.0 <= s <= 1.0 and 0.0 <= t <= 1.0:
                return float((q + t * e)[2] - (p + s * d)[2])
    return None


def _crossing(self_contact, t_s=0.1):
    """A stretch along x and, 3 cm above it, a stretch of the same cord along y crossing it between
    two nodes, flung at each other at 1.5 m/s each. Returns the upper stretch's height over the
    lower one where they cross, at each step, and the energy's largest rise (J)."""
    x = polyline_points([(0.0, 0.0, 3.0), (0.2, 0.0, 3.0), (0.2, 0.0, 3.03), (0.2, 0.1, 3.03), (0.105, 0.1, 3.03),
                          (0.105, -0.12, 3.03)], SEG)
    x[:, 1] += 5.0
    v, inv_m, stuck, tension, out = _chain(x)
    lower = np.flatnonzero(x[:, 2] < 3.001)
    upper = np.flatnonzero((x[:, 2] > 3.029) & (np.abs(x[:, 0] - 0.105) < 1e-9))
    v[lower[1:], 2] = 1.5
    v[upper, 2] = -1.5
    a = x[0].copy()
    e0 = cord_energy(x, v, inv_m)
    rise, dz = 0.0, []
    for _ in range(int(round(t_s / DT))):
        _step(x, v, inv_m, stuck, tension, out, a, self_contact)
        rise = max(rise, cord_energy(x, v, inv_m) - e0)
        dz.append(_crossing_dz(x, lower, upper))
    return dz, rise


def test_two_crossing_stretches_of_cord_do_not_pass_through_each_other():
    on, rise_on = _crossing(1)
    off, rise_off = _crossing(0)
    assert all(d is not None for d in on + off)  # they cross, seen from above, the whole 0.1 s
    assert min(off) < -0.05  # without the contact they pass through
    # with it, the upper one stays on the lower one: never closer than two cord radii less 0.2 mm
    # (measured: 0.0080 to 0.0099 m after they meet)
    assert min(on) > 2 * CORD_R - 2e-4, on
    assert rise_on < 1e-6 and rise_off < 1e-6, (rise_on, rise_off)


def test_the_switch_selects_the_solver_and_off_is_its_default():
    """The solver's default (no switch argument) is the switch off, bit for bit; on, the folded
    cord's stretches push apart and the run differs (so the argument reaches the solve). That the
    solver with it off is the one before the self-contact existed is ``benchmarks/world_identity.py``'s
    check against an older tree."""
    runs = []
    for sc in (None, 0, 1):
        x = _folded()
        v, inv_m, stuck, tension, out = _chain(x)
        a = x[0].copy()
        t = [_step(x, v, inv_m, stuck, tension, out, a, sc) for _ in range(120)]
        runs.append((x.tobytes(), v.tobytes(), np.array(t).tobytes(), tension.tobytes(), out.tobytes()))
    assert runs[0] == runs[1]
    assert runs[2][0] != runs[1][0]


def test_the_switch_is_off_by_default_and_packed():
    from flightstack.core.config import CONFIG_DIR, load_config
    from sim_px4_bridge.world.perching_world import PerchingWorld

    cfg = load_config(CONFIG_DIR / "nominal.toml")
    assert cfg.sim.tether_self_contact is False
    with PerchingWorld(cfg, seed=0) as w:
        w.reset()
        assert w._chain_params[PARAMS.index("self_contact")] == 0.0
        assert w._chain_params[PARAMS.index("self_skip")] == SKIP
        assert w._chain_params[PARAMS.index("self_radius")] == 0.0  # the collision radius
    with PerchingWorld(cfg.replace(sim={"tether_self_contact": True}), seed=0) as w:
        w.reset()
        assert w._chain_params[PARAMS.index("self_contact")] == 1.0
