"""The tether as a chain of point masses on inextensible segments, solved outside Bullet.

Why not Bullet: the tether as a Bullet multibody (10 cm capsule links) blew up whenever it wound
tight on the 1 cm bar or carried the hanging drone (docs/world.md: links driven 5 mm into the bar,
then thousands of m/s), and no solver setting, contact stiffness or segment count cured it. Here
the tether is solved by its own small integrator, compiled with numba:

* **Position-based substeps** (Macklin et al. 2019, "Small Steps in Physics Simulation"): each
  world step of ``dt`` is cut into ``substeps`` steps of ``h``; each predicts the nodes under
  gravity, then projects the constraints and takes the velocities from the moved positions.
* **Exact segment lengths by a direct chain solve**: the linearised length constraints of a chain
  couple only neighbours, so one Newton step is a tridiagonal solve (Thomas algorithm, O(n))
  instead of Gauss-Seidel sweeps, which cannot keep a chain straight with mass ratios of 10^4
  (230 g drone, 0.03 g nodes, 10 g weight). ``iterations`` Newton steps per substep.
* **Contacts inside the chain solve**: a node on the bar (or the floor) cannot move along the
  contact normal in the length solve (its inverse mass is projected onto the tangent plane), so
  a loaded wrap keeps its length; a node the chain pulls off its surface is free again.
* **No segment through the bar**: contact is a node's, so a free segment's centre line that
  cuts into the bar between its nodes is moved back out to the bar's surface on the side it
  came from (``_segments_off_bar``), and the config keeps segments short enough that a wrap's
  chords stay outside the bar (``flightstack.core.config.max_chain_segment_m``).
* **Static friction by the capstan law over the wrap**: the cord on the bar holds (its nodes
  stay where they were, out of the length solve) while the larger of its end tensions is at most
  ``e^(mu theta)`` times the smaller (``theta``: the angle it covers about the bar); else it
  slides, and kinetic friction (Coulomb's law on the velocities after the solve, as Mueller et
  al. 2020, "Detailed Rigid Body Simulation with Extended Position Based Dynamics", do it) takes
  at most mu_k times the normal velocity change off each contact node's tangential velocity
  (mu_k its own coefficient, ``mu_kin``; the capstan hold keeps the static ``mu_bar``).
  Measured while building it: lengths and contacts solved one after the other stretched a wrap
  holding the falling drone by 15 % to 95 % (the light nodes were pulled into the bar and pushed
  out again); friction on the velocities alone let the wrap slide off under any load (the length
  solve slid the nodes before friction saw them); friction cones node by node, with stuck nodes
  pinned and their motion undone, made a jerked wrap stretch 40 % to 230 % and, with one Newton
  step, blow up (a 2 cm node on a 1.4 cm bar turns the cord by ~80 degrees: node-wise cones
  over-grip, then let the wrap unzip one node at a time).
* **Internal (axial) damping**: the cord as a Kelvin-Voigt material (``damp_s``, the dashpot's
  retardation time c / EA), XPBD's damping term in the length solve (Macklin et al. 2016): a
  segment resists the rate of its length change as well as the change; 0 leaves the solve as
  it was, operation for operation.
* **Two-way coupling with the drone**: node 0 is the attach point on the drone, with the drone's
  full rigid-body inverse mass at that point (translation and rotation,
  ``1/m + [r]x^T I^-1 [r]x``). The caller steps the drone in Bullet without the tether, passes the
  attach point's start and end, and applies the returned corrections (position, attitude,
  velocity, rate) to the drone: the tether's pull acts on the drone in the same implicit solve
  that keeps its length, so a drone hanging on the tether is as stable as the chain itself.

* **Two-way contact with the drone's box** (``[sim] tether_drone_contact``): a cord node or the
  weight inside the drone's collision box is moved out along the nearest face by a position-level
  contact between the node and the drone's rigid body, as the attach point's coupling: the node's
  inverse mass against the drone's at the contact point (``1/m + (e x n)^T I^-1 (e x n)``), the
  drone taking the equal and opposite impulse, force and torque, in the same corrections the
  caller applies. Frictionless.

* **The cord against itself and the weight against the cord** (``[sim] tether_self_contact``,
  off by default): the segments are capsules of the cord's radius, the weight a sphere of its
  own; two segments (or the weight and a segment) that are not neighbours along the chain
  (``self_skip``: the pairs that could only touch folded back on themselves are not compared)
  and overlap are pushed apart along the line between their closest points, between their
  nodes by their inverse masses at the contact points (Mueller et al. 2007, "Position Based
  Dynamics", the collision constraint; closest points of two segments: Ericson 2005, "Real-Time
  Collision Detection", 5.1.9), once per substep after the length solve, before the bar's last
  push-out and the velocities. Frictionless (a normal move only): a turn lying on an earlier one
  does not grip it, and it does not count in the capstan hold (docs/world.md). Held nodes and the
  attach point do not move. The candidate pairs are found once a step (``_self_pairs``: blocks of
  ``SELF_BLOCK`` segments bounded by spheres, then segment midpoints) with a reach of what the
  nodes can move in the step, at least a segment; testing every pair every substep gives the
  same replays.

All arrays are float64 and all loops run in a fixed order: the same inputs give the same outputs
bit for bit. With ``self_contact`` 0 the solve is the one without it, operation for operation.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["GROUND_FRICTION", "chain_step", "tail_hold"]

#: Coulomb coefficient of the cord and weight on the floor: only touched when the tether drags on
#: the ground before take-off or after a crash, which no test or reward looks at.
GROUND_FRICTION = 0.5


FREE, BAR, FLOOR = 0, 1, 2
#: tension difference (N) a wrap holds regardless of its angle: keeps a wrap with slack on both
#: sides (both tensions ~0) from flickering between held and sliding
CAPSTAN_SLACK_N = 1e-3
#: relative length error above which the chain solve takes extra Newton steps, and how many at most
LENGTH_TOLERANCE = 1e-3
MAX_EXTRA_ITERATIONS = 20


@njit(cache=True, fastmath=False)
def tail_hold(t_tail, anchor_n):
    """The pull the wrap's tail side holds with when the weight rests on the bar: what the tail
    pulls, counted from zero, plus the weight's own friction ``anchor_n`` (N). Why from zero: a
    cord cannot push, and the short tail's constraint tension dips below zero for a substep as
    the weight settles on the bar; added to that dip, the anchor was cancelled and the capstan
    hold let go (measured: a 4.8-turn wrap with the weight on the bar slid under a 2 N load in a
    descent's load test: ``perch-eval`` episode seed 1003 of ``runs/fh/s1``, docs/training.md)."""
    return max(t_tail, 0.0) + anchor_n


@njit(cache=True, fastmath=False)
def _touch(p0, p1, p2, r_i, c0, c1, c2, u0, u1, u2, bar_reach, bar_half_len, margin):
    """Which surface the point (p0, p1, p2) of radius r_i touches (FREE, BAR, FLOOR), the outward
    normal and the penetration depth. Scalars only: array arguments cost numba a reference count
    per call, which made this solver five times slower."""
    px0 = p0 - c0
    px1 = p1 - c1
    px2 = p2 - c2
    ax = px0 * u0 + px1 * u1 + px2 * u2
    q0 = px0 - ax * u0
    q1 = px1 - ax * u1
    q2 = px2 - ax * u2
    dist = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
    if -bar_half_len <= ax <= bar_half_len and 1e-12 < dist < bar_reach + margin:
        return BAR, bar_reach - dist, q0 / dist, q1 / dist, q2 / dist
    if p2 < r_i + margin:
        return FLOOR, r_i - p2, 0.0, 0.0, 1.0
    return FREE, 0.0, 0.0, 0.0, 0.0


@njit(cache=True, fastmath=False)
def _to_drone(q0, q1, q2, th0, th1, th2, inv_md, h, dp, dv, dth, dw, x, r_attach):
    """An impulse (times h) ``q`` on the drone and the rotation ``th`` it gives: into the drone's
    accumulated corrections (position ``dp``, velocity ``dv``, rotation ``dth``, rate ``dw``) and
    onto the attach node ``x[0]``, which moves with the drone. The attach point's pull and the
    box contact's push reach the drone the same way."""
    dp[0] += q0 * inv_md
    dp[1] += q1 * inv_md
    dp[2] += q2 * inv_md
    dv[0] += q0 * inv_md / h
    dv[1] += q1 * inv_md / h
    dv[2] += q2 * inv_md / h
    dth[0] += th0
    dth[1] += th1
    dth[2] += th2
    dw[0] += th0 / h
    dw[1] += th1 / h
    dw[2] += th2 / h
    x[0, 0] += q0 * inv_md + (th1 * r_attach[2] - th2 * r_attach[1])
    x[0, 1] += q1 * inv_md + (th2 * r_attach[0] - th0 * r_attach[2])
    x[0, 2] += q2 * inv_md + (th0 * r_attach[1] - th1 * r_attach[0])


@njit(cache=True, fastmath=False)
def _normal_to(u0, u1, u2):
    """A unit vector normal to the unit vector u (a fixed choice, so angles about u are comparable)."""
    if abs(u0) < 0.9:
        a0, a1, a2 = 0.0, u2, -u1  # x cross u
    else:
        a0, a1, a2 = -u2, 0.0, u0  # y cross u
    nn = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    return a0 / nn, a1 / nn, a2 / nn


@njit(cache=True, fastmath=False)
def _w_dot(w, surf, stick, d, ca, cb):
    """a^T W_k b from d = a.b, ca = a.c, cb = b.c: W_k = w I when free, w (I - c c^T) when sliding
    on a surface of normal c, 0 when held by static friction."""
    if surf == FREE:
        return w * d
    if stick:
        return 0.0
    return w * (d - ca * cb)


#: the self-contact's broad phase: the chain in blocks of this many segments, each bounded by a
#: sphere about its middle node (radius: the arc length to its farthest node, so it holds for any
#: shape of an inextensible chain); only the segments of blocks whose spheres overlap are compared
SELF_BLOCK = 5
#: slack on a segment's length in the self-contact's bounds (a segment is within 1e-3 of its
#: length after the solve; the contacts stretch it a little more)
SELF_STRETCH = 1.1


@njit(cache=True, fastmath=False)
def _closest(p0, p1, p2, d0, d1, d2, q0, q1, q2, e0, e1, e2):
    """The closest points of the segments p + s d and q + t e (s, t in [0, 1]): (s, t). Ericson,
    "Real-Time Collision Detection" (2005), 5.1.9, ClosestPtSegmentSegment. Scalars only."""
    r0 = p0 - q0
    r1 = p1 - q1
    r2 = p2 - q2
    a = d0 * d0 + d1 * d1 + d2 * d2
    e = e0 * e0 + e1 * e1 + e2 * e2
    f = e0 * r0 + e1 * r1 + e2 * r2
    c = d0 * r0 + d1 * r1 + d2 * r2
    b = d0 * e0 + d1 * e1 + d2 * e2
    den = a * e - b * b
    s = 0.0
    if den > 1e-12 * a * e:
        s = (b * f - c * e) / den
        s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
    t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        s = -c / a
        s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
    elif t > 1.0:
        t = 1.0
        s = (b - c) / a
        s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
    return s, t


@njit(cache=True, fastmath=False)
def _point_on(p0, p1, p2, d0, d1, d2, q0, q1, q2):
    """The parameter t in [0, 1] of the point of the segment p + t d closest to q. Scalars only."""
    a = d0 * d0 + d1 * d1 + d2 * d2
    t = ((q0 - p0) * d0 + (q1 - p1) * d1 + (q2 - p2) * d2) / a
    return 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)


