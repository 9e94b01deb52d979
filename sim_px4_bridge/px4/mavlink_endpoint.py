"""The bridge's MAVLink side: PX4 SITL's offboard-API link, spoken with pymavlink.

Why a raw UDP socket and not ``mavutil.mavlink_connection("udpin:...")``: PX4 SITL's offboard
link listens on 14580 *and sends to 14540 from the start*, before it has heard anyone, which is
what lets MAVSDK's ``udpin://127.0.0.1:14540`` discover it; a pymavlink ``udpin`` sends nothing
until it has heard a peer. So the endpoint binds ``127.0.0.1:<listen_port>``, always sends to
``127.0.0.1:<send_port>`` and also answers every other peer it has heard within the last 10 s
(a pymavlink ground station that sends to 14580, for example). One pymavlink parser per peer
keeps interleaved streams apart; bytes that do not parse (bad CRC, truncated, unknown id) are
dropped and counted. MAVLink 2 out, 1 or 2 in. System 1, component 1 (autopilot).

``Px4MavlinkServer`` answers the protocol as PX4 v1.14 does for what MAVSDK, pymavlink and a
ground station use (measured facts in ``docs/mavlink-zenoh-notes.md``):

* HEARTBEAT (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base mode flags, custom mode main << 16 |
  sub << 24) at 1 Hz of *wall* time whatever the simulation speed (MAVSDK drops the link 3 s of
  wall time after the last one), at once when the mode, arming or system status changes, and
  at once (to every peer) when a peer is heard for the first time (so MAVSDK's discovery,
  ``first_autopilot``, does not wait for the next 1 Hz one).
  SYS_STATUS (sensor present/enabled/health bits, vision position health from the estimator) at
  5 Hz wall, PX4's onboard-mode rate. Every other stream runs on *simulated* time at the rates of
  PX4's onboard link mode (``DEFAULT_RATES_HZ``: ATTITUDE 100 Hz, HIGHRES_IMU, ATTITUDE_QUATERNION
  and GLOBAL_POSITION_INT 50 Hz, LOCAL_POSITION_NED and ODOMETRY 30 Hz, TIMESYNC and VFR_HUD
  10 Hz, EXTENDED_SYS_STATE 5 Hz, ESTIMATOR_STATUS and SYSTEM_TIME 1 Hz, HOME_POSITION and
  BATTERY_STATUS 0.5 Hz). LOCAL_POSITION_NED, GLOBAL_POSITION_INT and ODOMETRY are sent only
  while the emulated estimator's position is valid (fresh external vision), HOME_POSITION only
  once home is set (the first valid estimate), as PX4 does; MAVSDK's
  ``health.is_local_position_ok`` follows them (measured), and its ``is_armable`` follows
  SYS_STATUS's PREARM_CHECK bit. MAV_CMD_SET_MESSAGE_INTERVAL changes any of them (0 = default,
  -1 = off), MAV_CMD_GET_MESSAGE_INTERVAL reports them (MESSAGE_INTERVAL, then the ack, as PX4),
  and MAV_CMD_REQUEST_MESSAGE sends one now (also AUTOPILOT_VERSION with the firmware hash,
  HOME_POSITION, GPS_GLOBAL_ORIGIN and PROTOCOL_VERSION). Every frame carries the link's next
  sequence number; STATUSTEXT longer than 50 bytes goes in MAVLink 2 chunks (``id``,
  ``chunk_seq``).
* COMMAND_LONG and COMMAND_INT: a COMMAND_ACK for every command addressed to system 1 (or 0).
  ARM_DISARM (param2 21196 forces), DO_SET_MODE, NAV_TAKEOFF (without an altitude: MIS_TAKEOFF_ALT
  above home), NAV_LAND, NAV_RETURN_TO_LAUNCH, DO_FLIGHTTERMINATION, SET/GET_MESSAGE_INTERVAL,
  REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES; anything else is MAV_RESULT_UNSUPPORTED.
  Refused arming and mode changes answer TEMPORARILY_REJECTED, as PX4's commander.
* Mission protocol as PX4 with nothing uploaded: MISSION_REQUEST_LIST (mission, fence, rally)
  gets MISSION_COUNT 0, MISSION_CLEAR_ALL and an empty upload MISSION_ACK accepted; an upload
  with items is refused (MAV_MISSION_UNSUPPORTED, with a status text): this emulation flies
  offboard only.
* Parameters: PARAM_REQUEST_LIST (ending with ``_HASH_CHECK``), PARAM_REQUEST_READ (by name or
  index), PARAM_SET as PX4's parameter manager (a value of the wrong type is ignored with a status
  text; ranges are not enforced; only a non-finite float is refused), with PX4's bytewise encoding
  of integer parameters (advertised in AUTOPILOT_VERSION's capabilities).
* SET_POSITION_TARGET_LOCAL_NED (frame LOCAL_NED, type_mask honoured per vector: a vector is
  used only when all three of its axes are), SET_ATTITUDE_TARGET (quaternion and thrust;
  rate-only targets are not flown, said once), VISION_POSITION_ESTIMATE, ODOMETRY and
  ATT_POS_MOCAP go to the emulation (``px4_emulation``), NED converted to ENU with
  ``flightstack.core.frames`` only.
* Any other message type is logged once and otherwise ignored.

The streams sent at every step or often are packed by ``FramePacker`` (the bytes pymavlink packs,
without its message objects: a step's telemetry is most of the bridge's own work per step); the
rest through pymavlink's ``*_encode(...).pack``.

The local NED origin is the world's origin (the lab floor under the branch, ENU (0, 0, 0)); the
global origin is ``MavlinkConfig.origin_*``; home is the launch stand.
"""

from __future__ import annotations

import inspect
import math
import random
import socket
import struct
import subprocess
import time
import zlib
from pathlib import Path
from dataclasses import dataclass
from typing import Callable, Iterable

from pymavlink.dialects.v20 import common as mavlink2

from flightstack.core.frames import (enu_to_ned, flu_to_frd, ned_to_enu, quat_enu_flu_to_ned_frd,
                                quat_ned_frd_to_enu_flu, quat_to_euler, rotate, quat_conj,
                                yaw_ned_to_enu)
