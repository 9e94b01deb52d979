"""``flightstack``: run | check | plan | monitor | sim-mission | log.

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

from flightstack.errors import ConfigError, PolicyError

EXIT_OK, EXIT_FAIL, EXIT_INPUT = 0, 1, 2

#: wall seconds without a tick, while the stack is not holding the bridge itself, before a
#: lockstep stack's clock goes on with wall time (``BridgeClock.grace_s``: the bridge is taken for
#: dead). A slow bridge step is not a dead bridge: the chain tether's first physics step after
#: the release from the stand took 0.3 s on an idle machine and 1.1 to 1.4 s beside two CPU hogs
#: (measured 2026-12-14, numba), and with the former 1.0 s the clock jumped, the stack saw
#: "mocap stale" in the take-off and disarmed a vehicle being released. 3 s: MAVSDK's own
#: heartbeat timeout, so a dead bridge is still reported within about the same time.
LOCKSTEP_GRACE_S = 3.0


def _load_cfg(args):
    from flightstack.config import load_config

    cfg = load_config(args.config)
    if getattr(args, "zenoh", None):
        cfg = cfg.replace(mocap={"zenoh_endpoint": args.zenoh})
    return cfg


def _add_common(p: argparse.ArgumentParser, policy: bool = True, vehicle: bool = True) -> None:
    p.add_argument("--config", required=True, help="mission TOML (mission_configs/nominal.toml)")
    if policy:
        p.add_argument("--policy", help="exported ONNX policy")
        p.add_argument("--scripted", action="store_true", help="use the scripted stand-in instead of an ONNX policy")
    p.add_argument("--zenoh", help="override [mocap] zenoh_endpoint (loopback only)")
    if vehicle:
        p.add_argument("--connect", help="MAVSDK connection URL (default: [mavlink] connect_url)")
        p.add_argument("--vehicle-timeout", type=float, default=5.0, help="seconds to wait for the autopilot")
    p.add_argument("--clock", choices=("auto", "sim", "monotonic"), default="auto",
                   help="time base: the bridge's sim/clock or the monotonic clock (auto: sim if it ticks)")


async def _open_ingest(cfg, which: str, auto_ack: bool = False):
    from flightstack.clock import BridgeClock, MonotonicClock
    from flightstack.mocap_ingest import MocapIngest

    # lockstep: ticks pause while the bridge waits for this stack, so wall time fills in only
    # after a long gap (the bridge died), see BridgeClock
    bridge = (BridgeClock(grace_s=LOCKSTEP_GRACE_S) if auto_ack else BridgeClock()) if which in ("auto", "sim") else None
    ingest = MocapIngest(cfg, bridge or MonotonicClock(), sim_clock=bridge)
    lockstep = auto_ack and bridge is not None

    def hold_first(tick) -> None:
        # lockstep: hold the bridge at its first tick (not acked) until the stack is ready: its
        # log and ground-truth subscription are attached after this returns, and the preflight's
        # mocap window releases the hold (flightstack.preflight.LockstepPreflight). Acking from the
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
    await ingest.start()
    if bridge is not None:
        t0 = time.monotonic()
        while not bridge.ticking and time.monotonic() - t0 < 1.0:
            await asyncio.sleep(0.02)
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

    ``hooks`` (``flightstack.sim_mission``): simulation-only additions (ground truth to the log,
    fault injection on the stack's side); None onboard."""
    from flightstack.mocap_ingest import VisionForwarder
    from flightstack.preflight import PreflightResult, check_arming, check_mocap, check_plan, check_policy, check_vehicle
    from flightstack.vehicle import Vehicle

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
        res.add("mocap", False, str(exc))
        return res, ingest, vehicle, fwd_task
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
    url = args.connect or cfg.mavlink.connect_url

    def on_tel(key, values):
        if log is not None:
            log.log("/telemetry", ingest.clock.now(), {"key": key, **values})

    vehicle = Vehicle(url, ingest.clock, on_telemetry=on_tel, inline_setpoints=cfg.approach.setpoint_inline)
    if await check_vehicle(cfg, vehicle, res, args.vehicle_timeout):
        fwd = VisionForwarder(ingest, vehicle, cfg.approach.vision_hz)
        fwd_task = asyncio.create_task(fwd.run())
        if mocap_ok:
            await check_arming(cfg, vehicle, ingest, res, wait_s=2.5)
        else:
            res.add("arming state", False, "skipped: mocap not healthy")
    check_plan(cfg, res)
    return res, ingest, vehicle, fwd_task


