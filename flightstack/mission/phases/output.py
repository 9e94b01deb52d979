"""What a phase decider returns: the contract between the deciders and the runner.

A decider's ``update(StepInputs) -> PhaseOutput`` says what the step decided; the runner carries
it out in a fixed order: the numbers for the mission's record (``observed``), the new position
hold (``move_hold_to``), the log records, the console notice, then the event through the state
machine. When that event's transition commands a position hold, it holds at ``then_hold_at``
(the path's end, say) instead of where the drone is.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from flightstack.mission.inputs import StepInputs
from flightstack.mission.state_machine import Event

__all__ = ["Observed", "PhaseOutput", "PhaseDecider"]


@dataclass(frozen=True)
class Observed:
    """Measured on this step, for the mission's worst-case record (None: not measured)."""

    latency_s: float | None = None  # mocap latency, worst body checked
    link_loss: float | None = None  # MAVLink attitude stream lost
    tracking_error_m: float | None = None  # one the phase counts (the take-off's climb does not)


@dataclass(frozen=True)
class PhaseOutput:
    event: Event | None = None
    reason: str = ""  # goes into the transition's reason (what failed, measured values)
    move_hold_to: np.ndarray | None = None  # the position hold from this step on
    then_hold_at: np.ndarray | None = None  # where a HOLD_POSITION of this event's transition holds
    log: tuple[tuple[str, dict[str, Any]], ...] = ()  # (topic, record), at the step's time
    notice: str | None = None  # one console line for the operator
    observed: Observed = Observed()


class PhaseDecider(Protocol):
    def update(self, inp: StepInputs) -> PhaseOutput:
        """Decide one control step of this phase from the step's measurements."""
        ...