from flightstack.core.px4_params import PX4_PARAMS
from sim_px4_bridge.px4.control import AttitudeTarget, PositionTarget
from sim_px4_bridge.px4.emulation import NavMode, Px4Emulation, Result, VisionSource, custom_mode, mode_from_custom

__all__ = ["UdpLink", "Px4MavlinkServer", "Telemetry", "DEFAULT_RATES_HZ", "FORCE_MAGIC"]

FORCE_MAGIC = 21196
PEER_TIMEOUT_S = 10.0
EARTH_R = 6378137.0

#: default stream rates (Hz of simulated time) of the sim-time streams: PX4's onboard link mode
#: (``mavlink_main.cpp``, ``MAVLINK_MODE_ONBOARD``), the mode PX4 SITL starts its offboard-API link
#: in (``-m onboard``); the streams it has there that this vehicle has nothing for (camera, ESC,
#: distance sensor, flow, ...) are left out
DEFAULT_RATES_HZ: dict[str, float] = {
    "TIMESYNC": 10.0,
    "HIGHRES_IMU": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ATTITUDE": 100.0,
    "ODOMETRY": 30.0,
    "ATTITUDE_QUATERNION": 50.0,
    "BATTERY_STATUS": 0.5,
    "ESTIMATOR_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 5.0,
    "GLOBAL_POSITION_INT": 50.0,
    "HOME_POSITION": 0.5,
    "SYSTEM_TIME": 1.0,
    "VFR_HUD": 10.0,
}
#: SYS_STATUS's rate in PX4's onboard mode (on the wall clock here, as HEARTBEAT)
SYS_STATUS_HZ = 5.0
_NEEDS_ESTIMATE = frozenset({"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ODOMETRY"})
#: PX4 sends HOME_POSITION only once home is set, at the first valid position estimate
_NEEDS_HOME = frozenset({"HOME_POSITION"})
_GRAVITY = 9.80665
_STANDARD_PRESSURE_HPA = 1013.25
_MSG_IDS = {name: getattr(mavlink2, f"MAVLINK_MSG_ID_{name}") for name in
            list(DEFAULT_RATES_HZ) + ["HEARTBEAT", "SYS_STATUS", "AUTOPILOT_VERSION", "GPS_GLOBAL_ORIGIN"]}
_MSG_IDS["PROTOCOL_VERSION"] = 300
_MSG_NAMES = {v: k for k, v in _MSG_IDS.items()}

# SYS_STATUS sensor bits PX4 reports for a vision-positioned multicopter
_S = mavlink2
_SENSORS_ALWAYS = (_S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | _S.MAV_SYS_STATUS_SENSOR_3D_MAG | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                   | _S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | _S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                   | _S.MAV_SYS_STATUS_SENSOR_YAW_POSITION | _S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                   | _S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | _S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                   | _S.MAV_SYS_STATUS_AHRS | _S.MAV_SYS_STATUS_SENSOR_BATTERY)
_SENSOR_VISION = _S.MAV_SYS_STATUS_SENSOR_VISION_POSITION
_SENSOR_PREARM = _S.MAV_SYS_STATUS_PREARM_CHECK

_CAPABILITIES = (_S.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | _S.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                 | _S.MAV_PROTOCOL_CAPABILITY_MISSION_INT | _S.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | _S.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                 | _S.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                 | _S.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                 | _S.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION | _S.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
_PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # v1.14.0 release
_STATUSTEXT_LEN = 50  # bytes of text in one STATUSTEXT


def _firmware_hash() -> bytes:
    """AUTOPILOT_VERSION's ``flight_custom_version``: the first 8 bytes of the project's git
    commit, packed as PX4 packs its own (``px4_firmware_version_binary``); zeros outside a checkout."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=5)
        return int(out.stdout.strip()[:16], 16).to_bytes(8, "little") if out.returncode == 0 else bytes(8)
    except (OSError, ValueError, subprocess.SubprocessError):
        return bytes(8)


_FIRMWARE_HASH = _firmware_hash()
#: PROTOCOL_VERSION as PX4 answers it (``mavlink_main.cpp``: MAVLink 2, 1 to 2 supported)
_PROTOCOL = (200, 100, 200)


class ProtocolVersionMessage(mavlink2.MAVLink_message):
    """PROTOCOL_VERSION (id 300), which PX4 v1.14 answers to MAV_CMD_REQUEST_MESSAGE and older
    QGroundControl-derived ground stations ask for before they use MAVLink 2. pymavlink's
    dialects no longer define it, so it is built here from its definition (22-byte payload:
    three uint16 versions, then the 8-byte spec and library hashes; CRC extra 217)."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    crc_extra = 217
    unpacker = struct.Struct("<HHH8s8s")

    def __init__(self, version: int, min_version: int, max_version: int,
                 spec_hash: bytes = bytes(8), library_hash: bytes = bytes(8)) -> None:
        super().__init__(self.id, self.msgname)
        self._fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash, self.library_version_hash = spec_hash, library_hash

    def pack(self, mav: mavlink2.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = self.unpacker.pack(self.version, self.min_version, self.max_version,
                                     self.spec_version_hash, self.library_version_hash)
        return self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)


def _crc32part(data: bytes, crc: int) -> int:
    """PX4's ``crc32part``: the CRC-32 table update without zlib's inversions before and after
    (QGroundControl computes its parameter-cache hash the same way)."""
    return ~zlib.crc32(data, ~crc & 0xFFFFFFFF) & 0xFFFFFFFF


def _int(v: float) -> int:
    """A command parameter as an integer (MAVSDK sends NaN for unused ones)."""
    return int(round(v)) if math.isfinite(v) else 0


def _i16(v: float) -> int:
    return int(min(max(round(v), -32768), 32767)) if math.isfinite(v) else 0


def _i32(v: float) -> int:
    return int(min(max(round(v), -2**31), 2**31 - 1)) if math.isfinite(v) else 0


_HEADER = struct.Struct("<BBBBBBBHB")


_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)  # pymavlink's fast path (fastcrc), when installed


def _crc(data: bytes) -> int:
    """X.25 CRC (CRC-16/MCRF4XX) of ``data``, as pymavlink computes it (``x25crc``)."""
    return _MCRF4XX(data, 0xFFFF) if _MCRF4XX is not None else mavlink2.x25crc(data).crc


