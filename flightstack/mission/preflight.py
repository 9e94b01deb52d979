"""Preflight: every check the mission needs before it arms, each with a verdict and a reason.

Checks, in order (later ones are skipped with a reason when an earlier one they need failed):
config, policy contract against the config, the plan (rollout + optimiser), mocap per body
(samples, age, rate, rejections), the branch where the config says, vehicle connected,
parameters read (MPC_THR_HOVER, and the plan's: ``PLANNING_PARAMS``), the MAVLink link (the attitude stream requested
at ``approach.link_stream_hz`` and its loss by the autopilot's timestamps), the telemetry
streams the stack does not read turned off (a refusal is a warning), arming state
(disarmed, landed, flight mode known) and PX4's position estimate agreeing with mocap (vision
fusion works, frames agree).

Lockstep (``flightstack run --lockstep``, the simulated missions): the preflight runs on the
bridge's simulated time only, so that the mission starts at the same simulated instant in every
run whatever the machine's load (a seed's outcome is reproducible). Simulated time advances only
in two fixed windows, each run to an exact tick and then *held* there (the stack stops acking,
the bridge waits and keeps serving MAVLink): the mocap window (``wait_s`` from the first tick)
and the link window after the vehicle is connected. Everything that takes wall time (MAVSDK
discovery, parameter reads, the first heartbeats, planning) happens while the bridge is held,
and the mission releases the hold at its first step (``Mission.run``).
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from flightstack.adapters.clock import sample_age
from flightstack.adapters.vehicle import UNREAD_MESSAGES, UNREAD_STREAMS, VehicleError
from flightstack.core.errors import PolicyError
from flightstack.mission.health import LatencyMonitor, link_problem
from flightstack.planning.planner import Plan, PlanError, make_closed_loop_plan, make_plan, scripted_policy
from flightstack.planning.optimiser import LIMIT_PARAMS
from flightstack.planning.tracking_model import TRACKING_PARAMS
from flightstack.planning.policy import load_policy

__all__ = ["CheckItem", "PreflightResult", "check_policy", "untrained_refusal", "check_mocap", "check_vehicle", "check_arming",
           "check_plan", "link_verdict", "link_caught_up", "LockstepPreflight", "stop_preflight_streams"]


@dataclass(frozen=True)
class CheckItem:
    """One preflight verdict, printed as a ``[PASS]``/``[WARN]``/``[FAIL]`` line and logged."""

    name: str
    ok: bool
    detail: str
    #: passed, but the operator should read it (``[WARN]``): it never stops a mission
    warning: bool = False

    def line(self) -> str:
        tag = "FAIL" if not self.ok else "WARN" if self.warning else "PASS"
        return f"[{tag}] {self.name}: {self.detail}"


@dataclass
class PreflightResult:
    items: list[CheckItem] = field(default_factory=list)
    policy: Any = None
    plan: Plan | None = None
    hover_thrust: float | None = None
    px4_params: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(i.ok for i in self.items)

    def add(self, name: str, ok: bool, detail: str, warning: bool = False) -> bool:
        self.items.append(CheckItem(name, ok, detail, warning))
        return ok


def untrained_refusal(policy_path, cfg, mismatches) -> str:
    """The one wording of a policy refused for a mission it was not trained for, naming the
    option that flies it anyway."""
    return (f"{policy_path}: not trained for the mission {cfg.source}: " + "; ".join(mismatches)
            + ". To fly it anyway (a robustness study), pass --allow-untrained-mission")


def check_policy(cfg, policy_path: str | None, scripted: bool, res: PreflightResult,
                 allow_untrained_mission: bool = False) -> None:
    if scripted:
        res.policy = scripted_policy(cfg)
        res.add("policy", True, "scripted stand-in (no ONNX file): a swoop over the branch")
        return
    if not policy_path:
        res.add("policy", False, "no --policy given")
        return
    try:
        # the file and its graph are checked as always; the mission values it was not trained
        # for refuse it, or (``--allow-untrained-mission``, robustness studies) are a WARN line
        pol = load_policy(policy_path, None)
    except PolicyError as exc:
        res.add("policy", False, f"contract mismatch or unreadable: {str(exc).replace(chr(10), ' ')}")
        return
    off = pol.mission_mismatches(cfg)
    if off and not allow_untrained_mission:
        res.add("policy", False, untrained_refusal(policy_path, cfg, off))
        return
    res.policy = pol
    if off:
        res.items.append(CheckItem("policy", True, f"{policy_path}: {pol.contract.algorithm}, flown OUTSIDE what it "
                                                   f"was trained for (--allow-untrained-mission): " + "; ".join(off),
                                   warning=True))
        return
    res.add("policy", True, f"{policy_path}: {pol.contract.algorithm}, contract matches {cfg.source}")


def check_plan(cfg, res: PreflightResult, max_steps: int | None = None, closed_loop: bool = False) -> None:
    """The plan item: what will be flown. Open loop: the rollout timed by the optimiser
    (``make_plan``); closed loop: the policy's action box inside the flight volume and the
    reference rollout timed one waypoint per interval (``make_closed_loop_plan``): the open-loop
    plan is not what a closed loop flies, so its optimiser window does not refuse one."""
    if res.policy is None:
        res.add("plan", False, "skipped: no policy")
        return
    try:
        res.plan = (make_closed_loop_plan(res.policy, cfg, px4_params=res.px4_params or None) if closed_loop else
                    make_plan(res.policy, cfg, max_steps=max_steps, px4_params=res.px4_params or None))
    except PlanError as exc:
        res.add("plan", False, str(exc))
        return
    s = res.plan.summary()
    if closed_loop:
        res.add("plan", True, f"closed loop: the policy's waypoints inside its action box, inside the flight volume; "
                              f"reference rollout {len(s['waypoints'])} waypoints, {s['duration_s']} s")
        return
    tracked = ("" if res.plan.rollout_lag_m is None else
               f"; rolled out for the tracked vehicle, at most {res.plan.rollout_lag_m:.2f} m behind its waypoints")
    res.add("plan", True, f"{len(s['waypoints'])} waypoints, {s['duration_s']} s, mean {s['mean_speed']} m/s, "
                          f"peak {s['peak_speed']} m/s, {s['peak_accel']} m/s^2, over the branch at {s['crossing_speed']} m/s"
                          + tracked)


#: what the plan reads from the vehicle, where PX4 has it: the optimiser's limits
#: (``optimiser.LIMIT_PARAMS``) and the gains and limits of the rollout's tracking model
#: (``tracking_model.TRACKING_PARAMS``); the mission's PX4 table stands in for any it lacks
PLANNING_PARAMS: tuple[str, ...] = tuple(dict.fromkeys(LIMIT_PARAMS + TRACKING_PARAMS))

#: lockstep: how much longer than its nominal window the link check waits for a full window of
#: the attitude stream, and in what steps (simulated seconds)
LINK_WINDOW_EXTRA_S = 2.0
LINK_WINDOW_STEP_S = 0.05
#: lockstep: how long (wall seconds) the link check waits, the bridge held, for the attitude
#: messages stamped up to the held tick to come through (under the bridge's default lockstep
#: timeout, 5 s), and for a first message when none has come yet (the stream may not have
#: started in simulated time: simulated time runs on then)
LINK_ARRIVAL_WAIT_S = 2.0
LINK_FIRST_MESSAGE_WAIT_S = 0.3


async def link_caught_up(vehicle, t_held: float, wall_limit_s: float) -> bool:
    """Wait (wall time) until the requested attitude stream's newest timestamp is within one and
    a half periods of ``t_held``, the simulated time the bridge is held at: every message it
    sent before holding has arrived. False when the wall limit ran out, or at once after
    ``LINK_FIRST_MESSAGE_WAIT_S`` when no message of the stream has come at all."""
    period = 1.0 / float(vehicle.link_stream_hz)
    w0 = time.monotonic()
    while time.monotonic() - w0 < wall_limit_s:
        newest = vehicle.link.newest
        if newest is not None and newest >= t_held - 1.5 * period:
            return True
        if newest is None and time.monotonic() - w0 >= LINK_FIRST_MESSAGE_WAIT_S:
            return False  # nothing of the stream yet: it has not started, simulated time must run
        await asyncio.sleep(0.005)
    return False


class LockstepPreflight:
    """The preflight's hand on a lockstep bridge: run simulated time to an exact tick, hold there.

    Active only while the ingest acks ticks itself (``ingest.auto_ack``: the lockstep preflight)
    on a ``BridgeClock``, or an earlier window left the bridge held. ``run_to(t)`` acks ticks until the first tick at or after ``t`` and does
    not ack that one: the bridge holds at it, and the clock is held (``BridgeClock.hold_at``), so
    however long the next wall-time step takes, simulated time stays there. The tick listener runs
    before the ingest's own auto-ack of the same tick, so the stop is exact."""

    def __init__(self, ingest) -> None:
        self.ingest = ingest
        self.clock = ingest.clock
        held_here = getattr(ingest.clock, "held_tick", None) is not None  # an earlier window held it
        self.active = ((bool(getattr(ingest, "auto_ack", False)) or held_here)
                       and getattr(ingest, "sim_clock", None) is not None
                       and ingest.clock is ingest.sim_clock and hasattr(ingest.clock, "hold_at"))

    async def run_to(self, t_target: float, wall_limit_s: float,
                     on_tick: Callable[[Any], None] | None = None) -> bool:
        """True when the bridge is held at the first tick >= ``t_target`` (False: wall limit hit)."""
        ing, clock = self.ingest, self.clock
        reached = asyncio.Event()

        def listener(tick) -> None:
            if reached.is_set():
                return
            if on_tick is not None:
                on_tick(tick)
            if tick.t >= t_target - 1e-9:
                ing.auto_ack = False  # this tick is not acked: the bridge holds at it
                clock.hold_at(tick)
                reached.set()

        ing.tick_listeners.append(listener)
        try:
            held = clock.release_held_tick()
            ing.auto_ack = True
            if held is not None:
                ing.ack(held)
            try:
                await asyncio.wait_for(reached.wait(), wall_limit_s)
            except asyncio.TimeoutError:
                return False
            return True
        finally:
            ing.tick_listeners.remove(listener)


