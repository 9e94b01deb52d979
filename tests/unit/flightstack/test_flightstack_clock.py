"""The bridge clock's hold (the stack's own lockstep waits never look like a dead bridge)."""

from __future__ import annotations

import time

from flightstack.adapters.clock import BridgeClock, ManualClock, MonotonicClock, held, sample_age
from flightstack.core.sim_clock import ClockTick


def test_sample_age_is_now_minus_capture_never_negative():
    assert sample_age(2.0, 1.95) == 2.0 - 1.95
    assert sample_age(2.0, 2.004) == 0.0


def test_without_ticks_the_clock_fills_in_wall_time_after_the_grace_but_not_while_held():
    c = BridgeClock(grace_s=0.05)
    c.on_tick(ClockTick(step=3, t=1.25, lockstep=True))
    assert c.first_t == 1.25
    with held(c):
        time.sleep(0.15)
        assert c.now() == 1.25  # the stack holds the bridge: exactly the tick's time
    assert c.now() == 1.25  # the held time was not silence of the bridge
    time.sleep(0.15)
    assert c.now() > 1.3  # now the bridge is silent on its own: wall time fills in


def test_hold_at_a_tick_and_release_returns_it_for_the_ack():
    c = BridgeClock(grace_s=0.01)
    tick = ClockTick(step=7, t=2.0, lockstep=True)
    c.on_tick(tick)
    c.hold_at(tick)
    assert c.is_held and c.held_tick is tick
    time.sleep(0.05)
    assert c.now() == 2.0
    assert c.release_held_tick() is tick
    assert not c.is_held and c.release_held_tick() is None


def test_held_is_a_no_op_on_other_clocks():
    m = ManualClock(3.0)
    with held(m):
        m.advance(1.0)
    assert m.now() == 4.0
    mono = MonotonicClock()
    t0 = mono.now()
    with held(mono):
        time.sleep(0.01)
        assert mono.now() > t0  # onboard time always runs


def test_a_dead_bridge_still_ages_the_clock_across_the_missions_held_steps():
    """The mission holds the clock during each step; with the bridge dead its waits between
    steps must still add up (a fill-in that restarted at every release froze the clock and the
    abort hold after a killed bridge never ended)."""
    c = BridgeClock(grace_s=0.05)
    c.on_tick(ClockTick(step=1, t=1.0, lockstep=True))
    for _ in range(6):  # wait 0.1 s for a tick that does not come, then a held step
        time.sleep(0.1)
        with held(c):
            time.sleep(0.02)
    assert c.now() > 1.0 + 0.6 - 0.05 - 0.03
