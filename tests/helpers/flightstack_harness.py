"""An in-process stand-in for PX4 + mocap around the real ``Mission`` loop (tests only).

The mission's code is unchanged; only its two IO adapters are replaced: ``SimVehicle`` (the
MAVSDK adapter's interface, applying setpoints to a ``PerchingWorld`` and answering arm /
offboard / kill like PX4) and ``SimIngest`` (the Zenoh ingest's interface, feeding the real
estimators from the world at the mocap rate). A ``WorldTicker`` steps physics between control
steps on a ``ManualClock``, so a mission runs in simulated time with no sockets.
"""

from __future__ import annotations

import asyncio
import math
from types import SimpleNamespace

import numpy as np

from flightstack.adapters.clock import ManualClock
from flightstack.adapters.estimator import BodyEstimator, EstimatorSettings
from flightstack.adapters.flightlog import NullLog
from flightstack.adapters.vehicle import VehicleError, VehicleState
from flightstack.core.mocap_codec import MocapSample
from flightstack.core.wraps import BranchAxis
from flightstack.mission.runner import Mission


class SimVehicle:
    def __init__(self, world, clock, deny_arm: bool = False, deny_offboard: bool = False) -> None:
        from sim_px4_bridge.px4.control import AttitudeTarget, PositionTarget  # optional dependency: numba ([sim])

        self.world, self.clock = world, clock
        self.PT, self.AT = PositionTarget, AttitudeTarget
        self.state = VehicleState(connected=True, armed=False, flight_mode="HOLD", in_air=False)
        self.connected: bool | None = True  # ``Vehicle.connected``: the heartbeat heard (set False: link lost)
        self.deny_arm, self.deny_offboard = deny_arm, deny_offboard
        self.setpoints_sent = 0
        self.commands: list[str] = []
        self.last_setpoint = None
        self.killed_at_z: float | None = None

    async def arm(self) -> None:
        self.commands.append("arm")
        if self.deny_arm:
            raise VehicleError("vehicle: arm failed: COMMAND_DENIED")
        self.state.armed = True

    async def disarm(self) -> None:
        self.commands.append("disarm")
        if self.state.in_air:
            raise VehicleError("vehicle: disarm failed: COMMAND_DENIED")
        self.state.armed = False
        self.world.disarm()

    async def kill(self) -> None:
        self.commands.append("kill")
        self.killed_at_z = self.world.state().drone_pos[2]
        self.state.armed = False
        self.world.disarm()

    async def offboard_start(self) -> None:
        self.commands.append("offboard_start")
        if self.deny_offboard:
            raise VehicleError("vehicle: offboard start failed: COMMAND_DENIED")
        if self.last_setpoint is None:
            raise VehicleError("vehicle: offboard start failed: NO_SETPOINT_SET")
        self.state.flight_mode = "OFFBOARD"
        self.state.in_air = True
        self.world.arm()

    async def offboard_stop(self) -> None:
        self.commands.append("offboard_stop")
        self.state.flight_mode = "HOLD"
        if self.state.armed:
            s = self.world.state()
            self.world.set_target(self.PT(position=s.drone_pos, yaw=math.radians(180)))

    async def set_position_velocity(self, p, v, yaw, acc=None) -> None:
        self.last_setpoint = ("pos", tuple(p), tuple(v))
        if self.state.flight_mode == "OFFBOARD" and self.state.armed:
            a = None if acc is None else tuple(map(float, acc))
            self.world.set_target(self.PT(position=tuple(map(float, p)), velocity=tuple(map(float, v)),
                                          acceleration=a, yaw=yaw))
        self.setpoints_sent += 1

    async def set_attitude(self, q, thrust) -> None:
        self.last_setpoint = ("att", tuple(q), thrust)
        if self.state.flight_mode == "OFFBOARD" and self.state.armed:
            self.world.set_target(self.AT(attitude=tuple(q), thrust=float(thrust)))
        self.setpoints_sent += 1

    async def send_vision(self, p, q) -> None:
        pass

    async def close(self) -> None:
        pass


