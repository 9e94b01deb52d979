"""The compiled PX4-like controller and motors (sim_px4_bridge.px4.control on px4_kernels)
against the straightforward pure-Python implementation they replaced, kept below verbatim as the
reference: the same numbers, to rounding, over a few hundred random vehicles, states, setpoints
and parameter sets, and the same Python interface (attributes, reset, set_params, target)."""

from __future__ import annotations

import math
import random
from typing import Mapping, Sequence

import numpy as np
import pytest

from flightstack.core.frames import Quat, Vec3, quat_conj, quat_mul, rotate
from flightstack.core.px4_params import PX4_PARAMS, default_params
from sim_px4_bridge.px4.control import (AttitudeTarget, MotorModel, PositionTarget, Px4Controller,
                                        attitude_from_thrust_dir, fly)

# ================================================================================================
# Reference: the former pure-Python implementation (git history of sim_px4_bridge/px4/control.py,
# before the numba kernels), unchanged but for the class names.
# ================================================================================================
_DEG = math.pi / 180.0
_MOTORS: tuple[tuple[float, float, float], ...] = (
    (1.0, -1.0, -1.0),   # 1 front right, CCW
    (-1.0, 1.0, -1.0),   # 2 rear left, CCW
    (1.0, 1.0, 1.0),     # 3 front left, CW
    (-1.0, -1.0, 1.0),   # 4 rear right, CW
)


def ref_attitude_from_thrust_dir(z_b: Sequence[float], yaw: float) -> Quat:
    """The attitude whose body z is ``z_b`` (unit, ENU) with heading ``yaw`` (PX4's bodyzToAttitude)."""
    yc = (-math.sin(yaw), math.cos(yaw), 0.0)
    xb = (yc[1] * z_b[2] - yc[2] * z_b[1], yc[2] * z_b[0] - yc[0] * z_b[2], yc[0] * z_b[1] - yc[1] * z_b[0])
    n = math.sqrt(xb[0] ** 2 + xb[1] ** 2 + xb[2] ** 2)
    if n < 1e-6:  # thrust axis horizontal along the heading: any x works
        xb = (0.0, 0.0, 1.0)
    else:
        xb = (xb[0] / n, xb[1] / n, xb[2] / n)
    yb = (z_b[1] * xb[2] - z_b[2] * xb[1], z_b[2] * xb[0] - z_b[0] * xb[2], z_b[0] * xb[1] - z_b[1] * xb[0])
    return _quat_from_axes(xb, yb, z_b)


def _quat_from_axes(x: Sequence[float], y: Sequence[float], z: Sequence[float]) -> Quat:
    """Quaternion of the rotation matrix with columns x, y, z (Shepperd's method)."""
    m00, m11, m22 = x[0], y[1], z[2]
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        return (0.25 * s, (y[2] - z[1]) / s, (z[0] - x[2]) / s, (x[1] - y[0]) / s)
    if m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        return ((y[2] - z[1]) / s, 0.25 * s, (y[0] + x[1]) / s, (z[0] + x[2]) / s)
    if m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        return ((z[0] - x[2]) / s, (y[0] + x[1]) / s, 0.25 * s, (z[1] + y[2]) / s)
    s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
    return ((x[1] - y[0]) / s, (z[0] + x[2]) / s, (z[1] + y[2]) / s, 0.25 * s)


