"""The perching mission as a transition table: pure data and pure functions, no IO.

Why a table: every way the mission can move is one row ``(state, event, guard, next, actions)``
that a reviewer can read and a test can enumerate. Compared with Aerostack2's behaviour-tree /
FSM style (transitions wired in code, side effects inside the callbacks) this table differs in
three ways:

* **Actions are data.** A transition returns ``Command`` values; the IO loop (``runner.py``)
  executes them. The machine itself cannot arm, disarm or send a setpoint, so the property test
  can check every command any event sequence could ever produce.
* **Guards are named predicates over an explicit snapshot** (``Context``: armed, in the air,
  offboard by telemetry, tether holding), evaluated in row order; the first row whose guard
  passes wins, so "otherwise" is simply the last row. The safety rule (no disarm in the air
  unless the tether holds the vehicle) is a guard, not a comment.
* **The offboard stream is part of the state.** Every command sets ``stream`` to one of a
  closed set (NONE, POSITION, PATH, ATTITUDE), and ``check_invariants`` states which streams each
  phase allows, so "offboard streaming in an unknown state" is not representable.

Events the table does not list for a state are *ignored* (and reported as ignored), never an
exception: a late "path done" after an abort must not crash the loop that keeps the vehicle in
hold. ABORT and HANGING are terminal.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Callable, Sequence


class Phase(enum.Enum):
    PREFLIGHT = "preflight"
    TAKEOFF = "takeoff"  # takeoff / hold at the start point
    APPROACH = "approach"
    WRAPPING = "wrapping"
    DESCENT = "descent"
    HANGING = "hanging"
    ABORT = "abort"


class Event(enum.Enum):
    PREFLIGHT_OK = "preflight_ok"
    PREFLIGHT_FAILED = "preflight_failed"
    ARM_DENIED = "arm_denied"
    OFFBOARD_DENIED = "offboard_denied"
    AT_START = "at_start"  # settled at the start point
    TAKEOFF_TIMEOUT = "takeoff_timeout"
    PATH_DONE = "path_done"
    WRAPS_REACHED = "wraps_reached"
    WRAP_TIMEOUT = "wrap_timeout"
    DESCENT_DONE = "descent_done"  # clearance or low-thrust criterion met
    HEALTH_FAILED = "health_failed"  # mocap stale, not in offboard by telemetry, tracking error
    LINK_LOST = "link_lost"
    STOP = "stop"  # SIGINT / SIGTERM / operator


class Command(enum.Enum):
    """What the IO loop must do. The stream each command leaves is in ``STREAM_AFTER``."""

    BEGIN_TAKEOFF = "begin_takeoff"  # stream position at the current pose > 1 s, arm, offboard, fly to start
    FOLLOW_PATH = "follow_path"  # stream position+velocity along tau at the setpoint rate
    HOLD_POSITION = "hold_position"  # stream a position hold at the current estimate
    START_DESCENT = "start_descent"  # stream attitude + thrust (the attitude-tension descent)
    KILL = "kill"  # PX4 forced disarm (MAVSDK action.kill); only with the tether holding
    DISARM = "disarm"  # normal disarm; only on the ground
    STOP_STREAM = "stop_stream"  # stop sending setpoints


class Stream(enum.Enum):
    NONE = "none"
    POSITION = "position"
    PATH = "path"
    ATTITUDE = "attitude"


STREAM_AFTER: dict[Command, Stream | None] = {
    Command.BEGIN_TAKEOFF: Stream.POSITION,
    Command.FOLLOW_PATH: Stream.PATH,
    Command.HOLD_POSITION: Stream.POSITION,
    Command.START_DESCENT: Stream.ATTITUDE,
    Command.KILL: None,  # unchanged: a KILL is always followed by STOP_STREAM in the table
    Command.DISARM: None,
    Command.STOP_STREAM: Stream.NONE,
}

#: Which streams each phase may have. ABORT has NONE only when the vehicle was not flying.
ALLOWED_STREAMS: dict[Phase, frozenset[Stream]] = {
    Phase.PREFLIGHT: frozenset({Stream.NONE}),
    Phase.TAKEOFF: frozenset({Stream.POSITION}),
    Phase.APPROACH: frozenset({Stream.PATH}),
    Phase.WRAPPING: frozenset({Stream.POSITION}),
    Phase.DESCENT: frozenset({Stream.ATTITUDE}),
    Phase.HANGING: frozenset({Stream.NONE}),
    Phase.ABORT: frozenset({Stream.NONE, Stream.POSITION}),
}

TERMINAL: frozenset[Phase] = frozenset({Phase.ABORT, Phase.HANGING})


@dataclass(frozen=True)
class Context:
    """The facts guards may look at, as the IO loop measured them when the event arose.

    ``tether_holds``: the weight is wrapped at least the target turns and the tether carries the
    vehicle (the IO loop decides it from wraps and the descent's sink rate); it is the only
    condition under which a vehicle in the air may be disarmed.
    """

    armed: bool = False
    in_air: bool = False
    offboard: bool = False
    wraps: float = 0.0
    target_wraps: float = 1.0
    tether_holds: bool = False


Guard = Callable[[Context], bool]


def always(ctx: Context) -> bool:
    return True


def wraps_reached(ctx: Context) -> bool:
    return ctx.wraps >= ctx.target_wraps


def tether_holds(ctx: Context) -> bool:
    return ctx.tether_holds and ctx.wraps >= ctx.target_wraps


def flying(ctx: Context) -> bool:
    """Armed and possibly airborne: the safe state is a hold, never a disarm."""
    return ctx.armed and ctx.in_air


def armed_on_ground(ctx: Context) -> bool:
    return ctx.armed and not ctx.in_air


def disarmed(ctx: Context) -> bool:
    return not ctx.armed


def grounded_disarmed(ctx: Context) -> bool:
    return not ctx.armed and not ctx.in_air


def may_disarm(ctx: Context) -> bool:
    """The safety rule: a disarm is allowed on the ground or with the tether holding."""
    return (not ctx.in_air) or tether_holds(ctx)


@dataclass(frozen=True)
class Transition:
    state: Phase
    event: Event
    guard: Guard
    next: Phase
    actions: tuple[Command, ...]
    why: str

    @property
    def name(self) -> str:
        return f"{self.state.value} --{self.event.value}[{self.guard.__name__}]--> {self.next.value}"


def _abort_rows(state: Phase, event: Event, why: str) -> list[Transition]:
    """The abort of a phase: hold if flying, disarm if armed on the ground, else nothing."""
    return [
        Transition(state, event, flying, Phase.ABORT, (Command.HOLD_POSITION,), f"{why}: hold position in the air"),
        Transition(state, event, armed_on_ground, Phase.ABORT, (Command.DISARM, Command.STOP_STREAM),
                   f"{why}: armed on the ground, disarm"),
        Transition(state, event, grounded_disarmed, Phase.ABORT, (Command.STOP_STREAM,),
                   f"{why}: not armed, on the ground: stop streaming"),
        # Anything else (e.g. disarmed by telemetry yet in the air): keep a position hold
        # streaming; it is harmless on a disarmed vehicle and safe on a flying one.
        Transition(state, event, always, Phase.ABORT, (Command.HOLD_POSITION,), f"{why}: hold position"),
    ]


def _build_table() -> tuple[Transition, ...]:
    P, E, C = Phase, Event, Command
    rows: list[Transition] = [
        Transition(P.PREFLIGHT, E.PREFLIGHT_OK, always, P.TAKEOFF, (C.BEGIN_TAKEOFF,), "preflight passed"),
        Transition(P.PREFLIGHT, E.PREFLIGHT_FAILED, always, P.ABORT, (C.STOP_STREAM,), "preflight failed"),
        Transition(P.PREFLIGHT, E.STOP, always, P.ABORT, (C.STOP_STREAM,), "stopped before flight"),
        Transition(P.PREFLIGHT, E.LINK_LOST, always, P.ABORT, (C.STOP_STREAM,), "vehicle link lost before flight"),
        Transition(P.TAKEOFF, E.AT_START, always, P.APPROACH, (C.FOLLOW_PATH,), "settled at the start point"),
        Transition(P.APPROACH, E.PATH_DONE, always, P.WRAPPING, (C.HOLD_POSITION,), "path flown: hold at its end"),
        Transition(P.WRAPPING, E.WRAPS_REACHED, wraps_reached, P.DESCENT, (C.START_DESCENT,),
                   "wrap target reached and the settle time over"),
        Transition(P.DESCENT, E.DESCENT_DONE, tether_holds, P.HANGING, (C.KILL, C.STOP_STREAM),
                   "descent done with the tether holding: forced disarm"),
        Transition(P.DESCENT, E.DESCENT_DONE, always, P.ABORT, (C.HOLD_POSITION,),
                   "descent done but the tether does not hold: hold position"),
    ]
    for ev, why in [(E.ARM_DENIED, "arming denied"), (E.OFFBOARD_DENIED, "offboard denied"),
                    (E.TAKEOFF_TIMEOUT, "start point not reached in time")]:
        rows += _abort_rows(P.TAKEOFF, ev, why)
    rows += _abort_rows(P.WRAPPING, E.WRAP_TIMEOUT, "wrap timeout")
    for phase in (P.TAKEOFF, P.APPROACH, P.WRAPPING, P.DESCENT):
        for ev, why in [(E.HEALTH_FAILED, "health check failed"), (E.LINK_LOST, "vehicle link lost"),
                        (E.STOP, "stopped by signal")]:
            rows += _abort_rows(phase, ev, f"{why} in {phase.value}")
    return tuple(rows)


TABLE: tuple[Transition, ...] = _build_table()


@dataclass(frozen=True)
class Step:
    """The outcome of one event: the transition taken (None if ignored) and its commands."""

    prev: Phase
    event: Event
    next: Phase
    transition: Transition | None
    commands: tuple[Command, ...]
    reason: str

    @property
    def ignored(self) -> bool:
        return self.transition is None


@dataclass
class StateMachine:
    """Runs events through ``TABLE``; holds the phase, the stream state and the history."""

    phase: Phase = Phase.PREFLIGHT
    stream: Stream = Stream.NONE
    table: Sequence[Transition] = TABLE
    history: list[Step] = field(default_factory=list)
    abort_reason: str | None = None

    def handle(self, event: Event, ctx: Context, detail: str = "") -> Step:
        """Apply an event. ``detail`` (what failed, measured values) goes into the reason."""
        for row in self.table:
            if row.state is self.phase and row.event is event and row.guard(ctx):
                reason = row.why + (f": {detail}" if detail else "")
                step = Step(self.phase, event, row.next, row, row.actions, reason)
                for cmd in row.actions:
                    if cmd in (Command.KILL, Command.DISARM) and not may_disarm(ctx):
                        # Unreachable by construction (guards); kept as a last line of defence.
                        raise AssertionError(f"table row {row.name} would disarm in the air")
                    after = STREAM_AFTER[cmd]
                    if after is not None:
                        self.stream = after
                self.phase = row.next
                if row.next is Phase.ABORT and self.abort_reason is None:
                    self.abort_reason = reason
                self.history.append(step)
                return step
        step = Step(self.phase, event, self.phase, None, (), f"{event.value} ignored in {self.phase.value}")
        self.history.append(step)
        return step

    @property
    def terminal(self) -> bool:
        return self.phase in TERMINAL


def events_for(phase: Phase) -> set[Event]:
    """The events a phase reacts to (for docs, the CLI and the tests)."""
    return {row.event for row in TABLE if row.state is phase}


def check_invariants(sm: StateMachine) -> None:
    """Raise AssertionError if the machine is in a state the design does not allow."""
    allowed = ALLOWED_STREAMS[sm.phase]
    if sm.stream not in allowed:
        raise AssertionError(f"phase {sm.phase.value} with stream {sm.stream.value} (allowed {sorted(s.value for s in allowed)})")