class FramePacker:
    """One message type's MAVLink 2 frame, byte for byte what pymavlink's ``<name>_encode(...)``
    then ``pack(mav)`` gives, without building a message object: the payload's ``struct`` and the
    field order are taken from pymavlink's message class once, here. Called with the sequence
    number, the sender's system and component, then the fields in ``<name>_encode``'s order
    (trailing extension fields may be left out: pymavlink's defaults). Unsigned frames only (this
    link never signs)."""

    def __init__(self, name: str) -> None:
        cls = getattr(mavlink2, f"MAVLink_{name.lower()}_message")
        enc = getattr(mavlink2.MAVLink, f"{name.lower()}_encode")
        self.name, self.msg_id, self.crc_extra = name, cls.id, bytes([cls.crc_extra])
        params = list(inspect.signature(enc).parameters.values())[1:]
        assert [q.name for q in params] == list(cls.fieldnames), name
        args, defaults = [], {}
        for q in params:
            if q.default is inspect.Parameter.empty:
                args.append(f"a_{q.name}")
            else:
                defaults[f"d_{q.name}"] = q.default
                args.append(f"a_{q.name}=d_{q.name}")
        wire = []
        for k, fname in enumerate(cls.ordered_fieldnames):
            n = cls.array_lengths[k]
            if n and cls.fieldtypes[cls.fieldnames.index(fname)] != "char":
                wire += [f"a_{fname}[{i}]" for i in range(n)]
            else:
                wire.append(f"a_{fname}")
        src = (f"def pack(seq, sysid, compid, {', '.join(args)}):\n"
               f"    p = S({', '.join(wire)})\n"
               "    p = p.rstrip(b'\\0') or p[:1]\n"
               "    f = H(253, len(p), 0, 0, seq, sysid, compid, MID & 0xFFFF, MID >> 16) + p\n"
               "    return f + (CRC(f[1:] + X) & 0xFFFF).to_bytes(2, 'little')\n")
        ns = {"S": cls.unpacker.pack, "H": _HEADER.pack, "MID": cls.id, "CRC": _crc, "X": self.crc_extra, **defaults}
        exec(compile(src, f"<FramePacker {name}>", "exec"), ns)
        self.pack = ns["pack"]


#: the packers of the streams sent at every step or often (the others go through pymavlink's objects)
_PACK = {name: FramePacker(name) for name in
         ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ODOMETRY", "HIGHRES_IMU",
          "VFR_HUD", "BATTERY_STATUS", "ESTIMATOR_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION", "SYSTEM_TIME",
          "TIMESYNC", "HEARTBEAT", "SYS_STATUS")}