@njit(cache=True, fastmath=False)
def _self_w(inv_m, stuck, surf, k):
    """A node's inverse mass in the self-contact: 0 for the attach point (the drone's motion is
    the caller's) and for a node held on the bar by static friction (it stays where it was)."""
    if k == 0 or (stuck[k] and surf[k] != FREE):
        return 0.0
    return inv_m[k]


@njit(cache=True, fastmath=False)
def _self_pairs(x, rad, rc, seg_len, skip, margin, pairs, wsegs):
    """The self-contact's broad phase, once a step: the segment pairs (a, b), ``b - a > skip``, and
    the segments b (``n - 1 - b > skip``) against the weight, that could come within contact
    distance plus ``margin`` (m: what the nodes can move in the step) of each other, into
    ``pairs`` (rows a, b) and ``wsegs``; returns their counts. The chain in blocks of
    ``SELF_BLOCK`` segments, each bounded by a sphere about its middle node (radius: the arc
    length to its farthest node, which holds for any shape of an inextensible chain); only the
    segments of blocks whose spheres overlap are compared, by their midpoints. Fixed order."""
    n = x.shape[0] - 1
    n_pairs = 0
    n_w = 0
    if n < skip + 2:
        return n_pairs, n_w
    rw = rad[n]
    sl = SELF_STRETCH * seg_len
    cut_cc = sl + 2.0 * rc + margin  # two segments' midpoints this far apart cannot touch in the step
    cut_wc = 0.5 * sl + rw + rc + margin
    cc4 = 4.0 * cut_cc * cut_cc
    wc4 = 4.0 * cut_wc * cut_wc
    nb = (n + SELF_BLOCK - 1) // SELF_BLOCK
    for ka in range(nb):
        a_lo = ka * SELF_BLOCK
        a_hi = min(a_lo + SELF_BLOCK, n)  # segments a_lo .. a_hi - 1, nodes a_lo .. a_hi
        ca = (a_lo + a_hi) // 2
        ra = max(ca - a_lo, a_hi - ca) * sl + rc + 0.5 * margin
        for kb in range(ka, nb):
            b_lo = kb * SELF_BLOCK
            b_hi = min(b_lo + SELF_BLOCK, n)
            if b_hi - 1 - a_lo <= skip:
                continue
            if kb > ka:
                cb = (b_lo + b_hi) // 2
                rb = max(cb - b_lo, b_hi - cb) * sl + rc + 0.5 * margin
                g0 = x[ca, 0] - x[cb, 0]
                g1 = x[ca, 1] - x[cb, 1]
                g2 = x[ca, 2] - x[cb, 2]
                if g0 * g0 + g1 * g1 + g2 * g2 >= (ra + rb) * (ra + rb):
                    continue
            for a in range(a_lo, a_hi):
                b0 = a + skip + 1
                if b0 < b_lo:
                    b0 = b_lo
                for b in range(b0, b_hi):
                    m0 = x[a, 0] + x[a + 1, 0] - x[b, 0] - x[b + 1, 0]  # twice the midpoints' offset
                    m1 = x[a, 1] + x[a + 1, 1] - x[b, 1] - x[b + 1, 1]
                    m2 = x[a, 2] + x[a + 1, 2] - x[b, 2] - x[b + 1, 2]
                    if m0 * m0 + m1 * m1 + m2 * m2 < cc4:
                        pairs[n_pairs, 0] = a
                        pairs[n_pairs, 1] = b
                        n_pairs += 1
        # the weight against this block's segments
        if n - 1 - a_lo <= skip:
            continue
        g0 = x[n, 0] - x[ca, 0]
        g1 = x[n, 1] - x[ca, 1]
        g2 = x[n, 2] - x[ca, 2]
        if g0 * g0 + g1 * g1 + g2 * g2 >= (ra + rw + 0.5 * margin) * (ra + rw + 0.5 * margin):
            continue
        for b in range(a_lo, min(a_hi, n - 1 - skip)):
            m0 = 2.0 * x[n, 0] - x[b, 0] - x[b + 1, 0]
            m1 = 2.0 * x[n, 1] - x[b, 1] - x[b + 1, 1]
            m2 = 2.0 * x[n, 2] - x[b, 2] - x[b + 1, 2]
            if m0 * m0 + m1 * m1 + m2 * m2 < wc4:
                wsegs[n_w] = b
                n_w += 1
    return n_pairs, n_w


