"""What aborts any phase, and how an aborted or finished mission ends (pure decisions).

* ``interrupt``: at the start of every step a stop request (SIGINT/SIGTERM, the operator) fires
  STOP, whose table row is the current phase's safe state (position hold in the air, never a
  disarm); in a flying phase, a vehicle whose heartbeat MAVSDK no longer hears fires LINK_LOST.
* ``MissionEnd``: HANGING ends with the disarm confirmed by telemetry; an ABORT that left the
  stream off never flew (disarm on the stand if it was armed); any other ABORT streams its hold
  for ``approach.abort_hold_s``, then hands the vehicle over to PX4's own HOLD mode -- unless it
  is **tethered** (the tether round the branch: at least ``approach.tethered_wraps``).
* **The safe end of a tethered abort.** A vehicle tied to the branch can neither fly home nor
  hover for ever (PX4 would sit in HOLD, or in DESCEND once the vision stream stopped with the
  stack, armed, until its battery is gone), and it must not be dropped. So: its abort hold moves
  clear of the branch (``letdown_point``: at its height, at least the descent entry's distance
  from the axis, on its side), holds there for ``abort_hold_s``, and then the stack hands it to
  **PX4's AUTO.LAND** with the vision stream still going (``Ending.LAND_TETHERED``): PX4 descends
  at MPC_LAND_SPEED; either it reaches the floor (the wrap slid) or the tether takes its weight
  and stops it, and in both cases its land detector sees low thrust and no vertical motion,
  declares it landed and disarms it COM_DISARM_LAND later. That is PX4's own disarm, for the
  reason PX4 disarms any landed vehicle; the stack never kills it in the air here. The stack waits
  up to ``tethered_land_timeout_s`` for the disarm, then hands over to HOLD.
* ``disarm_on_the_stand`` / ``armed_on_the_stand``: the ground disarms those endings do.
"""

from __future__ import annotations

import enum
import math

import numpy as np

from flightstack.core.wraps import BranchAxis
from flightstack.mission.descent import pull_direction
from flightstack.mission.state_machine import TERMINAL, Event, Phase, Stream

__all__ = ["FLYING_PHASES", "Ending", "MissionEnd", "interrupt", "disarm_on_the_stand", "armed_on_the_stand",
           "letdown_point", "UNKNOWN_NO_MOCAP"]

#: where the stack says the vehicle ended when its mocap had stopped: it does not know, and claims
#: neither a hang nor a fall (the simulated mission then has no verdict to compare with the truth)
UNKNOWN_NO_MOCAP = "unknown (no fresh mocap)"

#: the phases a lost vehicle link aborts
FLYING_PHASES = frozenset({Phase.TAKEOFF, Phase.APPROACH, Phase.WRAPPING, Phase.DESCENT})


def interrupt(phase: Phase, stop_requested: bool, connected: bool | None) -> tuple[Event, str] | None:
    """The event that aborts ``phase`` whatever its decider says, or None. ``connected``: the
    vehicle's heartbeat heard (None: no vehicle link to judge)."""
    if stop_requested and phase not in TERMINAL:
        return Event.STOP, "signal received"
    if phase in FLYING_PHASES and connected is False:
        return Event.LINK_LOST, "no heartbeat from the vehicle for 3 s"
    return None


class Ending(enum.Enum):
    CONFIRM_DISARM = "confirm_disarm"  # hanging: the kill was sent, telemetry must show it disarmed
    DISARM_ON_THE_STAND = "disarm_on_the_stand"  # aborted without streaming: it never flew
    HAND_OVER_TO_PX4 = "hand_over_to_px4"  # the abort hold has lasted: PX4's HOLD takes over
    LAND_TETHERED = "land_tethered"  # the abort hold of a tethered vehicle has lasted: PX4's LAND lets it down


class MissionEnd:
    """Decides, after every step, whether the mission ends and how."""

    def __init__(self, abort_hold_s: float) -> None:
        self.abort_hold_s = abort_hold_s
        self.abort_t: float | None = None  # the first step seen in ABORT with a hold streaming

    def update(self, phase: Phase, stream: Stream, now: float, tethered: bool = False) -> Ending | None:
        """``tethered``: in the air with the tether round the branch (see the module doc)."""
        if phase is Phase.HANGING:
            return Ending.CONFIRM_DISARM
        if phase is Phase.ABORT:
            if stream is Stream.NONE:
                return Ending.DISARM_ON_THE_STAND
            self.abort_t = now if self.abort_t is None else self.abort_t
            if now - self.abort_t >= self.abort_hold_s:
                return Ending.LAND_TETHERED if tethered else Ending.HAND_OVER_TO_PX4
        return None


def letdown_point(branch: BranchAxis, pos, distance_m: float, fallback) -> np.ndarray:
    """Where a tethered abort holds before PX4 lets it down: at ``pos``'s height, at least
    ``distance_m`` horizontally from the branch axis on ``pos``'s side (``fallback``: the way to go
    when right above or below the axis), so the vertical letdown clears the branch."""
    p = np.asarray(pos, float)
    r = branch.radial(p)
    h = math.hypot(r[0], r[1])
    if h >= distance_m:
        return p
    d = pull_direction(branch, p, fallback)
    foot = p - np.asarray(r, float)
    return np.array([foot[0] + distance_m * d[0], foot[1] + distance_m * d[1], p[2]])


def disarm_on_the_stand(arm_accepted: bool, left_stand: bool, in_air: bool | None, armed: bool | None) -> bool:
    """An abort that never flew: disarm if PX4 accepted an arm and telemetry does not show it
    disarmed yet (on the ground only: PX4 refuses a plain disarm in the air)."""
    return arm_accepted and not left_stand and not in_air and armed is not False


def armed_on_the_stand(left_stand: bool, in_air: bool | None, armed: bool | None) -> bool:
    """Armed on the ground at the end of an abort hold: disarm before the hand-over."""
    return bool(armed) and not left_stand and not in_air
