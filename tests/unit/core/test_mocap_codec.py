"""The shared mocap and clock payloads: round trips, versions, frames of the branch pose."""

import math

import pytest

from flightstack.core import mocap_codec as mc
from flightstack.core import sim_clock as sc
from flightstack.core.zenoh_config import check_loopback, connect_config, listen_config


def test_mocap_round_trip_and_size():
    s = mc.MocapSample(t_capture=1.25, position=(0.1, -2.0, 3.15), quat=(0.0, 0.0, 0.0, 1.0), seq=7,
                       t_publish=1.27)
    b = mc.encode(s)
    assert len(b) == mc.SIZE == 80
    d = mc.decode(b)
    assert d == s and d.is_finite


def test_occluded_and_nan_samples_are_not_finite():
    nan = math.nan
    s = mc.decode(mc.encode(mc.MocapSample(t_capture=0.5, position=(nan, nan, nan), valid=False)))
    assert not s.valid and not s.is_finite
    s = mc.decode(mc.encode(mc.MocapSample(t_capture=0.5, position=(nan, 0.0, 0.0))))
    assert s.valid and not s.is_finite
    assert s.t_publish == 0.5  # an unset publish time is the capture time


def test_wrong_version_magic_or_size_rejected():
    b = bytearray(mc.encode(mc.MocapSample(t_capture=0.0, position=(0.0, 0.0, 0.0))))
    b[2] = 2
    with pytest.raises(mc.MocapDecodeError, match="version 2"):
        mc.decode(bytes(b))
    with pytest.raises(mc.MocapDecodeError, match="bytes"):
        mc.decode(b"MC\x01")
    b[2] = 1
    b[0] = ord("X")
    with pytest.raises(mc.MocapDecodeError, match="magic"):
        mc.decode(bytes(b))


@pytest.mark.parametrize("axis", [(0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.6, 0.8, 0.0),
                                  (0.0, 0.0, 1.0)])
def test_branch_axis_quaternion(axis):
    q = mc.quat_for_branch_axis(axis)
    assert abs(sum(v * v for v in q) - 1.0) < 1e-12
    got = mc.branch_axis_of(q)
    assert all(abs(a - b) < 1e-9 for a, b in zip(got, axis))


def test_clock_tick_and_ack_round_trip():
    t = sc.ClockTick(step=2400, t=10.0, speed=4.0, lockstep=True)
    assert sc.decode_tick(sc.encode_tick(t)) == t
    a = sc.decode_ack(sc.encode_ack(t))
    assert a == sc.ClockAck(step=2400, t=10.0, leaving=False)
    assert sc.decode_ack(sc.encode_ack(t, leaving=True)).leaving
    assert sc.ack_key("sim/clock") == "sim/clock/ack"
    with pytest.raises(sc.ClockDecodeError):
        sc.decode_tick(sc.encode_ack(t))
    clock = sc.SimClock()
    clock.on_tick(sc.encode_tick(t))
    clock.on_tick(sc.ClockTick(step=1, t=5.0))  # never goes back
    assert clock.now() == 10.0


def test_zenoh_configs_are_loopback_only():
    lc = listen_config("tcp/127.0.0.1:7447")
    cc = connect_config("tcp/127.0.0.1:7447")
    for c in (lc, cc):
        assert c["mode"] == "peer"
        assert c["scouting/multicast/enabled"] is False and c["scouting/gossip/enabled"] is False
    assert lc["listen/endpoints"] == ["tcp/127.0.0.1:7447"] and lc["connect/endpoints"] == []
    assert cc["connect/endpoints"] == ["tcp/127.0.0.1:7447"] and cc["listen/endpoints"] == []
    with pytest.raises(ValueError, match="loopback"):
        check_loopback("tcp/0.0.0.0:7447")
    with pytest.raises(ValueError, match="loopback"):
        check_loopback("tcp/192.168.1.2:7447")


def test_a_low_latency_peer_and_a_default_one_still_exchange_samples():
    """The bridge offers Zenoh's low-latency transport and a lockstep stack asks for it
    (``zenoh_config._low_latency``); a mocap relay or a tool with Zenoh's default transport must
    still connect either way round."""
    import time

    from flightstack.core.zenoh_config import open_session
    from sim_px4_bridge.sitl.ports import free_ports

    for ll_listener in (True, False):
        (port,) = free_ports(1)
        lc, cc = listen_config(f"tcp/127.0.0.1:{port}"), connect_config(f"tcp/127.0.0.1:{port}", 3000, low_latency=True)
        plain = cc if ll_listener else lc
        for k in ("transport/unicast/lowlatency", "transport/unicast/qos/enabled"):
            plain.pop(k)
        listener = open_session(lc)
        got: list = []
        try:
            sub = listener.declare_subscriber("k", lambda s: got.append(s.payload.to_bytes()))
            client = open_session(cc)
            try:
                pub = client.declare_publisher("k")
                end = time.monotonic() + 10.0
                while len(got) < 3 and time.monotonic() < end:
                    pub.put(b"x")
                    time.sleep(0.05)
                assert got[:1] == [b"x"]
                pub.undeclare()
            finally:
                client.close()
            sub.undeclare()
        finally:
            listener.close()