class UdpLink:
    """A UDP socket on loopback that parses MAVLink per peer and sends to the target and peers."""

    def __init__(self, listen_port: int, send_port: int, host: str = "127.0.0.1",
                 sysid: int = 1, compid: int = 1, drop_rate: float = 0.0, seed: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((host, listen_port))
        self.sock.setblocking(False)
        self.target = (host, send_port)
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._parsers: dict[tuple[str, int], mavlink2.MAVLink] = {}
        self._peer_seen: dict[tuple[str, int], float] = {}
        #: peers heard for the first time (or again after ``PEER_TIMEOUT_S`` of silence) since
        #: the server last looked (``Px4MavlinkServer.poll`` greets each with a HEARTBEAT)
        self.new_peers: list[tuple[str, int]] = []
        self._peer_list: list[tuple[str, int]] | None = None  # peers() until _peer_list_until
        self._peer_list_until = 0.0
        self.drop_rate = drop_rate
        self._rng = random.Random(seed ^ 0x5A5A)
        self.rx_packets = self.rx_messages = self.rx_bad = self.tx_messages = self.dropped = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    def receive(self) -> list[tuple[object, tuple[str, int]]]:
        """Every message waiting in the socket, with its sender; malformed bytes are dropped."""
        out: list[tuple[object, tuple[str, int]]] = []
        now = time.monotonic()
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            self.rx_packets += 1
            if self.drop_rate > 0.0 and self._rng.random() < self.drop_rate:
                self.dropped += 1
                continue
            if addr not in self._peer_seen:
                self.new_peers.append(addr)
                self._peer_list = None
            self._peer_seen[addr] = now
            parser = self._parsers.get(addr)
            if parser is None:
                parser = self._parsers[addr] = mavlink2.MAVLink(None)
                parser.robust_parsing = True
            try:
                msgs = parser.parse_buffer(data) or []
            except Exception:  # pymavlink raises on some corrupt inputs even when robust
                self.rx_bad += 1
                parser.buf = bytearray()
                parser.buf_index = 0
                continue
            # a left-over is the start of a frame the next datagram completes (PX4's parser runs
            # on a byte stream); a truncated frame is dropped when the next magic byte resyncs it
            for m in msgs:
                kind = m.get_type()
                if kind == "BAD_DATA" or kind.startswith("UNKNOWN_"):  # an id outside the dialect
                    self.rx_bad += 1  # is noise to PX4 too (random bytes make many such "ids")
                    continue
                self.rx_messages += 1
                out.append((m, addr))
        return out

    def peers(self) -> list[tuple[str, int]]:
        """The send port and every peer heard within ``PEER_TIMEOUT_S``. The list is kept until a
        new peer is heard or the first of them could expire (a peer heard since only expires later)."""
        now = time.monotonic()
        if self._peer_list is not None and now <= self._peer_list_until:
            return self._peer_list
        for addr, seen in list(self._peer_seen.items()):
            if now - seen > PEER_TIMEOUT_S:
                del self._peer_seen[addr]
                self._parsers.pop(addr, None)
        self._peer_list = [self.target] + [a for a in self._peer_seen if a != self.target]
        self._peer_list_until = min(self._peer_seen.values(), default=math.inf) + PEER_TIMEOUT_S
        return self._peer_list

    def send(self, msg: object, to: Iterable[tuple[str, int]] | None = None) -> None:
        """Pack with the link's sequence number and advance it, as PX4 does per channel
        (pymavlink advances it only inside ``MAVLink.send``, which this link does not use: every
        frame went out as 0 and a ground station counted 99 % loss)."""
        self._send_frame(msg.pack(self.mav), to)  # type: ignore[attr-defined]

    def send_packed(self, packer: "FramePacker", *fields, to: Iterable[tuple[str, int]] | None = None) -> None:
        """``send`` of the message ``packer`` packs from ``fields`` (the same bytes, faster)."""
        mav = self.mav
        self._send_frame(packer.pack(mav.seq, mav.srcSystem, mav.srcComponent, *fields), to)

    def _send_frame(self, buf: bytes, to: Iterable[tuple[str, int]] | None) -> None:
        self.mav.seq = (self.mav.seq + 1) % 256
        self.tx_messages += 1
        if self.drop_rate > 0.0 and self._rng.random() < self.drop_rate:
            self.dropped += 1
            return
        for addr in (to if to is not None else self.peers()):
            try:
                self.sock.sendto(buf, addr)
            except OSError:
                pass  # nobody listening (ECONNREFUSED on loopback) or buffer full: like UDP on a radio


@dataclass
class Telemetry:
    """What the streams report, refreshed by the runner after each step (world ENU, SI)."""

    t: float = 0.0
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    rate: tuple[float, float, float] = (0.0, 0.0, 0.0)  # body FLU
    thrust: float = 0.0  # normalised collective thrust 0..1 (VFR_HUD's throttle)


class Px4MavlinkServer:
    """PX4 as a MAVLink peer sees it. ``set_params`` applies changed PX4 parameters (the world's)."""

    def __init__(self, link: UdpLink, emu: Px4Emulation, params: dict[str, float],
                 set_params: Callable[[dict[str, float]], None], origin: tuple[float, float, float],
                 log: Callable[[str], None] = print, on_setpoint: Callable[[object], None] | None = None) -> None:
        self.link = link
        self.mav = link.mav
        self.emu = emu
        self.params = params
        self._set_params = set_params
        self.origin = origin  # lat deg, lon deg, alt m of world (0, 0, 0)
        self.log = log
        self.on_setpoint = on_setpoint
        self.tel = Telemetry()
        self.param_names = sorted(PX4_PARAMS)
        self.intervals: dict[str, float] = {k: 1.0 / v for k, v in DEFAULT_RATES_HZ.items()}
        self._next_due: dict[str, float] = {k: 0.0 for k in DEFAULT_RATES_HZ}
        #: the earliest ``_next_due`` of a stream that is on (a step before it sends nothing)
        self._first_due = 0.0
        self._next_heartbeat = 0.0
        self._next_sys_status = 0.0
        self._last_status: tuple | None = None
        self._logged: set[str] = set()
        self.unhandled: dict[str, int] = {}
        self.commands: list[tuple[int, int]] = []  # (command, result) in order, for tests and logs
        self.setpoints_received = 0
        self.boot_wall = time.time()
        self._statustext_id = 0
        self._home_set = False
        self._last_vel: tuple[float, tuple[float, float, float]] | None = None
        self._accel: tuple[float, float, float] = (0.0, 0.0, 0.0)

    # ---- housekeeping on the wall clock --------------------------------------------------------
    def _status_key(self) -> tuple:
        e = self.emu
        return (e.armed, e.mode, e.failsafe is not None, e.terminated, e.pos_valid(), e.landed_state)

    def wall_tick(self, now: float) -> None:
        """HEARTBEAT at 1 Hz and SYS_STATUS at PX4's onboard-mode 5 Hz, both of wall time (a
        client's link and armability must not stall while lockstep holds the simulation), and
        both at once on any state change."""
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0 if now - self._next_heartbeat > 1.0 else self._next_heartbeat + 1.0
            self._last_status = self._status_key()
            self.send_heartbeat()
            self.send_sys_status()
            self._next_sys_status = now + 1.0 / SYS_STATUS_HZ
        elif now >= self._next_sys_status:
            self._next_sys_status = now + 1.0 / SYS_STATUS_HZ
            self.send_sys_status()
            self.heartbeat_if_changed()
        else:
            self.heartbeat_if_changed()
        while self.emu.status_texts:
            sev, text = self.emu.status_texts.pop(0)
            self.send_statustext(sev, text)

    def send_statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT as MAVLink 2 sends a long text: 50-byte chunks sharing a non-zero ``id``,
        numbered by ``chunk_seq``, the last one shorter than 50 bytes (an empty one if the text
        fills its chunks exactly), so a receiver knows where it ends. A short text goes in one
        message with ``id`` 0, as PX4 sends it."""
        raw = text.encode("utf-8", "replace")
        if len(raw) <= _STATUSTEXT_LEN:
            self.link.send(self.mav.statustext_encode(severity, raw, 0, 0))
            return
        self._statustext_id = self._statustext_id % 0xFFFF + 1
        chunks = [raw[i:i + _STATUSTEXT_LEN] for i in range(0, len(raw), _STATUSTEXT_LEN)]
        if len(chunks[-1]) == _STATUSTEXT_LEN:
            chunks.append(b"")
        for seq, chunk in enumerate(chunks):
            self.link.send(self.mav.statustext_encode(severity, chunk, self._statustext_id, seq))

    def heartbeat_if_changed(self) -> None:
        """HEARTBEAT and SYS_STATUS now if mode, arming, landing or the estimate changed (MAVSDK
        reads armed and mode from heartbeats only, and armability from SYS_STATUS)."""
        key = self._status_key()
        if key != self._last_status:
            landed_changed = self._last_status is None or key[-1] != self._last_status[-1]
            self._last_status = key
            self.send_heartbeat()
            self.send_sys_status()
            if landed_changed:
                self.send_message("EXTENDED_SYS_STATE")

    def send_heartbeat(self, to: Iterable[tuple[str, int]] | None = None) -> None:
        e = self.emu
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if e.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        if e.mode in (NavMode.MANUAL, NavMode.ALTCTL, NavMode.POSCTL, NavMode.STABILIZED):
            base |= mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
        if e.mode is NavMode.POSCTL:
            base |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        if e.mode in (NavMode.TAKEOFF, NavMode.HOLD, NavMode.LAND, NavMode.RTL, NavMode.DESCEND):
            base |= (mavlink2.MAV_MODE_FLAG_AUTO_ENABLED | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
                     | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED)
        if e.mode is NavMode.OFFBOARD:
            base |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
        if e.terminated:
            status = mavlink2.MAV_STATE_FLIGHT_TERMINATION
        elif e.failsafe is not None and e.armed:
            status = mavlink2.MAV_STATE_CRITICAL
        elif e.armed:
            status = mavlink2.MAV_STATE_ACTIVE
        else:
            status = mavlink2.MAV_STATE_STANDBY
        self.link.send_packed(_PACK["HEARTBEAT"], mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                              base, custom_mode(e.mode), status, to=to)

    def send_sys_status(self) -> None:
        present = _SENSORS_ALWAYS | _SENSOR_VISION | _SENSOR_PREARM
        enabled = present
        health = _SENSORS_ALWAYS
        if self.emu.pos_valid():
            health |= _SENSOR_VISION
        if self.emu.preflight_ok():
            health |= _SENSOR_PREARM
        self.link.send_packed(_PACK["SYS_STATUS"], present, enabled, health, 250, 16800, 500, 90, 0, 0, 0, 0, 0, 0)

    # ---- streams on simulated time -------------------------------------------------------------
    def sim_tick(self, t: float) -> None:
        """Send every sim-time stream that is due at ``t``."""
        self._home_set = self._home_set or self.emu.pos_valid()
        self.tel.thrust = self.emu.thrust
        self._update_acceleration()
        if t + 1e-9 < self._first_due:
            return
        first = math.inf
        for name, interval in self.intervals.items():
            if interval <= 0.0:
                continue
            due = self._next_due[name]
            if t + 1e-9 < due:
                first = min(first, due)
            else:
                due = self._next_due[name] = due + interval if t - due < interval else t + interval
                first = min(first, due)
                if name in _NEEDS_ESTIMATE and not self.emu.pos_valid():
                    continue  # PX4 streams a position only while the estimator says it is valid
                if name in _NEEDS_HOME and not self._home_set:
                    continue
                try:
                    self.send_message(name)
                except (struct.error, ValueError, OverflowError) as exc:  # a value out of its field's range
                    self._once(f"tx:{name}", f"mavlink: could not send {name}: {exc}")
        self._first_due = first

    def _update_acceleration(self) -> None:
        """World ENU acceleration from the velocity between two ticks (for HIGHRES_IMU)."""
        t, v = self.tel.t, self.tel.vel
        if self._last_vel is not None and t > self._last_vel[0]:
            dt = t - self._last_vel[0]
            self._accel = tuple((a - b) / dt for a, b in zip(v, self._last_vel[1]))
        self._last_vel = (t, v)

    def _boot_ms(self) -> int:
        return int(self.tel.t * 1000.0)

    def send_message(self, name: str) -> bool:
        """Send one message by name now; False if this autopilot cannot send it."""
        tel, mav, ms = self.tel, self.mav, self._boot_ms()
        if name == "ATTITUDE":
            q = quat_enu_flu_to_ned_frd(tel.quat)
            r, p, y = quat_to_euler(q)
            wr = flu_to_frd(tel.rate)
            msg = (_PACK["ATTITUDE"], ms, r, p, y, *wr)
        elif name == "ATTITUDE_QUATERNION":
            q = quat_enu_flu_to_ned_frd(tel.quat)
            wr = flu_to_frd(tel.rate)
            msg = (_PACK["ATTITUDE_QUATERNION"], ms, *q, *wr)
        elif name == "LOCAL_POSITION_NED":
            msg = (_PACK["LOCAL_POSITION_NED"], ms, *enu_to_ned(tel.pos), *enu_to_ned(tel.vel))
        elif name == "GLOBAL_POSITION_INT":
            lat, lon, alt = self._global(tel.pos)
            vn, ve, vd = enu_to_ned(tel.vel)
            yaw = quat_to_euler(quat_enu_flu_to_ned_frd(tel.quat))[2]
            hdg = int(round(math.degrees(yaw) % 360.0 * 100.0)) % 36000
            rel = (tel.pos[2] - self.emu.home[2]) * 1000.0
            msg = (_PACK["GLOBAL_POSITION_INT"], ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                   _i32(alt * 1000.0), _i32(rel), _i16(vn * 100), _i16(ve * 100), _i16(vd * 100), hdg)
        elif name == "ODOMETRY":
            q = quat_enu_flu_to_ned_frd(tel.quat)
            v_body = flu_to_frd(rotate(quat_conj(tel.quat), tel.vel))
            nan21 = [math.nan] + [0.0] * 20
            msg = (_PACK["ODOMETRY"], int(tel.t * 1e6), mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD,
                   *enu_to_ned(tel.pos), q, *v_body, *flu_to_frd(tel.rate), nan21, nan21,
                   0, mavlink2.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100 if self.emu.pos_valid() else 0)
        elif name == "HIGHRES_IMU":
            # an ideal IMU: specific force and rates in body FRD, the altitude's ISA pressure
            f_enu = (self._accel[0], self._accel[1], self._accel[2] + _GRAVITY)
            f_frd = flu_to_frd(rotate(quat_conj(tel.quat), f_enu))
            alt = self._global(tel.pos)[2]
            p_hpa = _STANDARD_PRESSURE_HPA * (1.0 - 2.25577e-5 * alt) ** 5.25588
            msg = (_PACK["HIGHRES_IMU"], int(tel.t * 1e6), *f_frd, *flu_to_frd(tel.rate), 0.2, 0.0, 0.4,
                   p_hpa, 0.0, alt, 20.0, 0b1_1111_1111_1111)
        elif name == "VFR_HUD":
            vn, ve, vd = enu_to_ned(tel.vel)
            yaw = quat_to_euler(quat_enu_flu_to_ned_frd(tel.quat))[2]
            ground = math.hypot(vn, ve)
            msg = (_PACK["VFR_HUD"], ground, ground, int(round(math.degrees(yaw))) % 360,
                   int(round(100.0 * min(max(tel.thrust, 0.0), 1.0))), self._global(tel.pos)[2], -vd)
        elif name == "BATTERY_STATUS":
            # the same 4S pack SYS_STATUS reports (16.8 V, 5 A, 90 %): the simulation has no battery model
            cells = [4200] * 4 + [65535] * 6
            msg = (_PACK["BATTERY_STATUS"], 0, mavlink2.MAV_BATTERY_FUNCTION_ALL, mavlink2.MAV_BATTERY_TYPE_LIPO,
                   32767, cells, 500, -1, -1, 90)
        elif name == "ESTIMATOR_STATUS":
            ok = self.emu.pos_valid()
            flags = (mavlink2.ESTIMATOR_ATTITUDE | mavlink2.ESTIMATOR_VELOCITY_VERT | mavlink2.ESTIMATOR_POS_VERT_ABS
                     | mavlink2.ESTIMATOR_PRED_POS_HORIZ_REL)
            if ok:
                flags |= (mavlink2.ESTIMATOR_VELOCITY_HORIZ | mavlink2.ESTIMATOR_POS_HORIZ_REL
                          | mavlink2.ESTIMATOR_POS_VERT_AGL)
            msg = (_PACK["ESTIMATOR_STATUS"], int(tel.t * 1e6), flags, 0.0, 0.0 if ok else 1.0, 0.0, 0.0, 0.0, 0.0,
                   0.01 if ok else 0.0, 0.01 if ok else 0.0)
        elif name == "EXTENDED_SYS_STATE":
            msg = (_PACK["EXTENDED_SYS_STATE"], mavlink2.MAV_VTOL_STATE_UNDEFINED, int(self.emu.landed_state))
        elif name == "HOME_POSITION":
            h = self.emu.home
            lat, lon, alt = self._global(h)
            msg = (_PACK["HOME_POSITION"], int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                   *enu_to_ned(h), (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(tel.t * 1e6))
        elif name == "GPS_GLOBAL_ORIGIN":
            lat, lon, alt = self.origin
            msg = mav.gps_global_origin_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                               int(tel.t * 1e6))
        elif name == "SYSTEM_TIME":
            msg = (_PACK["SYSTEM_TIME"], int(time.time() * 1e6), ms)
        elif name == "TIMESYNC":
            msg = (_PACK["TIMESYNC"], 0, int(tel.t * 1e9))
        elif name == "AUTOPILOT_VERSION":
            msg = mav.autopilot_version_encode(_CAPABILITIES, _PX4_VERSION, _PX4_VERSION, 0, 0,
                                               list(_FIRMWARE_HASH), [0] * 8, [0] * 8, 0, 0, 0x5349_4D50_5834)  # "SIMPX4"
        elif name == "PROTOCOL_VERSION":
            msg = ProtocolVersionMessage(*_PROTOCOL)
        elif name == "HEARTBEAT":
            self.send_heartbeat()
            return True
        elif name == "SYS_STATUS":
            self.send_sys_status()
            return True
        else:
            return False
        if isinstance(msg, tuple):
            self.link.send_packed(*msg)
        else:
            self.link.send(msg)
        return True

    def _global(self, p: tuple[float, float, float]) -> tuple[float, float, float]:
        lat0, lon0, alt0 = self.origin
        n, e, d = enu_to_ned(p)
        lat = lat0 + math.degrees(n / EARTH_R)
        lon = lon0 + math.degrees(e / (EARTH_R * math.cos(math.radians(lat0))))
        return lat, lon, alt0 - d

    # ---- incoming ------------------------------------------------------------------------------
    def _once(self, key: str, text: str) -> None:
        if key not in self._logged:
            self._logged.add(key)
            self.log(text)

    def poll(self, t: float) -> int:
        """Handle every message waiting in the socket at simulated time ``t``; returns how many."""
        msgs = self.link.receive()
        if self.link.new_peers:  # a new peer hears the autopilot at once, not up to 1 s later
            self.link.new_peers.clear()
            # to every peer: a frame to the new one alone would be a gap in the others' sequence numbers
            self.send_heartbeat()
        for msg, addr in msgs:
            try:
                self.handle(msg, addr, t)
            except Exception as exc:  # a message we mis-handle must not kill the vehicle
                self._once(f"err:{msg.get_type()}", f"mavlink: error handling {msg.get_type()}: {exc!r} (dropped)")
        return len(msgs)

    def _for_us(self, target_system: int) -> bool:
        return target_system in (0, self.mav.srcSystem)

    def handle(self, msg: object, addr: tuple[str, int], t: float) -> None:
        kind = msg.get_type()  # type: ignore[attr-defined]
        h = getattr(self, f"_on_{kind.lower()}", None)
        if h is None:
            self.unhandled[kind] = self.unhandled.get(kind, 0) + 1
            self._once(f"unhandled:{kind}", f"mavlink: unhandled message {kind} (id {msg.get_msgId()}) from "
                                            f"{addr[0]}:{addr[1]}, ignored (logged once)")
            return
        h(msg, addr, t)

    def _on_heartbeat(self, msg, addr, t) -> None:
        pass

    def _on_command_ack(self, msg, addr, t) -> None:
        pass

    def _on_timesync(self, msg, addr, t) -> None:
        if msg.tc1 == 0:  # a request: answer with our time
            self.link.send(self.mav.timesync_encode(int(self.tel.t * 1e9), msg.ts1), to=[addr])

    def _on_system_time(self, msg, addr, t) -> None:
        pass

    def _on_ping(self, msg, addr, t) -> None:
        if msg.target_system == 0:  # a request: answer it addressed to the sender
            self.link.send(self.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()),
                           to=[addr])

    # commands
    def _on_command_long(self, msg, addr, t) -> None:
        if not self._for_us(msg.target_system):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg.command, p, msg, addr, t)

    def _on_command_int(self, msg, addr, t) -> None:
        if not self._for_us(msg.target_system):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
        self._command(msg.command, p, msg, addr, t)

    def _command(self, cmd: int, p: tuple, msg, addr, t: float) -> None:
        try:
            result = self._execute(cmd, p, t)
        except Exception as exc:  # answer anyway: a sender waits for its ack
            self._once(f"cmderr:{cmd}", f"mavlink: command {cmd} failed: {exc!r}")
            result = Result.FAILED
        self.commands.append((cmd, int(result)))
        self.link.send(self.mav.command_ack_encode(cmd, int(result), 0, 0, msg.get_srcSystem(),
                                                   msg.get_srcComponent()))
        self.heartbeat_if_changed()

    def _execute(self, cmd: int, p: tuple, t: float) -> Result:
        C = mavlink2
        e = self.emu
        if cmd == C.MAV_CMD_COMPONENT_ARM_DISARM:
            force = _int(p[1]) == FORCE_MAGIC
            if math.isfinite(p[0]) and p[0] > 0.5:
                return e.arm(t, force=force)
            return e.disarm(t, force=force)
        if cmd == C.MAV_CMD_DO_SET_MODE:
            if not _int(p[0]) & C.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return Result.UNSUPPORTED
            mode = mode_from_custom(_int(p[1]), _int(p[2]))
            if mode is None:
                self._once(f"mode:{p[1]}:{p[2]}", f"mavlink: DO_SET_MODE main {_int(p[1])} sub {_int(p[2])} "
                                                  "is not a mode this emulation flies")
                return Result.UNSUPPORTED
            return e.set_mode(t, mode)
        if cmd == C.MAV_CMD_NAV_TAKEOFF:
            z = None if not math.isfinite(p[6]) else p[6] - self.origin[2]
            return e.takeoff(t, z)
        if cmd == C.MAV_CMD_NAV_LAND:
            return e.set_mode(t, NavMode.LAND)
        if cmd == C.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return e.set_mode(t, NavMode.RTL)
        if cmd == C.MAV_CMD_DO_FLIGHTTERMINATION:  # PX4: DENIED while disarmed or for param1 0
            if p[0] > 0.5 and e.armed:
                e.terminate(t, "by command")
                return Result.ACCEPTED
            return Result.DENIED
        if cmd == C.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(_int(p[0]), p[1] if math.isfinite(p[1]) else 0.0)
        if cmd == C.MAV_CMD_REQUEST_MESSAGE:
            name = _MSG_NAMES.get(_int(p[0]))
            if name is None or not self.send_message(name):
                return Result.UNSUPPORTED
            return Result.ACCEPTED
        if cmd == C.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.send_message("AUTOPILOT_VERSION")
            return Result.ACCEPTED
        if cmd == C.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = _int(p[0])
            self.link.send(self.mav.message_interval_encode(msg_id, self._interval_us(msg_id)))
            return Result.ACCEPTED
        self._once(f"cmd:{cmd}", f"mavlink: command {cmd} not supported (MAV_RESULT_UNSUPPORTED)")
        return Result.UNSUPPORTED

    def _interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL's value: the period in us, -1 for a stream switched off, 0 for one
        this autopilot does not send (the MAVLink definitions of the field)."""
        name = _MSG_NAMES.get(msg_id)
        if name in ("HEARTBEAT", "SYS_STATUS"):
            return 1_000_000
        if name not in self.intervals:
            return 0
        interval = self.intervals[name]
        return -1 if interval <= 0.0 else int(round(interval * 1e6))

    def _set_interval(self, msg_id: int, interval_us: float) -> Result:
        name = _MSG_NAMES.get(msg_id)
        if name is None or name not in self.intervals:
            if name in ("HEARTBEAT", "SYS_STATUS"):
                return Result.ACCEPTED  # on the wall clock at 1 Hz, as PX4's link needs
            return Result.UNSUPPORTED
        if interval_us == 0:
            self.intervals[name] = 1.0 / DEFAULT_RATES_HZ[name]
        elif interval_us < 0:
            self.intervals[name] = 0.0
        else:
            self.intervals[name] = interval_us / 1e6
        self._next_due[name] = self.tel.t
        self._first_due = min(self._first_due, self.tel.t)
        return Result.ACCEPTED

    # mission protocol: PX4 with nothing uploaded (mission, fence and rally alike)
    def _on_mission_request_list(self, msg, addr, t) -> None:
        if self._for_us(msg.target_system):
            self.link.send(self.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                         msg.mission_type), to=[addr])

    def _on_mission_clear_all(self, msg, addr, t) -> None:
        if self._for_us(msg.target_system):
            self._mission_ack(msg, addr, mavlink2.MAV_MISSION_ACCEPTED)

    def _on_mission_count(self, msg, addr, t) -> None:
        """An upload: an empty one is accepted; items are refused (this emulation flies no missions,
        and says so) rather than accepted and ignored."""
        if not self._for_us(msg.target_system):
            return
        if msg.count == 0:
            self._mission_ack(msg, addr, mavlink2.MAV_MISSION_ACCEPTED)
        else:
            self.send_statustext(mavlink2.MAV_SEVERITY_WARNING, "Mission upload refused: this PX4 emulation "
                                                                 "flies offboard only")
            self._mission_ack(msg, addr, mavlink2.MAV_MISSION_UNSUPPORTED)

    def _mission_ack(self, msg, addr, result: int) -> None:
        self.link.send(self.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                                   msg.mission_type), to=[addr])

    # parameters
    def _param_value(self, name: str, to=None) -> None:
        v = self.params[name]
        meta = PX4_PARAMS[name]
        if meta.is_int:
            fv = struct.unpack("<f", struct.pack("<i", int(v)))[0]
            ptype = mavlink2.MAV_PARAM_TYPE_INT32
        else:
            fv, ptype = float(v), mavlink2.MAV_PARAM_TYPE_REAL32
        self.link.send(self.mav.param_value_encode(name.encode(), fv, ptype, len(self.param_names),
                                                   self.param_names.index(name)), to=to)

    @staticmethod
    def _param_id(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", "replace")
        return raw.split("\x00", 1)[0]

    def _on_param_request_list(self, msg, addr, t) -> None:
        if self._for_us(msg.target_system):
            for name in self.param_names:
                self._param_value(name)
            self._send_hash()  # PX4 ends the list with it

    def _on_param_request_read(self, msg, addr, t) -> None:
        if not self._for_us(msg.target_system):
            return
        if msg.param_index >= 0:
            if msg.param_index < len(self.param_names):
                self._param_value(self.param_names[msg.param_index])
            return
        name = self._param_id(msg.param_id)
        if name == "_HASH_CHECK":
            self._send_hash(to=[addr])
        elif name in self.params and name in PX4_PARAMS:
            self._param_value(name)
        else:
            self._once(f"param:{name}", f"mavlink: PARAM_REQUEST_READ of unknown parameter {name!r}")

    def _on_param_set(self, msg, addr, t) -> None:
        """As PX4's ``MavlinkParametersManager``: an unknown name gets no answer; a value sent with
        the other type (REAL32 for an INT32 parameter or the reverse) is ignored with a status
        text; anything else is stored, range or not (PX4 checks no ranges on PARAM_SET), and
        echoed. One deviation: a non-finite float is refused, because the simulated controller
        cannot run on it."""
        if not self._for_us(msg.target_system):
            return
        name = self._param_id(msg.param_id)
        meta = PX4_PARAMS.get(name)
        if meta is None:
            self._once(f"param:{name}", f"mavlink: PARAM_SET of unknown parameter {name!r}, ignored")
            return
        sent_int = msg.param_type != mavlink2.MAV_PARAM_TYPE_REAL32
        if sent_int != meta.is_int:
            self.send_statustext(mavlink2.MAV_SEVERITY_INFO, f"[pm] param types mismatch param: {name}")
            return
        if meta.is_int:  # PX4's bytewise encoding
            value = float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
        else:
            value = float(msg.param_value)
        if not math.isfinite(value):
            self.send_statustext(mavlink2.MAV_SEVERITY_WARNING, f"Parameter {name} = {value} refused: not finite")
        elif value != self.params.get(name):
            if not meta.lo <= value <= meta.hi:
                self.log(f"param {name} = {value:g} is outside PX4's documented [{meta.lo:g}, {meta.hi:g}]: stored")
            self._set_params({name: value})
            self.log(f"param {name} = {value:g}")
        self._param_value(name)

    def _param_hash(self) -> int:
        """``_HASH_CHECK``'s value: a CRC-32 over every parameter's name and value bytes, in index
        order, as PX4's ``param_hash_check`` (a ground station caches the list under it)."""
        crc = 0
        for name in self.param_names:
            v = self.params[name]
            raw = struct.pack("<i", int(v)) if PX4_PARAMS[name].is_int else struct.pack("<f", float(v))
            crc = _crc32part(name.encode() + raw, crc)
        return crc

    def _send_hash(self, to=None) -> None:
        bits = struct.unpack("<f", struct.pack("<I", self._param_hash()))[0]
        self.link.send(self.mav.param_value_encode(b"_HASH_CHECK", bits, mavlink2.MAV_PARAM_TYPE_UINT32,
                                                   len(self.param_names), 65535), to=to)

    # setpoints and vision
    def _on_set_position_target_local_ned(self, msg, addr, t) -> None:
        if not self._for_us(msg.target_system):
            return
        if msg.coordinate_frame != mavlink2.MAV_FRAME_LOCAL_NED:
            self._once(f"frame:{msg.coordinate_frame}", "mavlink: SET_POSITION_TARGET_LOCAL_NED in frame "
                                                        f"{msg.coordinate_frame} ignored (LOCAL_NED only)")
            return
        m = msg.type_mask

        def vec(bits: int, values: tuple) -> tuple | None:
            used = [(m >> b) & 1 == 0 for b in range(bits, bits + 3)]
            if all(used) and all(math.isfinite(v) for v in values):
                return ned_to_enu(values)
            if any(used):
                self._once(f"partial:{bits}", "mavlink: a setpoint vector with only some axes set is not "
                                              "flown (all three or none)")
            return None

        pos = vec(0, (msg.x, msg.y, msg.z))
        vel = vec(3, (msg.vx, msg.vy, msg.vz))
        acc = vec(6, (msg.afx, msg.afy, msg.afz))
        yaw = yaw_ned_to_enu(msg.yaw) if not m & 1024 and math.isfinite(msg.yaw) else None
        if m & 2048 == 0 and msg.yaw_rate != 0.0:
            self._once("yaw_rate", "mavlink: yaw_rate setpoints are not flown (yaw only)")
        if pos is None and vel is None and acc is None:
            target = PositionTarget(position=self.tel.pos, yaw=yaw)
        else:
            target = PositionTarget(position=pos, velocity=vel, acceleration=acc, yaw=yaw)
        self._setpoint(t, target)

    def _on_set_attitude_target(self, msg, addr, t) -> None:
        if not self._for_us(msg.target_system):
            return
        if msg.type_mask & 128:
            self._once("rates_only", "mavlink: SET_ATTITUDE_TARGET with the attitude ignored (rates only) is "
                                     "not flown")
            return
        q = tuple(msg.q)
        n = math.sqrt(sum(v * v for v in q))
        if not math.isfinite(n) or n < 1e-6:
            return
        q_enu = quat_ned_frd_to_enu_flu(tuple(v / n for v in q))
        thrust = msg.thrust if not msg.type_mask & 64 else self.params["MPC_THR_HOVER"]
        self._setpoint(t, AttitudeTarget(attitude=q_enu, thrust=min(max(float(thrust), 0.0), 1.0)))

    def _setpoint(self, t: float, target) -> None:
        self.setpoints_received += 1
        self.emu.on_setpoint(t, target)
        if self.on_setpoint is not None:
            self.on_setpoint(target)

    def _on_vision_position_estimate(self, msg, addr, t) -> None:
        finite = all(math.isfinite(v) for v in (msg.x, msg.y, msg.z))
        self.emu.on_vision(t, VisionSource.VISION_POSITION_ESTIMATE, finite)

    def _on_odometry(self, msg, addr, t) -> None:
        est = msg.estimator_type
        if est in (mavlink2.MAV_ESTIMATOR_TYPE_VISION, mavlink2.MAV_ESTIMATOR_TYPE_VIO,
                   mavlink2.MAV_ESTIMATOR_TYPE_UNKNOWN, mavlink2.MAV_ESTIMATOR_TYPE_NAIVE):
            src = VisionSource.ODOMETRY_VISION
        elif est == mavlink2.MAV_ESTIMATOR_TYPE_MOCAP:
            src = VisionSource.ODOMETRY_MOCAP
        else:
            src = VisionSource.ODOMETRY_OTHER
        finite = all(math.isfinite(v) for v in (msg.x, msg.y, msg.z))
        self.emu.on_vision(t, src, finite)

    def _on_att_pos_mocap(self, msg, addr, t) -> None:
        self.emu.on_vision(t, VisionSource.ATT_POS_MOCAP)
