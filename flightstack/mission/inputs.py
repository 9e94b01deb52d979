"""What a phase decider sees on one control step, and the facts the transition table's guards see.

The runner (``flightstack.mission.runner``) gathers these from its adapters (the mocap
estimators, the vehicle's telemetry, the link monitor, the clock) once per step, after the
step's commands ran and just before the decider of the current phase is called. A decider reads
nothing else: no adapter, no clock, no asyncio, so each one is tested by building a
``StepInputs`` by hand.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from flightstack.adapters.estimator import Estimate
from flightstack.core.wraps import BranchAxis
from flightstack.mission.descent import speed_from_branch, tether_holds
from flightstack.mission.health import StreamLossMonitor
from flightstack.mission.state_machine import Context

__all__ = ["MocapHealth", "StepInputs", "guard_context"]


@dataclass(frozen=True)
class MocapHealth:
    """One mocap body's stream, as the health check needs it."""

    age_s: float  # the newest sample's age (inf: none yet)
    non_finite: int  # samples flagged valid but not finite, rejected since the mission began
    latency_s: float | None = None  # ``LatencyMonitor.latency``: None until a whole window was seen
    frozen: int = 0  # samples rejected as a repeated pose (a frozen tracker), since the launch


@dataclass(frozen=True)
class StepInputs:
    """One control step's measurements, on the mission's clock."""

    now: float
    t_phase: float  # when the current phase began
    drone: Estimate | None  # the drone's estimate (None: no sample yet)
    wraps: float  # the live wrap count (``flightstack.core.wraps.WrapCounter``)
    hold: np.ndarray  # the position hold the POSITION stream carries now
    mocap: Mapping[str, MocapHealth]  # per body: "drone", "weight"
    flight_mode: str = "UNKNOWN"  # by telemetry
    #: the MAVLink link's loss monitor, once the attitude stream it counts was requested; None before
    link: StreamLossMonitor | None = None
    #: the drone's estimate predicted to ``now`` over its sample's age (latency included); None: ``drone``
    drone_now: Estimate | None = None
    #: the weight's estimate (None: no sample yet)
    weight: Estimate | None = None


def guard_context(*, armed: bool, in_air: bool, flight_mode: str, wraps: float, target_wraps: float,
                  drone: Estimate | None, branch: BranchAxis, sink_rate_max_mps: float,
                  perch_confirmed: bool | None = None) -> Context:
    """The table's ``Context`` from the measured facts. The tether holds only with an estimate
    that shows the vehicle not falling away from the branch (``descent.tether_holds``) and, where
    the descent's perch check has a verdict (``perch_confirmed`` not None), with that check
    agreeing (``phases.perch_check``)."""
    holds = False
    if drone is not None:
        holds = tether_holds(wraps, target_wraps, speed_from_branch(branch, drone.position, drone.velocity),
                             sink_rate_max_mps)
    if perch_confirmed is not None:
        holds = holds and perch_confirmed
    return Context(armed=armed, in_air=in_air, offboard=flight_mode == "OFFBOARD",
                   wraps=wraps, target_wraps=target_wraps, tether_holds=holds)
