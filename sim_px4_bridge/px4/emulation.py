"""PX4's commander, navigator modes, land detector and EKF2 vision-validity, as pure logic.

Why separate from the MAVLink endpoint: the rules a flight stack relies on (when arming is
refused, when OFFBOARD may be entered, what happens when setpoints or vision stop) are what the
tests must pin down, and they are much easier to test as plain function calls on simulated time
than through sockets. Nothing here does IO or reads a clock: every call takes ``t`` (simulated
seconds) and the runner (``sim_px4_bridge.cli``) feeds it the world's state each physics step.
Frames: everything here is world ENU (the endpoint converts MAVLink's NED with
``flightstack.core.frames`` before calling in).

What is emulated, and how it maps to PX4 v1.14:

* Modes (``NavMode``) with PX4's custom main/sub modes (``custom_mode``): MANUAL, ALTCTL,
  POSCTL, AUTO.TAKEOFF, AUTO.LOITER (HOLD), AUTO.LAND, AUTO.RTL, OFFBOARD, plus the failsafe
  states DESCEND (reported as AUTO.LAND, as PX4 does) and TERMINATION (reported as MANUAL).
  STABILIZED. The vehicle boots in HOLD. No RC exists, so a user's switch to MANUAL, ALTCTL,
  POSCTL or STABILIZED is refused as PX4 refuses it without stick input ("No manual control
  input"); a failsafe action that picks one flies it as with centred sticks.
* Arming (``arm``): refused unless disarmed, landed, not terminated, not blocked by a fault
  scenario, and with a valid position estimate when the current mode needs one (HOLD does).
  Disarm: refused unless landed; ``force`` (MAVLink param2 = 21196, MAVSDK's kill) always
  disarms, in the air too. Auto-disarm: COM_DISARM_LAND s after landing, COM_DISARM_PRFLT s
  after arming without taking off (either <= 0 disables it).
* OFFBOARD (``set_mode``) is available, as in PX4's ``OffboardChecks``
  (``commander/HealthAndArmingChecks/checks/offboardCheck.cpp``), while the last setpoint is at
  most COM_OF_LOSS_T s old and, for position/velocity/acceleration setpoints, the position
  estimate is valid (attitude setpoints need no position). One fresh setpoint is enough, as
  MAVSDK's own offboard examples expect; the hysteresis in PX4's commander delays only the loss.
* Refusals of a mode change or of arming answer TEMPORARILY_REJECTED, as PX4's
  ``Commander::handle_command`` does (DENIED is for commands that can never succeed, e.g. flight
  termination while disarmed). Offboard loss: no setpoint for
  COM_OF_LOSS_T s triggers COM_OBL_RC_ACT (0 position, 1 altitude, 2 manual, 3 return, 4 land,
  5 hold, 6 terminate, 7 disarm); an action that needs position without one becomes DESCEND.
* External vision (``on_vision``): VISION_POSITION_ESTIMATE and ODOMETRY with estimator type
  VISION or VIO are fused when EKF2_EV_CTRL has its horizontal-position bit (1) set; ODOMETRY
  with estimator MOCAP and ATT_POS_MOCAP are not fused (as PX4's EKF2), and the emulation says
  so once. The local position is valid while the last fused sample is at most
  ``EV_TIMEOUT_S`` old (EKF2's no-aiding timeout, 1 s). In the air in a mode that needs
  position, an invalid estimate for COM_POS_FS_DELAY s makes the vehicle DESCEND.
* Land detector: disarmed is landed (PX4); armed, the vehicle is landed after
  ``LAND_TRIGGER_S`` of low thrust (below MPC_THR_MIN + 10 % of the hover margin) with vertical
  speed under 0.5 m/s and horizontal under 1.5 m/s (LNDMC_* defaults); it is in the air after
  the thrust exceeds the low-thrust level (MPC_THR_MIN + 30 %) for ``TAKEOFF_TRIGGER_S``.
  Landed and armed in a non-offboard mode, the motors idle (no target), as PX4's auto modes do
  on the ground.

Parameters with an effect (read live from the world's parameter dict, so PARAM_SET acts at
once): every MPC_* and MC_* gain and limit (the world's ``Px4Controller``), MPC_THR_HOVER and
MPC_THR_MIN (also the land detector), COM_OF_LOSS_T, COM_OBL_RC_ACT, COM_DISARM_LAND,
COM_DISARM_PRFLT, COM_POS_FS_DELAY, EKF2_EV_CTRL. Stored and served but without effect here:
COM_ARM_WO_GPS, EKF2_EV_DELAY, EKF2_EVP_NOISE, EKF2_HGT_REF, MAV_SYS_ID (PX4 needs a reboot),
MPC_MAN_Y_MAX (no RC), MPC_ACC_HOR_MAX (the flight stack's planner reads it; the controller does not).

HOLD's estimate: PX4 runs AUTO.LOITER only with a global position (``mode_requirements.cpp``:
mode_req_global_position), which a vision-only EKF2 has once its origin is set (SET_GPS_GLOBAL_ORIGIN
or a configured origin). The emulation takes the origin as set (``MavlinkConfig.origin_*``, as the
bridge reports it in GPS_GLOBAL_ORIGIN), so HOLD needs the fused vision alone; a real vision-only
vehicle needs the origin set before its HOLD (and the flight stack's abort to it) is available.

Start state (the bridge's decision, see ``sim_px4_bridge.cli``): the vehicle rests on a
*launch stand* at the mission's start point, disarmed, in HOLD, landed. The stand holds it
(physics frozen) until it is armed and in OFFBOARD or TAKEOFF; then ``on_stand`` turns False
and the runner releases it with the motors at hover. The stand is its home position.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Callable, MutableMapping

from sim_px4_bridge.px4.control import AttitudeTarget, PositionTarget

__all__ = ["NavMode", "Result", "LandedState", "VisionSource", "VehicleState", "Px4Emulation",
           "custom_mode", "mode_from_custom", "EV_TIMEOUT_S"]

EV_TIMEOUT_S = 1.0
LAND_TRIGGER_S = 1.0
TAKEOFF_TRIGGER_S = 0.2
LAND_SPEED_MPS = 0.7  # MPC_LAND_SPEED
LAND_Z_VEL_MAX = 0.5  # LNDMC_Z_VEL_MAX
LAND_XY_VEL_MAX = 1.5  # LNDMC_XY_VEL_MAX
RTL_ACCEPT_RADIUS_M = 0.3
TAKEOFF_ACCEPT_M = 0.1


class NavMode(enum.Enum):
    MANUAL = "MANUAL"
    ALTCTL = "ALTCTL"
    POSCTL = "POSCTL"
    STABILIZED = "STABILIZED"
    TAKEOFF = "TAKEOFF"
    HOLD = "HOLD"
    LAND = "LAND"
    RTL = "RTL"
    OFFBOARD = "OFFBOARD"
    DESCEND = "DESCEND"
    TERMINATION = "TERMINATION"


# PX4 custom modes: main (bits 16..23) and sub (bits 24..31) of HEARTBEAT.custom_mode
_CUSTOM: dict[NavMode, tuple[int, int]] = {
    NavMode.MANUAL: (1, 0), NavMode.ALTCTL: (2, 0), NavMode.POSCTL: (3, 0), NavMode.STABILIZED: (7, 0),
    NavMode.TAKEOFF: (4, 2), NavMode.HOLD: (4, 3), NavMode.LAND: (4, 6), NavMode.RTL: (4, 5),
    NavMode.OFFBOARD: (6, 0), NavMode.DESCEND: (4, 6), NavMode.TERMINATION: (1, 0),
}
_NEEDS_POSITION = {NavMode.POSCTL, NavMode.TAKEOFF, NavMode.HOLD, NavMode.RTL}
#: modes PX4 runs only with stick input (``mode_requirements.cpp``: mode_req_manual_control); this
#: vehicle has no RC, so ``ModeChecks`` ("No manual control input") refuses them to a user
_NEEDS_MANUAL_CONTROL = {NavMode.MANUAL, NavMode.ALTCTL, NavMode.POSCTL, NavMode.STABILIZED}
#: modes PX4 will not arm in (``mode_requirements.cpp``: mode_req_prevent_arming)
#: PX4's refusal of an arming request whose checks failed (``commander``, v1.14)
ARMING_DENIED_TEXT = "Arming denied: Resolve system health failures first"
_PREVENTS_ARMING = {NavMode.LAND, NavMode.DESCEND, NavMode.RTL, NavMode.TERMINATION}


def custom_mode(mode: NavMode) -> int:
    """HEARTBEAT.custom_mode of a mode: main << 16 | sub << 24."""
    main, sub = _CUSTOM[mode]
    return (main << 16) | (sub << 24)


def mode_from_custom(main: int, sub: int) -> NavMode | None:
    """The mode DO_SET_MODE asks for (None: one this emulation does not fly)."""
    if main == 4:
        return {2: NavMode.TAKEOFF, 3: NavMode.HOLD, 5: NavMode.RTL, 6: NavMode.LAND}.get(sub)
    return {1: NavMode.MANUAL, 2: NavMode.ALTCTL, 3: NavMode.POSCTL, 6: NavMode.OFFBOARD,
            7: NavMode.STABILIZED}.get(main)


class Result(enum.IntEnum):
    """MAV_RESULT values."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE values."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class VisionSource(enum.Enum):
    VISION_POSITION_ESTIMATE = "VISION_POSITION_ESTIMATE"
    ODOMETRY_VISION = "ODOMETRY(estimator VISION/VIO)"
    ODOMETRY_MOCAP = "ODOMETRY(estimator MOCAP)"
    ODOMETRY_OTHER = "ODOMETRY(other estimator)"
    ATT_POS_MOCAP = "ATT_POS_MOCAP"