@njit(cache=True, fastmath=False)
def _segments_off_bar(x, xp, inv_m, stuck, surf, rad, c0, c1, c2, u0, u1, u2, bar_r, bar_half_len):
    """Keep each free segment's centre line out of the bar; returns how many segments it moved.

    Why: the bar contact above is a node's (a node within the bar's radius plus its own is pushed
    out), so between two nodes a segment can cut into the bar and, when the cord sweeps across it
    fast, pass through it: the weight then flies on past a thin bar instead of wrapping round it
    (docs/world.md, "The cord between its nodes", has the missions that show it). So a segment whose
    closest point to the axis lies between its nodes and inside the bar's radius is moved out,
    along the line from the axis, to the bar's surface, on the side it was on at the start of the
    substep: its nodes share the move by their inverse masses at that point (Mueller et al. 2007,
    "Position Based Dynamics", a point on an edge against a static body), a held node or the
    attach point not at all. The cord's body may still overlap the bar by up to its radius
    between nodes. Only segments with both nodes off the bar: one with a node on it is the
    wrap's, or the cord leaving it, held by the node contact and its friction (guarding those
    too lifted a loaded wrap's nodes off the bar, and it slid as if frictionless), and with the
    segments the config allows (``flightstack.core.config.max_chain_segment_m``) a segment
    pivoting about a node on the bar cannot reach through it (its far node would come within the
    node contact's reach first). Frictionless: the move is along the normal only."""
    n = x.shape[0] - 1
    moved = 0
    for j in range(n):
        if surf[j] == BAR or surf[j + 1] == BAR:
            continue  # the wrap's and the cord's leaving it: the node contact's, with its friction
        wa = 0.0 if (j == 0 or stuck[j]) else inv_m[j]
        wb = 0.0 if stuck[j + 1] else inv_m[j + 1]
        if wa + wb <= 0.0:
            continue
        # both ends relative to the axis, their parts along it and across it, now and at the start
        a0 = x[j, 0] - c0
        a1 = x[j, 1] - c1
        a2 = x[j, 2] - c2
        b0 = x[j + 1, 0] - c0
        b1 = x[j + 1, 1] - c1
        b2 = x[j + 1, 2] - c2
        aa = a0 * u0 + a1 * u1 + a2 * u2
        ba = b0 * u0 + b1 * u1 + b2 * u2
        a0 -= aa * u0
        a1 -= aa * u1
        a2 -= aa * u2
        b0 -= ba * u0
        b1 -= ba * u1
        b2 -= ba * u2
        e0 = b0 - a0
        e1 = b1 - a1
        e2 = b2 - a2
        ee = e0 * e0 + e1 * e1 + e2 * e2
        if ee < 1e-18:
            continue  # along the axis: its nodes meet the bar first
        t = -(a0 * e0 + a1 * e1 + a2 * e2) / ee
        if t <= 0.0 or t >= 1.0:
            continue  # nearest at a node: the node contact's
        ax = aa + t * (ba - aa)
        if ax < -bar_half_len or ax > bar_half_len:
            continue
        p0 = a0 + t * e0
        p1 = a1 + t * e1
        p2 = a2 + t * e2
        d = np.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
        if d >= bar_r:
            continue
        # the side it came from: the same point of the segment at the substep's start
        q0 = (1.0 - t) * xp[j, 0] + t * xp[j + 1, 0] - c0
        q1 = (1.0 - t) * xp[j, 1] + t * xp[j + 1, 1] - c1
        q2 = (1.0 - t) * xp[j, 2] + t * xp[j + 1, 2] - c2
        qa = q0 * u0 + q1 * u1 + q2 * u2
        q0 -= qa * u0
        q1 -= qa * u1
        q2 -= qa * u2
        dq = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
        if dq > 1e-12:
            n0, n1, n2 = q0 / dq, q1 / dq, q2 / dq
        elif d > 1e-12:
            n0, n1, n2 = p0 / d, p1 / d, p2 / d
        else:
            continue
        depth = bar_r - (p0 * n0 + p1 * n1 + p2 * n2)
        if depth <= 0.0:
            continue
        ca = 1.0 - t
        lam = depth / (ca * ca * wa + t * t * wb)
        x[j, 0] += ca * wa * lam * n0
        x[j, 1] += ca * wa * lam * n1
        x[j, 2] += ca * wa * lam * n2
        x[j + 1, 0] += t * wb * lam * n0
        x[j + 1, 1] += t * wb * lam * n1
        x[j + 1, 2] += t * wb * lam * n2
        # a node the move took into the bar (a segment straddling the axis) goes out as a node does
        for k in (j, j + 1):
            if k == 0:
                continue
            sf, dep, nb0, nb1, nb2 = _touch(x[k, 0], x[k, 1], x[k, 2], rad[k], c0, c1, c2, u0, u1, u2,
                                            bar_r + rad[k], bar_half_len, 0.0)
            if sf == BAR and dep > 0.0:
                x[k, 0] += dep * nb0
                x[k, 1] += dep * nb1
                x[k, 2] += dep * nb2
        moved += 1
    return moved


