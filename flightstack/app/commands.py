"""The composition root of ``flightstack``: what each command wires (ingest, vehicle, preflight,
mission runner, flight log) and runs. ``flightstack.app.cli`` parses arguments and calls these;
the software-in-the-loop harness calls ``run_mission`` with its hooks.

Exit codes: 0 success (``run``: only when the vehicle ended disarmed and hanging); 1 the mission
aborted or a check failed; 2 bad input (config, policy file, arguments).
The last line of ``run``, ``check`` and ``plan`` is one JSON object.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

from flightstack.adapters.clock import BridgeClock, MonotonicClock
from flightstack.adapters.flightlog import FlightLog
from flightstack.adapters.mocap_ingest import MocapIngest, VisionForwarder
from flightstack.adapters.vehicle import Vehicle
from flightstack.core.config import load_config
from flightstack.core.errors import ConfigError, PolicyError
from flightstack.core.policy_contract import px4_mismatches, sim_mismatches
from flightstack.mission.closed_loop import ClosedLoopApproach, ClosedLoopSettings
from flightstack.mission.preflight import (
    CheckItem,
    PreflightResult,
    check_arming,
    check_mocap,
    check_plan,
    check_policy,
    check_vehicle,
    stop_preflight_streams,
    untrained_refusal,
)
from flightstack.mission.runner import Mission
from flightstack.mission.tickers import LockstepTicker
from flightstack.planning.planner import PlanError, make_plan, scripted_policy
from flightstack.planning.policy import load_policy

EXIT_OK, EXIT_FAIL, EXIT_INPUT = 0, 1, 2

#: wall seconds without a tick, while the stack is not holding the bridge itself, before a
#: lockstep stack's clock goes on with wall time (``BridgeClock.grace_s``: the bridge is taken for
#: dead). A slow bridge step is not a dead bridge: the chain tether's first physics step after
#: the release from the stand took 0.3 s on an idle machine and 1.1 to 1.4 s beside two CPU hogs
#: (measured with the numba solvers), and with the former 1.0 s the clock jumped, the stack saw
#: "mocap stale" in the take-off and disarmed a vehicle being released. 3 s: MAVSDK's own
#: heartbeat timeout, so a dead bridge is still reported within about the same time.
LOCKSTEP_GRACE_S = 3.0


def _load_cfg(args):
    cfg = load_config(args.config)
    if getattr(args, "zenoh", None):
        cfg = cfg.replace(mocap={"zenoh_endpoint": args.zenoh})
    return cfg


async def _open_ingest(cfg, which: str, auto_ack: bool = False):
    # lockstep: ticks pause while the bridge waits for this stack, so wall time fills in only
    # after a long gap (the bridge died), see BridgeClock
    bridge = (BridgeClock(grace_s=LOCKSTEP_GRACE_S) if auto_ack else BridgeClock()) if which in ("auto", "sim") else None
    # on the bridge's clock for sure (``--clock sim``): its frame messages, one a frame
    # (``MocapIngest.frames``); ``auto`` may fall back to a mocap source that has no frames
    ingest = MocapIngest(cfg, bridge or MonotonicClock(), sim_clock=bridge, frames=which == "sim")
    lockstep = auto_ack and bridge is not None

    def hold_first(tick) -> None:
        # lockstep: hold the bridge at its first tick (not acked) until the stack is ready: its
        # log and ground-truth subscription are attached after this returns, and the preflight's
        # mocap window releases the hold (flightstack.mission.preflight.LockstepPreflight). Acking from the
        # first tick on let a ``--wait-for-ack`` bridge run during this function's wall-time wait,
        # so a run's log and filters began at a load-dependent tick. A bridge without
        # ``--wait-for-ack`` runs free until the first ack, so the tick to release is the newest
        # one: that is where it waits once the ack engages it
        if bridge.held_tick is None:
            if ingest.ticks_in == 1:
                bridge.hold_at(tick)
        else:
            bridge.held_tick = tick

    if lockstep:
        ingest.tick_listeners.append(hold_first)
    first = asyncio.get_running_loop().create_future()  # the first tick: waited for without polling

    def on_first(tick) -> None:
        if not first.done():
            first.set_result(None)

    if bridge is not None:
        ingest.tick_listeners.append(on_first)
    await ingest.start()
    if bridge is not None:
        if not bridge.ticking:
            await asyncio.wait({first}, timeout=1.0)
        ingest.tick_listeners.remove(on_first)
        if lockstep:
            ingest.tick_listeners.remove(hold_first)
        if not bridge.ticking:
            if which == "sim":
                raise ConnectionError(f"no tick on {cfg.mocap.clock_key} within 1 s (is the bridge running?)")
            ingest.clock = MonotonicClock()  # no simulation clock: onboard time base
            ingest.reset_estimators()  # arrivals so far were stamped before the time base was known
        # (on the bridge's clock the ingest reset its estimators at the first tick itself)
    return ingest


async def _preflight(args, cfg, log=None, hooks=None):
    """Shared by ``check`` and ``run``: returns (PreflightResult, ingest, vehicle, forwarder task).

    ``hooks`` (``sim_px4_bridge.sitl.mission``): simulation-only additions (ground truth to the log,
    fault injection on the stack's side); None onboard."""
    res = PreflightResult()
    res.add("config", True, f"{cfg.source} valid")
    check_policy(cfg, args.policy, args.scripted, res, getattr(args, "allow_untrained_mission", False))
    check_policy_world(cfg, res)
    if hooks is not None and res.policy is not None:
        res.policy = hooks.wrap_policy(res.policy)
    ingest = vehicle = fwd_task = None
    try:
        ingest = await _open_ingest(cfg, args.clock, auto_ack=bool(getattr(args, "lockstep", False)))
    except ConnectionError as exc:
        res.add("mocap", False, str(exc))  # and on to the vehicle: every missing part is named
    url = args.connect or cfg.mavlink.connect_url
    clock = ingest.clock if ingest is not None else MonotonicClock()

    def on_tel(key, values):
        if log is not None:
            log.log("/telemetry", clock.now(), {"key": key, **values})

    vehicle = Vehicle(url, clock, on_telemetry=on_tel, inline_setpoints=cfg.approach.setpoint_inline)
    vehicle.open()  # MAVSDK made and its socket bound during the mocap check; the vehicle is heard in check_vehicle
    mocap_ok = False
    if ingest is not None:
        if log is not None:  # raw samples to the log from the start; the mission logs its own from its start
            def log_sample(body, est, ok, perf, _log=log, _ingest=ingest):
                s = est.last_sample
                if s is not None and not getattr(_ingest, "mission_logging", False):
                    _log.log(f"/mocap/{body}", _ingest.clock.now(), {"accepted": ok, "seq": s.seq, "t_capture": s.t_capture,
                                                                    "position": s.position, "quat": s.quat,
                                                                    "reject": None if ok else est.last_reject})
            ingest.listeners.append(log_sample)
        if hooks is not None:
            hooks.attach_ingest(ingest, log)
        mocap_ok = await check_mocap(cfg, ingest, res, wait_s=1.2)
    if await check_vehicle(cfg, vehicle, res, args.vehicle_timeout):
        if ingest is not None:
            fwd = VisionForwarder(ingest, vehicle, cfg.approach.vision_hz)
            fwd_task = asyncio.create_task(fwd.run())
        if mocap_ok:
            await check_arming(cfg, vehicle, ingest, res, wait_s=2.5)
        else:
            res.add("arming state", False, "skipped: mocap not healthy")
        await stop_preflight_streams(vehicle, res)
    check_plan(cfg, res, closed_loop=bool(getattr(args, "closed_loop", False)))
    return res, ingest, vehicle, fwd_task


def check_policy_world(cfg, res) -> None:
    """The policy's recorded ``[sim]`` world and PX4 tune against the mission's: a ``[WARN]`` item
    naming each difference (``policy_contract.sim_mismatches`` and ``px4_mismatches`` say why a
    warning and not a refusal). Nothing
    for the scripted stand-in or a policy that did not load (no contract)."""
    contract = getattr(res.policy, "contract", None)
    if contract is None:
        return
    found = sim_mismatches(contract, cfg) + px4_mismatches(contract, cfg)
    if found:
        res.items.append(CheckItem("policy world", True, "the policy was trained in another simulated world "
                                   "(flies anyway; results may not be the policy's): " + "; ".join(found),
                                   warning=True))
    else:
        res.add("policy world", True, "the mission's [sim] settings and PX4 tune are the ones the policy was trained with")


async def _stop_task(task) -> None:
    if task is not None:
        task.cancel()
        try:
            await task
        except (asyncio.CancelledError, Exception):
            pass


async def _cleanup(ingest, vehicle, fwd_task) -> None:
    await _stop_task(fwd_task)
    if vehicle is not None:
        await vehicle.close()
    if ingest is not None:
        await ingest.close()


# ------------------------------------------------------------------------------------ check
async def check(args) -> int:
    cfg = _load_cfg(args)
    if getattr(args, "mocap_only", False):
        return await check_mocap_only(args, cfg)
    res, ingest, vehicle, fwd = await _preflight(args, cfg)
    try:
        for item in res.items:
            print(item.line(), flush=True)
        failed = [i.name for i in res.items if not i.ok]
        print(json.dumps({"ok": res.ok, "failed": failed,
                          "reasons": {i.name: i.detail for i in res.items if not i.ok},
                          "warnings": {i.name: i.detail for i in res.items if i.ok and i.warning}}), flush=True)
        return EXIT_OK if res.ok else EXIT_FAIL
    finally:
        await _cleanup(ingest, vehicle, fwd)


async def check_mocap_only(args, cfg) -> int:
    """``check --mocap-only``: the config and the preflight's mocap items (samples, age, rate,
    latency per body, the branch where the config says), with no policy and no vehicle: the
    stream a lab checks before a flight, or a replay (``flightstack replay-mocap``)."""
    res = PreflightResult()
    m = cfg.mocap
    res.add("config", True, f"{cfg.source} valid (mocap: {m.format}"
                            + (f", {m.ros2_message} over {m.ros2_keys}" if m.format == "ros2" else "") + ")")
    ingest = None
    try:
        ingest = await _open_ingest(cfg, args.clock)
    except ConnectionError as exc:
        res.add("mocap", False, str(exc))
    try:
        if ingest is not None:
            await check_mocap(cfg, ingest, res, wait_s=args.mocap_wait)
        for item in res.items:
            print(item.line(), flush=True)
        print(json.dumps({"ok": res.ok, "failed": [i.name for i in res.items if not i.ok],
                          "reasons": {i.name: i.detail for i in res.items if not i.ok}}), flush=True)
        return EXIT_OK if res.ok else EXIT_FAIL
    finally:
        if ingest is not None:
            await ingest.close()


# ------------------------------------------------------------------------------------ run
async def run_mission(args, hooks=None) -> int:
    """``hooks``: see ``_preflight``; with hooks the JSON result goes to ``hooks.result`` instead of stdout."""
    cfg = _load_cfg(args) if hooks is None or hooks.cfg is None else hooks.cfg
    log_dir = Path(args.log_dir)
    log_path = log_dir / f"flight_{time.strftime('%Y%m%d_%H%M%S')}_{os.getpid()}.mcap"
    log = FlightLog(log_path)
    signalled: list[str] = []
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):  # until the mission's own handlers take over
        try:
            loop.add_signal_handler(sig, lambda s=sig: signalled.append(signal.Signals(s).name))
        except (NotImplementedError, RuntimeError):
            pass
    if hooks is not None:
        hooks.log_path = str(log_path)
        hooks.preflight_started()
    res, ingest, vehicle, fwd = await _preflight(args, cfg, log, hooks)
    if signalled:
        res.add("signal", False, f"stopped by signal in preflight ({signalled[0]})")
    for item in res.items:
        print(item.line(), flush=True)
        log.log("/preflight", ingest.clock.now() if ingest else 0.0, {"name": item.name, "ok": item.ok, "detail": item.detail,
                                                                      "warning": item.warning})
    mission = None
    try:
        if ingest is None or vehicle is None or res.plan is None or not res.ok:
            failed = [f"{i.name}: {i.detail}" for i in res.items if not i.ok]
            out = {"outcome": "preflight failed: " + "; ".join(failed), "disarmed": True, "exit_code": EXIT_FAIL,
                   "log": str(log_path)}
            log.log("/phase", ingest.clock.now() if ingest else 0.0,
                    {"event": "preflight_failed", "from": "preflight", "to": "abort", "reason": out["outcome"]})
            if hooks is not None:
                hooks.result = out
            else:
                print(json.dumps(out), flush=True)
            return EXIT_FAIL
        ticker = LockstepTicker(ingest, cfg.approach.setpoint_hz) if args.lockstep else None
        ingest.auto_ack = False  # from here the ticker acks each tick after its setpoints
        closed_loop = (ClosedLoopApproach(res.policy, ClosedLoopSettings.from_config(cfg, res.policy))
                       if getattr(args, "closed_loop", False) else None)  # the policy flies the approach on live estimates
        mission = Mission(cfg, vehicle, ingest, ingest.clock, res.plan, log, res.hover_thrust, ticker=ticker,
                          on_step=hooks.on_step if hooks is not None else None, closed_loop=closed_loop)
        ingest.mission_logging = True  # the mission's listener logs samples and estimates from here
        mission.install_signal_handlers()
        if hooks is not None:
            hooks.mission = mission
        result = await mission.run(res.items)
        out = result.as_dict()
        out["log"] = str(log_path)
        if hooks is not None:
            hooks.result = out
        else:
            print(json.dumps(out, default=float), flush=True)
        return result.exit_code
    finally:
        if hooks is not None and ingest is not None:
            await _stop_task(fwd)  # the vision stream stops with the mission, as when the stack exits
            try:
                await hooks.after_mission(ingest)
            except Exception as exc:  # the end of a simulated run must not keep the stack from closing
                print(f"sim-mission: after the mission: {exc}", file=sys.stderr, flush=True)
        await _cleanup(ingest, vehicle, fwd)
        log.close()


