"""Preflight: every check the mission needs before it arms, each with a verdict and a reason.

Checks, in order (later ones are skipped with a reason when an earlier one they need failed):
config, policy contract against the config, the plan (rollout + optimiser), mocap per body
(samples, age, rate, rejections), the branch where the config says, vehicle connected,
parameters read (MPC_THR_HOVER, MPC_XY_VEL_MAX), arming state (disarmed, landed, flight mode
known) and PX4's position estimate agreeing with mocap (vision fusion works, frames agree).
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flightstack.mission import CheckItem
from flightstack.planner import Plan, PlanError, make_plan, scripted_policy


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

    def add(self, name: str, ok: bool, detail: str) -> bool:
        self.items.append(CheckItem(name, ok, detail))
        return ok


def check_policy(cfg, policy_path: str | None, scripted: bool, res: PreflightResult) -> None:
    if scripted:
        res.policy = scripted_policy(cfg)
        res.add("policy", True, "scripted stand-in (no ONNX file): a swoop over the branch")
        return
    if not policy_path:
        res.add("policy", False, "no --policy given")
        return
    from flightstack.errors import PolicyError
    from flightstack.policy import load_policy

    try:
        pol = load_policy(policy_path, cfg)
    except PolicyError as exc:
        res.add("policy", False, f"contract mismatch or unreadable: {str(exc).replace(chr(10), ' ')}")
        return
    res.policy = pol
    res.add("policy", True, f"{policy_path}: {pol.contract.algorithm}, contract matches {cfg.source}")


def check_plan(cfg, res: PreflightResult, max_steps: int | None = None) -> None:
    if res.policy is None:
        res.add("plan", False, "skipped: no policy")
        return
    try:
        res.plan = make_plan(res.policy, cfg, max_steps=max_steps, px4_params=res.px4_params or None)
    except PlanError as exc:
        res.add("plan", False, str(exc))
        return
    s = res.plan.summary()
    res.add("plan", True, f"{len(s['waypoints'])} waypoints, {s['duration_s']} s, mean {s['mean_speed']} m/s, "
                          f"peak {s['peak_speed']} m/s, {s['peak_accel']} m/s^2, over the branch at {s['crossing_speed']} m/s")


async def check_mocap(cfg, ingest, res: PreflightResult, wait_s: float) -> bool:
    # wait_s on the injected clock (simulated seconds in lockstep: a loaded machine slows the
    # bridge, and a wall-clock wait then saw too few samples), at most 10x that in wall time
    t0, w0 = ingest.clock.now(), time.monotonic()
    while ingest.clock.now() - t0 < wait_s and time.monotonic() - w0 < 10.0 * wait_s:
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
        detail = f"{rate:.1f} Hz, age {age * 1e3:.1f} ms, rejected {sum(e.rejected.values())}"
        all_ok &= res.add(f"mocap {body}", not problems, "; ".join(problems) if problems else detail)
    b = ingest.est.get("branch")
    if b is not None and b.ready:
        p = np.asarray(b.estimate(now).position)
        off = float(np.linalg.norm(p - np.asarray(cfg.branch.position_m)))
        all_ok &= res.add("branch position", off <= 0.05, f"mocap branch {np.round(p, 3).tolist()} is {off:.3f} m "
                                                          f"from the config's {cfg.branch.position_m}")
    return all_ok


async def check_vehicle(cfg, vehicle, res: PreflightResult, timeout_s: float) -> bool:
    from flightstack.vehicle import VehicleError

    try:
        await vehicle.connect(timeout_s)
    except VehicleError as exc:
        res.add("vehicle", False, str(exc))
        return False
    res.add("vehicle", True, f"autopilot found on {vehicle.url}")
    try:
        hover = await vehicle.get_param_float("MPC_THR_HOVER")
        res.px4_params["MPC_THR_HOVER"] = hover
        for name in ("MPC_XY_VEL_MAX", "MPC_TILTMAX_AIR"):  # the optimiser's limits, when PX4 has them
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
    return True


async def check_arming(cfg, vehicle, ingest, res: PreflightResult, wait_s: float) -> None:
    deadline = asyncio.get_running_loop().time() + wait_s
    st = vehicle.state
    while asyncio.get_running_loop().time() < deadline and (st.armed is None or st.position_enu is None):
        await asyncio.sleep(0.05)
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