async def check_mocap(cfg, ingest, res: PreflightResult, wait_s: float) -> bool:
    # wait_s on the injected clock (simulated seconds in lockstep: a loaded machine slows the
    # bridge, and a wall-clock wait then saw too few samples), at most 10x that in wall time;
    # in lockstep exactly to the tick wait_s after the first one, and held there
    lat_lim = cfg.approach.mocap_latency_max_s
    lat = {b: LatencyMonitor(min(cfg.approach.mocap_latency_window_s, 0.5 * wait_s)) for b in ingest.est if b != "branch"}

    def observe(now: float) -> None:
        for b, m in lat.items():
            e = ingest.est[b]
            if e.ready:
                m.on_step(now, sample_age(now, e.t_last))

    lock = LockstepPreflight(ingest)
    if lock.active:
        origin = getattr(ingest.clock, "first_t", None) or 0.0
        await lock.run_to(origin + wait_s, 10.0 * wait_s + 5.0, on_tick=lambda tick: observe(tick.t))
    else:
        t0, w0 = ingest.clock.now(), time.monotonic()
        while ingest.clock.now() - t0 < wait_s and time.monotonic() - w0 < 10.0 * wait_s:
            observe(ingest.clock.now())
            await asyncio.sleep(0.01)
    now = ingest.clock.now()
    all_ok = True
    lim = max(cfg.approach.mocap_timeout_s, 0.1)
    for body, e in ingest.est.items():
        if not e.ready:
            all_ok &= res.add(f"mocap {body}", False, f"no valid samples on {ingest.keys[body]} in {wait_s:g} s "
                                                      f"(rejected: {e.rejected}{'; ' + e.last_reject if e.last_reject else ''})")
            continue
        age, rate = e.age(now), e.rate(now)
        problems = []
        static = body == "branch"  # a static body: published slowly (the bridge: 1 Hz), no rate check
        blim = 3.0 if static else lim
        if age > blim:
            problems.append(f"stale: last sample {age:.3f} s old (limit {blim} s)")
        if not static and not e.rate_ok(now):
            s = e.settings
            problems.append(f"rate {rate:.1f} Hz outside {s.rate_hz * (1 - s.rate_tolerance):.0f}-{s.rate_hz * (1 + s.rate_tolerance):.0f} Hz")
        latency = lat[body].latency(now) if body in lat else None
        if latency is not None and latency > lat_lim:
            problems.append(f"latency {latency * 1e3:.0f} ms > {lat_lim * 1e3:.0f} ms")
        detail = (f"{rate:.1f} Hz, age {age * 1e3:.1f} ms, "
                  + (f"latency {latency * 1e3:.1f} ms, " if latency is not None else "")
                  + f"rejected {sum(e.rejected.values())}")
        all_ok &= res.add(f"mocap {body}", not problems, "; ".join(problems) if problems else detail)
    b = ingest.est.get("branch")
    if b is not None and b.ready:
        p = np.asarray(b.estimate(now).position)
        off = float(np.linalg.norm(p - np.asarray(cfg.branch.position_m)))
        all_ok &= res.add("branch position", off <= 0.05, f"mocap branch {np.round(p, 3).tolist()} is {off:.3f} m "
                                                          f"from the config's {cfg.branch.position_m}")
    return all_ok