@dataclass(frozen=True)
class VehicleState:
    """What the emulation reads of the world each step (ENU, SI)."""

    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    yaw: float
    thrust: float


class Px4Emulation:
    """One emulated PX4 vehicle. ``params`` is the live parameter dict (the world's)."""

    def __init__(self, params: MutableMapping[str, float], home: tuple[float, float, float],
                 home_yaw: float = 0.0, log: Callable[[str], None] | None = None) -> None:
        self.params = params
        self.home = tuple(float(v) for v in home)
        self.home_yaw = home_yaw
        self._log = log or (lambda msg: None)
        self.armed = False
        self.mode = NavMode.HOLD
        self.on_stand = True
        self.terminated = False
        self.landed = True
        self.failsafe: str | None = None  # the reason of the active failsafe, if any
        self.arming_block: str | None = None  # a fault scenario's reason to refuse arming
        self.offboard_block: str | None = None  # a fault scenario's reason to refuse OFFBOARD
        self.offboard_target: PositionTarget | AttitudeTarget | None = None
        self._sp_last = -math.inf
        self._ev_last = -math.inf
        self._pos_invalid_since: float | None = None
        self._t = 0.0
        self._state = VehicleState(self.home, (0.0, 0.0, 0.0), home_yaw, 0.0)
        self._hold_pos = self.home
        self._hold_yaw = home_yaw
        self._alt_hold = self.home[2]
        self._takeoff_z = self.home[2]
        self._land_timer = 0.0
        self._takeoff_timer = 0.0
        self._landed_since: float | None = 0.0
        self._armed_at = -math.inf
        #: simulated time of the last disarm, None while armed or never armed; kept here, where
        #: the command lands, because an arm and a disarm can both arrive between two physics steps
        self.disarmed_at: float | None = None
        self._took_off = False
        self._said: set[str] = set()
        self.status_texts: list[tuple[int, str]] = []  # (MAV_SEVERITY, text) for STATUSTEXT
        self.events: list[str] = []  # everything notable, in order (tests read it)

    # ---- helpers -------------------------------------------------------------------------------
    def _p(self, name: str) -> float:
        return float(self.params[name])

    def _say(self, text: str, severity: int = 6) -> None:
        self.events.append(text)
        self.status_texts.append((severity, text))
        self._log(text)

    def _once(self, key: str, text: str) -> None:
        if key not in self._said:
            self._said.add(key)
            self._say(text, 4)

    @property
    def thrust(self) -> float:
        """The collective thrust of the last update (0..1), as PX4 reports it in VFR_HUD."""
        return self._state.thrust

    def pos_valid(self, t: float | None = None) -> bool:
        """The local position estimate is valid: fused vision no older than ``EV_TIMEOUT_S``."""
        t = self._t if t is None else t
        return t - self._ev_last <= EV_TIMEOUT_S

    def preflight_ok(self, t: float | None = None) -> bool:
        """PX4's prearm checks pass (SYS_STATUS PREARM_CHECK health; MAVSDK's ``is_armable``)."""
        return (not self.terminated and self.arming_block is None
                and (self.pos_valid(t) or not self.mode_needs_position()))

    def offboard_ready(self, t: float) -> bool:
        """A setpoint is fresh: no older than COM_OF_LOSS_T (PX4's ``data_is_recent``)."""
        return t - self._sp_last <= self._p("COM_OF_LOSS_T")

    def _target_needs_position(self) -> bool:
        return not isinstance(self.offboard_target, AttitudeTarget)

    def mode_needs_position(self, mode: NavMode | None = None) -> bool:
        mode = self.mode if mode is None else mode
        if mode is NavMode.OFFBOARD:
            return self._target_needs_position()
        return mode in _NEEDS_POSITION

    @property
    def landed_state(self) -> LandedState:
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode in (NavMode.LAND, NavMode.DESCEND):
            return LandedState.LANDING
        if self.mode is NavMode.TAKEOFF:
            return LandedState.TAKEOFF
        return LandedState.IN_AIR

    # ---- inputs --------------------------------------------------------------------------------
    def on_setpoint(self, t: float, target: PositionTarget | AttitudeTarget) -> None:
        """An offboard setpoint (already in ENU) arrived."""
        self._sp_last = t
        self.offboard_target = target

    def on_vision(self, t: float, source: VisionSource, finite: bool = True) -> bool:
        """A vision/mocap message arrived; returns whether EKF2 would fuse it."""
        if source in (VisionSource.ODOMETRY_MOCAP, VisionSource.ATT_POS_MOCAP, VisionSource.ODOMETRY_OTHER):
            self._once(source.value, f"EKF2: {source.value} is not fused (PX4 fuses VISION_POSITION_ESTIMATE "
                                     "and ODOMETRY with estimator_type VISION/VIO)")
            return False
        if not int(self._p("EKF2_EV_CTRL")) & 1:
            self._once("ev_ctrl", "EKF2: external vision position not fused: EKF2_EV_CTRL has bit 0 clear")
            return False
        if not finite:
            self._once("ev_nan", "EKF2: rejected a vision sample with NaN values")
            return False
        if not self.pos_valid(t):
            self._say("EKF2: external vision position fusion started")
        self._ev_last = t
        return True

    # ---- commands ------------------------------------------------------------------------------
    def arm(self, t: float, force: bool = False) -> Result:
        """Arm with PX4's preflight checks; ``force`` (param2 21196) skips all but termination."""
        if self.armed:
            return Result.ACCEPTED
        reason = None
        if self.terminated:
            reason = "flight termination active"
        elif force:
            reason = None
        elif self.terminated:
            reason = "flight termination active"
        elif self.arming_block:
            reason = self.arming_block
        elif not self.landed:
            reason = "vehicle not landed"
        elif self.mode in _NEEDS_MANUAL_CONTROL:
            reason = "No manual control input"
        elif self.mode in _PREVENTS_ARMING:
            reason = "Mode not suitable for arming"
        elif self.mode_needs_position() and not self.pos_valid(t):
            reason = f"{self.mode.value} requires a valid local position (no fresh external vision)"
        elif self.mode is NavMode.OFFBOARD and not self.offboard_ready(t):
            reason = "offboard setpoints not streaming"
        if reason:
            # as PX4's health and arming checks report it: the failed check, then the refusal
            # (51 characters: a ground station gets it whole only from chunked STATUSTEXT)
            self._say(f"Preflight Fail: {reason}", 2)
            self._say(ARMING_DENIED_TEXT, 2)
            return Result.TEMPORARILY_REJECTED
        self.armed = True
        self._armed_at = t
        self.disarmed_at = None
        self._took_off = False
        self._landed_since = t
        self._say("Armed")
        return Result.ACCEPTED

    def disarm(self, t: float, force: bool = False) -> Result:
        if not self.armed:
            return Result.ACCEPTED
        if not force and not self.landed:
            self._say("Disarming denied: not landed", 4)
            return Result.TEMPORARILY_REJECTED
        self._disarm(t, "forced (kill)" if force else "by command")
        return Result.ACCEPTED

    def _disarm(self, t: float, why: str) -> None:
        self.armed = False
        self.disarmed_at = t
        self.landed = True if self.on_stand else self.landed
        self._say(f"Disarmed {why}")

    def set_mode(self, t: float, mode: NavMode) -> Result:
        if mode is self.mode and self.failsafe is None:
            return Result.ACCEPTED
        if self.terminated:
            return Result.TEMPORARILY_REJECTED
        if mode is NavMode.OFFBOARD:
            if self.offboard_block:
                self._say(f"Switching to OFFBOARD denied: {self.offboard_block}", 4)
                return Result.TEMPORARILY_REJECTED
            if not self.offboard_ready(t):
                self._say("Switching to OFFBOARD denied: no offboard setpoint stream", 4)
                return Result.TEMPORARILY_REJECTED
        if mode in _NEEDS_MANUAL_CONTROL:
            self._say(f"Switching to {mode.value} is currently not possible: No manual control input", 2)
            return Result.TEMPORARILY_REJECTED
        if mode in (NavMode.LAND, NavMode.DESCEND):
            # AUTO.LAND needs a local altitude, which here only vision gives; DESCEND is PX4's
            # failsafe state, never a user's mode (a request for it is one for LAND)
            if not self.pos_valid(t):
                self._say("Switching to LAND is currently not possible: no valid local position", 4)
                return Result.TEMPORARILY_REJECTED
            self._enter(t, NavMode.LAND, None)
            return Result.ACCEPTED
        if self.mode_needs_position(mode) and not self.pos_valid(t):
            self._say(f"Switching to {mode.value} denied: no valid local position", 4)
            return Result.TEMPORARILY_REJECTED
        if mode is NavMode.TAKEOFF and not self.armed:
            return Result.TEMPORARILY_REJECTED
        self._enter(t, mode, None)
        return Result.ACCEPTED

    def takeoff(self, t: float, z_enu: float | None) -> Result:
        """MAV_CMD_NAV_TAKEOFF: climb to ``z_enu``; without one (NaN), to MIS_TAKEOFF_ALT above home,
        as PX4's navigator does."""
        if not self.armed or not self.landed:
            return Result.TEMPORARILY_REJECTED
        if not self.pos_valid(t):
            self._say("Takeoff denied: no valid local position", 4)
            return Result.TEMPORARILY_REJECTED
        self._enter(t, NavMode.TAKEOFF, None)
        if z_enu is None or not math.isfinite(z_enu):
            z_enu = self.home[2] + self._p("MIS_TAKEOFF_ALT")
        self._takeoff_z = z_enu
        return Result.ACCEPTED

    def terminate(self, t: float, why: str) -> None:
        """Flight termination: motors off, latched until restart (PX4 needs a reboot)."""
        self.terminated = True
        self._enter(t, NavMode.TERMINATION, why)
        if self.armed:
            self._disarm(t, f"by flight termination ({why})")

    def _enter(self, t: float, mode: NavMode, failsafe: str | None) -> None:
        s = self._state
        if mode in (NavMode.HOLD, NavMode.POSCTL, NavMode.TAKEOFF, NavMode.LAND, NavMode.RTL):
            self._hold_pos, self._hold_yaw = s.pos, s.yaw
        self._alt_hold = s.pos[2]
        self._takeoff_z = s.pos[2]
        prev = self.mode
        self.mode = mode
        self.failsafe = failsafe
        if prev is not mode:
            self._say(f"Mode {mode.value}" + (f" (failsafe: {failsafe})" if failsafe else ""),
                      4 if failsafe else 6)

    def _failsafe(self, t: float, reason: str, action: int) -> None:
        """Apply a COM_OBL_RC_ACT-style action."""
        table = {0: NavMode.POSCTL, 1: NavMode.ALTCTL, 2: NavMode.MANUAL, 3: NavMode.RTL, 4: NavMode.LAND,
                 5: NavMode.HOLD}
        if action == 6:
            self.terminate(t, reason)
            return
        if action == 7:
            self._enter(t, NavMode.HOLD, reason)
            self._disarm(t, "by failsafe")
            return
        mode = table.get(action, NavMode.HOLD)
        if (mode in _NEEDS_POSITION or mode is NavMode.LAND) and not self.pos_valid(t):
            mode = NavMode.DESCEND
        self._enter(t, mode, reason)

    # ---- the periodic update -------------------------------------------------------------------
    def update(self, t: float, s: VehicleState, dt: float) -> PositionTarget | AttitudeTarget | None:
        """One step: failsafes, land detector, auto-disarm; returns the controller's target."""
        self._t = t
        self._state = s
        if self.armed:
            self._check_failsafes(t)
        self._land_detector(t, s, dt)
        if self.armed:
            self._auto_disarm(t)
        if self.on_stand and self.armed and self.mode in (NavMode.OFFBOARD, NavMode.TAKEOFF):
            self.on_stand = False
            self._say("Released from the launch stand")
        return self._target(t, s)

    def _check_failsafes(self, t: float) -> None:
        if self.mode is NavMode.OFFBOARD and t - self._sp_last > self._p("COM_OF_LOSS_T"):
            self._failsafe(t, "offboard setpoints lost", int(self._p("COM_OBL_RC_ACT")))
            return
        if self.landed or self.mode in (NavMode.DESCEND, NavMode.TERMINATION):
            self._pos_invalid_since = None
            return
        needs = self.mode_needs_position() or self.mode is NavMode.LAND
        if needs and not self.pos_valid(t):
            if self._pos_invalid_since is None:
                self._pos_invalid_since = t
            if t - self._pos_invalid_since >= self._p("COM_POS_FS_DELAY"):
                self._pos_invalid_since = None
                self._enter(t, NavMode.DESCEND, "local position estimate invalid (no fresh external vision)")
        else:
            self._pos_invalid_since = None

    def _land_detector(self, t: float, s: VehicleState, dt: float) -> None:
        if self.on_stand or not self.armed:
            if not self.landed:
                self.landed = True
                self._landed_since = t
            self._land_timer = self._takeoff_timer = 0.0
            return
        thr_min, hover = self._p("MPC_THR_MIN"), self._p("MPC_THR_HOVER")
        if self.landed:
            if s.thrust > thr_min + 0.3 * (hover - thr_min):
                self._takeoff_timer += dt
                if self._takeoff_timer >= TAKEOFF_TRIGGER_S:
                    self.landed = False
                    self._took_off = True
                    self._landed_since = None
                    self._land_timer = 0.0
                    self._say("Takeoff detected")
            else:
                self._takeoff_timer = 0.0
            return
        still = abs(s.vel[2]) < LAND_Z_VEL_MAX and math.hypot(s.vel[0], s.vel[1]) < LAND_XY_VEL_MAX
        if s.thrust <= thr_min + 0.1 * (hover - thr_min) and still:
            self._land_timer += dt
            if self._land_timer >= LAND_TRIGGER_S:
                self.landed = True
                self._landed_since = t
                self._takeoff_timer = 0.0
                self._say("Landing detected")
        else:
            self._land_timer = 0.0

    def _auto_disarm(self, t: float) -> None:
        if not self.landed or self._landed_since is None:
            return
        if self._took_off:
            limit = self._p("COM_DISARM_LAND")
            if limit > 0.0 and t - self._landed_since >= limit:
                self._disarm(t, "after landing (COM_DISARM_LAND)")
        else:
            limit = self._p("COM_DISARM_PRFLT")
            if limit > 0.0 and t - self._armed_at >= limit:
                self._disarm(t, "because it did not take off (COM_DISARM_PRFLT)")

    def _target(self, t: float, s: VehicleState) -> PositionTarget | AttitudeTarget | None:
        if not self.armed or self.on_stand:
            return None
        mode = self.mode
        if mode is NavMode.OFFBOARD:
            return self.offboard_target
        if self.landed and mode is not NavMode.TAKEOFF:
            return None  # idle on the ground
        kp = self._p("MPC_XY_P")
        hx, hy, hz = self._hold_pos
        if mode in (NavMode.HOLD, NavMode.POSCTL):
            return PositionTarget(position=self._hold_pos, yaw=self._hold_yaw)
        if mode is NavMode.TAKEOFF:
            if abs(s.pos[2] - self._takeoff_z) < TAKEOFF_ACCEPT_M and not self.landed:
                self._enter(t, NavMode.HOLD, None)
            return PositionTarget(position=(hx, hy, self._takeoff_z), yaw=self._hold_yaw)
        if mode is NavMode.ALTCTL:
            vz = self._p("MPC_Z_P") * (self._alt_hold - s.pos[2])
            return PositionTarget(velocity=(0.0, 0.0, vz), yaw=self._hold_yaw)
        if mode in (NavMode.MANUAL, NavMode.STABILIZED):  # a failsafe's: centred sticks, level, hover
            return PositionTarget(velocity=(0.0, 0.0, 0.0), yaw=self._hold_yaw)
        if mode is NavMode.LAND:
            return PositionTarget(velocity=(kp * (hx - s.pos[0]), kp * (hy - s.pos[1]), -LAND_SPEED_MPS),
                                  yaw=self._hold_yaw)
        if mode is NavMode.DESCEND:
            return PositionTarget(velocity=(0.0, 0.0, -LAND_SPEED_MPS), yaw=s.yaw)
        if mode is NavMode.RTL:
            hx, hy, hz = self.home
            z = max(self._hold_pos[2], hz)
            if math.hypot(s.pos[0] - hx, s.pos[1] - hy) < RTL_ACCEPT_RADIUS_M:
                self._enter(t, NavMode.LAND, None)
                self._hold_pos = (hx, hy, z)
            return PositionTarget(position=(hx, hy, z), yaw=self.home_yaw)
        return None
