"""The bridge's boot: numba's kernels load without importing scipy.linalg (``cli._without_scipy_linalg``)."""

import subprocess
import sys

import pytest

pytest.importorskip("pybullet")

PROBE = """
import sys
from sim_px4_bridge.cli import _without_scipy_linalg
from sim_px4_bridge.px4 import kernels
from sim_px4_bridge.world import tether_chain
with _without_scipy_linalg():
    try:
        import scipy.linalg
    except ImportError:
        blocked = True
    else:
        blocked = False
    kernels.warm_up()
    tether_chain.warm_up()
loaded_inside = "scipy.linalg" in sys.modules and sys.modules["scipy.linalg"] is not None
import scipy.linalg  # importable again afterwards
print(blocked, loaded_inside, scipy.linalg.__name__)
"""


def test_kernels_load_without_scipy_linalg_which_stays_importable():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "False", "scipy.linalg"]


def test_it_changes_nothing_once_scipy_linalg_is_imported():
    import scipy.linalg  # noqa: F401

    from sim_px4_bridge.cli import _without_scipy_linalg

    before = sys.modules["scipy.linalg"]
    with _without_scipy_linalg():
        assert sys.modules["scipy.linalg"] is before
    assert sys.modules["scipy.linalg"] is before


def test_lockstep_wake_makes_the_wake_fd_readable():
    import select

    from sim_px4_bridge.lockstep import LockstepServer

    ls = LockstepServer(log=lambda msg: None)
    try:
        assert select.select([ls.wake_fd], [], [], 0.0)[0] == []
        ls.wake()
        assert select.select([ls.wake_fd], [], [], 1.0)[0] == [ls.wake_fd]
        ls.drain_wake()
        assert select.select([ls.wake_fd], [], [], 0.0)[0] == []
    finally:
        ls.close()


def test_lockstep_acks_by_udp_are_acks_as_the_zenoh_ones_are():
    """An ack datagram on the announced port makes ``ack_fd`` readable and counts as the same
    ack on Zenoh would (engage, advance, leave); a bad datagram is counted, not taken."""
    import select
    import socket

    from flightstack.core.sim_clock import ClockTick, encode_ack
    from sim_px4_bridge.lockstep import LockstepServer

    logs: list[str] = []
    ls = LockstepServer(log=logs.append, udp_port=0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert ls.ack_port and ls.ack_fd is not None
        zenoh_only = LockstepServer(log=logs.append)
        assert zenoh_only.ack_port is None and zenoh_only.ack_fd is None
        zenoh_only.close()
        assert ls.must_wait(0, 0.0) is False  # not engaged: no wait
        tx.sendto(encode_ack(ClockTick(step=0, t=0.0)), ("127.0.0.1", ls.ack_port))
        tx.sendto(b"not an ack", ("127.0.0.1", ls.ack_port))
        assert select.select([ls.ack_fd], [], [], 1.0)[0] == [ls.ack_fd]
        assert ls.read_udp_acks() == 2 and ls.read_udp_acks() == 0
        assert ls.engaged and ls.acked_step == 0 and ls.bad_acks == 1 and ls.udp_acks == 2
        assert ls.must_wait(3, 0.0) is True
        ls.on_ack(encode_ack(ClockTick(step=3, t=0.0125)))  # the same ack by Zenoh
        assert ls.must_wait(3, 0.0) is False
        tx.sendto(encode_ack(ClockTick(step=3, t=0.0125), leaving=True), ("127.0.0.1", ls.ack_port))
        select.select([ls.ack_fd], [], [], 1.0)
        ls.read_udp_acks()
        assert not ls.engaged and any("left at step 3" in m for m in logs)
    finally:
        tx.close()
        ls.close()


def test_a_clock_subscriber_is_noticed_for_the_frame_0_announcement():
    """A subscriber on the clock key sets ``Bridge._clock_matched`` (Zenoh's matching status),
    which the ``--wait-for-ack`` loop turns into an announcement of frame 0 at once."""
    import time

    from flightstack.core.config import load_config
    from flightstack.core.zenoh_config import connect_config, open_session
    from sim_px4_bridge.cli import Bridge
    from sim_px4_bridge.sitl.ports import free_ports

    a, b, z = free_ports(3)
    br = Bridge(load_config("mission_configs/nominal.toml"), speed=0.0, listen_port=a, send_port=b,
                zenoh_endpoint=f"tcp/127.0.0.1:{z}", quiet=True)
    client = open_session(connect_config(f"tcp/127.0.0.1:{z}"))
    try:
        assert br._clock_matched is False
        sub = client.declare_subscriber(br.cfg.mocap.clock_key, lambda sample: None)
        end = time.monotonic() + 10.0
        while not br._clock_matched and time.monotonic() < end:
            time.sleep(0.01)
        assert br._clock_matched
        sub.undeclare()
    finally:
        client.close()
        br.close()


def test_a_frame_subscriber_gets_frame_0_in_one_message_and_is_noticed():
    """The frame key (``sim/clock/frame``) carries frame 0 as its keys do, in one message: the
    samples, then the tick; a subscriber on it is noticed as a clock subscriber is."""
    import time

    from flightstack.core.config import load_config
    from flightstack.core.sim_clock import ack_udp_key, decode_ack_address, decode_frame, decode_tick, frame_key
    from flightstack.core.zenoh_config import connect_config, open_session
    from sim_px4_bridge.cli import Bridge
    from sim_px4_bridge.sitl.ports import free_ports

    a, b, z = free_ports(3)
    br = Bridge(load_config("mission_configs/nominal.toml"), speed=0.0, listen_port=a, send_port=b,
                zenoh_endpoint=f"tcp/127.0.0.1:{z}", quiet=True)
    client = open_session(connect_config(f"tcp/127.0.0.1:{z}"))
    got: list = []
    try:
        m = br.cfg.mocap
        sub = client.declare_subscriber(frame_key(m.clock_key), lambda s: got.append(s.payload.to_bytes()))
        end = time.monotonic() + 10.0
        while not br._clock_matched and time.monotonic() < end:
            time.sleep(0.01)
        assert br._clock_matched
        br._publish_mocap(br._frame0)  # the --wait-for-ack loop's announcement
        br._publish_tick()
        while not got and time.monotonic() < end:
            time.sleep(0.01)
        items = decode_frame(got[0])
        # the samples, the UDP ack address (lockstep rule 6), the tick
        assert [k for k, _ in items] == [k for k, _ in br._frame0] + [ack_udp_key(m.clock_key), m.clock_key]
        assert [p for _, p in items[:-2]] == [p for _, p in br._frame0]
        assert decode_ack_address(items[-2][1]) == ("127.0.0.1", br.lockstep.ack_port)
        assert decode_tick(items[-1][1]).step == 0
        sub.undeclare()
    finally:
        client.close()
        br.close()
