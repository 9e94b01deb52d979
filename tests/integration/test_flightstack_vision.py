"""The vision forwarder on the injected clock, and the ingest's tick acks gated by its sends.

A real ``MocapIngest`` (not started: no Zenoh) is fed encoded samples and clock ticks the way its
Zenoh callbacks hand them to the loop, with a stand-in ack publisher and vehicle. What is checked
is what makes a lockstep fault run reproducible: which samples are forwarded depends only on the
clock, a tick is not acked while an estimate decided before it is still being sent, and the
filters start on the same sample whatever the bridge re-sent before the first ack.
"""

from __future__ import annotations

import asyncio

import pytest

from flightstack.core.config import load_config
from flightstack.core.mocap_codec import MocapSample, encode
from flightstack.adapters.mocap_ingest import MocapIngest, VisionForwarder
from flightstack.core.sim_clock import ClockTick, SimClock, decode_ack, encode_tick

CFG = "mission_configs/nominal.toml"


class Pub:
    def __init__(self) -> None:
        self.acks: list = []

    def put(self, data: bytes) -> None:
        self.acks.append(decode_ack(data))

    def undeclare(self) -> None:
        pass


class Vehicle:
    """send_vision records the pose; with ``gate`` set it waits for the test to let it finish."""

    def __init__(self) -> None:
        self.sent: list[tuple[float, float, float]] = []
        self.gate: asyncio.Event | None = None

    async def send_vision(self, pos, quat) -> None:
        if self.gate is not None:
            await self.gate.wait()
        self.sent.append(tuple(pos))


def make_ingest() -> tuple[MocapIngest, SimClock, Pub]:
    clock = SimClock()
    ing = MocapIngest(load_config(CFG), clock, sim_clock=clock)
    pub = Pub()
    ing._ack_pub = pub
    return ing, clock, pub


def frame(ing: MocapIngest, k: int, seq: int | None = None) -> None:
    """Frame ``k`` (t = k / 100 s): the drone's sample, then its tick (the bridge's order)."""
    t = k / 100.0
    s = MocapSample(t_capture=t, position=(2.0 - 0.01 * k, 0.0, 3.15), quat=(1.0, 0.0, 0.0, 0.0),
                    seq=k if seq is None else seq)
    ing._on_raw("drone", encode(s), 0.0)
    ing._on_tick(encode_tick(ClockTick(step=k, t=t)))


def test_forwards_at_vision_hz_on_the_injected_clock_not_the_sample_rate():
    async def go():
        ing, clock, pub = make_ingest()
        veh = Vehicle()
        fwd = VisionForwarder(ing, veh, 40.0)
        fwd.attach()
        ing.auto_ack = True
        for k in range(101):  # 1 s of 100 Hz mocap
            frame(ing, k)
            await asyncio.sleep(0)  # the send task runs
        await fwd.detach()
        return veh, pub, fwd

    veh, pub, fwd = asyncio.run(go())
    xs = [round((2.0 - p[0]) * 100) for p in veh.sent]  # the frame index of each forwarded sample
    assert xs[0] == 0  # (each sample arrives before its frame's tick: the clock is the last tick's)
    # a 25 ms schedule on the 10 ms grid: 40 estimates a second, never the same sample twice
    assert len(xs) == 40 and len(set(xs)) == len(xs)
    # (frame 1 came at the clock of tick 0, as frame 0 did: the first gap is 4 frames)
    assert [b - a for a, b in zip(xs, xs[1:])][0] == 4 and {b - a for a, b in zip(xs[1:], xs[2:])} == {2, 3}
    assert fwd.sent == 40 and fwd.failed == 0
    assert [a.step for a in pub.acks] == list(range(101))  # every tick acked, in order


def test_a_tick_is_not_acked_before_the_estimate_decided_before_it_was_sent():
    async def go():
        ing, clock, pub = make_ingest()
        veh = Vehicle()
        fwd = VisionForwarder(ing, veh, 40.0)
        fwd.attach()
        ing.auto_ack = True
        frame(ing, 0)
        await asyncio.sleep(0.01)  # frame 0's estimate sent
        veh.gate = asyncio.Event()  # from here a send waits for the test
        for k in (1, 2, 3):  # not due: they come at the clock of ticks 0, 1, 2 (next send at 0.025 s)
            frame(ing, k)
        frame(ing, 4)  # due (clock at tick 3, 0.03 s): sent, and the send waits
        await asyncio.sleep(0.01)
        before = [a.step for a in pub.acks]
        veh.gate.set()
        await asyncio.sleep(0.01)
        after = [a.step for a in pub.acks]
        ing.ack(ClockTick(step=9, t=0.09), leaving=True)  # a leaving ack is never held back
        await fwd.detach()
        return before, after, pub

    before, after, pub = asyncio.run(go())
    assert before == [0, 1, 2, 3]  # tick 4's ack waits for frame 4's estimate
    assert after == [0, 1, 2, 3, 4]
    assert pub.acks[-1].leaving and pub.acks[-1].step == 9


def test_filters_start_at_the_first_tick_whatever_was_resent_before_the_ack():
    """A bridge held at t = 0 re-sends frame 0 every 0.25 s of wall time until it is acked: how
    many re-sends came in must not change the filters (their first sample is frame 1's)."""
    def run(resends: int) -> tuple:
        ing, clock, pub = make_ingest()
        frame(ing, 0)
        for _ in range(resends):
            frame(ing, 0)  # the same samples and sequence numbers, the same tick 0
        for k in range(1, 30):
            frame(ing, k)
        e = ing.est["drone"]
        return e.accepted, tuple(e.kf.x), e.kf.P.tobytes()

    assert run(0) == run(3)
    assert run(0)[0] == 29  # frames 1..29; frame 0 (before the time base) is not in the filter


@pytest.mark.parametrize("hz", [30.0, 50.0])
def test_schedule_keeps_the_mean_rate(hz):
    ing, clock, pub = make_ingest()
    fwd = VisionForwarder(ing, Vehicle(), hz)
    n = sum(fwd.due(k / 100.0) for k in range(1, 1001))  # 10 s of 100 Hz candidates
    assert n == pytest.approx(10 * hz, abs=1)