async def check_vehicle(cfg, vehicle, res: PreflightResult, timeout_s: float) -> bool:
    try:
        await vehicle.connect(timeout_s)
    except VehicleError as exc:
        res.add("vehicle", False, str(exc).removeprefix("vehicle: "))  # the item's name says it
        return False
    res.add("vehicle", True, f"autopilot found on {vehicle.url}")
    try:
        hover = await vehicle.get_param_float("MPC_THR_HOVER")
        res.px4_params["MPC_THR_HOVER"] = hover
        for name in PLANNING_PARAMS:  # the optimiser's limits and the rollout's tracking model, when PX4 has them
            try:
                res.px4_params[name] = await vehicle.get_param_float(name)
            except VehicleError:
                pass
    except VehicleError as exc:
        res.add("params", False, str(exc))
        return False
    expect = cfg.hover_thrust_fraction
    rel = abs(hover - expect) / expect
    res.hover_thrust = hover
    res.add("params", rel <= 0.25, f"MPC_THR_HOVER = {hover:.3f} (config's system {expect:.3f}, {rel * 100:.0f} % off)"
            + ("" if rel <= 0.25 else ": the vehicle does not match the mission's mass"))
    a = cfg.approach
    try:
        await vehicle.request_link_stream(a.link_stream_hz, a.link_loss_window_s)
    except VehicleError as exc:
        res.add("mavlink link", False, f"MAVLink link: {exc}")
    if hasattr(vehicle, "request_heartbeat"):
        # armed state and flight mode come with heartbeats (1 Hz): one now, for the arming check
        await vehicle.request_heartbeat()
    if hasattr(vehicle, "stop_unread_streams"):
        refused = await vehicle.stop_unread_streams()
        res.add("telemetry", True, ("unread streams off: " + ", ".join([*UNREAD_STREAMS, *UNREAD_MESSAGES])) if not refused else
                f"left on (costs CPU, not safety): {'; '.join(refused)}", warning=bool(refused))
    return True


