"""The arithmetic of ``sim_px4_bridge.px4.control``, compiled with numba.

Why: the controller and the motors run at every 240 Hz world step, and in plain Python they cost
as much as the physics (about 60 us a step, measured: tuple maths, ``min``/``max`` calls and
attribute reads). Here one call does a whole control step (position, attitude and rate control
and the mixer) and one call a motor step, in a few microseconds; ``fly_step`` does both, as the
world steps them, in one call (most of a call's cost is numba unboxing its arguments), and
``fly_wrench`` adds what the world then applies to its Bullet body: the airframe's drag and
disturbance, the force and torque in the world frame.

How: every number of a controller lives in one float64 array (``CTRL_SIZE``): its integrator and
filter states, its setpoint and its parameters, at the offsets below; ``Px4Controller`` keeps
that array and shows its parts as the attributes it always had. One array, because each call
from Python unboxes every array argument. The helpers take and return scalars only (an array
argument costs numba a reference count per call: five times slower in the tether solver).

The operations are those of the former pure-Python controller, in the same order, with
Python's own ``min``/``max`` semantics (``_pmin``/``_pmax``: the first argument unless the second
compares smaller/larger) and no fast-math, so results agree to the last bit or, where CPython and
libm differ (``math.hypot``, ``x ** 2``), to rounding. Division by zero raises as in Python.
"""

from __future__ import annotations

import math

from numba import njit

__all__ = ["CTRL_SIZE", "MOTOR_SIZE", "MOTORS", "AIR_SIZE", "control_step", "motor_step", "fly_step", "fly_wrench",
           "attitude_from_thrust_dir", "warm_up"]

_DEG = math.pi / 180.0
_RATE_I_SCALE = 400.0 * _DEG  # RateControl's i_factor: the integral fades out towards 400 deg/s error
_VEL_D_CUTOFF_HZ = 5.0

#: Quad X, PX4 motor order, FLU body: (x sign, y sign, yaw sign) with yaw +1 for a CW rotor
#: (its reaction torque turns the body counter-clockwise, +z in FLU).
MOTORS: tuple[tuple[float, float, float], ...] = (
    (1.0, -1.0, -1.0),   # 1 front right, CCW
    (-1.0, 1.0, -1.0),   # 2 rear left, CCW
    (1.0, 1.0, 1.0),     # 3 front left, CW
    (-1.0, -1.0, 1.0),   # 4 rear right, CW
)
_MX = tuple(mo[0] for mo in MOTORS)
_MY = tuple(mo[1] for mo in MOTORS)
_MYAW = tuple(mo[2] for mo in MOTORS)

# ---- controller array layout ------------------------------------------------------------------
# states
S_VEL_INT = 0        # 3: velocity integrator (acceleration units)
S_RATE_INT = 3       # 3: rate integrator (normalised torque)
S_PREV_VEL = 6       # 3: last measured velocity, valid if S_HAS_PREV_VEL
S_HAS_PREV_VEL = 9
S_VEL_DOT = 10       # 3: low-passed velocity derivative
S_PREV_RATE = 13     # 3: last measured body rate, valid if S_HAS_PREV_RATE
S_HAS_PREV_RATE = 16
S_LAST_THRUST = 17
S_LAST_ATT_SP = 18   # 4: last attitude setpoint (w, x, y, z)
S_LAST_RATE_SP = 22  # 3: last body-rate setpoint
STATE_SIZE = 25
# setpoint
T_MODE = 25          # 0 none (motors off), 1 PositionTarget, 2 AttitudeTarget
T_HAS_POS = 26
T_POS = 27           # 3
T_VEL = 30           # 3: velocity feed-forward (zeros if none)
T_ACC = 33           # 3: acceleration feed-forward (zeros if none)
T_HAS_YAW = 36
T_YAW = 37
T_ATT = 38           # 4: attitude setpoint
T_THRUST = 42        # attitude target's thrust, clipped to [0, 1]
TARGET_START, TARGET_END = 25, 43
MODE_NONE, MODE_POSITION, MODE_ATTITUDE = 0.0, 1.0, 2.0
# parameters
P_G = 43
P_K_POS = 44         # 3
P_K_VEL_P = 47       # 3
P_K_VEL_I = 50       # 3
P_K_VEL_D = 53       # 3
P_VEL_MAX_XY = 56
P_VEL_MAX_UP = 57
P_VEL_MAX_DN = 58
P_TILT_MAX = 59      # rad
P_THR_HOVER = 60
P_THR_MIN = 61
P_THR_MAX = 62
P_THR_XY_MARG = 63
P_K_ATT = 64         # 3
P_YAW_W = 67
P_RATE_MAX = 68      # 3, rad/s
P_K_RATE_P = 71      # 3
P_K_RATE_I = 74      # 3
P_K_RATE_D = 77      # 3
P_RATE_INT_LIM = 80  # 3
P_THR_FLOOR_Z = 83   # 1: MPC_THR_MIN floors the vertical part too; 0: the collective only (PX4)
CTRL_SIZE = 84