# ------------------------------------------------------------------------------------ plan
def plan(args) -> int:
    cfg = _load_cfg(args)
    if args.scripted:
        policy = scripted_policy(cfg)
    elif args.policy:
        policy = load_policy(args.policy)  # an unreadable file or graph: PolicyError, as before
        off = policy.mission_mismatches(cfg)
        if off and not getattr(args, "allow_untrained_mission", False):
            raise PolicyError(untrained_refusal(args.policy, cfg, off))
        res = PreflightResult(policy=policy)
        if off:
            print(f"[WARN] policy: planned OUTSIDE what it was trained for (--allow-untrained-mission): "
                  + "; ".join(off), file=sys.stderr)
        check_policy_world(cfg, res)
        for item in res.items:
            if item.warning:
                print(item.line(), file=sys.stderr)
    else:
        print("plan: give --policy FILE.onnx or --scripted", file=sys.stderr)
        return EXIT_INPUT
    try:
        t0 = time.perf_counter()
        plan = make_plan(policy, cfg)
        ms = (time.perf_counter() - t0) * 1e3
    except PlanError as exc:
        print(f"plan failed: {exc}", file=sys.stderr)
        print(json.dumps({"ok": False, "error": str(exc)}))
        return EXIT_FAIL
    s = plan.summary()
    print(f"{'i':>3} {'x':>8} {'y':>8} {'z':>8} {'vx':>7} {'vy':>7} {'vz':>7} {'|v|':>6} {'t':>7}")
    for i, (p, v, t) in enumerate(zip(s["waypoints"], s["velocities"], s["times"])):
        print(f"{i:3d} {p[0]:8.3f} {p[1]:8.3f} {p[2]:8.3f} {v[0]:7.3f} {v[1]:7.3f} {v[2]:7.3f} "
              f"{math.sqrt(sum(c * c for c in v)):6.3f} {t:7.3f}")
    print(f"length {s['length_m']} m, duration {s['duration_s']} s, mean speed {s['mean_speed']} m/s, "
          f"peak speed {s['peak_speed']} m/s, peak accel {s['peak_accel']} m/s^2")
    print(f"crosses over the branch at {s['crossing_point']} at {s['crossing_speed']} m/s, t = {s['crossing_time_s']} s")
    print(f"rollout + optimiser: {ms:.2f} ms")
    if args.plot:
        _plot(plan, cfg, args.plot, getattr(policy, "speed_window_mps", None))
        print(f"plot written to {args.plot}")
    s["solve_ms"] = round(ms, 3)
    print(json.dumps(s))
    return EXIT_OK


