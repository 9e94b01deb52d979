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
* **Contacts and friction inside the chain solve**: a node on the bar (or the floor) cannot move
  along the contact normal in the length solve (its inverse mass is projected onto the tangent
  plane), and a node held by static friction keeps only ``STICK_MOBILITY`` of its tangential
  mobility, so a loaded wrap keeps its length and grips by the capstan effect. After the solve,
  Coulomb's law acts on the velocities (Mueller et al. 2020, "Detailed Rigid Body Simulation with
  Extended Position Based Dynamics"): a contact node's tangential velocity loses at most mu times
  the normal velocity change its contact made; a node that this stops is held by static friction
  from the next substep on, until the chain's tangential pull on it leaves the friction cone.
  Measured while building it: lengths and contacts solved one after the other stretched a wrap
  holding the falling drone by 15 % to 95 % (the light nodes were pulled into the bar and pushed
  out again); friction on the velocities alone let the wrap slide off under any load (the length
  solve slid the nodes before friction saw them); pinning stuck nodes and undoing their motion
  made a jerked wrap stretch 40 % to 230 % and, with one Newton step, blow up.
* **Two-way coupling with the drone**: node 0 is the attach point on the drone, with the drone's
  full rigid-body inverse mass at that point (translation and rotation,
  ``1/m + [r]x^T I^-1 [r]x``). The caller steps the drone in Bullet without the tether, passes the
  attach point's start and end, and applies the returned corrections (position, attitude,
  velocity, rate) to the drone: the tether's pull acts on the drone in the same implicit solve
  that keeps its length, so a drone hanging on the tether is as stable as the chain itself.

All arrays are float64 and all loops run in a fixed order: the same inputs give the same outputs
bit for bit. The cord does not collide with itself or with the drone's body, like the multibody
before it (docs/world.md says what that leaves out).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["GROUND_FRICTION", "chain_step"]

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
def _touch(x, i, r_i, bar_c, bar_u, bar_reach, bar_half_len, margin, normal):
    """Which surface node i touches (FREE, BAR, FLOOR), its outward normal and penetration depth."""
    px0 = x[i, 0] - bar_c[0]
    px1 = x[i, 1] - bar_c[1]
    px2 = x[i, 2] - bar_c[2]
    ax = px0 * bar_u[0] + px1 * bar_u[1] + px2 * bar_u[2]
    q0 = px0 - ax * bar_u[0]
    q1 = px1 - ax * bar_u[1]
    q2 = px2 - ax * bar_u[2]
    dist = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
    if -bar_half_len <= ax <= bar_half_len and 1e-12 < dist < bar_reach + margin:
        normal[0] = q0 / dist
        normal[1] = q1 / dist
        normal[2] = q2 / dist
        return BAR, bar_reach - dist
    if x[i, 2] < r_i + margin:
        normal[0] = 0.0
        normal[1] = 0.0
        normal[2] = 1.0
        return FLOOR, r_i - x[i, 2]
    return FREE, 0.0


@njit(cache=True, fastmath=False)
def _normal_to(u):
    """A unit vector normal to the unit vector u (a fixed choice, so angles about u are comparable)."""
    if abs(u[0]) < 0.9:
        a0, a1, a2 = 0.0, u[2], -u[1]  # x cross u
    else:
        a0, a1, a2 = -u[2], 0.0, u[0]  # y cross u
    nn = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    return a0 / nn, a1 / nn, a2 / nn


@njit(cache=True, fastmath=False)
def _w_dot(w, surf, stick, cn, k, na, ia, nb, ib):
    """na[ia]^T W_k nb[ib]: W_k = w I when free, w (I - c c^T) when sliding on a surface of normal
    c, 0 when held by static friction."""
    if surf != FREE and stick:
        return 0.0
    d = na[ia, 0] * nb[ib, 0] + na[ia, 1] * nb[ib, 1] + na[ia, 2] * nb[ib, 2]
    if surf != FREE:
        ca = na[ia, 0] * cn[k, 0] + na[ia, 1] * cn[k, 1] + na[ia, 2] * cn[k, 2]
        cb = nb[ib, 0] * cn[k, 0] + nb[ib, 1] * cn[k, 1] + nb[ib, 2] * cn[k, 2]
        d -= ca * cb
    return w * d


