"""Where the vehicle is while it flies a waypoint path: PX4's position loop as a point mass.

Why the open-loop rollout needs it: a path policy was trained on the drone's *measured* position,
which on an agile path runs up to half a metre behind the policy's own waypoints (the position
loop's lag). A rollout that feeds the policy its previous waypoint as the position shows it a
vehicle that is not where the vehicle would be, and the rolled-out path drifts off the one the
closed loop flies from the same start (``docs/missions.md``, "The open-loop rollout"). This model
is the cheapest thing that puts the rolled-out vehicle where the vehicle flies: PX4's
``PositionControl`` (position P with the velocity feed-forward, velocity PID with the acceleration
feed-forward, its velocity limits and the tilt limit on the horizontal demand) driving a point
mass whose thrust direction turns towards the demand's with a first-order lag, at most at the
roll and pitch rate limit (the attitude loop's), whose vertical acceleration follows the demand
with the motors' lag, and which the rotors' momentum drag slows. What it leaves out: the
tether's pull (once the cord is on the bar it drags the vehicle off by tenths of a metre), the
hull's quadratic drag, the thrust limits and the attitude dynamics beyond that lag.

Its gains are the vehicle's PX4 parameters (``flightstack.core.px4_params.params_for`` and what
the preflight read from the vehicle), the thrust direction's time constant the attitude loop's
(1 / MC_ROLL_P), the motors' and the rotor drag the mission config's ``[vehicle]``. How well it
puts the vehicle where the simulated one flies: ``python experiments/tracking_model_fit.py``.

Pure logic, no IO; the same for the flight stack's rollout and ``perch-eval --open-loop``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

__all__ = ["TRACKING_PARAMS", "TrackingModel", "Tracker"]

Vec3 = tuple[float, float, float]

#: the PX4 parameters the model reads (``TrackingModel.from_params``)
TRACKING_PARAMS: tuple[str, ...] = (
    "MPC_XY_P", "MPC_Z_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_XY_VEL_D_ACC", "MPC_Z_VEL_P_ACC",
    "MPC_Z_VEL_I_ACC", "MPC_Z_VEL_D_ACC", "MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_TILTMAX_AIR",
    "MC_ROLL_P", "MC_PITCH_P", "MC_ROLLRATE_MAX", "MC_PITCHRATE_MAX")


@dataclass(frozen=True)
class TrackingModel:
    """PX4's multicopter position loop and a point mass, at ``dt_s`` a tick."""

    k_pos: Vec3  # MPC_XY_P, MPC_XY_P, MPC_Z_P (1/s)
    k_vel_p: Vec3  # MPC_XY_VEL_P_ACC, .., MPC_Z_VEL_P_ACC (1/s)
    k_vel_i: Vec3  # MPC_*_VEL_I_ACC (1/s^2)
    k_vel_d: Vec3  # MPC_*_VEL_D_ACC (-)
    vel_max_xy_mps: float
    vel_max_up_mps: float
    vel_max_dn_mps: float
    tilt_max_rad: float
    tilt_time_constant_s: float
    vertical_time_constant_s: float
    tilt_rate_max_radps: float = math.inf  # MC_ROLLRATE_MAX, MC_PITCHRATE_MAX (the smaller)
    rotor_drag_per_s: float = 0.0  # in-plane specific force per m/s ([vehicle] rotor_drag_per_s)
    gravity_mps2: float = 9.81
    dt_s: float = 1.0 / 240.0

    @staticmethod
    def from_params(params: Mapping[str, float], vertical_time_constant_s: float, rotor_drag_per_s: float = 0.0,
                    gravity_mps2: float = 9.81, dt_s: float = 1.0 / 240.0,
                    tilt_time_constant_s: float | None = None) -> "TrackingModel":
        """The model of a vehicle with these PX4 parameters (PX4's names and units: the tilt in deg).

        The thrust direction's time constant is the attitude loop's, 1 / MC_ROLL_P (the softer of
        roll and pitch): a P loop on the attitude error turns the vehicle at that gain, the rate
        loop under it faster (``tilt_time_constant_s`` replaces it, for fitting)."""
        p = params
        if tilt_time_constant_s is None:
            tilt_time_constant_s = 1.0 / min(float(p["MC_ROLL_P"]), float(p["MC_PITCH_P"]))
        return TrackingModel((p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"]),
                             (p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"]),
                             (p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"]),
                             (p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"]),
                             float(p["MPC_XY_VEL_MAX"]), float(p["MPC_Z_VEL_MAX_UP"]), float(p["MPC_Z_VEL_MAX_DN"]),
                             math.radians(float(p["MPC_TILTMAX_AIR"])), float(tilt_time_constant_s),
                             float(vertical_time_constant_s),
                             math.radians(min(float(p["MC_ROLLRATE_MAX"]), float(p["MC_PITCHRATE_MAX"]))),
                             float(rotor_drag_per_s), float(gravity_mps2), float(dt_s))

    def tracker(self, start: Sequence[float]) -> "Tracker":
        """A vehicle at rest at ``start`` (the approach begins from a settled hover)."""
        return Tracker(self, start)


class Tracker:
    """One vehicle's state under a ``TrackingModel``: fly a setpoint for a while, read where it is."""

    def __init__(self, model: TrackingModel, start: Sequence[float]) -> None:
        self.model = model
        self.position = np.asarray(start, dtype=float).reshape(3).copy()
        self.velocity = np.zeros(3)
        self._accel = np.zeros(3)  # the acceleration the thrust produces now (lagging the demand)
        self._tilt = np.zeros(2)  # the thrust direction's tilt towards x and y (rad)
        self._integral = np.zeros(3)
        self.flown: list[np.ndarray] = []  # the position at the end of each ``fly``

    def fly(self, position_sp: Sequence[float], velocity_ff: Sequence[float], accel_ff: Sequence[float],
            duration_s: float) -> np.ndarray:
        """Hold this position setpoint with these feed-forwards for ``duration_s``; the position then.

        The setpoint is held, not interpolated, as the env and the open-loop mission command a
        waypoint for its interval (``flightstack.core.waypoint_step.path_feedforward``)."""
        m = self.model
        sp = np.asarray(position_sp, dtype=float)
        vff = np.asarray(velocity_ff, dtype=float)
        aff = np.asarray(accel_ff, dtype=float)
        kp, kvp, kvi, kvd = (np.asarray(k, float) for k in (m.k_pos, m.k_vel_p, m.k_vel_i, m.k_vel_d))
        dt = m.dt_s
        tilt_step = m.tilt_rate_max_radps * dt
        a_z = min(1.0, dt / m.vertical_time_constant_s)
        tan_tilt = math.tan(m.tilt_max_rad)
        p, v, acc, integ, tilt = self.position, self.velocity, self._accel, self._integral, self._tilt
        for _ in range(max(1, int(round(duration_s / dt)))):
            vsp = kp * (sp - p) + vff
            h = math.hypot(vsp[0], vsp[1])
            if h > m.vel_max_xy_mps:
                vsp[:2] *= m.vel_max_xy_mps / h
            vsp[2] = min(max(vsp[2], -m.vel_max_dn_mps), m.vel_max_up_mps)
            err = vsp - v
            accel = acc.copy()  # what the vehicle accelerates at: the thrust's, less the rotor drag
            accel[:2] -= m.rotor_drag_per_s * v[:2]
            demand = kvp * err + integ - kvd * accel + aff  # D on the measured velocity's derivative
            # PositionControl's thrust direction: (a_x, a_y, g) normalised, tilt limited, the
            # collective then scaled by 1 / cos(tilt) for the vertical demand: the horizontal
            # acceleration produced is (g + a_z) tan(tilt), tan(tilt) = |a_xy| / g at most tan(max)
            room = m.gravity_mps2 * tan_tilt
            h = math.hypot(demand[0], demand[1])
            if h > room:
                demand[:2] *= room / h
            integ += kvi * err * dt
            integ[2] = min(max(integ[2], -m.gravity_mps2), m.gravity_mps2)
            acc[2] += (demand[2] - acc[2]) * a_z
            # the thrust direction turns towards the demand's: first order, at most the rate limit
            want = np.arctan2(demand[:2], m.gravity_mps2)
            tilt += np.clip((want - tilt) * (dt / m.tilt_time_constant_s), -tilt_step, tilt_step)
            acc[:2] = max(m.gravity_mps2 + acc[2], 0.0) * np.tan(tilt)
            v[:2] += (acc[:2] - m.rotor_drag_per_s * v[:2]) * dt
            v[2] += acc[2] * dt
            p += v * dt
        self.flown.append(p.copy())
        return p.copy()

    def follow(self, times: Sequence[float], positions: Sequence[Sequence[float]],
               velocities: Sequence[Sequence[float]], accelerations: Sequence[Sequence[float]]) -> np.ndarray:
        """Setpoint k flown from ``times[k]`` to ``times[k + 1]`` (held, as PX4 holds the last one
        it was sent): a flight log's setpoints replayed. Whole ticks, the clock kept so that the
        rounding does not add up; the position at each ``times[k + 1]``, shape (len - 1, 3)."""
        dt = self.model.dt_s
        t, out = float(times[0]), []
        for k in range(len(times) - 1):
            n = int(round((float(times[k + 1]) - t) / dt))
            if n > 0:
                self.fly(positions[k], velocities[k], accelerations[k], n * dt)
                t += n * dt
            out.append(self.position.copy())
        return np.array(out).reshape(-1, 3)