def _plot(plan, cfg, path: str, own_window: tuple[float, float, float] | None = None) -> None:
    """``own_window``: the path's own mean-speed window where it carries one (the scripted
    stand-in's, ``optimiser.Limits.for_policy``), else the config's is drawn."""
    import matplotlib  # optional dependency (the [sim] extra): only ``plan --plot`` needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # optional dependency, as above
    import numpy as np

    tr = plan.trajectory
    sp = np.linalg.norm(tr.grid_vel, axis=1)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    sc = ax1.scatter(tr.grid_pos[:, 0], tr.grid_pos[:, 2], c=sp, cmap="viridis", s=8)
    ax1.plot(tr.waypoints[:, 0], tr.waypoints[:, 2], "k.", ms=5, label="waypoints")
    b = cfg.branch.position_m
    ax1.add_patch(plt.Circle((b[0], b[2]), max(cfg.branch.radius_m, 0.02), color="brown", label="branch"))
    ax1.set_xlabel("x [m]"); ax1.set_ylabel("z [m]"); ax1.set_aspect("equal"); ax1.legend()
    fig.colorbar(sc, ax=ax1, label="speed [m/s]")
    ax2.plot(tr.grid_t, sp, label="|v|")
    ax2.plot(tr.grid_t, np.linalg.norm(tr.grid_acc, axis=1) / 10, label="|a| / 10")
    lo, hi = own_window[:2] if own_window is not None else (cfg.approach.mean_speed_min_mps, cfg.approach.mean_speed_max_mps)
    ax2.axhspan(lo, hi, alpha=0.2, label="mean-speed window")
    ax2.set_xlabel("t [s]"); ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


# ------------------------------------------------------------------------------------ monitor
async def monitor(args) -> int:
    cfg = _load_cfg(args)
    try:
        ingest = await _open_ingest(cfg, args.clock)
    except ConnectionError as exc:
        print(f"monitor: {exc}", file=sys.stderr)
        return EXIT_FAIL
    try:
        t_end = time.monotonic() + args.duration if args.duration else math.inf
        n = 0
        while time.monotonic() < t_end and (not args.count or n < args.count):
            await asyncio.sleep(1.0 / args.hz)
            now = ingest.clock.now()
            for body, est in ingest.est.items():
                e = est.estimate(now)
                if e is None:
                    rec = {"body": body, "t": now, "ready": False, "rejected": est.rejected}
                else:
                    rec = e.as_dict()
                    rec["now"] = round(now, 6)
                    rec["rejected"] = est.rejected
                print(json.dumps(rec), flush=True)
            n += 1
        return EXIT_OK
    finally:
        await ingest.close()
