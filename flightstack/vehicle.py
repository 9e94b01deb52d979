"""The MAVSDK 4.1 adapter: the only module that talks to PX4.

What it does and why (see ../shared/notes/mavsdk-pymavlink-zenoh.md for the measured facts):

* Built on MAVSDK's native (ctypes) plugins, not the ``mavsdk.asyncio`` wrappers, for every call
  after discovery: the asyncio wrappers run each call on the loop's *default* executor, where a
  few unanswered 2 s commands stall a setpoint for about a second. Here setpoints have their own
  one-thread executor, the vision estimate its own, and commands (arm, offboard start/stop,
  kill, params) a third. Nothing blocking runs on the event loop.
* Telemetry arrives by the plugins' callbacks on MAVSDK's thread and is handed to the loop with
  ``call_soon_threadsafe``; ``state`` is a plain snapshot with the time of each update on the
  injected clock, so health checks can ask "how old is the flight mode".
* Flight mode comes from telemetry (heartbeats), never from ``offboard.is_active()``, which stays
  True for seconds after a refused start.
* ``action.arm_force()`` is never used: in 4.1.0 it sends the kill command. The forced disarm of a
  hanging vehicle is ``kill()`` (MAV_CMD_COMPONENT_ARM_DISARM p1=0 p2=21196), used only where the
  state machine commands it.
* World ENU <-> PX4 NED only through ``flightstack.frames``.
"""

from __future__ import annotations

import asyncio
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from flightstack.clock import Clock
from flightstack.frames import (
    enu_to_ned,
    ned_to_enu,
    quat_enu_flu_to_ned_frd,
    quat_ned_frd_to_enu_flu,
    quat_to_euler,
    yaw_enu_to_ned,
)

__all__ = ["Vehicle", "VehicleError", "VehicleState"]


_LOG_ROUTED = False


def _route_mavsdk_log() -> None:
    """MAVSDK's own log goes to stdout by default, which would break the CLI's last JSON line:
    warnings and errors go to stderr, debug and info are dropped."""
    global _LOG_ROUTED
    if _LOG_ROUTED:
        return
    import sys

    from mavsdk.logging import LogLevel, log_subscribe

    def handler(level, message, file, line) -> bool:
        if level >= LogLevel.WARN:
            print(f"mavsdk {level.name.lower()}: {message}", file=sys.stderr, flush=True)
        return True

    try:
        log_subscribe(handler)
        _LOG_ROUTED = True
    except Exception:
        pass


class VehicleError(RuntimeError):
    """A vehicle operation failed; the message names the operation and PX4's answer."""


@dataclass
class VehicleState:
    connected: bool = False
    armed: bool | None = None
    flight_mode: str = "UNKNOWN"
    in_air: bool | None = None
    landed_state: str = "UNKNOWN"
    position_enu: tuple[float, float, float] | None = None
    velocity_enu: tuple[float, float, float] | None = None
    attitude_enu_flu: tuple[float, float, float, float] | None = None
    updated: dict[str, float] = field(default_factory=dict)

    def age(self, key: str, now: float) -> float:
        t = self.updated.get(key)
        return math.inf if t is None else now - t

    def as_dict(self) -> dict[str, Any]:
        return {"connected": self.connected, "armed": self.armed, "flight_mode": self.flight_mode,
                "in_air": self.in_air, "landed_state": self.landed_state,
                "position_enu": self.position_enu, "velocity_enu": self.velocity_enu,
                "attitude_enu_flu": self.attitude_enu_flu}


