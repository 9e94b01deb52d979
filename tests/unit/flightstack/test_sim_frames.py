"""The bridge's frame messages (``sim/clock/frame``): the codec, and the ingest reading them as it
reads the keys they carry."""

import asyncio
import time

import pytest

from flightstack.core.sim_clock import (ClockDecodeError, ClockTick, decode_frame, encode_frame, encode_tick,
                                        encode_truth, frame_key)


def test_a_frame_keeps_its_items_their_keys_and_their_order():
    items = [("mocap/drone/pose", b"\x01" * 80), ("mocap/weight/pose", b""), ("sim/truth", b'{"t":0.5}'),
             ("sim/clock", b"\x00" * 28)]
    assert decode_frame(encode_frame(items)) == items
    assert decode_frame(encode_frame([])) == []
    assert frame_key("sim/clock") == "sim/clock/frame"


def test_a_damaged_frame_is_refused():
    good = encode_frame([("sim/clock", b"x" * 28)])
    for bad in (b"", b"FR", b"XX" + good[2:], good[:-1], good + b"\0", good[:2] + b"\x07" + good[3:]):
        with pytest.raises(ClockDecodeError):
            decode_frame(bad)


def test_the_ingest_takes_a_frames_samples_truth_and_tick_in_order():
    from flightstack.adapters.clock import BridgeClock
    from flightstack.adapters.mocap_ingest import MocapIngest
    from flightstack.core.config import load_config
    from flightstack.core.mocap_codec import MocapSample, encode

    cfg = load_config("mission_configs/nominal.toml")
    m = cfg.mocap
    clock = BridgeClock()
    ing = MocapIngest(cfg, clock, sim_clock=clock, frames=True)
    seen: list = []
    ing.listeners.append(lambda body, est, ok, perf: seen.append((body, ok, clock.now())))
    ing.tick_listeners.append(lambda tick: seen.append(("tick", tick.step, tick.t)))
    ing._truth_callback = lambda raw: seen.append(("truth", raw))  # as ``subscribe_truth`` sets it

    def sample(t: float, seq: int) -> bytes:
        return encode(MocapSample(t_capture=t, position=(0.0, 0.0, 1.0 + t), seq=seq, t_publish=t))

    async def go():
        ing._loop = asyncio.get_running_loop()
        f0 = encode_frame([(m.drone_key, sample(0.0, 0)), (m.weight_key, sample(0.0, 0)),
                           (m.clock_key, encode_tick(ClockTick(step=0, t=0.0)))])
        f1 = encode_frame([(m.drone_key, sample(0.01, 1)), ("another/key", b"?"),
                           ("sim/truth", encode_truth({"t": 0.0125, "step": 3})),
                           (m.clock_key, encode_tick(ClockTick(step=3, t=0.0125)))])
        ing._on_frame(f0, time.perf_counter())
        ing._on_frame(f1, time.perf_counter())
        ing._on_frame(b"not a frame", time.perf_counter())  # dropped, as an undecodable tick is

    asyncio.run(go())
    assert [s[0] for s in seen] == ["drone", "weight", "tick", "drone", "truth", "tick"]
    assert seen[2][1:] == (0, 0.0) and seen[5][1:] == (3, 0.0125)
    assert seen[3] == ("drone", True, 0.0)  # a frame's samples come before its tick: on the last tick's time
    assert ing.ticks_in == 2 and ing.est["drone"].accepted == 1  # frame 0's samples came before the time base
