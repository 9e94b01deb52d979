"""Flight-stack latency: mocap sample arrival -> the setpoint that used it leaving the process.

Set-up (all real processes on loopback): ``sim-px4-bridge`` publishes mocap at 100 Hz over Zenoh
and answers MAVLink like PX4; this process runs the flight stack's own parts, as ``flightstack
run`` wires them: ``MocapIngest`` (Zenoh thread -> asyncio), the per-body Kalman filters, the
mocap-triggered ``MocapTicker`` at the 50 Hz setpoint rate, the MAVSDK ``Vehicle`` adapter with
its own setpoint executor, the vision forwarder at 40 Hz, telemetry subscriptions and the MCAP
flight log. Each control step reads the drone's estimate (the sample that triggered it) and
sends a position + velocity setpoint from it.

Measured:

* ``mocap_to_setpoint``: from the sample's arrival on the Zenoh callback thread
  (``perf_counter``) to the return of MAVSDK's setpoint call (the MAVLink packet is sent).
* ``loop_lag``: a task sleeping 5 ms records how late it wakes (event-loop responsiveness).
* ``cpu_percent``: this process's CPU time over the wall time of the run (100 = one core).
* ``optimiser_ms``: median solve of the velocity optimiser on a 20-waypoint approach.

Run: ``python benchmarks/flightstack_latency.py [--seconds 10]``; the last line is
``mocap_to_setpoint_median_ms=<m> mocap_to_setpoint_p99_ms=<p> loop_lag_p99_ms=<l> cpu_percent=<c> optimiser_ms=<o>``.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from flightstack.clock import MonotonicClock  # noqa: E402
from flightstack.config import CONFIG_DIR, load_config  # noqa: E402
from flightstack.flightlog import FlightLog  # noqa: E402
from flightstack.mission import MocapTicker  # noqa: E402
from flightstack.mocap_ingest import MocapIngest, VisionForwarder  # noqa: E402
from flightstack.optimiser import Limits, optimise  # noqa: E402
from flightstack.planner import make_plan, scripted_policy  # noqa: E402
from flightstack.vehicle import Vehicle  # noqa: E402
from sim_px4_bridge.testing import BridgeProcess  # noqa: E402


def optimiser_ms(cfg, n: int = 50) -> float:
    plan = make_plan(scripted_policy(cfg), cfg)
    wps = plan.waypoints
    lim = Limits.from_config(cfg)
    vol = (cfg.flight_volume.min_m, cfg.flight_volume.max_m)
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        optimise(wps, lim, vol, cfg.branch.position_m, cfg.branch.axis)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e3)


async def measure(cfg, br: BridgeProcess, seconds: float, inline: bool = False) -> dict:
    from flightstack.clock import BridgeClock

    bridge_clock = BridgeClock()
    ingest = MocapIngest(cfg, bridge_clock, sim_clock=bridge_clock)
    await ingest.start()
    clock = ingest.clock
    log = FlightLog(Path(tempfile.mkdtemp()) / "bench.mcap")
    vehicle = Vehicle(br.ports.mavsdk_url, clock, on_telemetry=lambda k, v: log.log("/telemetry", clock.now(), v),
                      inline_setpoints=inline)
    await vehicle.connect(10.0)
    fwd = VisionForwarder(ingest, vehicle, cfg.approach.vision_hz)
    fwd_task = asyncio.create_task(fwd.run())
    ingest.listeners.append(lambda body, est, ok, perf: log.log(f"/estimate/{body}", clock.now(),
                                                                 {"ok": ok}))
    ticker = MocapTicker(ingest, cfg.approach.setpoint_hz)
    lat: list[float] = []
    lags: list[float] = []
    stop = asyncio.Event()

    async def lag_probe() -> None:
        while not stop.is_set():
            t0 = time.perf_counter()
            await asyncio.sleep(0.005)
            lags.append((time.perf_counter() - t0 - 0.005) * 1e3)

    probe = asyncio.create_task(lag_probe())
    await asyncio.sleep(1.0)  # warm up: filters, discovery, telemetry
    lat.clear()
    lags.clear()
    cpu0, wall0 = time.process_time(), time.perf_counter()
    steps = 0
    wake: list[float] = []
    n_drone0 = ingest.est["drone"].accepted
    while time.perf_counter() - wall0 < seconds:
        await ticker.wait()
        t_wake = time.perf_counter()
        trig = ticker.trigger_perf
        e = ingest.est["drone"].estimate(clock.now())
        if e is None:
            continue
        await vehicle.set_position_velocity(e.position, (0.0, 0.0, 0.0), np.pi)
        if trig is not None:
            t_sent = time.perf_counter()
            lat.append((t_sent - trig) * 1e3)
            wake.append((t_sent - t_wake) * 1e3)
        log.log("/setpoint", clock.now(), {"position": e.position})
        steps += 1
    cpu = (time.process_time() - cpu0) / (time.perf_counter() - wall0) * 100.0
    mocap_hz = (ingest.est["drone"].accepted - n_drone0) / (time.perf_counter() - wall0)
    stop.set()
    await probe
    fwd_task.cancel()
    try:
        await fwd_task
    except (asyncio.CancelledError, Exception):
        pass
    await vehicle.close()
    await ingest.close()
    log.close()
    return {"lat": np.array(lat), "lags": np.array(lags), "cpu": cpu, "steps": steps, "seconds": seconds,
            "vision": fwd.sent, "wake": np.array(wake), "mocap_hz": mocap_hz}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--config", default=str(CONFIG_DIR / "nominal.toml"))
    ap.add_argument("--compare-inline", action="store_true", help="also measure setpoints called on the loop thread")
    args = ap.parse_args()
    base = load_config(args.config)
    opt = optimiser_ms(base)
    inline_r = None
    if args.compare_inline:  # the alternative: MAVSDK's setpoint call on the loop thread
        with BridgeProcess(config=str(Path(args.config).resolve().relative_to(REPO)), extra=["--quiet", "--no-lockstep"]) as br:
            cfg = base.replace(mocap={"zenoh_endpoint": br.ports.zenoh_endpoint})
            inline_r = asyncio.run(measure(cfg, br, args.seconds, inline=True))
    with BridgeProcess(config=str(Path(args.config).resolve().relative_to(REPO)), extra=["--quiet", "--no-lockstep"]) as br:
        cfg = base.replace(mocap={"zenoh_endpoint": br.ports.zenoh_endpoint})
        r = asyncio.run(measure(cfg, br, args.seconds, inline=base.approach.setpoint_inline))
    if inline_r is not None:
        li, gi = inline_r["lat"], inline_r["lags"]
        print(f"[inline setpoints] mocap -> setpoint: median {np.median(li):.3f} ms, p99 {np.percentile(li, 99):.3f} ms; "
              f"loop lag p99 {np.percentile(gi, 99):.3f} ms; CPU {inline_r['cpu']:.1f} %")
    print(f"[setpoints {'inline' if base.approach.setpoint_inline else 'on their own executor'} (the config)]")
    lat, lags = r["lat"], r["lags"]
    rate = r["steps"] / r["seconds"]
    print(f"control steps: {r['steps']} in {r['seconds']:.1f} s ({rate:.1f} Hz, target {base.approach.setpoint_hz:g}); "
          f"vision estimates sent: {r['vision']}")
    print(f"mocap -> setpoint: median {np.median(lat):.3f} ms, p90 {np.percentile(lat, 90):.3f} ms, "
          f"p99 {np.percentile(lat, 99):.3f} ms, max {lat.max():.3f} ms (n={len(lat)})")
    w = r["wake"]
    print(f"  of which step start -> setpoint sent (the stack's own work): median {np.median(w):.3f} ms, "
          f"p99 {np.percentile(w, 99):.3f} ms; drone mocap received at {r['mocap_hz']:.1f} Hz")
    print(f"machine load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (shared with other work)")
    print(f"event-loop lag (5 ms sleeps): median {np.median(lags):.3f} ms, p99 {np.percentile(lags, 99):.3f} ms")
    print(f"CPU of this process: {r['cpu']:.1f} % of one core; optimiser (20 waypoints): {opt:.3f} ms median")
    print(f"mocap_to_setpoint_median_ms={np.median(lat):.3f} mocap_to_setpoint_p99_ms={np.percentile(lat, 99):.3f} "
          f"loop_lag_p99_ms={np.percentile(lags, 99):.3f} cpu_percent={r['cpu']:.1f} optimiser_ms={opt:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
