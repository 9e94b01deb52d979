"""The bridge's MAVLink endpoint in one process: a ``UdpLink`` and ``Px4MavlinkServer`` on loopback
sockets, read by pymavlink (no bridge process, no world)."""

from __future__ import annotations

import math
import socket
import time

import pytest

from pymavlink.dialects.v20 import common as mav2

from flightstack.core.px4_params import default_params
from sim_px4_bridge.px4.emulation import Px4Emulation
from sim_px4_bridge.px4.mavlink_endpoint import Px4MavlinkServer, UdpLink
from sim_px4_bridge.sitl.ports import free_ports

HOME = (2.0, 0.0, 3.15)


class Endpoint:
    """A server on free ports, a socket on its send port (the MAVSDK side) and a pymavlink peer."""

    def __init__(self) -> None:
        listen, send = free_ports(2)
        self.target = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.target.bind(("127.0.0.1", send))
        self.target.settimeout(0.3)
        self.link = UdpLink(listen, send)
        params = default_params()
        params["MPC_THR_HOVER"] = 0.27
        self.emu = Px4Emulation(params, HOME, math.pi)
        self.server = Px4MavlinkServer(self.link, self.emu, params, lambda changed: params.update(changed),
                                       (47.0, 8.0, 400.0), log=lambda msg: None)
        self.listen = listen

    def recv_all(self, sock: socket.socket) -> list:
        """Every message waiting on ``sock`` (one read with its timeout, then none)."""
        parser = mav2.MAVLink(None)
        out = []
        while True:
            try:
                data = sock.recv(65535)
            except (socket.timeout, BlockingIOError):
                return out
            out.extend(parser.parse_buffer(data) or [])
            sock.settimeout(0.05)

    def close(self) -> None:
        self.link.close()
        self.target.close()


@pytest.fixture
def ep():
    e = Endpoint()
    yield e
    e.close()


