"""The chain's kinetic friction apart from the static one, and its internal axial damping, on the
solver directly (``tether_chain.chain_step``): a cord sliding over the bar slides faster with a
lower kinetic coefficient, a weight dropped on a slack cord rebounds less with damping, and
neither makes energy (kinetic plus potential never rises above its start)."""

from __future__ import annotations

import math

import numpy as np

from sim_px4_bridge.world.tether_chain import chain_step, tail_hold
from tether_chain_testkit import BAR_R, CORD_R, DT, G, SEG, WEIGHT_R, chord_points, cord_energy, step_args


def _energy(x, v, inv_m, m0, v0, z0) -> float:
    """The cord's and the weight's energy and a free attach point's of mass m0 (J)."""
    return cord_energy(x, v, inv_m) + 0.5 * m0 * float(v0 @ v0) + m0 * G * z0


def _step(x, v, inv_m, stuck, tension, out, a0, a1, m_drone, bar_c, mu, mu_kin, damp, static=1):
    return chain_step(*step_args(x, v, inv_m, stuck, tension, out, a0, a1, m_drone=m_drone, bar_c=bar_c, mu=mu,
                                 mu_kin=mu_kin, damp=damp, static=static))


def _slide(mu_kin: float, t_s: float = 0.2):
    """A 0.4 m cord over the bar (a half turn), a 2 g end on the -x side (node 0, free: a light
    'drone' integrated as the world integrates the drone) and the 10 g weight on the +x side,
    sliding under kinetic friction alone (``static_friction`` 0: the capstan hold, which keeps
    the static coefficient, is what a sliding wrap has left behind). Returns the weight's drop (m)
    after ``t_s`` and the largest rise of the energy over its start (J)."""
    rc = BAR_R + CORD_R
    n = 20
    leg0 = 0.16

    def curve(s):
        if s < leg0:  # up the -x side
            return np.array([-rc, 0.0, -leg0 + s])
        s -= leg0
        if s < math.pi * rc:  # over the top
            a = s / rc
            return np.array([-rc * math.cos(a), 0.0, rc * math.sin(a)])
        s -= math.pi * rc
        return np.array([rc, 0.0, -s])

    bar_c = np.array([0.0, 0.0, 3.0])  # well above the floor
    x = chord_points(curve, SEG, n=n) + bar_c
    v = np.zeros_like(x)
    inv_m = np.full(n + 1, n / 0.003)
    inv_m[n] = 1.0 / 0.010
    m0 = 0.002
    p, u = x[0].copy(), np.zeros(3)
    stuck, tension, out = np.zeros(n + 1, np.int64), np.zeros(n), np.zeros((6, 3))
    e0 = _energy(x, v, inv_m, m0, u, p[2])
    z_start = x[n, 2]
    rise = 0.0
    for _ in range(int(round(t_s / DT))):
        up = u - np.array([0.0, 0.0, G * DT])
        a1 = p + up * DT
        _step(x, v, inv_m, stuck, tension, out, p, a1, m0, bar_c, 0.3, mu_kin, 0.0, static=0)
        p = a1 + out[0]
        u = up + out[2]
        rise = max(rise, _energy(x, v, inv_m, m0, u, p[2]) - e0)
    return z_start - x[n, 2], rise


def test_a_lower_kinetic_friction_slides_a_loaded_wrap_faster():
    drops = {}
    for ratio in (1.0, 0.5, 0.0):
        drop, rise = _slide(0.3 * ratio)
        drops[ratio] = drop
        assert rise < 1e-4, (ratio, rise)  # friction takes energy out, never puts it in
    assert drops[1.0] > 0.01  # it slides with one coefficient too
    assert drops[0.5] > 1.5 * drops[1.0], drops  # measured: 0.025, 0.064, 0.107 m
    assert drops[0.0] > 1.3 * drops[0.5], drops
    # never faster than free fall
    assert drops[0.0] < 0.5 * G * 0.2 ** 2


def _drop(damp: float, t_s: float = 0.6):
    """The weight let go beside the attach point (held fixed) on a slack 0.2 m cord folded below
    it: it falls 0.2 m onto the cord and snaps it taut. Returns the weight's fastest rise after
    the snap (m/s), the snap's peak tension at the attach point (N) and the largest rise of the
    energy over its start (J)."""
    n = 10
    half = 5  # down the first leg, across, up the second to the weight beside the attach point
    x = np.zeros((n + 1, 3))
    for i in range(half + 1):
        x[i] = (0.0, 0.0, -i * SEG)
    x[half + 1] = (SEG, 0.0, -half * SEG)
    for i in range(half + 2, n + 1):
        x[i] = (SEG, 0.0, -(n + 1 - i) * SEG)
    x += (0.0, 5.0, 3.0)  # far from the bar (its end at y = 1)
    v = np.zeros_like(x)
    inv_m = np.full(n + 1, n / 0.003)
    inv_m[n] = 1.0 / 0.010
    stuck, tension, out = np.zeros(n + 1, np.int64), np.zeros(n), np.zeros((6, 3))
    a = x[0].copy()
    bar_c = np.array([0.0, 0.0, 2.7])
    e0 = _energy(x, v, inv_m, 1.0, np.zeros(3), 0.0)
    rise, peak_t, up = 0.0, 0.0, 0.0
    snapped = False
    for _ in range(int(round(t_s / DT))):
        t = _step(x, v, inv_m, stuck, tension, out, a, a, 1e12, bar_c, 0.3, 0.3, damp)
        peak_t = max(peak_t, t)
        if t > 1.0:
            snapped = True
        if snapped:
            up = max(up, v[n, 2])
        rise = max(rise, _energy(x, v, inv_m, 1.0, np.zeros(3), 0.0) - e0)
    assert snapped
    return up, peak_t, rise