class SimIngest:
    def __init__(self, cfg, clock) -> None:
        self.cfg, self.clock = cfg, clock
        st = EstimatorSettings.from_config(cfg)
        self.est = {b: BodyEstimator(b, st) for b in ("drone", "weight", "branch")}
        self.listeners = []
        self.tick_listeners = []
        self.last_arrival_perf = {}
        self.keys = {"drone": "d", "weight": "w", "branch": "b"}
        self.seq = 0
        self.mocap_enabled = True

    def publish(self, s) -> None:
        if not self.mocap_enabled:
            return
        t = self.clock.now()
        self.seq += 1
        for body, pos, q in (("drone", s.drone_pos, s.drone_quat), ("weight", s.weight_pos, (1.0, 0, 0, 0))):
            ok = self.est[body].ingest(MocapSample(t, tuple(pos), tuple(q), seq=self.seq), t)
            for f in self.listeners:
                f(body, self.est[body], ok, 0.0)
        if self.seq % 100 == 1:
            self.est["branch"].ingest(MocapSample(t, tuple(self.cfg.branch.position_m), seq=self.seq), t)

    def ack(self, tick, leaving=False) -> None:
        pass


class WorldTicker:
    """Steps physics to the next control time (50 Hz), publishing mocap at 100 Hz on the way."""

    def __init__(self, world, ingest: SimIngest, clock: ManualClock, hz: float, on_tick=None,
                 max_sim_s: float = 60.0) -> None:
        self.world, self.ingest, self.clock = world, ingest, clock
        self.period = 1.0 / hz
        self.mocap_period = 1.0 / ingest.cfg.mocap.rate_hz
        self._next_mocap = 0.0
        self.trigger_perf = None
        self.on_tick = on_tick
        self.max_sim_s = max_sim_s
        self.states = []

    async def wait(self) -> None:
        t_end = self.clock.now() + self.period
        while self.world.t < t_end - 1e-9:
            s = self.world.step()
            self.clock.set(s.t)
            if s.t >= self._next_mocap - 1e-9:
                self._next_mocap += self.mocap_period
                self.ingest.publish(s)
                self.states.append(s)
        if self.clock.now() > self.max_sim_s:
            raise TimeoutError("mission did not end in simulated time")
        if self.on_tick is not None:
            self.on_tick(self)
        await asyncio.sleep(0)

    def done(self) -> None:
        pass


def make_mission(cfg, plan, closed_loop=None, **vehicle_kw):
    """(mission, world, vehicle, ingest, ticker) with the world at the start point on its stand.
    ``closed_loop``: a ``ClosedLoopApproach`` for the approach (None: the plan's path)."""
    from sim_px4_bridge.world.perching_world import PerchingWorld  # optional dependency: pybullet ([sim])

    clock = ManualClock()
    world = PerchingWorld(cfg, seed=0)
    world.reset(armed=True, hold=True)  # hovering at the start point stands in for the launch stand
    vehicle = SimVehicle(world, clock, **vehicle_kw)
    ingest = SimIngest(cfg, clock)
    ticker = WorldTicker(world, ingest, clock, cfg.approach.setpoint_hz)
    mission = Mission(cfg, vehicle, ingest, clock, plan, NullLog(), cfg.hover_thrust_fraction, ticker=ticker,
                      closed_loop=closed_loop)
    return mission, world, vehicle, ingest, ticker