@njit(cache=True, fastmath=False)
def chain_step(x, v, inv_m, rad, stuck, tension, seg_len, compliance, n_sub, n_iter, dt, gravity,
               a0, a1, m_drone, inertia_inv, r_attach,
               bar_c, bar_u, bar_r, bar_half_len, mu_bar, mu_ground, static_friction, out):
    """Advance the chain by ``dt`` in ``n_sub`` substeps; returns the mean tension at the drone (N).

    ``x, v`` (n+1, 3): node positions and velocities, node 0 the attach point, node n the weight;
    updated in place. ``inv_m`` (n+1,): inverse node masses (entry 0 unused: the drone's comes from
    ``m_drone, inertia_inv`` (world frame) and ``r_attach``, the attach point from the drone's centre
    of mass in the world frame). ``rad`` (n+1,): contact radius of each node (the cord's; the last:
    the weight's). ``stuck`` (n+1,) int: 1 where a node is held by static friction, ``tension``
    (n,): each segment's tension (N) in the last substep (both carried from step to step). ``compliance``: of one segment (m/N; its length over the
    cord's axial stiffness EA). ``a0, a1``: the attach point at the start and the end of the step
    as the drone moves without the tether. ``bar_*``: the branch (a point on its axis, the unit
    axis, radius, half length, friction). ``static_friction``: 0 for kinetic friction only.
    ``out`` (5, 3): written with the drone's corrections: position, small rotation vector,
    velocity, angular rate (all world frame) and, in row 4, [any node on the bar in the last
    substep (0/1), the weight on the bar (0/1), the highest index of a node on the bar (-1: none)].
    """
    n = x.shape[0] - 1
    h = dt / n_sub
    inv_md = 1.0 / m_drone
    margin = 1e-4  # a node this close to a surface counts as touching it
    alpha = compliance / (h * h)  # XPBD's compliance term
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
    nb = np.empty(3)
    surf = np.zeros(n + 1, np.int64)
    cn = np.zeros((n + 1, 3))  # contact normal of each node on a surface
    push = np.zeros(n + 1)  # normal impulse (times h, per unit inverse mass: a distance) of the substep
    contact_any = 0.0
    weight_contact = 0.0
    highest = -1.0
    tension_sum = 0.0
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
            for k in range(3):
                x[i, k] += h * v[i, k]
        # ---- contacts: which surface each node touches; push out what penetrates ------------
        first = -1
        last = -1
        for i in range(1, n + 1):
            sf, depth = _touch(x, i, rad[i], bar_c, bar_u, bar_r + rad[i], bar_half_len, margin, nb)
            surf[i] = sf
            stuck[i] = 0
            if sf == FREE:
                continue
            cn[i, 0] = nb[0]
            cn[i, 1] = nb[1]
            cn[i, 2] = nb[2]
            if depth > 0.0:
                for k in range(3):
                    x[i, k] += depth * nb[k]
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
            for i in range(first, last + 1):
                px0 = x[i, 0] - bar_c[0]
                px1 = x[i, 1] - bar_c[1]
                px2 = x[i, 2] - bar_c[2]
                # angle about the axis in a fixed frame: e1 any unit vector normal to the axis
                e10, e11, e12 = _normal_to(bar_u)
                e20 = bar_u[1] * e12 - bar_u[2] * e11
                e21 = bar_u[2] * e10 - bar_u[0] * e12
                e22 = bar_u[0] * e11 - bar_u[1] * e10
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
                if abs(seg_len - ln) > viol:
                    viol = abs(seg_len - ln)
            if it >= n_iter and (viol < LENGTH_TOLERANCE * seg_len or it >= n_iter + MAX_EXTRA_ITERATIONS):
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
                d = w0 if j == 0 else _w_dot(inv_m[j], surf[j], stuck[j], cn, j, nrm, j, nrm, j)
                diag[j] = d + _w_dot(inv_m[j + 1], surf[j + 1], stuck[j + 1], cn, j + 1, nrm, j, nrm, j) + alpha
                if j < n - 1:
                    off[j] = -_w_dot(inv_m[j + 1], surf[j + 1], stuck[j + 1], cn, j + 1, nrm, j, nrm, j + 1)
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
            for c in range(3):
                dp[c] += iq[c] * inv_md
                dv[c] += iq[c] * inv_md / h
            dth[0] += th0
            dth[1] += th1
            dth[2] += th2
            dw[0] += th0 / h
            dw[1] += th1 / h
            dw[2] += th2 / h
            x[0, 0] += iq[0] * inv_md + (th1 * r_attach[2] - th2 * r_attach[1])
            x[0, 1] += iq[1] * inv_md + (th2 * r_attach[0] - th0 * r_attach[2])
            x[0, 2] += iq[2] * inv_md + (th0 * r_attach[1] - th1 * r_attach[0])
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
        # ---- what still penetrates goes out; velocities; Coulomb friction on them ------------
        contact_any = 0.0
        weight_contact = 0.0
        highest = -1.0
        for i in range(1, n + 1):
            sf, depth = _touch(x, i, rad[i], bar_c, bar_u, bar_r + rad[i], bar_half_len, 0.0, nb)
            if sf != FREE and depth > 0.0:
                for k in range(3):
                    x[i, k] += depth * nb[k]
                if surf[i] != sf:
                    surf[i] = sf  # the solve moved a free node into a surface
                    stuck[i] = 0
                    cn[i, 0] = nb[0]
                    cn[i, 1] = nb[1]
                    cn[i, 2] = nb[2]
                push[i] += depth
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
            mu = mu_bar if surf[i] == BAR else mu_ground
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
    return tension_sum / n_sub
