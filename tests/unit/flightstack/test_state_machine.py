"""The mission transition table: every row, every guard, every abort path, and a property test."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flightstack.mission.state_machine import (
    ALLOWED_STREAMS,
    TABLE,
    Command,
    Context,
    Event,
    Phase,
    StateMachine,
    Stream,
    check_invariants,
    events_for,
    may_disarm,
)

FLYING = Context(armed=True, in_air=True, offboard=True, wraps=0.0, target_wraps=1.0)
GROUND_ARMED = Context(armed=True, in_air=False)
DISARMED = Context(armed=False, in_air=False)
HOLDING = Context(armed=True, in_air=True, offboard=True, wraps=1.3, target_wraps=1.0, tether_holds=True)

# Drive the machine to each phase along the nominal path, with a stream consistent with it.
_PATH = [
    (Event.PREFLIGHT_OK, DISARMED),
    (Event.AT_START, FLYING),
    (Event.PATH_DONE, FLYING),
    (Event.WRAPS_REACHED, HOLDING),
    (Event.DESCENT_DONE, HOLDING),
]
_ORDER = [Phase.PREFLIGHT, Phase.TAKEOFF, Phase.APPROACH, Phase.WRAPPING, Phase.DESCENT, Phase.HANGING]


def machine_in(phase: Phase) -> StateMachine:
    sm = StateMachine()
    for ev, ctx in _PATH[: _ORDER.index(phase)]:
        sm.handle(ev, ctx)
    assert sm.phase is phase
    return sm


def test_nominal_mission_sequence_and_commands():
    sm = StateMachine()
    cmds = []
    for ev, ctx in _PATH:
        step = sm.handle(ev, ctx)
        assert not step.ignored
        cmds += list(step.commands)
        check_invariants(sm)
    assert sm.phase is Phase.HANGING and sm.stream is Stream.NONE
    assert cmds == [Command.BEGIN_TAKEOFF, Command.FOLLOW_PATH, Command.HOLD_POSITION,
                    Command.START_DESCENT, Command.KILL, Command.STOP_STREAM]
    assert sm.abort_reason is None


def test_every_row_is_reachable_and_has_the_stream_its_phase_allows():
    """Each row, fired from its state with a context that passes its guard, leaves a valid stream."""
    contexts = [FLYING, GROUND_ARMED, DISARMED, HOLDING, Context(armed=False, in_air=True)]
    for row in TABLE:
        ctx = next((c for c in contexts if row.guard(c)), None)
        assert ctx is not None, f"no context passes {row.name}"
        sm = machine_in(row.state) if row.state is not Phase.ABORT else None
        # rows are tried in order: find a context for which this row is the first match
        for c in contexts:
            sm = machine_in(row.state)
            step = sm.handle(row.event, c)
            if step.transition is row:
                assert sm.phase is row.next
                check_invariants(sm)
                break
        else:
            pytest.fail(f"row {row.name} is shadowed by an earlier row for every context")


@pytest.mark.parametrize("phase", [Phase.TAKEOFF, Phase.APPROACH, Phase.WRAPPING, Phase.DESCENT])
@pytest.mark.parametrize("event", [Event.HEALTH_FAILED, Event.LINK_LOST, Event.STOP])
def test_abort_in_flight_holds_position_never_disarms(phase, event):
    sm = machine_in(phase)
    step = sm.handle(event, FLYING, detail="mocap stale 0.31 s")
    assert sm.phase is Phase.ABORT
    assert step.commands == (Command.HOLD_POSITION,)
    assert sm.stream is Stream.POSITION
    assert "mocap stale 0.31 s" in sm.abort_reason and phase.value in sm.abort_reason


@pytest.mark.parametrize("event", [Event.ARM_DENIED, Event.OFFBOARD_DENIED, Event.TAKEOFF_TIMEOUT,
                                   Event.HEALTH_FAILED, Event.STOP])
def test_takeoff_abort_on_the_ground_disarms(event):
    sm = machine_in(Phase.TAKEOFF)
    step = sm.handle(event, GROUND_ARMED)
    assert step.commands == (Command.DISARM, Command.STOP_STREAM)
    assert sm.phase is Phase.ABORT and sm.stream is Stream.NONE


@pytest.mark.parametrize("event", [Event.ARM_DENIED, Event.OFFBOARD_DENIED, Event.STOP])
def test_takeoff_abort_when_not_armed_on_the_ground_stops_the_stream(event):
    sm = machine_in(Phase.TAKEOFF)
    step = sm.handle(event, DISARMED)
    assert step.commands == (Command.STOP_STREAM,) and sm.stream is Stream.NONE
    assert Command.DISARM not in step.commands and Command.KILL not in step.commands


def test_abort_disarmed_but_in_air_keeps_a_hold():
    sm = machine_in(Phase.APPROACH)
    step = sm.handle(Event.HEALTH_FAILED, Context(armed=False, in_air=True))
    assert step.commands == (Command.HOLD_POSITION,) and sm.stream is Stream.POSITION


def test_wrap_timeout_holds():
    sm = machine_in(Phase.WRAPPING)
    step = sm.handle(Event.WRAP_TIMEOUT, FLYING, detail="0.4 turns after 3.0 s")
    assert sm.phase is Phase.ABORT and step.commands == (Command.HOLD_POSITION,)
    assert "wrap timeout" in sm.abort_reason


def test_wraps_reached_guard_refuses_too_few_wraps():
    sm = machine_in(Phase.WRAPPING)
    step = sm.handle(Event.WRAPS_REACHED, Context(armed=True, in_air=True, wraps=0.5, target_wraps=1.0))
    assert step.ignored and sm.phase is Phase.WRAPPING


def test_descent_done_without_tether_holding_holds_instead_of_kill():
    sm = machine_in(Phase.DESCENT)
    ctx = Context(armed=True, in_air=True, wraps=1.2, target_wraps=1.0, tether_holds=False)
    step = sm.handle(Event.DESCENT_DONE, ctx)
    assert sm.phase is Phase.ABORT and step.commands == (Command.HOLD_POSITION,)
    # wraps unwound below target during the descent: also no kill
    sm = machine_in(Phase.DESCENT)
    step = sm.handle(Event.DESCENT_DONE, Context(armed=True, in_air=True, wraps=0.6, target_wraps=1.0, tether_holds=True))
    assert Command.KILL not in step.commands


def test_preflight_failures_do_not_arm():
    for ev in (Event.PREFLIGHT_FAILED, Event.STOP, Event.LINK_LOST):
        sm = StateMachine()
        step = sm.handle(ev, DISARMED, detail="mocap drone: no samples")
        assert sm.phase is Phase.ABORT and step.commands == (Command.STOP_STREAM,)


def test_terminal_states_ignore_everything():
    for phase in (Phase.HANGING,):
        sm = machine_in(phase)
        for ev in Event:
            step = sm.handle(ev, FLYING)
            assert step.ignored and sm.phase is phase
    sm = machine_in(Phase.APPROACH)
    sm.handle(Event.STOP, FLYING)
    first = sm.abort_reason
    for ev in Event:
        assert sm.handle(ev, HOLDING).ignored
    assert sm.abort_reason == first and sm.stream is Stream.POSITION


def test_unlisted_events_are_ignored_not_raised():
    sm = machine_in(Phase.APPROACH)
    step = sm.handle(Event.WRAPS_REACHED, HOLDING)
    assert step.ignored and "ignored" in step.reason and sm.phase is Phase.APPROACH


def test_every_flying_phase_reacts_to_stop_health_and_link():
    for phase in (Phase.TAKEOFF, Phase.APPROACH, Phase.WRAPPING, Phase.DESCENT):
        assert {Event.STOP, Event.HEALTH_FAILED, Event.LINK_LOST} <= events_for(phase)
    assert events_for(Phase.ABORT) == set() and events_for(Phase.HANGING) == set()


def test_only_the_descent_may_kill_and_only_into_hanging():
    kills = [row for row in TABLE if Command.KILL in row.actions]
    assert len(kills) == 1
    assert kills[0].state is Phase.DESCENT and kills[0].next is Phase.HANGING
    assert kills[0].actions[-1] is Command.STOP_STREAM


def test_check_invariants_detects_a_bad_stream():
    sm = machine_in(Phase.APPROACH)
    sm.stream = Stream.ATTITUDE
    with pytest.raises(AssertionError):
        check_invariants(sm)
    assert set(ALLOWED_STREAMS) == set(Phase)


contexts = st.builds(
    Context,
    armed=st.booleans(),
    in_air=st.booleans(),
    offboard=st.booleans(),
    wraps=st.floats(-1.0, 3.0),
    target_wraps=st.sampled_from([0.5, 1.0, 2.0]),
    tether_holds=st.booleans(),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(list(Event)), contexts), max_size=30))
def test_no_event_sequence_disarms_in_the_air_or_loses_the_stream(seq):
    sm = StateMachine()
    for ev, ctx in seq:
        before = sm.phase
        step = sm.handle(ev, ctx)
        if Command.KILL in step.commands or Command.DISARM in step.commands:
            assert may_disarm(ctx), f"disarm in the air: {step.reason}"
        if Command.KILL in step.commands:
            assert before is Phase.DESCENT and ctx.wraps >= ctx.target_wraps and ctx.tether_holds
        check_invariants(sm)
        assert isinstance(sm.stream, Stream)
        if before in (Phase.ABORT, Phase.HANGING):
            assert step.ignored and sm.phase is before
        # a flying vehicle that we were flying and that ends in abort is left with a position
        # hold (in preflight we never commanded it, so there is nothing of ours to stop)
        if (sm.phase is Phase.ABORT and step.transition is not None and ctx.armed and ctx.in_air
                and before is not Phase.PREFLIGHT):
            assert sm.stream is Stream.POSITION