class KinematicWorld:
    """A scripted world for the later phases: the drone goes where the setpoints say, the weight
    follows a script (hanging, then wrapping the branch ``turns`` times), and under attitude
    setpoints the drone sinks at ``sink_mps`` (the tether holding it)."""

    def __init__(self, cfg, plan, turns: float = 1.3, sink_mps: float = 0.1, wrap_rate_hz: float = 0.6) -> None:
        self.cfg, self.plan = cfg, plan
        self.branch = BranchAxis.from_point_axis(cfg.branch.position_m, cfg.branch.axis)
        self.b = np.asarray(cfg.branch.position_m, float)
        self.t = 0.0
        self.dt = 1.0 / 400.0
        self.drone = np.asarray(cfg.start.position_m, float)
        self.vel = np.zeros(3)
        self.target = None
        self.armed = True
        self.turns, self.sink, self.rate = turns, sink_mps, wrap_rate_hz
        self.t_wrap: float | None = None
        self.mode = "pos"
        d_end = np.asarray(plan.trajectory.grid_pos[-1])
        w0 = d_end + np.array([0.0, 0.0, -cfg.tether.length_m])  # hanging below the path's end
        u = w0 - self.b
        u[1] = 0.0
        self.radius = float(np.linalg.norm(u))
        self.u0 = u / self.radius  # the circle starts where the weight hangs: no jump
        # the weight passes under the branch while the drone passes over it: opposite senses
        mid = len(plan.trajectory.grid_vel) // 2
        self.sense = -self.branch.sweep_sense(plan.trajectory.grid_pos[mid], plan.trajectory.grid_vel[mid])

    def set_target(self, target) -> None:
        self.target = target

    def arm(self) -> None:
        self.armed = True

    def disarm(self) -> None:
        self.armed = False

    def weight(self) -> np.ndarray:
        if self.t_wrap is None:
            return self.drone + np.array([0.0, 0.0, -self.cfg.tether.length_m])
        ang = min(self.turns, (self.t - self.t_wrap) * self.rate) * 2 * np.pi
        # rotate u0 about the axis (y) by sense * ang: right-handed about +y maps z->x
        c, s = np.cos(self.sense * ang), np.sin(self.sense * ang)
        ux, uz = self.u0[0], self.u0[2]
        # rotation about +y: x' = c x + s z, z' = -s x + c z
        r = np.array([c * ux + s * uz, 0.0, -s * ux + c * uz])
        return self.b + self.radius * r

    def step(self):
        self.t += self.dt
        tg = self.target
        if not self.armed:
            pass  # hanging: stays
        elif tg is not None and hasattr(tg, "position") and tg.position is not None:
            new = np.asarray(tg.position, float)
            self.vel = (new - self.drone) / self.dt if self.t > self.dt else np.zeros(3)
            self.vel = np.asarray(tg.velocity, float) if tg.velocity is not None else self.vel
            self.drone = new
        elif tg is not None and hasattr(tg, "thrust"):
            self.vel = np.array([0.0, 0.0, -self.sink])
            self.drone = self.drone + self.vel * self.dt
        # a micrometre of jitter, as a real tracker's noise: a drone exactly on a held setpoint
        # would repeat its pose bit for bit, which the stack takes for a frozen tracker
        jitter = np.array([1e-6 * np.sin(997.0 * self.t), 0.0, 0.0])
        return SimpleNamespace(t=self.t, drone_pos=tuple(self.drone + jitter), drone_quat=(1.0, 0.0, 0.0, 0.0),
                               weight_pos=tuple(self.weight() + jitter), wraps=0.0)

    def state(self):
        return SimpleNamespace(t=self.t, drone_pos=tuple(self.drone))

    def close(self) -> None:
        pass


def make_kinematic_mission(cfg, plan, closed_loop=None, **world_kw):
    """``make_mission`` in a ``KinematicWorld`` (no physics: the later phases scripted)."""
    clock = ManualClock()
    world = KinematicWorld(cfg, plan, **world_kw)
    vehicle = SimVehicle(world, clock)
    ingest = SimIngest(cfg, clock)
    ticker = WorldTicker(world, ingest, clock, cfg.approach.setpoint_hz)
    mission = Mission(cfg, vehicle, ingest, clock, plan, NullLog(), cfg.hover_thrust_fraction, ticker=ticker,
                      closed_loop=closed_loop)

    def on_tick(t):  # the weight starts wrapping when the path is done
        if mission.sm.phase.value == "wrapping" and world.t_wrap is None:
            world.t_wrap = world.t

    ticker.on_tick = on_tick
    return mission, world, vehicle, ingest, ticker