async def stop_preflight_streams(vehicle, res: PreflightResult) -> None:
    """The streams only the preflight reads (``PREFLIGHT_STREAMS``: PX4's local position, for the
    position check) off once it has read them; a refusal is a warning (it costs CPU, not safety).
    In lockstep the bridge is held at the preflight's last tick meanwhile: the streams stop at
    the same simulated time in every run."""
    if not hasattr(vehicle, "stop_preflight_streams") or getattr(vehicle, "connected", True) is False:
        return
    refused = await vehicle.stop_preflight_streams()
    if refused:
        res.add("telemetry after the checks", True, f"left on (costs CPU, not safety): {'; '.join(refused)}", warning=True)


def link_verdict(cfg, vehicle) -> tuple[bool | None, str]:
    """(ok, detail) of the MAVLink link from the requested attitude stream; ok None: too early."""
    lim = cfg.approach.link_loss_max
    mon = vehicle.link if getattr(vehicle, "link_stream_hz", None) is not None else None
    loss, problem = link_problem(mon, lim)
    if loss is None:
        return None, "attitude stream: not a full window yet"
    if problem:
        return False, problem
    return True, f"{loss * 100:.0f} % lost ({mon.describe()}; limit {lim * 100:.0f} %)"


async def check_arming(cfg, vehicle, ingest, res: PreflightResult, wait_s: float) -> None:
    st = vehicle.state
    lock = LockstepPreflight(ingest)
    if lock.active:
        # the link window in simulated time (the position estimate and the attitude stream are
        # sim-time streams), held at its end; armed state and flight mode come with heartbeats
        # (wall clock, 1 Hz), awaited in wall time meanwhile and, if they are not in by the
        # window's end, on with simulated time standing still. The window starts at the tick
        # held now and ends at a fixed tick whenever a heartbeat comes: the same run every time
        async def heard() -> None:
            w0 = time.monotonic()
            while time.monotonic() - w0 < wait_s and (st.armed is None or st.flight_mode == "UNKNOWN"):
                await asyncio.sleep(0.01)

        heartbeat = asyncio.ensure_future(heard())
        window = max(cfg.approach.link_loss_window_s + 0.2, 0.5)
        try:
            t_end = ingest.clock.now() + window
            await lock.run_to(t_end, 10.0 * window + 5.0)
            # held at the window's end, the messages the bridge stamped up to it are still on
            # their way through mavsdk_server (a loaded host: tenths of a second of simulated time
            # behind); they are awaited in wall time, so the window's verdict and the tick the
            # mission starts at do not depend on the load. Only a stream that really started late
            # in simulated time leaves the window short: it runs on, tick by tick, until it is
            # full, at most LINK_WINDOW_EXTRA_S more
            t_last = t_end + LINK_WINDOW_EXTRA_S
            streaming = getattr(vehicle, "link_stream_hz", None) is not None
            if streaming:
                await link_caught_up(vehicle, ingest.clock.now(), LINK_ARRIVAL_WAIT_S)
            while streaming and vehicle.link_loss() is None and ingest.clock.now() < t_last - 1e-9:
                if not await lock.run_to(ingest.clock.now() + LINK_WINDOW_STEP_S, 10.0):
                    break
                await link_caught_up(vehicle, ingest.clock.now(), LINK_ARRIVAL_WAIT_S)
            await heartbeat
        finally:
            heartbeat.cancel()
    else:
        # the injected clock (onboard: monotonic), bounded by wall time
        t0, w0 = ingest.clock.now(), time.monotonic()
        window = cfg.approach.link_loss_window_s + 0.2
        while (ingest.clock.now() - t0 < wait_s and time.monotonic() - w0 < wait_s + 5.0
               and (st.armed is None or st.position_enu is None
                    or (vehicle.link_loss() is None and ingest.clock.now() - t0 < window))):
            await asyncio.sleep(0.02)
    if getattr(vehicle, "link_stream_hz", None) is not None:
        ok, detail = link_verdict(cfg, vehicle)
        res.add("mavlink link", bool(ok), detail if ok is not None else
                f"MAVLink link: no full window of the requested attitude stream ({vehicle.link.describe()})")
    problems = []
    if st.armed is None:
        problems.append("no armed state from the vehicle (no heartbeat telemetry)")
    elif st.armed:
        problems.append("vehicle already armed")
    if st.flight_mode in ("UNKNOWN",):
        problems.append("flight mode unknown")
    if st.in_air:
        problems.append("vehicle reports in air")
    res.add("arming state", not problems, "; ".join(problems) if problems else
            f"disarmed, {st.landed_state.lower()}, flight mode {st.flight_mode}")
    d = ingest.est["drone"].estimate(ingest.clock.now()) if "drone" in ingest.est else None
    if st.position_enu is None or d is None:
        res.add("position estimate", False, "PX4 reports no local position (vision not fused?)"
                if st.position_enu is None else "no mocap drone estimate to compare with")
        return
    off = float(np.linalg.norm(np.asarray(st.position_enu) - np.asarray(d.position)))
    res.add("position estimate", off <= 0.2, f"PX4 local position {np.round(st.position_enu, 3).tolist()} vs mocap "
                                             f"{np.round(d.position, 3).tolist()}: {off:.3f} m apart")
