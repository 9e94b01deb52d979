"""What aborts any phase, and how an aborted or finished mission ends (pure decisions).

* ``interrupt``: at the start of every step a stop request (SIGINT/SIGTERM, the operator) fires
  STOP, whose table row is the current phase's safe state (position hold in the air, never a
  disarm); in a flying phase, a vehicle whose heartbeat MAVSDK no longer hears fires LINK_LOST.
* ``MissionEnd``: HANGING ends with the disarm confirmed by telemetry; an ABORT that left the
  stream off never flew (disarm on the stand if it was armed); any other ABORT streams its hold
  for ``approach.abort_hold_s``, then hands the vehicle over to PX4's own HOLD mode.
* ``disarm_on_the_stand`` / ``armed_on_the_stand``: the ground disarms those endings do.
"""

from __future__ import annotations

import enum

from flightstack.mission.state_machine import TERMINAL, Event, Phase, Stream

__all__ = ["FLYING_PHASES", "Ending", "MissionEnd", "interrupt", "disarm_on_the_stand", "armed_on_the_stand"]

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


class MissionEnd:
    """Decides, after every step, whether the mission ends and how."""

    def __init__(self, abort_hold_s: float) -> None:
        self.abort_hold_s = abort_hold_s
        self.abort_t: float | None = None  # the first step seen in ABORT with a hold streaming

    def update(self, phase: Phase, stream: Stream, now: float) -> Ending | None:
        if phase is Phase.HANGING:
            return Ending.CONFIRM_DISARM
        if phase is Phase.ABORT:
            if stream is Stream.NONE:
                return Ending.DISARM_ON_THE_STAND
            self.abort_t = now if self.abort_t is None else self.abort_t
            if now - self.abort_t >= self.abort_hold_s:
                return Ending.HAND_OVER_TO_PX4
        return None


def disarm_on_the_stand(arm_accepted: bool, left_stand: bool, in_air: bool | None, armed: bool | None) -> bool:
    """An abort that never flew: disarm if PX4 accepted an arm and telemetry does not show it
    disarmed yet (on the ground only: PX4 refuses a plain disarm in the air)."""
    return arm_accepted and not left_stand and not in_air and armed is not False


def armed_on_the_stand(left_stand: bool, in_air: bool | None, armed: bool | None) -> bool:
    """Armed on the ground at the end of an abort hold: disarm before the hand-over."""
    return bool(armed) and not left_stand and not in_air