# ---- motor array layout -----------------------------------------------------------------------
M_U = 0              # 4: motor states in [0, 1]
M_F_MAX = 4          # N per motor
M_D = 5              # arm's x and y offset, m
M_TAU = 6            # time constant, s
M_K_YAW = 7          # yaw moment per newton, m
MOTOR_SIZE = 8

# ---- airframe array layout (fly_wrench) --------------------------------------------------------
A_ROTOR_DRAG = 0     # rotor momentum drag per unit in-plane velocity, N s/m (rotor_drag_per_s * mass)
A_HULL_K = 1         # 0.5 rho Cd of the hull, kg/m^3
A_FACES = 2          # 3: the hull's face areas normal to body x, y, z, m^2
A_EXTERNAL = 5       # 3: the world-frame disturbance force, N
AIR_SIZE = 8


# ---- scalar helpers ---------------------------------------------------------------------------
@njit(cache=True, fastmath=False, inline="always")
def _pmax(a, b):
    """Python's ``max(a, b)``: a unless b > a (so NaN and signed zeros come out as in Python)."""
    return b if b > a else a


@njit(cache=True, fastmath=False, inline="always")
def _pmin(a, b):
    """Python's ``min(a, b)``: a unless b < a."""
    return b if b < a else a


@njit(cache=True, fastmath=False, inline="always")
def _quat_mul(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product (flightstack.core.frames.quat_mul), scalars in and out."""
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


@njit(cache=True, fastmath=False, inline="always")
def _rotate(w, x, y, z, vx, vy, vz):
    """(vx, vy, vz) rotated by (w, x, y, z) (flightstack.core.frames.rotate)."""
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty),
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


@njit(cache=True, fastmath=False)
def _quat_from_axes(x0, x1, x2, y0, y1, y2, z0, z1, z2):
    """Quaternion of the rotation matrix with columns x, y, z (Shepperd's method)."""
    m00, m11, m22 = x0, y1, z2
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        return (0.25 * s, (y2 - z1) / s, (z0 - x2) / s, (x1 - y0) / s)
    if m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        return ((y2 - z1) / s, 0.25 * s, (y0 + x1) / s, (z0 + x2) / s)
    if m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        return ((z0 - x2) / s, (y0 + x1) / s, 0.25 * s, (z1 + y2) / s)
    s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
    return ((x1 - y0) / s, (z0 + x2) / s, (z1 + y2) / s, 0.25 * s)


@njit(cache=True, fastmath=False)
def attitude_from_thrust_dir(z0, z1, z2, yaw):
    """The attitude whose body z is (z0, z1, z2) (unit, ENU) with heading ``yaw`` (PX4's bodyzToAttitude)."""
    yc0, yc1, yc2 = -math.sin(yaw), math.cos(yaw), 0.0
    xb0 = yc1 * z2 - yc2 * z1
    xb1 = yc2 * z0 - yc0 * z2
    xb2 = yc0 * z1 - yc1 * z0
    n = math.sqrt(xb0 ** 2 + xb1 ** 2 + xb2 ** 2)
    if n < 1e-6:  # thrust axis horizontal along the heading: any x works
        xb0, xb1, xb2 = 0.0, 0.0, 1.0
    else:
        xb0, xb1, xb2 = xb0 / n, xb1 / n, xb2 / n
    yb0 = z1 * xb2 - z2 * xb1
    yb1 = z2 * xb0 - z0 * xb2
    yb2 = z0 * xb1 - z1 * xb0
    return _quat_from_axes(xb0, xb1, xb2, yb0, yb1, yb2, z0, z1, z2)


# ---- the controller ---------------------------------------------------------------------------
@njit(cache=True, fastmath=False)
def _position_control(m, p0, p1, p2, v0, v1, v2, qw, qx, qy, qz, dt):
    """PositionControl: the attitude setpoint and collective thrust; updates the velocity
    integrator and derivative filter in ``m``. Returns (w, x, y, z, thrust)."""
    # velocity setpoint: P on position plus feed-forward, PX4's limits
    if m[T_HAS_POS] != 0.0:
        s0 = m[P_K_POS] * (m[T_POS] - p0) + m[T_VEL]
        s1 = m[P_K_POS + 1] * (m[T_POS + 1] - p1) + m[T_VEL + 1]
        s2 = m[P_K_POS + 2] * (m[T_POS + 2] - p2) + m[T_VEL + 2]
    else:
        s0, s1, s2 = m[T_VEL], m[T_VEL + 1], m[T_VEL + 2]
    vmax_xy = m[P_VEL_MAX_XY]
    hxy = math.hypot(s0, s1)
    if hxy > vmax_xy:
        s0 *= vmax_xy / hxy
        s1 *= vmax_xy / hxy
    s2 = _pmin(_pmax(s2, -m[P_VEL_MAX_DN]), m[P_VEL_MAX_UP])

    # velocity derivative for D (on the measurement, low-passed as PX4 does)
    if m[S_HAS_PREV_VEL] != 0.0 and dt > 0.0:
        a = dt / (dt + 1.0 / (2.0 * math.pi * _VEL_D_CUTOFF_HZ))
        m[S_VEL_DOT] += a * ((v0 - m[S_PREV_VEL]) / dt - m[S_VEL_DOT])
        m[S_VEL_DOT + 1] += a * ((v1 - m[S_PREV_VEL + 1]) / dt - m[S_VEL_DOT + 1])
        m[S_VEL_DOT + 2] += a * ((v2 - m[S_PREV_VEL + 2]) / dt - m[S_VEL_DOT + 2])
    m[S_PREV_VEL] = v0
    m[S_PREV_VEL + 1] = v1
    m[S_PREV_VEL + 2] = v2
    m[S_HAS_PREV_VEL] = 1.0

    e0, e1, e2 = s0 - v0, s1 - v1, s2 - v2
    acc0 = m[P_K_VEL_P] * e0 + m[S_VEL_INT] - m[P_K_VEL_D] * m[S_VEL_DOT] + m[T_ACC]
    acc1 = m[P_K_VEL_P + 1] * e1 + m[S_VEL_INT + 1] - m[P_K_VEL_D + 1] * m[S_VEL_DOT + 1] + m[T_ACC + 1]
    acc2 = m[P_K_VEL_P + 2] * e2 + m[S_VEL_INT + 2] - m[P_K_VEL_D + 2] * m[S_VEL_DOT + 2] + m[T_ACC + 2]

    # acceleration -> thrust direction (tilt limited) and collective, as PositionControl does
    g = m[P_G]
    tilt_max = m[P_TILT_MAX]
    thr_min, thr_max = m[P_THR_MIN], m[P_THR_MAX]
    zx, zy, zz = acc0, acc1, g
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    tilt = math.acos(_pmin(1.0, zz))
    if tilt > tilt_max:
        h = math.hypot(zx, zy)
        s = math.sin(tilt_max) / h
        zx, zy, zz = zx * s, zy * s, math.cos(tilt_max)
    hover = m[P_THR_HOVER]
    collective = (acc2 * hover / g + hover) / zz
    collective = _pmax(collective, thr_min)
    tx, ty, tz = zx * collective, zy * collective, zz * collective

    # saturation: vertical first, then what is left horizontally (PX4's priority). PX4 floors the
    # collective only (above); P_THR_FLOOR_Z floors the vertical part again, which on a tilted
    # vehicle raises it (the world's policies were trained so: [sim] px4_thrust_floor)
    tz_sat = _pmin(_pmax(tz, thr_min) if m[P_THR_FLOOR_Z] > 0.5 else tz, thr_max)
    thr_max_xy = math.sqrt(_pmax(0.0, thr_max ** 2 - tz_sat ** 2))
    thr_max_xy = _pmax(thr_max_xy, _pmin(m[P_THR_XY_MARG], thr_max * math.sin(tilt_max)))
    hxy = math.hypot(tx, ty)
    sat_xy = hxy > thr_max_xy
    if sat_xy:
        tx, ty = tx * thr_max_xy / hxy, ty * thr_max_xy / hxy
        tz_sat = _pmin(tz_sat, math.sqrt(_pmax(0.0, thr_max ** 2 - thr_max_xy ** 2)))

    # integrator with PX4's anti-reset-windup: the part of the demand not produced is not integrated
    err_z = e2
    if (tz > thr_max and err_z > 0.0) or (tz < thr_min and err_z < 0.0):
        err_z = 0.0
    acc_prod_x, acc_prod_y = tx * g / hover, ty * g / hover
    arw = 2.0 / m[P_K_VEL_P]
    err_x = e0 - arw * (acc0 - acc_prod_x) if sat_xy else e0
    err_y = e1 - arw * (acc1 - acc_prod_y) if sat_xy else e1
    m[S_VEL_INT] += m[P_K_VEL_I] * err_x * dt
    m[S_VEL_INT + 1] += m[P_K_VEL_I + 1] * err_y * dt
    m[S_VEL_INT + 2] += m[P_K_VEL_I + 2] * err_z * dt
    m[S_VEL_INT + 2] = _pmin(_pmax(m[S_VEL_INT + 2], -g), g)

    thrust = math.sqrt(tx * tx + ty * ty + tz_sat * tz_sat)
    d0, d1, d2 = tx / thrust, ty / thrust, tz_sat / thrust
    if m[T_HAS_YAW] != 0.0:
        yaw = m[T_YAW]
    else:
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    aw, ax, ay, az = attitude_from_thrust_dir(d0, d1, d2, yaw)
    return aw, ax, ay, az, thrust


@njit(cache=True, fastmath=False)
def _attitude_control(m, qw, qx, qy, qz, dw, dx, dy, dz):
    """AttitudeControl: body-rate setpoint from the attitude error, tilt first and yaw weighted."""
    e0, e1, e2 = _rotate(qw, qx, qy, qz, 0.0, 0.0, 1.0)
    f0, f1, f2 = _rotate(dw, dx, dy, dz, 0.0, 0.0, 1.0)
    # shortest rotation taking the current thrust axis to the desired one
    c = e0 * f0 + e1 * f1 + e2 * f2
    a0 = e1 * f2 - e2 * f1
    a1 = e2 * f0 - e0 * f2
    a2 = e0 * f1 - e1 * f0
    if c > -0.9999:
        w = 1.0 + c
        nrm = math.sqrt(w * w + a0 ** 2 + a1 ** 2 + a2 ** 2)
        rw, rx, ry, rz = _quat_mul(w / nrm, a0 / nrm, a1 / nrm, a2 / nrm, qw, qx, qy, qz)
    else:  # upside down: the reduced target is the full target
        rw, rx, ry, rz = dw, dx, dy, dz
    mw, mx, my, mz = _quat_mul(rw, -rx, -ry, -rz, dw, dx, dy, dz)
    if mw < 0.0:
        mw, mx, my, mz = -mw, -mx, -my, -mz
    mw = _pmin(1.0, _pmax(-1.0, mw))
    mz = _pmin(1.0, _pmax(-1.0, mz))
    yaw_w = m[P_YAW_W]
    nw, nx, ny, nz = _quat_mul(rw, rx, ry, rz, math.cos(yaw_w * math.acos(mw)), 0.0, 0.0,
                               math.sin(yaw_w * math.asin(mz)))
    ew, ex, ey, ez = _quat_mul(qw, -qx, -qy, -qz, nw, nx, ny, nz)
    sgn = 2.0 if ew >= 0.0 else -2.0
    r0 = m[P_K_ATT] * sgn * ex
    r1 = m[P_K_ATT + 1] * sgn * ey
    r2 = m[P_K_ATT + 2] * sgn * ez
    r2 /= _pmax(yaw_w, 1e-3)  # PX4 scales the yaw gain back up after weighting
    lim = m[P_RATE_MAX]
    r0 = _pmin(_pmax(r0, -lim), lim)
    lim = m[P_RATE_MAX + 1]
    r1 = _pmin(_pmax(r1, -lim), lim)
    lim = m[P_RATE_MAX + 2]
    r2 = _pmin(_pmax(r2, -lim), lim)
    return r0, r1, r2


@njit(cache=True, fastmath=False)
def _rate_axis(m, i, rate_sp, rate, has_prev, dt):
    """RateControl on one axis: P, I with limit and i_factor, D on the measured rate."""
    prev = m[S_PREV_RATE + i]
    m[S_PREV_RATE + i] = rate
    e = rate_sp - rate
    d = (rate - prev) / dt if (has_prev and dt > 0.0) else 0.0
    ri = m[S_RATE_INT + i]
    u = m[P_K_RATE_P + i] * e + ri - m[P_K_RATE_D + i] * d
    # PX4 integrates less as the error grows (i_factor) and limits the integral
    i_factor = _pmax(0.0, 1.0 - (e / _RATE_I_SCALE) ** 2)
    lim = m[P_RATE_INT_LIM + i]
    m[S_RATE_INT + i] = _pmin(_pmax(ri + i_factor * m[P_K_RATE_I + i] * e * dt, -lim), lim)
    return u


@njit(cache=True, fastmath=False)
def _mix(thrust, r, p, y):
    """Quad-X mixing with PX4's priority: roll and pitch first, then thrust, yaw with what is left."""
    rp0 = 0.5 * (r * _MY[0] - p * _MX[0])
    rp1 = 0.5 * (r * _MY[1] - p * _MX[1])
    rp2 = 0.5 * (r * _MY[2] - p * _MX[2])
    rp3 = 0.5 * (r * _MY[3] - p * _MX[3])
    lo = -_pmin(_pmin(_pmin(rp0, rp1), rp2), rp3)
    hi = 1.0 - _pmax(_pmax(_pmax(rp0, rp1), rp2), rp3)  # the collective range that keeps every motor in [0, 1]
    t = _pmin(_pmax(thrust, lo), hi) if lo <= hi else 0.5 * (lo + hi)
    u0, u1, u2, u3 = t + rp0, t + rp1, t + rp2, t + rp3
    y0, y1, y2, y3 = 0.5 * y * _MYAW[0], 0.5 * y * _MYAW[1], 0.5 * y * _MYAW[2], 0.5 * y * _MYAW[3]
    k = 1.0
    k = _yaw_room(k, u0, y0)
    k = _yaw_room(k, u1, y1)
    k = _yaw_room(k, u2, y2)
    k = _yaw_room(k, u3, y3)
    return (_pmin(1.0, _pmax(0.0, u0 + k * y0)), _pmin(1.0, _pmax(0.0, u1 + k * y1)),
            _pmin(1.0, _pmax(0.0, u2 + k * y2)), _pmin(1.0, _pmax(0.0, u3 + k * y3)))


@njit(cache=True, fastmath=False, inline="always")
def _yaw_room(k, ui, yi):
    room = (1.0 - ui) if yi > 0.0 else ui
    if abs(yi) > _pmax(room, 0.0):
        k = _pmin(k, _pmax(room, 0.0) / abs(yi))
    return k


@njit(cache=True, fastmath=False)
def control_step(m, pos, vel, q, rate, dt):
    """One step of ``Px4Controller.update`` on the controller array ``m`` (layout above):
    position (or the attitude target), attitude and rate control, mixer. ``pos``, ``vel``,
    ``q`` (w, x, y, z) and ``rate`` (body FLU) are tuples. Returns the four motor commands."""
    mode = m[T_MODE]
    if mode == MODE_NONE:
        return (0.0, 0.0, 0.0, 0.0)
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    if mode == MODE_ATTITUDE:
        dw, dx, dy, dz, thrust = m[T_ATT], m[T_ATT + 1], m[T_ATT + 2], m[T_ATT + 3], m[T_THRUST]
    else:
        dw, dx, dy, dz, thrust = _position_control(m, pos[0], pos[1], pos[2], vel[0], vel[1], vel[2],
                                                   qw, qx, qy, qz, dt)
    m[S_LAST_ATT_SP] = dw
    m[S_LAST_ATT_SP + 1] = dx
    m[S_LAST_ATT_SP + 2] = dy
    m[S_LAST_ATT_SP + 3] = dz
    m[S_LAST_THRUST] = thrust
    r0, r1, r2 = _attitude_control(m, qw, qx, qy, qz, dw, dx, dy, dz)
    m[S_LAST_RATE_SP] = r0
    m[S_LAST_RATE_SP + 1] = r1
    m[S_LAST_RATE_SP + 2] = r2
    has_prev = m[S_HAS_PREV_RATE] != 0.0
    m[S_HAS_PREV_RATE] = 1.0
    u0 = _rate_axis(m, 0, r0, rate[0], has_prev, dt)
    u1 = _rate_axis(m, 1, r1, rate[1], has_prev, dt)
    u2 = _rate_axis(m, 2, r2, rate[2], has_prev, dt)
    return _mix(thrust, u0, u1, u2)


# ---- the motors -------------------------------------------------------------------------------
@njit(cache=True, fastmath=False)
def motor_step(m, cmd, dt):
    """One step of ``MotorModel.step`` on the motor array ``m`` (layout above): first-order lag
    towards ``cmd`` (4 values in [0, 1]); returns (thrust along body z in N, (torque x, y, z) in N m)."""
    tau = m[M_TAU]
    a = 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)
    f_max, d, k_yaw = m[M_F_MAX], m[M_D], m[M_K_YAW]
    c = (float(cmd[0]), float(cmd[1]), float(cmd[2]), float(cmd[3]))  # constant indices: any 4-tuple
    fz = tx = ty = tz = 0.0
    for i in range(4):
        m[M_U + i] += a * (c[i] - m[M_U + i])
        f = m[M_U + i] * f_max
        fz += f
        tx += _MY[i] * d * f
        ty -= _MX[i] * d * f
        tz += _MYAW[i] * k_yaw * f
    return fz, (tx, ty, tz)


# ---- both, as the world steps them ------------------------------------------------------------
@njit(cache=True, fastmath=False)
def fly_step(ctrl, mot, armed, pos, vel, q, rate_w, dt):
    """A world step's control and motors in one call: ``control_step`` (if ``armed``; motors
    commanded to zero otherwise) on the body rates of the world-frame ``rate_w``, then
    ``motor_step``. Returns what ``motor_step`` returns."""
    if armed:
        qw, qx, qy, qz = q[0], q[1], q[2], q[3]
        rate_b = _rotate(qw, -qx, -qy, -qz, rate_w[0], rate_w[1], rate_w[2])  # frames.rotate(quat_conj(q), rate_w)
        cmd = control_step(ctrl, pos, vel, q, rate_b, dt)
    else:
        cmd = (0.0, 0.0, 0.0, 0.0)
    return motor_step(mot, cmd, dt)


@njit(cache=True, fastmath=False)
def fly_wrench(ctrl, mot, armed, pos, vel, q, rate_w, dt, air):
    """``fly_step``, then the world-frame force and torque on the airframe, in one call (the world's
    step): thrust along body z, minus the rotor momentum drag (``air[A_ROTOR_DRAG]`` times the
    velocity in the rotor plane), minus the hull's quadratic drag (``air[A_HULL_K]`` times the
    box's area projected along the velocity, times |v| v), plus the disturbance
    ``air[A_EXTERNAL:]``; the body torque rotated into the world frame. The operations and their
    order are those of the Python step it replaces (``frames.rotate``), so the force is the same
    to the last bit. Returns ((fx, fy, fz), (tx, ty, tz))."""
    fz, tau_b = fly_step(ctrl, mot, armed, pos, vel, q, rate_w, dt)
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    z0, z1, z2 = _rotate(qw, qx, qy, qz, 0.0, 0.0, 1.0)  # body z in the world
    v0, v1, v2 = vel[0], vel[1], vel[2]
    vz = v0 * z0 + v1 * z1 + v2 * z2
    b0, b1, b2 = _rotate(qw, -qx, -qy, -qz, v0, v1, v2)  # the velocity in the body frame
    kd = air[A_ROTOR_DRAG]
    kh = air[A_HULL_K] * (abs(b0) * air[A_FACES] + abs(b1) * air[A_FACES + 1] + abs(b2) * air[A_FACES + 2])
    f = (fz * z0 - kd * (v0 - vz * z0) - kh * v0 + air[A_EXTERNAL],
         fz * z1 - kd * (v1 - vz * z1) - kh * v1 + air[A_EXTERNAL + 1],
         fz * z2 - kd * (v2 - vz * z2) - kh * v2 + air[A_EXTERNAL + 2])
    return f, _rotate(qw, qx, qy, qz, tau_b[0], tau_b[1], tau_b[2])


_warm = False


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels now, with the argument types the world
    and the classes pass (float64 arrays, float tuples, a float dt): their first call otherwise
    stalls a running step (tens of ms from the cache, about 10 s when it compiles), which a
    lockstep bridge in flight cannot afford (the flight stack's mocap timeout is 0.1 s). Cheap
    after the first call; ``Px4Controller`` and ``MotorModel`` call it when built."""
    global _warm
    if _warm:
        return
    import numpy as np

    ctrl, mot = np.zeros(CTRL_SIZE), np.zeros(MOTOR_SIZE)  # no target, tau 0: nothing divides
    v, q = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
    control_step(ctrl, v, v, q, v, 0.01)
    motor_step(mot, (0.0, 0.0, 0.0, 0.0), 0.01)
    fly_step(ctrl, mot, True, v, v, q, v, 0.01)
    fly_wrench(ctrl, mot, True, v, v, q, v, 0.01, np.zeros(AIR_SIZE))
    attitude_from_thrust_dir(0.0, 0.0, 1.0, 0.0)
    _warm = True
