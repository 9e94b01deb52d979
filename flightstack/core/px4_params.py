"""The PX4 parameters this project reads or emulates: names, PX4 defaults, ranges, units.

Why a table here: the simulator's PX4-like controller, the bridge's parameter protocol, the mission
config's ``[px4]`` overrides and the flight stack (which reads MPC_THR_HOVER before the descent)
must agree on what each parameter means. Defaults are PX4 v1.14's. Angles and rates keep PX4's
units (degrees, deg/s) because these are PX4's own names; code converts them once, on read.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from flightstack.core.errors import ConfigError

__all__ = ["Px4Param", "PX4_PARAMS", "default_params", "validate_overrides", "params_for", "vehicle_params"]


@dataclass(frozen=True)
class Px4Param:
    """One PX4 parameter as PX4 documents it."""

    name: str
    default: float
    lo: float
    hi: float
    unit: str
    is_int: bool = False
    doc: str = ""


_TABLE: tuple[Px4Param, ...] = (
    # multicopter position control (mc_pos_control)
    Px4Param("MPC_XY_P", 0.95, 0.0, 2.0, "1/s", doc="horizontal position gain"),
    Px4Param("MPC_Z_P", 1.0, 0.0, 2.0, "1/s", doc="vertical position gain"),
    Px4Param("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "1/s", doc="horizontal velocity P"),
    Px4Param("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "1/s^2", doc="horizontal velocity I"),
    Px4Param("MPC_XY_VEL_D_ACC", 0.2, 0.1, 2.0, "", doc="horizontal velocity D"),
    Px4Param("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "1/s", doc="vertical velocity P"),
    Px4Param("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "1/s^2", doc="vertical velocity I"),
    Px4Param("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "", doc="vertical velocity D"),
    Px4Param("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "m/s"),
    Px4Param("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s"),
    Px4Param("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s"),
    Px4Param("MPC_ACC_HOR_MAX", 5.0, 2.0, 15.0, "m/s^2", doc="limit of the offboard path's acceleration"),
    Px4Param("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "deg"),
    Px4Param("MPC_THR_HOVER", 0.5, 0.1, 0.8, "", doc="hover thrust (normalised); the config derives it"),
    Px4Param("MPC_THR_MIN", 0.12, 0.05, 0.5, ""),
    Px4Param("MPC_THR_MAX", 1.0, 0.0, 1.0, ""),
    Px4Param("MPC_THR_XY_MARG", 0.3, 0.0, 0.5, ""),
    Px4Param("MPC_MAN_Y_MAX", 150.0, 0.0, 400.0, "deg/s"),
    # multicopter attitude and rate control (mc_att_control, mc_rate_control)
    Px4Param("MC_ROLL_P", 6.5, 0.0, 12.0, "1/s"),
    Px4Param("MC_PITCH_P", 6.5, 0.0, 12.0, "1/s"),
    Px4Param("MC_YAW_P", 2.8, 0.0, 5.0, "1/s"),
    Px4Param("MC_YAW_WEIGHT", 0.4, 0.0, 1.0, ""),
    Px4Param("MC_ROLLRATE_P", 0.15, 0.01, 0.5, ""),
    Px4Param("MC_ROLLRATE_I", 0.2, 0.0, 1.0, ""),
    Px4Param("MC_ROLLRATE_D", 0.003, 0.0, 0.01, ""),
    Px4Param("MC_ROLLRATE_K", 1.0, 0.01, 5.0, ""),
    Px4Param("MC_RR_INT_LIM", 0.3, 0.0, 1.0, ""),
    Px4Param("MC_PITCHRATE_P", 0.15, 0.01, 0.6, ""),
    Px4Param("MC_PITCHRATE_I", 0.2, 0.0, 1.0, ""),
    Px4Param("MC_PITCHRATE_D", 0.003, 0.0, 0.01, ""),
    Px4Param("MC_PITCHRATE_K", 1.0, 0.01, 5.0, ""),
    Px4Param("MC_PR_INT_LIM", 0.3, 0.0, 1.0, ""),
    Px4Param("MC_YAWRATE_P", 0.2, 0.0, 0.6, ""),
    Px4Param("MC_YAWRATE_I", 0.1, 0.0, 1.0, ""),
    Px4Param("MC_YAWRATE_D", 0.0, 0.0, 0.01, ""),
    Px4Param("MC_YAWRATE_K", 1.0, 0.01, 5.0, ""),
    Px4Param("MC_YR_INT_LIM", 0.3, 0.0, 1.0, ""),
    Px4Param("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0, "deg/s"),
    Px4Param("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0, "deg/s"),
    Px4Param("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, "deg/s"),
    # commander: offboard loss, disarm, arming
    Px4Param("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", doc="offboard setpoint timeout"),
    # navigator (mission_params.c): MAV_CMD_NAV_TAKEOFF without an altitude climbs this far above home
    Px4Param("MIS_TAKEOFF_ALT", 2.5, 0.0, 1000.0, "m", doc="take-off altitude above home"),
    Px4Param("COM_OBL_RC_ACT", 0, 0, 7, "", True,
             "offboard loss action: 0 position, 1 altitude, 2 manual, 3 return, 4 land, 5 hold, 6 terminate, 7 disarm"),
    Px4Param("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", doc="auto-disarm after landing"),
    Px4Param("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "s", doc="auto-disarm if not taking off"),
    Px4Param("COM_POS_FS_DELAY", 1, 1, 100, "s", True, "position loss failsafe delay (INT32 in PX4)"),
    Px4Param("COM_ARM_WO_GPS", 1, 0, 1, "", True),
    # estimator: external vision
    Px4Param("EKF2_EV_CTRL", 15, 0, 15, "", True, "bitmask: 1 hpos, 2 vpos, 4 vel, 8 yaw"),
    Px4Param("EKF2_EV_DELAY", 0.0, 0.0, 300.0, "ms"),
    Px4Param("EKF2_EVP_NOISE", 0.1, 0.01, 1.0, "m"),
    Px4Param("EKF2_HGT_REF", 3, 0, 3, "", True, "height reference: 3 = vision"),
    Px4Param("MAV_SYS_ID", 1, 1, 250, "", True),
    # read by ground stations when they connect (QGroundControl's setup pages, MAVProxy's param
    # download); served as PX4 v1.14 SITL reports them, without effect in this emulation
    Px4Param("SYS_AUTOSTART", 4001, 0, 9999999, "", True, "airframe: 4001 Generic Quadrotor X (SITL x500)"),
    Px4Param("SYS_AUTOCONFIG", 0, 0, 2, "", True),
    Px4Param("SYS_HITL", 0, -1, 2, "", True),
    Px4Param("MAV_TYPE", 2, 0, 22, "", True, "2 = quadrotor"),
    Px4Param("COM_RC_IN_MODE", 3, 0, 4, "", True, "3 = RC or joystick, keep first (no RC here)"),
    Px4Param("COM_DL_LOSS_T", 10, 5, 300, "s", True, "data link loss time-out"),
    Px4Param("NAV_DLL_ACT", 0, 0, 6, "", True, "data link loss action: 0 disabled"),
    Px4Param("NAV_RCL_ACT", 2, 1, 6, "", True, "RC loss action: 2 return"),
    Px4Param("BAT1_N_CELLS", 4, 0, 50, "", True, "the 4S pack SYS_STATUS and BATTERY_STATUS report"),
    Px4Param("BAT1_V_CHARGED", 4.05, 0.0, 5.0, "V"),
    Px4Param("BAT1_V_EMPTY", 3.6, 2.5, 4.5, "V"),
    Px4Param("BAT1_CAPACITY", -1.0, -1.0, 100000.0, "mAh"),
    Px4Param("CAL_ACC0_ID", 1310988, -2**31, 2**31 - 1, "", True, "SITL's simulated accelerometer"),
    Px4Param("CAL_GYRO0_ID", 1310988, -2**31, 2**31 - 1, "", True, "SITL's simulated gyroscope"),
    Px4Param("CAL_MAG0_ID", 197388, -2**31, 2**31 - 1, "", True, "SITL's simulated magnetometer"),
    Px4Param("SENS_BOARD_ROT", 0, -1, 40, "", True),
    Px4Param("SENS_BOARD_X_OFF", 0.0, -360.0, 360.0, "deg"),
    Px4Param("SENS_BOARD_Y_OFF", 0.0, -360.0, 360.0, "deg"),
    Px4Param("SENS_BOARD_Z_OFF", 0.0, -360.0, 360.0, "deg"),
)

#: PX4 parameters by name.
PX4_PARAMS: dict[str, Px4Param] = {p.name: p for p in _TABLE}


def default_params() -> dict[str, float]:
    """PX4's defaults for every parameter in the table."""
    return {p.name: p.default for p in _TABLE}