def _peer(port_of_bridge: int) -> tuple[socket.socket, mav2.MAVLink]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(1.0)
    m = mav2.MAVLink(None, 255, 190)
    s.sendto(m.heartbeat_encode(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(m),
             ("127.0.0.1", port_of_bridge))
    return s, m


def test_a_new_peer_gets_a_heartbeat_at_once(ep):
    s, _ = _peer(ep.listen)
    ep.server.poll(0.0)  # no wall_tick: only the greeting can send a heartbeat
    got = [m for m in ep.recv_all(s) if m.get_type() == "HEARTBEAT"]
    assert len(got) == 1
    hb = got[0]
    assert hb.get_srcSystem() == 1 and hb.autopilot == mav2.MAV_AUTOPILOT_PX4
    assert hb.type == mav2.MAV_TYPE_QUADROTOR and hb.system_status == mav2.MAV_STATE_STANDBY
    # to every peer (the send port too): a frame to one alone is a gap in the others' sequence numbers
    assert len([m for m in ep.recv_all(ep.target) if m.get_type() == "HEARTBEAT"]) == 1
    s.close()


def test_a_known_peer_is_greeted_once(ep):
    s, m = _peer(ep.listen)
    ep.server.poll(0.0)
    ep.recv_all(s)
    s.sendto(m.heartbeat_encode(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(m),
             ("127.0.0.1", ep.listen))
    s.settimeout(0.2)
    ep.server.poll(0.0)
    assert [x for x in ep.recv_all(s) if x.get_type() == "HEARTBEAT"] == []
    s.close()


def test_the_send_port_peer_is_greeted_too(ep):
    """MAVSDK's udpin socket sends from the bridge's send port: its first heartbeat is answered."""
    m = mav2.MAVLink(None, 245, 190)
    ep.target.sendto(m.heartbeat_encode(mav2.MAV_TYPE_ONBOARD_CONTROLLER, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(m),
                     ("127.0.0.1", ep.listen))
    ep.server.poll(0.0)
    assert len([x for x in ep.recv_all(ep.target) if x.get_type() == "HEARTBEAT"]) == 1


def test_request_message_heartbeat_answers_a_heartbeat_then_the_ack(ep):
    s, m = _peer(ep.listen)
    ep.server.wall_tick(time.monotonic())  # the 1 Hz heartbeat went out: no state change is pending
    ep.server.poll(0.0)
    ep.recv_all(s)
    s.settimeout(1.0)
    s.sendto(m.command_long_encode(1, 1, mav2.MAV_CMD_REQUEST_MESSAGE, 0, mav2.MAVLINK_MSG_ID_HEARTBEAT,
                                   0, 0, 0, 0, 0, 0).pack(m), ("127.0.0.1", ep.listen))
    ep.server.poll(0.0)
    kinds = [(x.get_type(), getattr(x, "result", None)) for x in ep.recv_all(s)]
    assert kinds == [("HEARTBEAT", None), ("COMMAND_ACK", mav2.MAV_RESULT_ACCEPTED)]
    s.close()


# ---- FramePacker: the bytes pymavlink packs ----------------------------------------------------

_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
           "uint32_t": (0, 2**32 - 1), "int32_t": (-2**31, 2**31 - 1), "uint64_t": (0, 2**64 - 1),
           "int64_t": (-2**63, 2**63 - 1)}


def _sample(cls, rng, zero: bool = False, leave_out_extensions: bool = False):
    """Arguments for ``<name>_encode`` of message class ``cls``: random, or all zero."""
    import inspect

    enc = getattr(mav2.MAVLink, f"{cls.msgname.lower()}_encode")
    params = list(inspect.signature(enc).parameters.values())[1:]
    out = []
    for q in params:
        if leave_out_extensions and q.default is not inspect.Parameter.empty:
            break
        j = cls.ordered_fieldnames.index(q.name)
        n, kind = cls.array_lengths[j], cls.fieldtypes[cls.fieldnames.index(q.name)]

        def one():
            if kind in ("float", "double"):
                return 0.0 if zero else rng.uniform(-1e3, 1e3)
            lo, hi = _RANGES[kind]
            return 0 if zero else rng.randint(lo, hi)

        if kind == "char":
            out.append(b"" if zero else bytes(rng.randint(65, 90) for _ in range(rng.randint(1, n))))
        elif n:
            out.append([one() for _ in range(n)])
        else:
            out.append(one())
    return out


@pytest.mark.parametrize("name", sorted(__import__("sim_px4_bridge.px4.mavlink_endpoint", fromlist=["_PACK"])._PACK))
def test_frame_packer_gives_pymavlinks_bytes(name):
    import random

    from sim_px4_bridge.px4.mavlink_endpoint import FramePacker

    cls = getattr(mav2, f"MAVLink_{name.lower()}_message")
    packer = FramePacker(name)
    rng = random.Random(name)
    mav = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    cases = [_sample(cls, rng) for _ in range(20)] + [_sample(cls, rng, zero=True),
                                                      _sample(cls, rng, leave_out_extensions=True)]
    for k, args in enumerate(cases):
        mav.seq = (k * 37) % 256
        expected = getattr(mav, f"{name.lower()}_encode")(*args).pack(mav)
        assert packer.pack(mav.seq, 1, 1, *args) == expected, (name, args)
        # and pymavlink reads it back
        assert mav2.MAVLink(None).parse_buffer(expected)[0].get_type() == name


def test_send_packed_advances_the_sequence_like_send(ep):
    from sim_px4_bridge.px4.mavlink_endpoint import _PACK

    for _ in range(3):
        ep.link.send(ep.link.mav.timesync_encode(0, 5))
        ep.link.send_packed(_PACK["TIMESYNC"], 0, 5)
    frames = []
    while True:
        try:
            frames.append(ep.target.recv(65535))
        except socket.timeout:
            break
    assert [f[4] for f in frames] == list(range(6))
    assert all(f[:4] == frames[0][:4] and f[5:-2] == frames[0][5:-2] for f in frames)  # only seq (and CRC) differ