@njit(cache=True, fastmath=False)
def _self_contact(x, inv_m, stuck, surf, rad, rc, pairs, n_pairs, wsegs, n_w):
    """The cord against itself and the weight against the cord, one pass over the step's
    candidates (``_self_pairs``) in their fixed order (Gauss-Seidel: bit-reproducible).

    The cord's segments are capsules of the cord's radius (``rad[1]``), the weight a sphere of
    its own (``rad[n]``) at node n. Two segments closer than two cord radii, or the weight closer
    than its radius plus the cord's to a segment, are pushed apart along the line between their
    closest points: a position-level contact as the bar's, between the four (or three) nodes by
    their inverse masses at the contact points (Mueller et al. 2007, "Position Based Dynamics",
    the collision constraint C = |p - q| - d with p, q interpolated on the segments; weights
    (1 - s)^2 w_j + s^2 w_j+1, the generalised inverse mass). Frictionless: only the normal move;
    the velocities then come from the positions as for every other contact."""
    n = x.shape[0] - 1
    dc = 2.0 * rc
    dw = rad[n] + rc
    for c in range(n_pairs):
        a = pairs[c, 0]
        b = pairs[c, 1]
        d0 = x[a + 1, 0] - x[a, 0]
        d1 = x[a + 1, 1] - x[a, 1]
        d2 = x[a + 1, 2] - x[a, 2]
        e0 = x[b + 1, 0] - x[b, 0]
        e1 = x[b + 1, 1] - x[b, 1]
        e2 = x[b + 1, 2] - x[b, 2]
        s, t = _closest(x[a, 0], x[a, 1], x[a, 2], d0, d1, d2, x[b, 0], x[b, 1], x[b, 2], e0, e1, e2)
        u0 = x[a, 0] + s * d0 - x[b, 0] - t * e0
        u1 = x[a, 1] + s * d1 - x[b, 1] - t * e1
        u2 = x[a, 2] + s * d2 - x[b, 2] - t * e2
        dist = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        if dist >= dc or dist < 1e-12:
            continue
        wa0 = (1.0 - s) * _self_w(inv_m, stuck, surf, a)
        wa1 = s * _self_w(inv_m, stuck, surf, a + 1)
        wb0 = (1.0 - t) * _self_w(inv_m, stuck, surf, b)
        wb1 = t * _self_w(inv_m, stuck, surf, b + 1)
        wsum = (1.0 - s) * wa0 + s * wa1 + (1.0 - t) * wb0 + t * wb1
        if wsum <= 0.0:
            continue
        lc = (dc - dist) / (dist * wsum)  # along u (unnormalised)
        u0 *= lc
        u1 *= lc
        u2 *= lc
        x[a, 0] += wa0 * u0
        x[a, 1] += wa0 * u1
        x[a, 2] += wa0 * u2
        x[a + 1, 0] += wa1 * u0
        x[a + 1, 1] += wa1 * u1
        x[a + 1, 2] += wa1 * u2
        x[b, 0] -= wb0 * u0
        x[b, 1] -= wb0 * u1
        x[b, 2] -= wb0 * u2
        x[b + 1, 0] -= wb1 * u0
        x[b + 1, 1] -= wb1 * u1
        x[b + 1, 2] -= wb1 * u2
    ww = _self_w(inv_m, stuck, surf, n)
    for c in range(n_w):
        b = wsegs[c]
        e0 = x[b + 1, 0] - x[b, 0]
        e1 = x[b + 1, 1] - x[b, 1]
        e2 = x[b + 1, 2] - x[b, 2]
        t = _point_on(x[b, 0], x[b, 1], x[b, 2], e0, e1, e2, x[n, 0], x[n, 1], x[n, 2])
        u0 = x[n, 0] - x[b, 0] - t * e0
        u1 = x[n, 1] - x[b, 1] - t * e1
        u2 = x[n, 2] - x[b, 2] - t * e2
        dist = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        if dist >= dw or dist < 1e-12:
            continue
        wb0 = (1.0 - t) * _self_w(inv_m, stuck, surf, b)
        wb1 = t * _self_w(inv_m, stuck, surf, b + 1)
        wsum = ww + (1.0 - t) * wb0 + t * wb1
        if wsum <= 0.0:
            continue
        lc = (dw - dist) / (dist * wsum)
        x[n, 0] += ww * u0 * lc
        x[n, 1] += ww * u1 * lc
        x[n, 2] += ww * u2 * lc
        x[b, 0] -= wb0 * u0 * lc
        x[b, 1] -= wb0 * u1 * lc
        x[b, 2] -= wb0 * u2 * lc
        x[b + 1, 0] -= wb1 * u0 * lc
        x[b + 1, 1] -= wb1 * u1 * lc
        x[b + 1, 2] -= wb1 * u2 * lc


