"""A PX4-like multicopter controller: the cascade of mc_pos_control, mc_att_control and
mc_rate_control, a quad-X mixer and first-order motors.

Why our own and not a generic PID: the flight stack under test flies PX4, so the simulated
vehicle must answer setpoints the way PX4 does, with PX4's parameter names and defaults (the
table in ``flightstack.px4_params``). The structure follows PX4's PositionControl,
AttitudeControl and RateControl classes; it works in the world ENU frame with an FLU body (the
bridge converts MAVLink's NED at its edge) and in plain floats, because it runs at every physics
step and small numpy arrays would cost more than the arithmetic.

Pure logic: no PyBullet, no IO. ``update`` takes the measured state and returns the four motor
commands in [0, 1]; ``MotorModel`` turns them into body force and torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

from flightstack.frames import Quat, Vec3, quat_conj, quat_mul, rotate

__all__ = ["PositionTarget", "AttitudeTarget", "Px4Controller", "MotorModel", "attitude_from_thrust_dir"]

_DEG = math.pi / 180.0

# Quad X, PX4 motor order, FLU body: (x sign, y sign, yaw sign) with yaw +1 for a CW rotor
# (its reaction torque turns the body counter-clockwise, +z in FLU).
_MOTORS: tuple[tuple[float, float, float], ...] = (
    (1.0, -1.0, -1.0),   # 1 front right, CCW
    (-1.0, 1.0, -1.0),   # 2 rear left, CCW
    (1.0, 1.0, 1.0),     # 3 front left, CW
    (-1.0, -1.0, 1.0),   # 4 rear right, CW
)


@dataclass(frozen=True)
class PositionTarget:
    """An offboard trajectory setpoint in ENU; None fields are not controlled (PX4's type_mask)."""

    position: Vec3 | None = None
    velocity: Vec3 | None = None
    acceleration: Vec3 | None = None
    yaw: float | None = None  # ENU heading, rad


@dataclass(frozen=True)
class AttitudeTarget:
    """An offboard attitude setpoint: FLU-in-ENU quaternion (w, x, y, z) and thrust in [0, 1]."""

    attitude: Quat
    thrust: float


def attitude_from_thrust_dir(z_b: Sequence[float], yaw: float) -> Quat:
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


class Px4Controller:
    """Position -> velocity -> acceleration -> thrust and attitude -> body rates -> motors.

    Holds every integrator and filter state; ``reset`` clears all of them, so an episode never
    depends on the one before (the paper's simulator never reset its PID).
    """

    def __init__(self, params: Mapping[str, float], gravity: float = 9.81) -> None:
        self.g = gravity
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
        tz_sat = min(max(tz, self.thr_min), self.thr_max)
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
        return attitude_from_thrust_dir(zdir, yaw), thrust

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


class MotorModel:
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
