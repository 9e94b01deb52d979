"""The stack's own SET_ATTITUDE_TARGET frame carries MAVSDK 4.1's bytes for the same Euler angles.

MAVSDK itself (its native library on a ``raw://`` connection, discovered by one PX4 heartbeat)
is asked for attitude setpoints, and each datagram it sends is compared with
``Mav2Frames.attitude_target`` of ``mavlink_wire.mavsdk_attitude_quaternion`` for the same angles
and thrust: every payload byte but ``time_boot_ms`` (each sender's own clock) must agree."""

from __future__ import annotations

import asyncio
import os
import random
import struct
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mav2  # noqa: E402

from flightstack.adapters.vehicle import _frame  # noqa: E402
from flightstack.core.mavlink_wire import SET_ATTITUDE_TARGET, Mav2Frames, mavsdk_attitude_quaternion  # noqa: E402

pytestmark = pytest.mark.integration

#: payload bytes of SET_ATTITUDE_TARGET without its thrust_body extension (all zero, trimmed)
PAYLOAD = 39


def _angles(n: int) -> list[tuple[float, float, float, float]]:
    """Descent-like tilts, small tilts near the axes' yaws, pure yaws and wide draws, and thrusts."""
    rng = random.Random(7)
    out = [(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 180.0, 1.0), (0.0, 0.0, -180.0, 0.5), (23.03, -23.03, 90.0, 0.7)]
    for i in range(n):
        k = i % 4
        if k == 0:
            r, p, y = rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-180, 180)
        elif k == 1:
            r, p, y = rng.uniform(-1, 1), rng.uniform(-1, 1), rng.choice([0.0, 90.0, -90.0, 180.0]) + rng.uniform(-1e-3, 1e-3)
        elif k == 2:
            r, p, y = 0.0, 0.0, rng.uniform(-180, 180)
        else:
            r, p, y = rng.gauss(0, 10), rng.gauss(0, 10), rng.gauss(0, 100)
        out.append((r, p, y, rng.uniform(0.0, 1.0)))
    return out


def test_the_stacks_attitude_frame_is_mavsdks_bit_for_bit():
    mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
    from mavsdk.plugins.offboard import Attitude, Offboard

    sent: list[bytes] = []
    lock = threading.Lock()

    def on_bytes(data, *_):
        with lock:
            sent.append(bytes(data))

    async def capture(values):
        cfg = mavsdk_asyncio.Configuration.create_with_component_type(mavsdk_asyncio.ComponentType.COMPANION_COMPUTER)
        m = mavsdk_asyncio.Mavsdk(cfg)
        native = m._mavsdk
        native.subscribe_raw_bytes_to_be_sent(on_bytes)
        await m.add_any_connection("raw://")
        mav = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = mav.heartbeat_encode(mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_PX4, mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                  0, mav2.MAV_STATE_STANDBY).pack(mav)
        stop = threading.Event()

        def heartbeats():
            while not stop.is_set():
                native.pass_received_raw_bytes(hb)
                stop.wait(0.2)

        threading.Thread(target=heartbeats, daemon=True).start()
        try:
            system = await m.first_autopilot(timeout_s=10.0)
            assert system is not None, "MAVSDK did not discover the heartbeat's autopilot"
            off = Offboard(system._system)
            got = []
            for r, p, y, thr in values:
                with lock:
                    n0 = len(sent)
                off.set_attitude(Attitude(r, p, y, thr))
                want_thrust = struct.pack("<f", thr)
                frame, end = None, time.monotonic() + 2.0
                while frame is None and time.monotonic() < end:  # MAVSDK sends on its own thread
                    with lock:
                        new = sent[n0:]
                    for d in new:
                        msgid, payload = _frame(d)
                        payload = bytes(payload).ljust(PAYLOAD, b"\0")
                        if msgid == SET_ATTITUDE_TARGET and payload[32:36] == want_thrust:  # not a re-send
                            frame = payload
                            break
                    if frame is None:
                        time.sleep(0.0002)
                got.append(frame)
            return got
        finally:
            stop.set()

    values = _angles(2000)
    theirs = asyncio.run(capture(values))
    ours = Mav2Frames(1)
    bad = []
    for (r, p, y, thr), frame in zip(values, theirs):
        assert frame is not None, f"MAVSDK sent no attitude setpoint for {(r, p, y, thr)}"
        mine = bytes(_frame(ours.attitude_target(0, (1, 1), mavsdk_attitude_quaternion(r, p, y), thr))[1]).ljust(PAYLOAD, b"\0")
        if mine[4:] != frame[4:]:  # all but time_boot_ms
            bad.append(((r, p, y, thr), struct.unpack_from("<4f", frame, 4), struct.unpack_from("<4f", mine, 4)))
    assert not bad, f"{len(bad)} of {len(values)} differ, e.g. {bad[:3]}"