class Vehicle:
    """One PX4 vehicle over MAVSDK. Create, ``await connect()``, use, ``await close()``."""

    def __init__(self, url: str, clock: Clock, on_telemetry: Callable[[str, dict], None] | None = None,
                 inline_setpoints: bool = False) -> None:
        self.url = url
        #: MAVSDK's setpoint calls encode and send one datagram and wait for no answer (measured
        #: here: 0.05 ms median, 0.4 ms p99); inline, they skip the executor's thread hop, which
        #: is what costs the latency tail on a loaded machine. Off by default (own executor).
        self.inline_setpoints = inline_setpoints
        self.clock = clock
        self.state = VehicleState()
        self.on_telemetry = on_telemetry
        self._setpoint_pool = ThreadPoolExecutor(1, thread_name_prefix="fs-setpoint")
        self._vision_pool = ThreadPoolExecutor(1, thread_name_prefix="fs-vision")
        self._command_pool = ThreadPoolExecutor(2, thread_name_prefix="fs-command")
        self._mavsdk = None
        self._system = None
        self._plugins: dict[str, Any] = {}
        self._subs: list[tuple[Any, str, Any]] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self.setpoints_sent = 0

    # ---------------------------------------------------------------- connection
    async def connect(self, timeout_s: float = 5.0) -> None:
        """Discover the autopilot on ``url``; raise ``VehicleError`` naming the URL on timeout."""
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

        self._loop = asyncio.get_running_loop()
        _route_mavsdk_log()
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(cfg)
        try:
            await self._mavsdk.add_any_connection(self.url)
        except Exception as exc:  # MavsdkConnectionError
            raise VehicleError(f"vehicle: cannot open {self.url}: {exc}") from None
        system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise VehicleError(f"vehicle: no vehicle answered on {self.url} within {timeout_s:g} s")
        self._system = system._system  # the native system: plugins below are the native ones
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mocap import Mocap
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.telemetry import Telemetry

        raw = self._system
        self._plugins = {"telemetry": Telemetry(raw), "action": Action(raw), "offboard": Offboard(raw),
                         "mocap": Mocap(raw), "param": Param(raw)}
        self.state.connected = True
        self.state.updated["connected"] = self.clock.now()
        self._subscribe()

    def _subscribe(self) -> None:
        tel = self._plugins["telemetry"]
        loop = self._loop

        def hand(key: str, convert: Callable[[Any], dict]):
            def cb(data, _ud=None):
                try:
                    values = convert(data)
                except Exception:  # a conversion bug must not kill MAVSDK's thread
                    return
                loop.call_soon_threadsafe(self._update, key, values)
            return cb

        def pv(d):
            p = d.position
            v = d.velocity
            return {"position_enu": ned_to_enu((p.north_m, p.east_m, p.down_m)),
                    "velocity_enu": ned_to_enu((v.north_m_s, v.east_m_s, v.down_m_s))}

        def att(q):
            return {"attitude_enu_flu": quat_ned_frd_to_enu_flu((q.w, q.x, q.y, q.z))}

        for name, conv in [
            ("armed", lambda a: {"armed": bool(a)}),
            ("flight_mode", lambda m: {"flight_mode": getattr(m, "name", str(m))}),
            ("in_air", lambda a: {"in_air": bool(a)}),
            ("landed_state", lambda s: {"landed_state": getattr(s, "name", str(s))}),
            ("position_velocity_ned", pv),
            ("attitude_quaternion", att),
        ]:
            handle = getattr(tel, f"subscribe_{name}")(hand(name, conv))
            self._subs.append((tel, name, handle))

    def _update(self, key: str, values: dict) -> None:
        for k, v in values.items():
            setattr(self.state, k, v)
        self.state.updated[key] = self.clock.now()
        if self.on_telemetry is not None:
            self.on_telemetry(key, values)

    async def is_connected(self) -> bool:
        if self._system is None:
            return False
        ok = bool(self._system.is_connected())
        self.state.connected = ok
        return ok

    async def close(self) -> None:
        for plugin, name, handle in self._subs:
            try:
                getattr(plugin, f"unsubscribe_{name}")(handle)
            except Exception:
                pass
        self._subs.clear()
        if self._mavsdk is not None:
            try:
                self._mavsdk.destroy()
            except Exception:
                pass
        for pool in (self._setpoint_pool, self._vision_pool, self._command_pool):
            pool.shutdown(wait=False, cancel_futures=True)

    # ---------------------------------------------------------------- commands
    async def _command(self, what: str, fn: Callable[[], Any]) -> Any:
        loop = asyncio.get_running_loop()
        try:
            return await loop.run_in_executor(self._command_pool, fn)
        except Exception as exc:
            raise VehicleError(f"vehicle: {what} failed: {exc}") from None

    async def get_param_float(self, name: str) -> float:
        return float(await self._command(f"reading parameter {name}", lambda: self._plugins["param"].get_param_float(name)))

    async def get_param_int(self, name: str) -> int:
        return int(await self._command(f"reading parameter {name}", lambda: self._plugins["param"].get_param_int(name)))

    async def arm(self) -> None:
        await self._command("arm", lambda: self._plugins["action"].arm())

    async def disarm(self) -> None:
        await self._command("disarm", lambda: self._plugins["action"].disarm())

    async def kill(self) -> None:
        """PX4's forced disarm (MAV_CMD_COMPONENT_ARM_DISARM p2=21196): motors off, in the air too."""
        await self._command("kill (forced disarm)", lambda: self._plugins["action"].kill())

    async def offboard_start(self) -> None:
        await self._command("offboard start", lambda: self._plugins["offboard"].start())

    async def offboard_stop(self) -> None:
        """Leave offboard; MAVSDK asks PX4 for HOLD and stops re-sending the last setpoint."""
        await self._command("offboard stop", lambda: self._plugins["offboard"].stop())

    # ---------------------------------------------------------------- setpoints
    async def set_position_velocity(self, pos_enu: Sequence[float], vel_enu: Sequence[float], yaw_enu: float,
                                    acc_enu: Sequence[float] | None = None) -> None:
        """Position + velocity (+ acceleration feed-forward when given) setpoint, world ENU in."""
        from mavsdk.plugins.offboard import AccelerationNed, PositionNedYaw, VelocityNedYaw

        n, e, d = enu_to_ned(pos_enu)
        vn, ve, vd = enu_to_ned(vel_enu)
        yaw_deg = math.degrees(yaw_enu_to_ned(yaw_enu))
        p = PositionNedYaw(n, e, d, yaw_deg)
        v = VelocityNedYaw(vn, ve, vd, yaw_deg)
        off = self._plugins["offboard"]
        if acc_enu is None:
            await self._setpoint(lambda: off.set_position_velocity_ned(p, v))
        else:
            a = AccelerationNed(*enu_to_ned(acc_enu))
            await self._setpoint(lambda: off.set_position_velocity_acceleration_ned(p, v, a))

    async def set_attitude(self, quat_enu_flu: Sequence[float], thrust: float) -> None:
        from mavsdk.plugins.offboard import Attitude

        roll, pitch, yaw = quat_to_euler(quat_enu_flu_to_ned_frd(quat_enu_flu))
        a = Attitude(math.degrees(roll), math.degrees(pitch), math.degrees(yaw), float(min(1.0, max(0.0, thrust))))
        off = self._plugins["offboard"]
        await self._setpoint(lambda: off.set_attitude(a))

    async def _setpoint(self, fn: Callable[[], Any]) -> None:
        try:
            if self.inline_setpoints:
                fn()
            else:
                await asyncio.get_running_loop().run_in_executor(self._setpoint_pool, fn)
        except Exception as exc:
            raise VehicleError(f"vehicle: setpoint refused: {exc}") from None
        self.setpoints_sent += 1

    async def send_vision(self, pos_enu: Sequence[float], quat_enu_flu: Sequence[float]) -> None:
        """Forward a mocap pose as VISION_POSITION_ESTIMATE (EKF2 fuses it; MOCAP-marked odometry it does not)."""
        from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate

        n, e, d = enu_to_ned(pos_enu)
        roll, pitch, yaw = quat_to_euler(quat_enu_flu_to_ned_frd(quat_enu_flu))
        msg = VisionPositionEstimate(0, PositionBody(n, e, d), AngleBody(roll, pitch, yaw), Covariance([math.nan]))
        mocap = self._plugins["mocap"]
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(self._vision_pool, lambda: mocap.set_vision_position_estimate(msg))