def test_axial_damping_reduces_the_rebound_of_a_snap_and_makes_no_energy():
    ups = []
    for damp in (0.0, 5e-4, 2e-3):
        up, _, rise = _drop(damp)
        assert rise < 1e-4, (damp, rise)
        ups.append(up)
    assert ups[0] > 0.1, ups  # the undamped cord throws the weight back up
    # measured: 0.51, 0.42, 0.34 m/s (the folded cord's whip keeps part of it)
    assert ups[0] > ups[1] > ups[2], ups
    assert ups[2] < 0.8 * ups[0], ups


def test_the_new_keys_default_to_neutral():
    """kinetic_friction_ratio 1 and axial_damping_s 0 are the defaults: one coefficient and no
    damping (that the world is then bit for bit as before is ``benchmarks/world_identity.py``'s
    check against an older tree)."""
    from flightstack.core.config import CONFIG_DIR, load_config

    cfg = load_config(CONFIG_DIR / "nominal.toml")
    assert cfg.branch.kinetic_friction_ratio == 1.0
    assert cfg.tether.axial_damping_s == 0.0


def test_the_weight_resting_on_the_bar_anchors_the_tail_whatever_the_tail_pushes():
    """The holding side of a wrap whose weight rests on the bar: the tail's pull counted from
    zero plus the weight's friction. A substep's compression of the short tail must not cancel
    the anchor (it released a 4.8-turn wrap under a 2 N load, docs/world.md "Friction")."""
    anchor = 0.3 * G * 0.01
    assert tail_hold(-0.75, anchor) == anchor
    assert tail_hold(0.0, anchor) == anchor
    assert tail_hold(0.126, anchor) == 0.126 + anchor
    # the capstan then holds the load that a cancelled anchor let go: 4.8 turns, mu 0.3
    assert 2.0 <= math.exp(0.3 * 2.0 * math.pi * 4.8) * tail_hold(-0.75, anchor)


def _wound_on_the_bar(turns: float):
    """A cord wound ``turns`` round the bar (a helix at the cord's radius, 12 mm a turn along the
    axis) from a leg hanging on the -x side, its last node on the bar's top and the 10 g weight
    resting on the bar a segment further on: (x, inv_m, bar_c)."""
    rc = BAR_R + CORD_R
    leg, pitch = 0.3, 0.012
    a_end = 2.0 * math.pi * turns
    ds = math.hypot(rc, pitch / (2.0 * math.pi))

    def curve(s):
        if s < leg:
            return np.array([-rc, 0.0, -leg + s])
        a = min((s - leg) / ds, a_end)
        return np.array([-rc * math.cos(a), pitch * a / (2.0 * math.pi), rc * math.sin(a)])

    pts = chord_points(curve, SEG, s_max=leg + a_end * ds)
    last = pts[-1]
    ang = math.atan2(last[2], -last[0])
    rw = BAR_R + WEIGHT_R
    weight = next(w for w in (np.array([-rw * math.cos(ang + 0.01 * k), last[1], rw * math.sin(ang + 0.01 * k)])
                              for k in range(1, 300)) if np.linalg.norm(w - last) >= SEG)
    bar_c = np.array([0.0, 0.0, 3.0])
    x = np.vstack([pts, weight]) + bar_c
    n = len(x) - 1
    inv_m = np.full(n + 1, n / 0.003)
    inv_m[n] = 1.0 / 0.010
    return x, inv_m, bar_c


def test_a_compressed_tail_does_not_release_a_wrap_whose_weight_rests_on_the_bar():
    """The solver's own hold decision (one substep, so the decision reads the tensions given):
    2.25 turns with the weight resting on the bar's top, 1 N on the drone's side and the tail's
    last tension a push (-0.75 N, as a settling two-node tail gives for a substep). The capstan
    holds 1 N on the weight's friction alone (e^(0.3 x 14.1) x 0.029 N = 2 N), so the wound nodes
    stick; with the push added to the anchor the hold let go and none did."""
    x, inv_m, bar_c = _wound_on_the_bar(2.25)
    n = len(x) - 1
    v = np.zeros_like(x)
    stuck, out = np.zeros(n + 1, np.int64), np.zeros((6, 3))
    tension = np.full(n, 1.0)
    tension[-1] = -0.75
    args = list(step_args(x, v, inv_m, stuck, tension, out, x[0].copy(), x[0] + np.array([0.0, 0.0, -1e-4]),
                          m_drone=0.23, bar_c=bar_c))
    args[9] = 1  # one substep
    chain_step(*args)
    assert out[4, 1] == 1.0  # the weight is on the bar
    assert stuck[1:n].sum() >= 3, stuck