def check_policy_world(cfg, res) -> None:
    """The policy's recorded ``[sim]`` world against the mission's: a ``[WARN]`` item naming each
    difference (``policy_contract.sim_mismatches`` says why a warning and not a refusal). Nothing
    for the scripted stand-in or a policy that did not load (no contract)."""
    from flightstack.mission import CheckItem
    from flightstack.policy_contract import sim_mismatches

    contract = getattr(res.policy, "contract", None)
    if contract is None:
        return
    found = sim_mismatches(contract, cfg)
    if found:
        res.items.append(CheckItem("policy world", True, "the policy was trained in another simulated world "
                                   "(flies anyway; results may not be the policy's): " + "; ".join(found),
                                   warning=True))
    else:
        res.add("policy world", True, "the mission's [sim] settings are the ones the policy was trained with")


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
async def _check(args) -> int:
    cfg = _load_cfg(args)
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


# ------------------------------------------------------------------------------------ run
async def _run(args, hooks=None) -> int:
    """``hooks``: see ``_preflight``; with hooks the JSON result goes to ``hooks.result`` instead of stdout."""
    from flightstack.flightlog import FlightLog
    from flightstack.mission import CheckItem, LockstepTicker, Mission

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
        mission = Mission(cfg, vehicle, ingest, ingest.clock, res.plan, log, res.hover_thrust, ticker=ticker,
                          on_step=hooks.on_step if hooks is not None else None)
        if getattr(args, "closed_loop", False):  # the policy flies the approach on live estimates
            from flightstack.closed_loop import ClosedLoopApproach, ClosedLoopSettings

            mission.closed_loop = ClosedLoopApproach(res.policy, ClosedLoopSettings.from_config(cfg, res.policy))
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
def _plan(args) -> int:
    from flightstack.planner import PlanError, make_plan, scripted_policy

    cfg = _load_cfg(args)
    if args.scripted:
        policy = scripted_policy(cfg)
    elif args.policy:
        from flightstack.policy import load_policy
        from flightstack.preflight import PreflightResult

        policy = load_policy(args.policy, cfg)
        res = PreflightResult(policy=policy)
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
        _plot(plan, cfg, args.plot)
        print(f"plot written to {args.plot}")
    s["solve_ms"] = round(ms, 3)
    print(json.dumps(s))
    return EXIT_OK


def _plot(plan, cfg, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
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
    ax2.axhspan(cfg.approach.mean_speed_min_mps, cfg.approach.mean_speed_max_mps, alpha=0.2, label="mean-speed window")
    ax2.set_xlabel("t [s]"); ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


# ------------------------------------------------------------------------------------ monitor
async def _monitor(args) -> int:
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


# ------------------------------------------------------------------------------------ main
def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="flightstack", description="Onboard flight stack for tethered perching")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("run", help="fly one perching mission")
    _add_common(p)
    p.add_argument("--log-dir", default="logs")
    p.add_argument("--lockstep", action="store_true", help="step on the bridge's sim/clock and ack each tick")
    p.add_argument("--closed-loop", action="store_true",
                   help="approach: query the policy each waypoint interval on the live estimate and fly its "
                        "waypoint (default: the open-loop rollout, timed by the optimiser)")
    p.add_argument("--allow-untrained-mission", action="store_true",
                   help="fly the policy on mission values it was not trained for (robustness studies): "
                        "each mismatch becomes a WARN line instead of a preflight failure")
    p = sub.add_parser("check", help="the preflight checks alone")
    _add_common(p)
    p = sub.add_parser("plan", help="roll out the policy and time the path, without flying")
    p.add_argument("--config", required=True)
    p.add_argument("--policy")
    p.add_argument("--scripted", action="store_true")
    p.add_argument("--plot", metavar="FILE.png")
    from flightstack import sim_mission

    sim_mission.build_parser(sub)
    p = sub.add_parser("log", help="summarise a flight log (MCAP); --plot writes PNGs")
    p.add_argument("log", help="flight log (.mcap)")
    p.add_argument("--plot", action="store_true", help="write the path, speed heatmap and descent PNGs")
    p.add_argument("--config", default=None, help="mission TOML for the branch (default: the log's)")
    p.add_argument("--out-dir", default=None, help="where the PNGs go (default: beside the log)")
    p = sub.add_parser("monitor", help="print each body's estimated state as JSON lines")
    _add_common(p, policy=False, vehicle=False)
    p.add_argument("--hz", type=float, default=10.0)
    p.add_argument("--duration", type=float, default=0.0, help="seconds (0 = until Ctrl-C)")
    p.add_argument("--count", type=int, default=0, help="stop after this many rounds")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.cmd == "plan":
            return _plan(args)
        if args.cmd == "sim-mission":
            from flightstack.sim_mission import run as sim_run

            return sim_run(args)
        if args.cmd == "log":
            from flightstack.logplot import main as log_main

            return log_main(args)
        fn = {"check": _check, "run": _run, "monitor": _monitor}[args.cmd]
        return asyncio.run(fn(args))
    except (ConfigError, PolicyError) as exc:
        print(f"flightstack: {exc}", file=sys.stderr)
        print(json.dumps({"ok": False, "error": str(exc)}))
        return EXIT_INPUT
    except KeyboardInterrupt:
        return EXIT_FAIL


if __name__ == "__main__":
    sys.exit(main())