class RefController:
    """Position -> velocity -> acceleration -> thrust and attitude -> body rates -> motors.

    Holds every integrator and filter state; ``reset`` clears all of them, so an episode never
    depends on the one before (the paper's simulator never reset its PID).
    """

    def __init__(self, params: Mapping[str, float], gravity: float = 9.81, thrust_floor: str = "vertical") -> None:
        self.g = gravity
        self.floor_vertical = thrust_floor == "vertical"
        self.set_params(params)
        self.reset()

    # ---- parameters ---------------------------------------------------------------------------
    def set_params(self, params: Mapping[str, float]) -> None:
        """Take (new) PX4 parameter values; the bridge calls this when PARAM_SET changes one."""
        p = dict(params)
        self.params = p
        self.k_pos = (p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"])
        self.k_vel_p = (p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"])
        self.k_vel_i = (p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"])
        self.k_vel_d = (p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"])
        self.vel_max_xy = p["MPC_XY_VEL_MAX"]
        self.vel_max_up = p["MPC_Z_VEL_MAX_UP"]
        self.vel_max_dn = p["MPC_Z_VEL_MAX_DN"]
        self.tilt_max = p["MPC_TILTMAX_AIR"] * _DEG
        self.thr_hover = p["MPC_THR_HOVER"]
        self.thr_min = p["MPC_THR_MIN"]
        self.thr_max = p["MPC_THR_MAX"]
        self.thr_xy_marg = p["MPC_THR_XY_MARG"]
        self.k_att = (p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"])
        self.yaw_w = p["MC_YAW_WEIGHT"]
        self.rate_max = (p["MC_ROLLRATE_MAX"] * _DEG, p["MC_PITCHRATE_MAX"] * _DEG, p["MC_YAWRATE_MAX"] * _DEG)
        kr, kp, ky = p["MC_ROLLRATE_K"], p["MC_PITCHRATE_K"], p["MC_YAWRATE_K"]
        self.k_rate_p = (kr * p["MC_ROLLRATE_P"], kp * p["MC_PITCHRATE_P"], ky * p["MC_YAWRATE_P"])
        self.k_rate_i = (kr * p["MC_ROLLRATE_I"], kp * p["MC_PITCHRATE_I"], ky * p["MC_YAWRATE_I"])
        self.k_rate_d = (kr * p["MC_ROLLRATE_D"], kp * p["MC_PITCHRATE_D"], ky * p["MC_YAWRATE_D"])
        self.rate_int_lim = (p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"])

    def reset(self) -> None:
        """Clear integrators, filters and setpoints."""
        self.vel_int = [0.0, 0.0, 0.0]
        self.rate_int = [0.0, 0.0, 0.0]
        self.prev_vel: Vec3 | None = None
        self.vel_dot = [0.0, 0.0, 0.0]
        self.prev_rate: Vec3 | None = None
        self.target: PositionTarget | AttitudeTarget | None = None
        self.last_thrust = 0.0
        self.last_attitude_sp: Quat = (1.0, 0.0, 0.0, 0.0)
        self.last_rate_sp: Vec3 = (0.0, 0.0, 0.0)

    # ---- one control step ---------------------------------------------------------------------
    def update(self, pos: Vec3, vel: Vec3, q: Quat, rate: Vec3, dt: float) -> tuple[float, float, float, float]:
        """Motor commands in [0, 1] for the current target; zeros if there is none."""
        target = self.target
        if target is None:
            return (0.0, 0.0, 0.0, 0.0)
        if isinstance(target, AttitudeTarget):
            q_sp, thrust = target.attitude, min(max(target.thrust, 0.0), 1.0)
        else:
            q_sp, thrust = self._position_control(target, pos, vel, q, dt)
        self.last_attitude_sp, self.last_thrust = q_sp, thrust
        rate_sp = self._attitude_control(q, q_sp)
        self.last_rate_sp = rate_sp
        torque = self._rate_control(rate_sp, rate, dt)
        return _mix(thrust, torque)

    def _position_control(self, t: PositionTarget, pos: Vec3, vel: Vec3, q: Quat, dt: float) -> tuple[Quat, float]:
        # velocity setpoint: P on position plus feed-forward, PX4's limits
        vff = t.velocity or (0.0, 0.0, 0.0)
        if t.position is not None:
            vsp = [self.k_pos[i] * (t.position[i] - pos[i]) + vff[i] for i in range(3)]
        else:
            vsp = list(vff)
        hxy = math.hypot(vsp[0], vsp[1])
        if hxy > self.vel_max_xy:
            vsp[0] *= self.vel_max_xy / hxy
            vsp[1] *= self.vel_max_xy / hxy
        vsp[2] = min(max(vsp[2], -self.vel_max_dn), self.vel_max_up)

        # velocity derivative for D (on the measurement, low-passed as PX4 does)
        if self.prev_vel is not None and dt > 0.0:
            a = dt / (dt + 1.0 / (2.0 * math.pi * 5.0))
            for i in range(3):
                self.vel_dot[i] += a * ((vel[i] - self.prev_vel[i]) / dt - self.vel_dot[i])
        self.prev_vel = vel

        aff = t.acceleration or (0.0, 0.0, 0.0)
        err = [vsp[i] - vel[i] for i in range(3)]
        acc = [self.k_vel_p[i] * err[i] + self.vel_int[i] - self.k_vel_d[i] * self.vel_dot[i] + aff[i] for i in range(3)]

        # acceleration -> thrust direction (tilt limited) and collective, as PositionControl does
        g = self.g
        zx, zy, zz = acc[0], acc[1], g
        n = math.sqrt(zx * zx + zy * zy + zz * zz)
        zx, zy, zz = zx / n, zy / n, zz / n
        tilt = math.acos(min(1.0, zz))
        if tilt > self.tilt_max:
            h = math.hypot(zx, zy)
            s = math.sin(self.tilt_max) / h
            zx, zy, zz = zx * s, zy * s, math.cos(self.tilt_max)
        hover = self.thr_hover
        collective = (acc[2] * hover / g + hover) / zz
        collective = max(collective, self.thr_min)
        tx, ty, tz = zx * collective, zy * collective, zz * collective

        # saturation: vertical first, then what is left horizontally (PX4's priority)
        tz_sat = min(max(tz, self.thr_min) if self.floor_vertical else tz, self.thr_max)
        thr_max_xy = math.sqrt(max(0.0, self.thr_max ** 2 - tz_sat ** 2))
        thr_max_xy = max(thr_max_xy, min(self.thr_xy_marg, self.thr_max * math.sin(self.tilt_max)))
        hxy = math.hypot(tx, ty)
        if hxy > thr_max_xy:
            tx, ty = tx * thr_max_xy / hxy, ty * thr_max_xy / hxy
            tz_sat = min(tz_sat, math.sqrt(max(0.0, self.thr_max ** 2 - thr_max_xy ** 2)))

        # integrator with PX4's anti-reset-windup: the part of the demand not produced is not integrated
        err_z = err[2]
        if (tz > self.thr_max and err_z > 0.0) or (tz < self.thr_min and err_z < 0.0):
            err_z = 0.0
        acc_prod_x, acc_prod_y = tx * g / hover, ty * g / hover
        arw = 2.0 / self.k_vel_p[0]
        err_x = err[0] - arw * (acc[0] - acc_prod_x) if hxy > thr_max_xy else err[0]
        err_y = err[1] - arw * (acc[1] - acc_prod_y) if hxy > thr_max_xy else err[1]
        self.vel_int[0] += self.k_vel_i[0] * err_x * dt
        self.vel_int[1] += self.k_vel_i[1] * err_y * dt
        self.vel_int[2] += self.k_vel_i[2] * err_z * dt
        self.vel_int[2] = min(max(self.vel_int[2], -g), g)

        thrust = math.sqrt(tx * tx + ty * ty + tz_sat * tz_sat)
        zdir = (tx / thrust, ty / thrust, tz_sat / thrust)
        yaw = t.yaw if t.yaw is not None else _yaw_of(q)
        return ref_attitude_from_thrust_dir(zdir, yaw), thrust

    def _attitude_control(self, q: Quat, qd: Quat) -> Vec3:
        """Body-rate setpoint from the attitude error, tilt first and yaw weighted (AttitudeControl)."""
        e_z = rotate(q, (0.0, 0.0, 1.0))
        e_zd = rotate(qd, (0.0, 0.0, 1.0))
        # shortest rotation taking the current thrust axis to the desired one
        c = e_z[0] * e_zd[0] + e_z[1] * e_zd[1] + e_z[2] * e_zd[2]
        ax = (e_z[1] * e_zd[2] - e_z[2] * e_zd[1], e_z[2] * e_zd[0] - e_z[0] * e_zd[2], e_z[0] * e_zd[1] - e_z[1] * e_zd[0])
        if c > -0.9999:
            w = 1.0 + c
            nrm = math.sqrt(w * w + ax[0] ** 2 + ax[1] ** 2 + ax[2] ** 2)
            q_tilt = (w / nrm, ax[0] / nrm, ax[1] / nrm, ax[2] / nrm)
            qd_red = quat_mul(q_tilt, q)
        else:  # upside down: the reduced target is the full target
            qd_red = qd
        q_mix = quat_mul(quat_conj(qd_red), qd)
        if q_mix[0] < 0.0:
            q_mix = (-q_mix[0], -q_mix[1], -q_mix[2], -q_mix[3])
        mw = min(1.0, max(-1.0, q_mix[0]))
        mz = min(1.0, max(-1.0, q_mix[3]))
        qd = quat_mul(qd_red, (math.cos(self.yaw_w * math.acos(mw)), 0.0, 0.0, math.sin(self.yaw_w * math.asin(mz))))
        qe = quat_mul(quat_conj(q), qd)
        sgn = 2.0 if qe[0] >= 0.0 else -2.0
        rate_sp = []
        for i in range(3):
            r = self.k_att[i] * sgn * qe[i + 1]
            if i == 2:
                r /= max(self.yaw_w, 1e-3)  # PX4 scales the yaw gain back up after weighting
            lim = self.rate_max[i]
            rate_sp.append(min(max(r, -lim), lim))
        return (rate_sp[0], rate_sp[1], rate_sp[2])

    def _rate_control(self, rate_sp: Vec3, rate: Vec3, dt: float) -> Vec3:
        """Normalised torques from the body-rate error (RateControl: P, I with limit, D on the rate)."""
        prev = self.prev_rate
        self.prev_rate = rate
        out = []
        for i in range(3):
            e = rate_sp[i] - rate[i]
            d = (rate[i] - prev[i]) / dt if (prev is not None and dt > 0.0) else 0.0
            u = self.k_rate_p[i] * e + self.rate_int[i] - self.k_rate_d[i] * d
            # PX4 integrates less as the error grows (i_factor) and limits the integral
            i_factor = max(0.0, 1.0 - (e / (400.0 * _DEG)) ** 2)
            lim = self.rate_int_lim[i]
            self.rate_int[i] = min(max(self.rate_int[i] + i_factor * self.k_rate_i[i] * e * dt, -lim), lim)
            out.append(u)
        return (out[0], out[1], out[2])


def _yaw_of(q: Quat) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _mix(thrust: float, torque: Vec3) -> tuple[float, float, float, float]:
    """Quad-X mixing with PX4's priority: roll and pitch first, then thrust, yaw with what is left."""
    r, p, y = torque
    rp = [0.5 * (r * m[1] - p * m[0]) for m in _MOTORS]
    lo, hi = -min(rp), 1.0 - max(rp)  # the collective range that keeps every motor in [0, 1]
    t = min(max(thrust, lo), hi) if lo <= hi else 0.5 * (lo + hi)
    u = [t + d for d in rp]
    ys = [0.5 * y * m[2] for m in _MOTORS]
    k = 1.0
    for ui, yi in zip(u, ys):
        room = (1.0 - ui) if yi > 0.0 else ui
        if abs(yi) > max(room, 0.0):
            k = min(k, max(room, 0.0) / abs(yi))
    return tuple(min(1.0, max(0.0, ui + k * yi)) for ui, yi in zip(u, ys))  # type: ignore[return-value]


class RefMotors:
    """Four motors with first-order lag: commands in [0, 1] to body force (z) and torques (FLU)."""

    def __init__(self, max_thrust_n: float, arm_length_m: float, time_constant_s: float,
                 yaw_moment_coeff_m: float) -> None:
        self.f_max = max_thrust_n / 4.0
        self.d = arm_length_m * math.sqrt(0.5)
        self.tau = time_constant_s
        self.k_yaw = yaw_moment_coeff_m
        self.reset()

    def reset(self, level: float = 0.0) -> None:
        self.u = [level, level, level, level]

    def step(self, cmd: Sequence[float], dt: float) -> tuple[float, Vec3]:
        """Advance the motors by dt; returns (thrust along body z in N, body torque in N m)."""
        a = 1.0 if self.tau <= 0.0 else 1.0 - math.exp(-dt / self.tau)
        u = self.u
        fz = tx = ty = tz = 0.0
        for i in range(4):
            u[i] += a * (cmd[i] - u[i])
            f = u[i] * self.f_max
            mx, my, myaw = _MOTORS[i]
            fz += f
            tx += my * self.d * f
            ty -= mx * self.d * f
            tz += myaw * self.k_yaw * f
        return fz, (tx, ty, tz)


# ================================================================================================
# Tests
# ================================================================================================
REL, ABS = 1e-9, 1e-12  # rounding: CPython's math.hypot and x ** 2 differ from libm's in the last bit


def _close(a: Sequence[float], b: Sequence[float]) -> bool:
    return len(a) == len(b) and all(math.isclose(x, y, rel_tol=REL, abs_tol=ABS) or (math.isnan(x) and math.isnan(y))
                                    for x, y in zip(a, b))


def _unit_quat(rng: random.Random) -> Quat:
    v = [rng.gauss(0.0, 1.0) for _ in range(4)]
    n = math.sqrt(sum(x * x for x in v))
    return (v[0] / n, v[1] / n, v[2] / n, v[3] / n)


def _vec(rng: random.Random, s: float) -> Vec3:
    return (rng.uniform(-s, s), rng.uniform(-s, s), rng.uniform(-s, s))


def _random_params(rng: random.Random) -> dict[str, float]:
    """PX4's defaults, about a third of the controller's parameters drawn within PX4's ranges."""
    p = default_params()
    for name in p:
        if name.startswith(("MPC_", "MC_")) and rng.random() < 0.3:
            spec = PX4_PARAMS[name]
            p[name] = rng.uniform(spec.lo, spec.hi)
    p["MPC_XY_VEL_P_ACC"] = max(p["MPC_XY_VEL_P_ACC"], 1.2)  # the anti-windup divides by it
    p["MPC_THR_MAX"] = max(p["MPC_THR_MAX"], 0.3)  # 0 leaves no thrust: both divide by zero
    return p


def _random_target(rng: random.Random):
    k = rng.randrange(7)
    if k == 0:
        return AttitudeTarget(attitude=_unit_quat(rng), thrust=rng.uniform(-0.2, 1.2))
    if k == 1:
        return None
    return PositionTarget(position=_vec(rng, 6.0) if rng.random() < 0.8 else None,
                          velocity=_vec(rng, 4.0) if rng.random() < 0.5 else None,
                          acceleration=_vec(rng, 10.0) if rng.random() < 0.3 else None,
                          yaw=rng.uniform(-4.0, 4.0) if rng.random() < 0.7 else None)


def _random_state(rng: random.Random, big: bool):
    q = _unit_quat(rng)
    if rng.random() < 0.05:  # (nearly) upside down: AttitudeControl's other branch
        q = (1e-3 * rng.gauss(0, 1), 1.0, 1e-3 * rng.gauss(0, 1), 0.0)
        n = math.sqrt(sum(x * x for x in q))
        q = tuple(x / n for x in q)
    s = 3.0 if big else 1.0
    return _vec(rng, 4.0 * s), _vec(rng, 3.0 * s), q, _vec(rng, 3.0 * s)


def _controller_numbers(c) -> list[float]:
    out = list(c.vel_int) + list(c.rate_int) + list(c.vel_dot) + [c.last_thrust]
    out += list(c.last_attitude_sp) + list(c.last_rate_sp)
    out += list(c.prev_vel or (0.0, 0.0, 0.0)) + list(c.prev_rate or (0.0, 0.0, 0.0))
    return out


def test_controller_matches_the_reference_on_random_states():
    """300 controllers of random parameters, each 25 steps of random states (saturation, tilt
    limit, anti-windup, i_factor, upside-down included) and setpoints changed every 5 steps."""
    rng = random.Random(20240611)
    steps = 0
    for i in range(300):
        params, g = _random_params(rng), rng.choice([9.81, 9.80665])
        floor = ("vertical", "collective")[i % 2]  # [sim] px4_thrust_floor, both ways
        ref, new = RefController(params, g, floor), Px4Controller(params, g, floor)
        big = rng.random() < 0.5
        for k in range(25):
            if k % 5 == 0:
                target = _random_target(rng)
                ref.target = new.target = target
            pos, vel, q, rate = _random_state(rng, big)
            dt = rng.choice([1.0 / 240.0, 1.0 / 240.0, 0.01, 0.0])
            a = ref.update(pos, vel, q, rate, dt)
            b = new.update(pos, vel, q, rate, dt)
            assert type(b) is tuple and len(b) == 4
            assert _close(a, b), (a, b)
            assert _close(_controller_numbers(ref), _controller_numbers(new))
            assert (ref.prev_vel is None) == (new.prev_vel is None)
            assert (ref.prev_rate is None) == (new.prev_rate is None)
            steps += 1
    assert steps == 7500


def test_the_collective_floor_leaves_a_tilted_vehicle_s_vertical_thrust_alone():
    """PX4 floors the collective at MPC_THR_MIN, not its vertical part: asked to sink hard while
    tilted at the limit, the vertical thrust is the floored collective's cosine share (PX4), or
    raised back to the floor ("vertical", the world's trained default), which lifts the vehicle."""
    p = default_params()
    vertical = {}
    for floor in ("vertical", "collective"):
        c = Px4Controller(p, 9.81, floor)
        # 20 m/s^2 forward (tilt-limited at 45 deg) and 9 m/s^2 down: a collective under MPC_THR_MIN
        c.target = PositionTarget(position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0), acceleration=(20.0, 0.0, -9.0))
        c.update((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.01)
        q = c.last_attitude_sp
        vertical[floor] = c.last_thrust * math.cos(2.0 * math.asin(math.hypot(q[1], q[2])))
    thr_min = p["MPC_THR_MIN"]
    assert vertical["collective"] == pytest.approx(thr_min * math.cos(math.radians(p["MPC_TILTMAX_AIR"])))
    assert vertical["vertical"] == pytest.approx(thr_min)
    with pytest.raises(ValueError, match="thrust_floor"):
        Px4Controller(p, 9.81, "both")


def test_controller_matches_the_reference_in_closed_loop():
    """A rough closed loop (a point mass tilted by the attitude setpoint): the states are the
    controller's own, so its integrators and filters carry over many steps."""
    params = default_params()
    ref, new = RefController(params), Px4Controller(params)
    target = PositionTarget(position=(1.0, -0.5, 2.0), velocity=(0.2, 0.0, 0.0), yaw=0.7)
    ref.target = new.target = target
    pos, vel, q, rate = (0.0, 0.0, 1.5), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    dt = 1.0 / 240.0
    for _ in range(2400):
        a = ref.update(pos, vel, q, rate, dt)
        b = new.update(pos, vel, q, rate, dt)
        assert _close(a, b)
        assert _close(_controller_numbers(ref), _controller_numbers(new))
        q = ref.last_attitude_sp
        acc = rotate(q, (0.0, 0.0, 2.0 * 9.81 * ref.last_thrust))
        vel = (vel[0] + acc[0] * dt, vel[1] + acc[1] * dt, vel[2] + (acc[2] - 9.81) * dt)
        pos = (pos[0] + vel[0] * dt, pos[1] + vel[1] * dt, pos[2] + vel[2] * dt)
    assert math.dist(pos, (1.0, -0.5, 2.0)) < 1.0  # it flew to the target (the feed-forward leaves an offset)


def test_motors_match_the_reference():
    rng = random.Random(7)
    for tau in (0.0, 0.02, 0.05):
        args = (rng.uniform(4.0, 12.0), rng.uniform(0.1, 0.3), tau, rng.uniform(0.005, 0.02))
        ref, new = RefMotors(*args), MotorModel(*args)
        level = rng.uniform(0.0, 1.0)
        ref.reset(level)
        new.reset(level)
        for _ in range(200):
            cmd = tuple(rng.uniform(0.0, 1.0) for _ in range(4))
            dt = rng.choice([1.0 / 240.0, 0.01, 0.0])
            fa, ta = ref.step(cmd, dt)
            fb, tb = new.step(cmd, dt)
            assert type(tb) is tuple and _close((fa, *ta), (fb, *tb))
            assert _close(ref.u, new.u)
        assert new.u == pytest.approx(ref.u, rel=REL) and isinstance(new.u, list)


def test_fly_is_update_then_step():
    """``fly`` (the world's one call) gives the same numbers, bit for bit, as rotating the rate
    into the body, ``update`` and ``motors.step`` one by one; disarmed it commands zeros."""
    rng = random.Random(3)
    params = default_params()
    for armed in (True, False):
        c1, c2 = Px4Controller(params), Px4Controller(params)
        m1, m2 = MotorModel(8.0, 0.2, 0.03, 0.016), MotorModel(8.0, 0.2, 0.03, 0.016)
        for k in range(200):
            if k % 20 == 0:
                target = _random_target(rng)
                c1.target = c2.target = target
            pos, vel, q, rate_w = _random_state(rng, False)
            cmd = c1.update(pos, vel, q, rotate(quat_conj(q), rate_w), 1 / 240) if armed else (0.0, 0.0, 0.0, 0.0)
            assert m1.step(cmd, 1 / 240) == fly(c2, m2, armed, pos, vel, q, rate_w, 1 / 240)
            assert _controller_numbers(c1) == _controller_numbers(c2) and m1.u == m2.u


def test_no_target_commands_zeros_and_leaves_the_state():
    c = Px4Controller(default_params())
    assert c.target is None
    before = _controller_numbers(c)
    cmd = c.update((1.0, 2.0, 3.0), (0.5, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.1, 0.0, 0.0), 1 / 240)
    assert cmd == (0.0, 0.0, 0.0, 0.0)
    assert _controller_numbers(c) == before and c.prev_vel is None and c.prev_rate is None


def test_reset_and_attributes_keep_their_former_types():
    c = Px4Controller(default_params())
    t = PositionTarget(position=(0.0, 0.0, 1.0), yaw=0.2)
    c.target = t
    assert c.target is t
    for _ in range(50):
        c.update((0.3, 0.0, 0.5), (0.0, 0.2, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.3, 0.0), 1 / 240)
    assert any(v != 0.0 for v in c.vel_int) and any(v != 0.0 for v in c.rate_int)
    assert isinstance(c.vel_int, list) and isinstance(c.rate_int, list) and isinstance(c.vel_dot, list)
    assert c.prev_vel == (0.0, 0.2, 0.0) and c.prev_rate == (0.0, 0.3, 0.0)
    assert isinstance(c.last_thrust, float) and 0.0 < c.last_thrust <= 1.0
    assert isinstance(c.last_attitude_sp, tuple) and len(c.last_attitude_sp) == 4
    c.reset()
    assert c.vel_int == [0.0, 0.0, 0.0] and c.rate_int == [0.0, 0.0, 0.0] and c.vel_dot == [0.0, 0.0, 0.0]
    assert c.prev_vel is None and c.prev_rate is None and c.target is None
    assert c.last_thrust == 0.0 and c.last_attitude_sp == (1.0, 0.0, 0.0, 0.0) and c.last_rate_sp == (0.0, 0.0, 0.0)
    # the gains as before, and assigning one acts (the compiled step reads them from the same array)
    assert c.k_pos == (0.95, 0.95, 1.0) and c.tilt_max == pytest.approx(math.radians(45.0)) and c.g == 9.81
    c.vel_int = [0.1, -0.2, 0.3]
    assert c.vel_int == [0.1, -0.2, 0.3]


def test_set_params_changes_the_running_controller():
    p = default_params()
    ref, new = RefController(p), Px4Controller(p)
    t = PositionTarget(position=(2.0, 0.0, 1.0))
    ref.target = new.target = t
    state = ((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for step in range(20):
        if step == 10:
            p2 = dict(p, MPC_XY_P=1.7, MPC_TILTMAX_AIR=25.0, MC_ROLLRATE_P=0.3, MC_YAW_WEIGHT=0.9)
            ref.set_params(p2)
            new.set_params(p2)
            assert new.params == p2 and new.k_pos == (1.7, 1.7, 1.0)
        assert _close(ref.update(*state, 1 / 240), new.update(*state, 1 / 240))


def test_inputs_need_not_be_tuples():
    p = default_params()
    a, b = Px4Controller(p), Px4Controller(p)
    a.target = b.target = PositionTarget(position=(1.0, 1.0, 1.0), velocity=[0.1, 0.0, 0.0])
    ma, mb = MotorModel(8.0, 0.2, 0.03, 0.016), MotorModel(8.0, 0.2, 0.03, 0.016)
    for _ in range(5):
        ca = a.update((0.0, 0.0, 1.0), (0.1, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.2), 1 / 240)
        cb = b.update([0.0, 0.0, 1.0], np.array([0.1, 0.0, 0.0]), [1, 0, 0, 0], (0, 0, 0.2), 1 / 240)
        assert ca == cb
        assert ma.step(ca, 1 / 240) == mb.step(list(cb), 1 / 240)
    assert mb.step((1, 0.5, 0, 0), 1 / 240) == ma.step((1.0, 0.5, 0.0, 0.0), 1 / 240)


def test_attitude_from_thrust_dir_matches_the_reference():
    rng = random.Random(11)
    for _ in range(300):
        z = _vec(rng, 1.0)
        n = math.sqrt(sum(x * x for x in z))
        z = (z[0] / n, z[1] / n, z[2] / n)
        yaw = rng.uniform(-4.0, 4.0)
        assert _close(ref_attitude_from_thrust_dir(z, yaw), attitude_from_thrust_dir(z, yaw))
    # thrust axis horizontal along the heading: the degenerate branch
    assert _close(ref_attitude_from_thrust_dir((1.0, 0.0, 0.0), 0.0), attitude_from_thrust_dir((1.0, 0.0, 0.0), 0.0))


def test_division_by_zero_raises_as_before():
    """No thrust at all (MPC_THR_MIN and MPC_THR_MAX at 0, falling): Python raised ZeroDivisionError
    and so does the compiled step, instead of returning NaN."""
    p = dict(default_params(), MPC_THR_MIN=0.0, MPC_THR_MAX=0.0)
    ref, new = RefController(p), Px4Controller(p)
    ref.target = new.target = PositionTarget(position=(0.0, 0.0, 0.0))
    args = ((0.0, 0.0, 5.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1 / 240)
    with pytest.raises(ZeroDivisionError):
        ref.update(*args)
    with pytest.raises(ZeroDivisionError):
        new.update(*args)