@njit(cache=True, fastmath=False)
def chain_step(x, v, inv_m, rad, drag, stuck, tension, seg_len, compliance, n_sub, n_iter, dt, gravity,
               a0, a1, m_drone, inertia_inv, r_attach,
               bar_c, bar_u, bar_r, bar_half_len, mu_bar, mu_ground, static_friction, out,
               drone_rot, box_half, box_skip, mu_kin, damp_s, self_contact=0, self_skip=2, self_radius=0.0):
    """Advance the chain by ``dt`` in ``n_sub`` substeps; returns the mean tension at the drone (N).

    ``x, v`` (n+1, 3): node positions and velocities, node 0 the attach point, node n the weight;
    updated in place. ``inv_m`` (n+1,): inverse node masses (entry 0 unused: the drone's comes from
    ``m_drone, inertia_inv`` (world frame) and ``r_attach``, the attach point from the drone's centre
    of mass in the world frame). ``rad`` (n+1,): contact radius of each node (the cord's; the last:
    the weight's). ``drag`` (n+1,): each node's quadratic air drag, F = -drag |v| v (N s^2/m^2; 0:
    none), applied implicitly in the velocity so that no drag can reverse a node. ``stuck``
    (n+1,) int: 1 where a node is held by static friction, ``tension``
    (n,): each segment's tension (N) in the last substep (both carried from step to step). ``compliance``: of one segment (m/N; its length over the
    cord's axial stiffness EA). ``a0, a1``: the attach point at the start and the end of the step
    as the drone moves without the tether. ``bar_*``: the branch (a point on its axis, the unit
    axis, radius, half length, friction: ``mu_bar`` the static coefficient of the capstan hold,
    ``mu_kin`` the kinetic one of the Coulomb step on the velocities of a sliding cord).
    ``static_friction``: 0 for kinetic friction only. ``damp_s``: the cord's internal (axial)
    damping as a Kelvin-Voigt retardation time (s; the dashpot over the spring, c / EA per unit
    length; 0: none), in the length solve as XPBD's damping (Macklin et al. 2016, "XPBD", eq. 26):
    each segment's step is ``-(C + alpha lam + gamma dC) / ((1 + gamma) J W J^T + alpha)`` with
    ``gamma = damp_s / h`` and ``dC`` the segment's length change over the substep so far.
    ``out`` (6, 3): written with the drone's corrections: position, small rotation vector,
    velocity, angular rate (all world frame) and, in row 4, [any node on the bar in the last
    substep (0/1), the weight on the bar (0/1), the highest index of a node on the bar (-1: none)],
    in row 5 [the most Newton steps a substep took, the largest relative length error left],
    in row 5 col 2 whether a node touched the drone's box in the step (0/1).
    ``drone_rot`` (3, 3): the drone's attitude (body to world), ``box_half`` (3,): its collision
    box's half extents (all 0: no contact with the drone), ``box_skip``: the nodes 1 ..
    ``box_skip`` next to the attach point are not tested (the cord leaves the attach point).
    Contact with the drone (``_out_of_box``): a node of radius r inside the box grown by r is
    moved out along the box's nearest face at the end of each substep, before the velocities are
    taken from the positions, so the weight and cord cannot pass through the drone. Two-way and
    frictionless: the depth is shared between the node and the drone by their inverse masses
    along the face's normal (the drone's at the contact point, translation and rotation), and
    the drone's share goes into the corrections of ``out`` (rows 0 to 3) with the attach
    point's, so it reaches Bullet the same way. The box is taken where the drone is with the
    corrections so far (its attitude turned by the small rotation, to first order, as node 0).
    A drone of ``m_drone`` 1e12 and ``inertia_inv`` 0 (``step_kinematic``) is not moved.
    ``self_contact``: 1 for the cord's contact with itself and the weight's with the cord
    (``_self_pairs``, ``_self_contact``), segments ``self_skip`` or fewer apart along the chain not
    compared; 0 (the default): none, the solve as it was.
    """
    n = x.shape[0] - 1
    h = dt / n_sub
    inv_md = 1.0 / m_drone
    margin = 1e-4  # a node this close to a surface counts as touching it
    alpha = compliance / (h * h)  # XPBD's compliance term
    gamma = damp_s / h  # XPBD's damping term: (segment compliance) * (its dashpot) / h
    one_gamma = 1.0 + gamma
    dp = np.zeros(3)
    dth = np.zeros(3)
    dv = np.zeros(3)
    dw = np.zeros(3)
    xp = np.empty_like(x)
    nrm = np.empty((n, 3))
    diag = np.empty(n)
    off = np.empty(n)
    rhs = np.empty(n)
    cp = np.empty(n)
    lam = np.empty(n)
    lam_acc = np.empty(n)
    iq = np.empty(3)
    rxn = np.empty(3)
    surf = np.zeros(n + 1, np.int64)
    cn = np.zeros((n + 1, 3))  # contact normal of each node on a surface
    push = np.zeros(n + 1)  # normal impulse (times h, per unit inverse mass: a distance) of the substep
    contact_any = 0.0
    weight_contact = 0.0
    highest = -1.0
    tension_sum = 0.0
    most_iter = 0
    worst_viol = 0.0
    use_box = box_half[0] > 0.0 and box_half[1] > 0.0 and box_half[2] > 0.0
    drone_touch = 0.0
    bh0, bh1, bh2 = box_half[0], box_half[1], box_half[2]
    q00, q01, q02 = drone_rot[0, 0], drone_rot[0, 1], drone_rot[0, 2]
    q10, q11, q12 = drone_rot[1, 0], drone_rot[1, 1], drone_rot[1, 2]
    q20, q21, q22 = drone_rot[2, 0], drone_rot[2, 1], drone_rot[2, 2]
    n_pairs = 0
    n_w = 0
    self_r = self_radius if self_radius > 0.0 else rad[1]  # the cord's radius against itself
    if self_contact:
        # the self-contact's candidates for the whole step: what can come within contact distance
        # of each other while each node moves at most its speed at the start times dt, plus free
        # fall, plus the attach point's move (twice that for two nodes), and never less than one
        # segment (a snap accelerates nodes within the step)
        vmax = 0.0
        for i in range(1, n + 1):
            sp = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]
            if sp > vmax:
                vmax = sp
        g0 = a1[0] - a0[0]
        g1 = a1[1] - a0[1]
        g2 = a1[2] - a0[2]
        mv = np.sqrt(vmax) * dt + 0.5 * gravity * dt * dt + np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        reach = 2.0 * mv
        if reach < seg_len:
            reach = seg_len
        # room for every pair _self_pairs can list: a < b < n with b - a > self_skip
        m = n - self_skip - 1
        pairs = np.empty((m * (m + 1) // 2 if m > 0 else 0, 2), np.int64)
        wsegs = np.empty(n, np.int64)
        n_pairs, n_w = _self_pairs(x, rad, self_r, seg_len, self_skip, reach, pairs, wsegs)
    else:
        pairs = np.empty((0, 2), np.int64)
        wsegs = np.empty(0, np.int64)
    for s in range(1, n_sub + 1):
        # ---- predict ----------------------------------------------------------------------
        for k in range(3):
            dp[k] += h * dv[k]
            dth[k] += h * dw[k]
        for i in range(n + 1):
            for k in range(3):
                xp[i, k] = x[i, k]
            push[i] = 0.0
        f = s / n_sub
        # node 0: the drone's own path plus what the tether did to it so far
        x[0, 0] = a0[0] + (a1[0] - a0[0]) * f + dp[0] + (dth[1] * r_attach[2] - dth[2] * r_attach[1])
        x[0, 1] = a0[1] + (a1[1] - a0[1]) * f + dp[1] + (dth[2] * r_attach[0] - dth[0] * r_attach[2])
        x[0, 2] = a0[2] + (a1[2] - a0[2]) * f + dp[2] + (dth[0] * r_attach[1] - dth[1] * r_attach[0])
        for i in range(1, n + 1):
            v[i, 2] -= gravity * h
            if drag[i] > 0.0:
                sc = 1.0 / (1.0 + h * inv_m[i] * drag[i] * np.sqrt(v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]))
                for k in range(3):
                    v[i, k] *= sc
            for k in range(3):
                x[i, k] += h * v[i, k]
        # ---- contacts: which surface each node touches; push out what penetrates ------------
        first = -1
        last = -1
        for i in range(1, n + 1):
            sf, depth, nb0, nb1, nb2 = _touch(x[i, 0], x[i, 1], x[i, 2], rad[i], bar_c[0], bar_c[1], bar_c[2],
                                              bar_u[0], bar_u[1], bar_u[2], bar_r + rad[i], bar_half_len, margin)
            surf[i] = sf
            stuck[i] = 0
            if sf == FREE:
                continue
            cn[i, 0] = nb0
            cn[i, 1] = nb1
            cn[i, 2] = nb2
            if depth > 0.0:
                x[i, 0] += depth * nb0
                x[i, 1] += depth * nb1
                x[i, 2] += depth * nb2
                push[i] += depth
            if sf == BAR and i < n:
                if first < 0:
                    first = i
                last = i
        # ---- static friction: the capstan law over the wrap ----------------------------------
        # The cord on the bar holds if the larger of its end tensions is at most e^(mu theta)
        # times the smaller (theta: the angle it covers about the bar); then its nodes stay where
        # they were. Else it slides. Decided for the wrap as a whole rather than node by node: a
        # node of a 2 cm chain on a 1.4 cm bar turns the cord by ~80 deg, and node-wise cones
        # over-grip and let a loaded wrap unzip one node at a time (measured while building it).
        if static_friction and first > 0:
            theta = 0.0
            prev_phi = 0.0
            # angles about the axis in a fixed frame (e1, e2) normal to it, the same for every node
            e10, e11, e12 = _normal_to(bar_u[0], bar_u[1], bar_u[2])
            e20 = bar_u[1] * e12 - bar_u[2] * e11
            e21 = bar_u[2] * e10 - bar_u[0] * e12
            e22 = bar_u[0] * e11 - bar_u[1] * e10
            for i in range(first, last + 1):
                px0 = x[i, 0] - bar_c[0]
                px1 = x[i, 1] - bar_c[1]
                px2 = x[i, 2] - bar_c[2]
                phi = np.arctan2(px0 * e20 + px1 * e21 + px2 * e22, px0 * e10 + px1 * e11 + px2 * e12)
                if i > first:
                    d_phi = phi - prev_phi
                    while d_phi > np.pi:
                        d_phi -= 2.0 * np.pi
                    while d_phi < -np.pi:
                        d_phi += 2.0 * np.pi
                    theta += d_phi
                prev_phi = phi
            theta = abs(theta)
            t_in = tension[first - 1]
            t_out = tension[last] if last < n else 0.0
            if last < n:
                # The holding side takes at least the static pull of what hangs off it (the free
                # tail and the weight, along the line to the weight): the constraint tension of a
                # two-node tail flickers substep to substep, even to compression, and each dip
                # under it let a loaded wrap slide (measured: 4.9 turns unwound to 1.5 under a
                # swinging 2 N load, then the hanging drone fell).
                m_tail = 0.0
                for i in range(last + 1, n + 1):
                    m_tail += 1.0 / inv_m[i]
                r0 = x[n, 0] - x[last, 0]
                r1 = x[n, 1] - x[last, 1]
                r2 = x[n, 2] - x[last, 2]
                rl = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
                if rl > 1e-9 and r2 < 0.0:
                    t_static = m_tail * gravity * (-r2 / rl)
                    if t_static > t_out:
                        t_out = t_static
            if surf[n] == BAR and cn[n, 2] > 0.0:
                # the weight resting on the bar anchors the tail by its own friction, mu m g n_z: a
                # weight wound onto the bar pulls on the cord with ~0 N
                t_out = tail_hold(t_out, mu_bar * gravity * cn[n, 2] / inv_m[n])
            lo = min(t_in, t_out)
            hi = max(t_in, t_out)
            if lo < 0.0:
                lo = 0.0
            if hi <= np.exp(mu_bar * theta) * lo + CAPSTAN_SLACK_N:
                for i in range(first, last + 1):
                    if surf[i] == BAR:
                        stuck[i] = 1
                        for k in range(3):
                            x[i, k] = xp[i, k]
        for j in range(n):
            lam_acc[j] = 0.0
        it = 0
        while True:
            # ---- segment lengths: one Newton step, solved exactly along the chain ----------
            # at least n_iter steps, more (up to MAX_EXTRA_ITERATIONS) while a segment is off its
            # length by more than LENGTH_TOLERANCE: a slack tether snapping taut needs them
            viol = 0.0
            for j in range(n):
                d0 = x[j + 1, 0] - x[j, 0]
                d1 = x[j + 1, 1] - x[j, 1]
                d2 = x[j + 1, 2] - x[j, 2]
                ln = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                if ln < 1e-12:
                    ln = 1e-12
                nrm[j, 0] = d0 / ln
                nrm[j, 1] = d1 / ln
                nrm[j, 2] = d2 / ln
                rhs[j] = seg_len - ln - alpha * lam_acc[j]
                if gamma > 0.0:
                    # the length's change over the substep so far, to first order along n_j
                    rhs[j] -= gamma * (nrm[j, 0] * (d0 - xp[j + 1, 0] + xp[j, 0]) + nrm[j, 1] * (d1 - xp[j + 1, 1] + xp[j, 1])
                                       + nrm[j, 2] * (d2 - xp[j + 1, 2] + xp[j, 2]))
                if abs(seg_len - ln) > viol:
                    viol = abs(seg_len - ln)
            if it >= n_iter and (viol < LENGTH_TOLERANCE * seg_len or it >= n_iter + MAX_EXTRA_ITERATIONS):
                if it > most_iter:
                    most_iter = it
                if viol > worst_viol:
                    worst_viol = viol
                break
            it += 1
            # the drone's inverse mass at the attach point along segment 0 (translation + rotation)
            rxn[0] = r_attach[1] * nrm[0, 2] - r_attach[2] * nrm[0, 1]
            rxn[1] = r_attach[2] * nrm[0, 0] - r_attach[0] * nrm[0, 2]
            rxn[2] = r_attach[0] * nrm[0, 1] - r_attach[1] * nrm[0, 0]
            w0 = inv_md
            for a in range(3):
                for b in range(3):
                    w0 += rxn[a] * inertia_inv[a, b] * rxn[b]
            # A = J W J^T + alpha: tridiagonal for a chain
            for j in range(n):
                k = j + 1
                ck = nrm[j, 0] * cn[k, 0] + nrm[j, 1] * cn[k, 1] + nrm[j, 2] * cn[k, 2]
                if j == 0:
                    d = w0
                else:
                    cj = nrm[j, 0] * cn[j, 0] + nrm[j, 1] * cn[j, 1] + nrm[j, 2] * cn[j, 2]
                    d = _w_dot(inv_m[j], surf[j], stuck[j], 1.0, cj, cj)
                if gamma > 0.0:
                    diag[j] = one_gamma * (d + _w_dot(inv_m[k], surf[k], stuck[k], 1.0, ck, ck)) + alpha
                else:
                    diag[j] = d + _w_dot(inv_m[k], surf[k], stuck[k], 1.0, ck, ck) + alpha
                if j < n - 1:
                    nn = nrm[j, 0] * nrm[k, 0] + nrm[j, 1] * nrm[k, 1] + nrm[j, 2] * nrm[k, 2]
                    cn2 = nrm[k, 0] * cn[k, 0] + nrm[k, 1] * cn[k, 1] + nrm[k, 2] * cn[k, 2]
                    off[j] = -_w_dot(inv_m[k], surf[k], stuck[k], nn, ck, cn2)
                    if gamma > 0.0:
                        off[j] *= one_gamma
            # a segment between two held nodes cannot change: no row (its length error, if any,
            # heals when the wrap slides; solving it through the compliance alone gave 60 N spikes)
            for j in range(1, n):
                if stuck[j] and stuck[j + 1] and surf[j] != FREE and surf[j + 1] != FREE:
                    diag[j] = 1.0
                    rhs[j] = 0.0
            # Thomas algorithm (symmetric positive definite: no pivoting needed)
            cp[0] = off[0] / diag[0] if n > 1 else 0.0
            lam[0] = rhs[0] / diag[0]
            for j in range(1, n):
                m = diag[j] - off[j - 1] * cp[j - 1]
                cp[j] = off[j] / m if j < n - 1 else 0.0
                lam[j] = (rhs[j] - off[j - 1] * lam[j - 1]) / m
            for j in range(n - 2, -1, -1):
                lam[j] -= cp[j] * lam[j + 1]
            for j in range(n):
                lam_acc[j] += lam[j]
            # move the nodes: dx_k = W_k g_k, g_k = n_{k-1} lam_{k-1} - n_k lam_k
            for k in range(1, n + 1):
                g0 = nrm[k - 1, 0] * lam[k - 1]
                g1 = nrm[k - 1, 1] * lam[k - 1]
                g2 = nrm[k - 1, 2] * lam[k - 1]
                if k < n:
                    g0 -= nrm[k, 0] * lam[k]
                    g1 -= nrm[k, 1] * lam[k]
                    g2 -= nrm[k, 2] * lam[k]
                wk = inv_m[k]
                if surf[k] != FREE:
                    if stuck[k]:
                        continue
                    gc = g0 * cn[k, 0] + g1 * cn[k, 1] + g2 * cn[k, 2]
                    g0 -= gc * cn[k, 0]
                    g1 -= gc * cn[k, 1]
                    g2 -= gc * cn[k, 2]
                x[k, 0] += wk * g0
                x[k, 1] += wk * g1
                x[k, 2] += wk * g2
            # the drone takes q = -n_0 lam_0 (an impulse times h) at the attach point
            for c in range(3):
                iq[c] = -nrm[0, c] * lam[0]
            t0 = r_attach[1] * iq[2] - r_attach[2] * iq[1]
            t1 = r_attach[2] * iq[0] - r_attach[0] * iq[2]
            t2 = r_attach[0] * iq[1] - r_attach[1] * iq[0]
            th0 = inertia_inv[0, 0] * t0 + inertia_inv[0, 1] * t1 + inertia_inv[0, 2] * t2
            th1 = inertia_inv[1, 0] * t0 + inertia_inv[1, 1] * t1 + inertia_inv[1, 2] * t2
            th2 = inertia_inv[2, 0] * t0 + inertia_inv[2, 1] * t1 + inertia_inv[2, 2] * t2
            _to_drone(iq[0], iq[1], iq[2], th0, th1, th2, inv_md, h, dp, dv, dth, dw, x, r_attach)
            # ---- a contact the chain pulls off its surface is free from the next iteration on ----
            for k in range(1, n + 1):
                if surf[k] == FREE:
                    continue
                gc = nrm[k - 1, 0] * cn[k, 0] + nrm[k - 1, 1] * cn[k, 1] + nrm[k - 1, 2] * cn[k, 2]
                gc *= lam_acc[k - 1]
                if k < n:
                    gc -= (nrm[k, 0] * cn[k, 0] + nrm[k, 1] * cn[k, 1] + nrm[k, 2] * cn[k, 2]) * lam_acc[k]
                if push[k] - gc * inv_m[k] < 0.0:
                    surf[k] = FREE
                    stuck[k] = 0
        # ---- the cord and the weight against the cord (``[sim] tether_self_contact``) --------
        if self_contact and (n_pairs > 0 or n_w > 0):
            _self_contact(x, inv_m, stuck, surf, rad, self_r, pairs, n_pairs, wsegs, n_w)
        # ---- what still penetrates goes out; velocities; Coulomb friction on them ------------
        contact_any = 0.0
        weight_contact = 0.0
        highest = -1.0
        for i in range(1, n + 1):
            sf, depth, nb0, nb1, nb2 = _touch(x[i, 0], x[i, 1], x[i, 2], rad[i], bar_c[0], bar_c[1], bar_c[2],
                                              bar_u[0], bar_u[1], bar_u[2], bar_r + rad[i], bar_half_len, 0.0)
            if sf != FREE and depth > 0.0:
                x[i, 0] += depth * nb0
                x[i, 1] += depth * nb1
                x[i, 2] += depth * nb2
                if surf[i] != sf:
                    surf[i] = sf  # the solve moved a free node into a surface
                    stuck[i] = 0
                    cn[i, 0] = nb0
                    cn[i, 1] = nb1
                    cn[i, 2] = nb2
                push[i] += depth
        # ---- no segment through the bar between its nodes -------------------------------------
        _segments_off_bar(x, xp, inv_m, stuck, surf, rad, bar_c[0], bar_c[1], bar_c[2], bar_u[0], bar_u[1], bar_u[2],
                          bar_r, bar_half_len)
        for i in range(1, n + 1):
            if use_box and i > box_skip:
                # the node from the drone's centre, both as corrected so far: the centre is the
                # attach point less its lever arm turned by dth, the attitude R turned by dth
                # (to first order, as node 0 is), so the body frame is R^T (e - dth x e)
                e0 = x[i, 0] - x[0, 0] + r_attach[0] + (dth[1] * r_attach[2] - dth[2] * r_attach[1])
                e1 = x[i, 1] - x[0, 1] + r_attach[1] + (dth[2] * r_attach[0] - dth[0] * r_attach[2])
                e2 = x[i, 2] - x[0, 2] + r_attach[2] + (dth[0] * r_attach[1] - dth[1] * r_attach[0])
                # beyond the sphere through the corners of the box grown by r the node cannot
                # touch it: most of the cord, most of the time, skips the box test
                gb0 = bh0 + rad[i]
                gb1 = bh1 + rad[i]
                gb2 = bh2 + rad[i]
                if e0 * e0 + e1 * e1 + e2 * e2 >= gb0 * gb0 + gb1 * gb1 + gb2 * gb2:
                    inside, m0, m1, m2 = False, 0.0, 0.0, 0.0
                else:
                    inside, m0, m1, m2 = _out_of_box(e0 - (dth[1] * e2 - dth[2] * e1), e1 - (dth[2] * e0 - dth[0] * e2),
                                                     e2 - (dth[0] * e1 - dth[1] * e0), rad[i], q00, q01, q02, q10, q11,
                                                     q12, q20, q21, q22, bh0, bh1, bh2)
                if inside:
                    drone_touch = 1.0
                    # the move back in the world frame, (I + [dth]x) m
                    n0 = m0 + (dth[1] * m2 - dth[2] * m1)
                    n1 = m1 + (dth[2] * m0 - dth[0] * m2)
                    n2 = m2 + (dth[0] * m1 - dth[1] * m0)
                    depth = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
                    n0 /= depth
                    n1 /= depth
                    n2 /= depth
                    # two-way: one position-level contact between the node and the drone's rigid
                    # body at e, along n, as the attach point's coupling (Mueller et al. 2020):
                    # lam = depth / (w_node + 1/m + (e x n)^T I^-1 (e x n)); the node moves
                    # w_node lam n, the drone takes the impulse (times h) -lam n at e
                    c0 = e1 * n2 - e2 * n1
                    c1 = e2 * n0 - e0 * n2
                    c2 = e0 * n1 - e1 * n0
                    ic0 = inertia_inv[0, 0] * c0 + inertia_inv[0, 1] * c1 + inertia_inv[0, 2] * c2
                    ic1 = inertia_inv[1, 0] * c0 + inertia_inv[1, 1] * c1 + inertia_inv[1, 2] * c2
                    ic2 = inertia_inv[2, 0] * c0 + inertia_inv[2, 1] * c1 + inertia_inv[2, 2] * c2
                    lc = depth / (inv_m[i] + inv_md + c0 * ic0 + c1 * ic1 + c2 * ic2)
                    x[i, 0] += inv_m[i] * lc * n0
                    x[i, 1] += inv_m[i] * lc * n1
                    x[i, 2] += inv_m[i] * lc * n2
                    _to_drone(-lc * n0, -lc * n1, -lc * n2, -lc * ic0, -lc * ic1, -lc * ic2, inv_md, h,
                              dp, dv, dth, dw, x, r_attach)
            for k in range(3):
                v[i, k] = (x[i, k] - xp[i, k]) / h
            if surf[i] == FREE:
                continue
            if surf[i] == BAR:
                contact_any = 1.0
                highest = float(i)
                if i == n:
                    weight_contact = 1.0
            gc = nrm[i - 1, 0] * cn[i, 0] + nrm[i - 1, 1] * cn[i, 1] + nrm[i - 1, 2] * cn[i, 2]
            gc *= lam_acc[i - 1]
            if i < n:
                gc -= (nrm[i, 0] * cn[i, 0] + nrm[i, 1] * cn[i, 1] + nrm[i, 2] * cn[i, 2]) * lam_acc[i]
            pn = push[i] - gc * inv_m[i]
            if pn <= 0.0:
                stuck[i] = 0
                continue
            vn = v[i, 0] * cn[i, 0] + v[i, 1] * cn[i, 1] + v[i, 2] * cn[i, 2]
            t0 = v[i, 0] - vn * cn[i, 0]
            t1 = v[i, 1] - vn * cn[i, 1]
            t2 = v[i, 2] - vn * cn[i, 2]
            slip = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
            mu = mu_kin if surf[i] == BAR else mu_ground
            limit = mu * pn / h  # the largest tangential velocity change friction can make
            k_f = 1.0 if slip <= limit else limit / slip
            v[i, 0] -= k_f * t0
            v[i, 1] -= k_f * t1
            v[i, 2] -= k_f * t2
        for j in range(n):
            tension[j] = -lam_acc[j] / (h * h)
        tension_sum += tension[0]
    for k in range(3):
        v[0, k] = (x[0, k] - xp[0, k]) / h
        out[0, k] = dp[k]
        out[1, k] = dth[k]
        out[2, k] = dv[k]
        out[3, k] = dw[k]
    out[4, 0] = contact_any
    out[4, 1] = weight_contact
    out[4, 2] = highest
    out[5, 0] = most_iter
    out[5, 1] = worst_viol / seg_len
    out[5, 2] = drone_touch
    return tension_sum / n_sub


@njit(cache=True, fastmath=False)
def _out_of_box(d0, d1, d2, r, r00, r01, r02, r10, r11, r12, r20, r21, r22, h0, h1, h2):
    """How far to move a node of radius ``r`` at ``d`` from the box's centre (world frame) out of
    the box (attitude ``r..``, body to world; half extents ``h..``) grown by r, along its nearest
    face: (inside, move x, y, z). Scalars only, as ``_touch``: array arguments cost a reference
    count per call."""
    q0 = r00 * d0 + r10 * d1 + r20 * d2  # body-frame coordinates (R^T d)
    q1 = r01 * d0 + r11 * d1 + r21 * d2
    q2 = r02 * d0 + r12 * d1 + r22 * d2
    p0 = h0 + r - abs(q0)
    p1 = h1 + r - abs(q1)
    p2 = h2 + r - abs(q2)
    if p0 <= 0.0 or p1 <= 0.0 or p2 <= 0.0:
        return False, 0.0, 0.0, 0.0
    if p0 <= p1 and p0 <= p2:
        sg = p0 if q0 >= 0.0 else -p0
        return True, sg * r00, sg * r10, sg * r20
    if p1 <= p2:
        sg = p1 if q1 >= 0.0 else -p1
        return True, sg * r01, sg * r11, sg * r21
    sg = p2 if q2 >= 0.0 else -p2
    return True, sg * r02, sg * r12, sg * r22


#: the layout of ``coupled_step``'s ``params`` (one float array, so a call unboxes one argument)
PARAMS = ("seg_len", "compliance", "substeps", "iterations", "dt", "gravity", "drone_mass",
          "inv_ixx", "inv_iyy", "inv_izz", "attach_x", "attach_y", "attach_z",
          "bar_x", "bar_y", "bar_z", "axis_x", "axis_y", "axis_z", "bar_radius", "bar_half_length",
          "bar_friction", "ground_friction", "static_friction", "box_x", "box_y", "box_z", "box_skip",
          "kinetic_ratio", "axial_damping", "self_contact", "self_skip", "self_radius")


@njit(cache=True, fastmath=False)
def _rot(qx, qy, qz, qw):
    """Rotation matrix of the unit quaternion (x, y, z, w), Bullet's order."""
    r = np.empty((3, 3))
    r[0, 0] = 1 - 2 * (qy * qy + qz * qz)
    r[0, 1] = 2 * (qx * qy - qw * qz)
    r[0, 2] = 2 * (qx * qz + qw * qy)
    r[1, 0] = 2 * (qx * qy + qw * qz)
    r[1, 1] = 1 - 2 * (qx * qx + qz * qz)
    r[1, 2] = 2 * (qy * qz - qw * qx)
    r[2, 0] = 2 * (qx * qz - qw * qy)
    r[2, 1] = 2 * (qy * qz + qw * qx)
    r[2, 2] = 1 - 2 * (qx * qx + qy * qy)
    return r


@njit(cache=True, fastmath=False)
def coupled_step(x, v, inv_m, rad, drag, stuck, tension, params, pos0, quat0, pos1, quat1, vel1, rate1, out):
    """One tether step coupled to the drone, from the drone's Bullet state: ``pos0, quat0`` before
    Bullet's step, ``pos1, quat1, vel1, rate1`` after it (tuples as Bullet returns them,
    quaternions x-y-z-w). Returns the drone's corrected (position, quaternion x-y-z-w, velocity,
    angular rate) and the mean tension at the attach point, for ``resetBase...``.

    The frame work (the attach point in the world, the world-frame inverse inertia, the new
    attitude) is done here rather than in Python, where it cost as much as the tether solve."""
    p = params
    ab = np.array([p[10], p[11], p[12]])
    r0 = _rot(quat0[0], quat0[1], quat0[2], quat0[3])
    r1m = _rot(quat1[0], quat1[1], quat1[2], quat1[3])
    a0 = np.empty(3)
    a1 = np.empty(3)
    r1 = np.empty(3)
    for i in range(3):
        a0[i] = pos0[i] + r0[i, 0] * ab[0] + r0[i, 1] * ab[1] + r0[i, 2] * ab[2]
        r1[i] = r1m[i, 0] * ab[0] + r1m[i, 1] * ab[1] + r1m[i, 2] * ab[2]
        a1[i] = pos1[i] + r1[i]
    inertia_inv = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            inertia_inv[i, j] = r1m[i, 0] * p[7] * r1m[j, 0] + r1m[i, 1] * p[8] * r1m[j, 1] + r1m[i, 2] * p[9] * r1m[j, 2]
    bar_c = np.array([p[13], p[14], p[15]])
    bar_u = np.array([p[16], p[17], p[18]])
    box = np.array([p[24], p[25], p[26]])
    t = chain_step(x, v, inv_m, rad, drag, stuck, tension, p[0], p[1], int(p[2]), int(p[3]), p[4], p[5],
                   a0, a1, p[6], inertia_inv, r1, bar_c, bar_u, p[19], p[20], p[21], p[22], int(p[23]), out,
                   r1m, box, int(p[27]), p[21] * p[28], p[29], int(p[30]), int(p[31]), p[32])
    # attitude: the small rotation out[1] (world frame) applied before the Bullet attitude
    rx, ry, rz = out[1, 0], out[1, 1], out[1, 2]
    ang = np.sqrt(rx * rx + ry * ry + rz * rz)
    if ang < 1e-12:
        dw_, dx_, dy_, dz_ = 1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz
    else:
        sa = np.sin(0.5 * ang) / ang
        dw_, dx_, dy_, dz_ = np.cos(0.5 * ang), rx * sa, ry * sa, rz * sa
    qx, qy, qz, qw = quat1[0], quat1[1], quat1[2], quat1[3]
    nw = dw_ * qw - dx_ * qx - dy_ * qy - dz_ * qz
    nx = dw_ * qx + dx_ * qw + dy_ * qz - dz_ * qy
    ny = dw_ * qy - dx_ * qz + dy_ * qw + dz_ * qx
    nz = dw_ * qz + dx_ * qy - dy_ * qx + dz_ * qw
    nn = np.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return ((pos1[0] + out[0, 0], pos1[1] + out[0, 1], pos1[2] + out[0, 2]),
            (nx / nn, ny / nn, nz / nn, nw / nn),
            (vel1[0] + out[2, 0], vel1[1] + out[2, 1], vel1[2] + out[2, 2]),
            (rate1[0] + out[3, 0], rate1[1] + out[3, 1], rate1[2] + out[3, 2]),
            t)


def warm_up() -> None:
    """Compile (or load from numba's cache) the solver now, with the argument types the world
    passes: the first call otherwise stalls a world's first step by 0.3 to 0.6 s (10 s when it
    compiles), which a lockstep bridge in flight cannot afford (the flight stack's mocap timeout
    is 0.1 s)."""
    n = 2
    x = np.zeros((n + 1, 3))
    x[:, 2] = -np.arange(n + 1) * 0.1
    params = np.zeros(len(PARAMS))
    params[PARAMS.index("seg_len")] = 0.1
    params[PARAMS.index("compliance")] = 1e-6
    params[PARAMS.index("substeps")] = 1
    params[PARAMS.index("iterations")] = 1
    params[PARAMS.index("dt")] = 1e-3
    params[PARAMS.index("drone_mass")] = 1.0
    params[PARAMS.index("axis_y")] = 1.0
    params[PARAMS.index("bar_z")] = 10.0
    params[PARAMS.index("kinetic_ratio")] = 1.0
    params[PARAMS.index("self_skip")] = 2.0
    for k in ("inv_ixx", "inv_iyy", "inv_izz"):
        params[PARAMS.index(k)] = 1.0
    p, q, z = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0)
    coupled_step(x, np.zeros_like(x), np.ones(n + 1), np.full(n + 1, 0.01), np.full(n + 1, 1e-4), np.zeros(n + 1, np.int64),
                 np.zeros(n), params, p, q, p, q, z, z, np.zeros((6, 3)))