def validate_overrides(overrides: Mapping[str, object], source: str) -> None:
    """Reject unknown names, non-numbers and out-of-range values in a config's ``[px4]`` table."""
    for name, value in overrides.items():
        param = PX4_PARAMS.get(name)
        if param is None:
            raise ConfigError(f"{source}: [px4] {name}: not a PX4 parameter this project knows "
                              f"(known: {', '.join(sorted(PX4_PARAMS))})")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{source}: [px4] {name} = {value!r}: expected a number")
        if param.is_int and not float(value).is_integer():
            raise ConfigError(f"{source}: [px4] {name} = {value!r}: expected an integer")
        if not param.lo <= value <= param.hi:
            raise ConfigError(f"{source}: [px4] {name} = {value!r}: allowed range is "
                              f"[{param.lo}, {param.hi}] {param.unit}".rstrip())


def params_for(hover_thrust: float, overrides: Mapping[str, float]) -> dict[str, float]:
    """The full parameter set a vehicle starts with: defaults, its hover thrust, then overrides."""
    params = default_params()
    params["MPC_THR_HOVER"] = float(hover_thrust)
    params.update({k: float(v) for k, v in overrides.items()})
    return params


def vehicle_params(cfg: Any, read: Mapping[str, float] | None = None) -> dict[str, float]:
    """A mission's vehicle as the plan sees it: its config's PX4 table (``params_for`` of the
    config's hover thrust and ``[px4]``), with what the vehicle itself answered (``read``, the
    preflight's) winning."""
    return params_for(cfg.hover_thrust_fraction, {**cfg.px4, **(read or {})})

