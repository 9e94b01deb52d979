"""A PX4-like multicopter controller: the cascade of mc_pos_control, mc_att_control and
mc_rate_control, a quad-X mixer and first-order motors.

Why our own and not a generic PID: the flight stack under test flies PX4, so the simulated
vehicle must answer setpoints the way PX4 does, with PX4's parameter names and defaults (the
table in ``flightstack.core.px4_params``). The structure follows PX4's PositionControl,
AttitudeControl and RateControl classes; it works in the world ENU frame with an FLU body (the
bridge converts MAVLink's NED at its edge).

It runs at every physics step, so its arithmetic is compiled (``sim_px4_bridge.px4.kernels``,
numba): every integrator, filter, setpoint and parameter of a controller lives in one float64
array, which one compiled call per step reads and updates; the classes here keep the Python
interface (parameters in, setpoints as dataclasses, the states as the attributes they always
were, read from and written to that array). In plain Python the controller and the motors cost
as much as the physics (about 60 us a step, measured); compiled, a few microseconds.

Pure logic: no PyBullet, no IO. ``update`` takes the measured state and returns the four motor
commands in [0, 1]; ``MotorModel`` turns them into body force and torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from flightstack.core.config import PX4_THRUST_FLOORS
from flightstack.core.frames import Quat, Vec3
from sim_px4_bridge.px4 import kernels as _k

__all__ = ["PositionTarget", "AttitudeTarget", "Px4Controller", "MotorModel", "attitude_from_thrust_dir", "fly"]

_DEG = math.pi / 180.0

# Quad X, PX4 motor order, FLU body: (x sign, y sign, yaw sign) with yaw +1 for a CW rotor
# (its reaction torque turns the body counter-clockwise, +z in FLU).
_MOTORS: tuple[tuple[float, float, float], ...] = _k.MOTORS

_control_step = _k.control_step
_motor_step = _k.motor_step
_fly_step = _k.fly_step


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
    return _k.attitude_from_thrust_dir(float(z_b[0]), float(z_b[1]), float(z_b[2]), float(yaw))


# ---- attributes that live in a float64 array (the object's ``_mem``) --------------------------
class _Num:
    """A float at ``_mem[i]``."""

    def __init__(self, i: int) -> None:
        self.i = i

    def __get__(self, obj: Any, cls: type | None = None) -> Any:
        if obj is None:
            return self
        return obj._mem.item(self.i)

    def __set__(self, obj: Any, value: float) -> None:
        obj._mem[self.i] = value


class _Vec:
    """``n`` floats from ``_mem[i]``, read as a tuple (or a list, as the former attribute was)."""

    def __init__(self, i: int, n: int, as_list: bool = False) -> None:
        self.i, self.n, self.as_list = i, n, as_list

    def __get__(self, obj: Any, cls: type | None = None) -> Any:
        if obj is None:
            return self
        v = obj._mem[self.i:self.i + self.n].tolist()
        return v if self.as_list else tuple(v)

    def __set__(self, obj: Any, value: Sequence[float]) -> None:
        if len(value) != self.n:
            raise ValueError(f"expected {self.n} values, got {len(value)}")
        obj._mem[self.i:self.i + self.n] = value


class _OptVec(_Vec):
    """A ``_Vec`` that may be None (a flag at ``_mem[flag]``)."""

    def __init__(self, i: int, n: int, flag: int) -> None:
        super().__init__(i, n)
        self.flag = flag

    def __get__(self, obj: Any, cls: type | None = None) -> Any:
        if obj is None:
            return self
        return super().__get__(obj) if obj._mem[self.flag] != 0.0 else None

    def __set__(self, obj: Any, value: Sequence[float] | None) -> None:
        if value is None:
            obj._mem[self.flag] = 0.0
            obj._mem[self.i:self.i + self.n] = 0.0
        else:
            super().__set__(obj, value)
            obj._mem[self.flag] = 1.0


class Px4Controller:
    """Position -> velocity -> acceleration -> thrust and attitude -> body rates -> motors.

    Holds every integrator and filter state; ``reset`` clears all of them, so an episode never
    depends on the one before (the paper's simulator never reset its PID). The states,
    setpoint and parameters are the attributes below, stored in one float64 array (``_mem``,
    layout in ``px4_kernels``) that the compiled step reads and updates; writing an attribute
    (a gain, an integrator) acts from the next ``update`` on, as before. Reading one gives a
    copy (``vel_int`` a new list each time): change a state by assigning it, not in place.
    """

    # states
    vel_int = _Vec(_k.S_VEL_INT, 3, as_list=True)
    rate_int = _Vec(_k.S_RATE_INT, 3, as_list=True)
    prev_vel = _OptVec(_k.S_PREV_VEL, 3, _k.S_HAS_PREV_VEL)
    vel_dot = _Vec(_k.S_VEL_DOT, 3, as_list=True)
    prev_rate = _OptVec(_k.S_PREV_RATE, 3, _k.S_HAS_PREV_RATE)
    last_thrust = _Num(_k.S_LAST_THRUST)
    last_attitude_sp = _Vec(_k.S_LAST_ATT_SP, 4)
    last_rate_sp = _Vec(_k.S_LAST_RATE_SP, 3)
    # parameters (set_params fills them from PX4's names)
    g = _Num(_k.P_G)
    k_pos = _Vec(_k.P_K_POS, 3)
    k_vel_p = _Vec(_k.P_K_VEL_P, 3)
    k_vel_i = _Vec(_k.P_K_VEL_I, 3)
    k_vel_d = _Vec(_k.P_K_VEL_D, 3)
    vel_max_xy = _Num(_k.P_VEL_MAX_XY)
    vel_max_up = _Num(_k.P_VEL_MAX_UP)
    vel_max_dn = _Num(_k.P_VEL_MAX_DN)
    tilt_max = _Num(_k.P_TILT_MAX)
    thr_hover = _Num(_k.P_THR_HOVER)
    thr_min = _Num(_k.P_THR_MIN)
    thr_max = _Num(_k.P_THR_MAX)
    thr_xy_marg = _Num(_k.P_THR_XY_MARG)
    k_att = _Vec(_k.P_K_ATT, 3)
    yaw_w = _Num(_k.P_YAW_W)
    rate_max = _Vec(_k.P_RATE_MAX, 3)
    k_rate_p = _Vec(_k.P_K_RATE_P, 3)
    k_rate_i = _Vec(_k.P_K_RATE_I, 3)
    k_rate_d = _Vec(_k.P_K_RATE_D, 3)
    rate_int_lim = _Vec(_k.P_RATE_INT_LIM, 3)
    thr_floor_vertical = _Num(_k.P_THR_FLOOR_Z)  # 1.0: MPC_THR_MIN floors the vertical part too

    def __init__(self, params: Mapping[str, float], gravity: float = 9.81, thrust_floor: str = "vertical") -> None:
        """``thrust_floor``: ``[sim] px4_thrust_floor`` ("vertical" or "collective", PX4's own)."""
        _k.warm_up()  # the kernels' first call loads or compiles them: here, not in a running step
        if thrust_floor not in PX4_THRUST_FLOORS:
            raise ValueError(f"thrust_floor {thrust_floor!r}: one of {PX4_THRUST_FLOORS}")
        self._mem = np.zeros(_k.CTRL_SIZE)
        self._target: PositionTarget | AttitudeTarget | None = None
        self.g = gravity
        self.thr_floor_vertical = 1.0 if thrust_floor == "vertical" else 0.0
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
        self._mem[:_k.STATE_SIZE] = 0.0
        self._mem[_k.S_LAST_ATT_SP] = 1.0  # identity attitude setpoint
        self.target = None

    # ---- setpoint -----------------------------------------------------------------------------
    @property
    def target(self) -> PositionTarget | AttitudeTarget | None:
        """The setpoint ``update`` tracks (None: motors off); setting it copies its numbers into
        the controller's array, so it is read once, not at every step."""
        return self._target

    @target.setter
    def target(self, target: PositionTarget | AttitudeTarget | None) -> None:
        if target is None:
            row = [_k.MODE_NONE] + [0.0] * (_k.TARGET_END - _k.TARGET_START - 1)
        elif isinstance(target, AttitudeTarget):
            row = [_k.MODE_ATTITUDE] + [0.0] * 12 + list(target.attitude) + [min(max(target.thrust, 0.0), 1.0)]
        else:
            pos, yaw = target.position, target.yaw
            row = ([_k.MODE_POSITION, 0.0 if pos is None else 1.0]
                   + list(pos if pos is not None else (0.0, 0.0, 0.0))
                   + list(target.velocity or (0.0, 0.0, 0.0))
                   + list(target.acceleration or (0.0, 0.0, 0.0))
                   + [0.0 if yaw is None else 1.0, 0.0 if yaw is None else yaw]
                   + [0.0] * 5)
        if len(row) != _k.TARGET_END - _k.TARGET_START:
            raise ValueError(f"malformed target {target!r}")
        self._mem[_k.TARGET_START:_k.TARGET_END] = row
        self._target = target

    # ---- one control step ---------------------------------------------------------------------
    def update(self, pos: Vec3, vel: Vec3, q: Quat, rate: Vec3, dt: float) -> tuple[float, float, float, float]:
        """Motor commands in [0, 1] for the current target; zeros if there is none.

        Position (or the attitude target), attitude and rate control and the mixer, in one
        compiled call (``px4_kernels.control_step``)."""
        if type(pos) is not tuple or type(vel) is not tuple or type(q) is not tuple or type(rate) is not tuple:
            pos, vel, q, rate = tuple(pos), tuple(vel), tuple(q), tuple(rate)  # one compiled variant
        return _control_step(self._mem, pos, vel, q, rate, dt)


class MotorModel:
    """Four motors with first-order lag: commands in [0, 1] to body force (z) and torques (FLU)."""

    u = _Vec(_k.M_U, 4, as_list=True)
    f_max = _Num(_k.M_F_MAX)
    d = _Num(_k.M_D)
    tau = _Num(_k.M_TAU)
    k_yaw = _Num(_k.M_K_YAW)

    def __init__(self, max_thrust_n: float, arm_length_m: float, time_constant_s: float,
                 yaw_moment_coeff_m: float) -> None:
        _k.warm_up()
        self._mem = np.zeros(_k.MOTOR_SIZE)
        self.f_max = max_thrust_n / 4.0
        self.d = arm_length_m * math.sqrt(0.5)
        self.tau = time_constant_s
        self.k_yaw = yaw_moment_coeff_m
        self.reset()

    def reset(self, level: float = 0.0) -> None:
        self.u = [level, level, level, level]

    def step(self, cmd: Sequence[float], dt: float) -> tuple[float, Vec3]:
        """Advance the motors by dt; returns (thrust along body z in N, body torque in N m)."""
        if type(cmd) is not tuple:
            cmd = tuple(cmd)
        return _motor_step(self._mem, cmd, dt)


def fly(controller: Px4Controller, motors: MotorModel, armed: bool, pos: Vec3, vel: Vec3, q: Quat,
        rate_w: Vec3, dt: float) -> tuple[float, Vec3]:
    """One step of the vehicle's control as the world runs it, in one compiled call: if
    ``armed``, ``controller.update`` on the body rates of the world-frame ``rate_w``
    (``rotate(quat_conj(q), rate_w)``), else zero commands; then ``motors.step``. Returns what
    ``motors.step`` returns; the same numbers as those calls one by one."""
    if type(pos) is not tuple or type(vel) is not tuple or type(q) is not tuple or type(rate_w) is not tuple:
        pos, vel, q, rate_w = tuple(pos), tuple(vel), tuple(q), tuple(rate_w)
    return _fly_step(controller._mem, motors._mem, armed, pos, vel, q, rate_w, dt)
