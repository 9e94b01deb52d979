"""Speed of the sim bridge: real-time factor and MAVLink setpoint latency.

What it measures, in one run on this machine:

* ``bare``: the bare world (``PerchingWorld.step`` with the PX4-like controller holding a
  position, no IO) for ``--bare-s`` simulated seconds: its real-time factor.
* ``bridge``: ``sim-px4-bridge --speed 0`` (as fast as it can) in a subprocess, flown by the
  real MAVSDK: vision forwarded from the Zenoh mocap (100 Hz of simulated time) by the flight
  stack's own ``VisionForwarder`` at 50 Hz of wall time, armed, OFFBOARD, ``set_position_velocity_ned`` streamed at 50 Hz of wall time for
  ``--window-s`` seconds. Its real-time factor comes from the ``sim/clock`` ticks received in
  that window; ``ratio_to_bare_world`` = bridge RTF / bare RTF.
* setpoint latency: wall time from just before the MAVSDK call to the moment the bridge hands
  that setpoint to the world's controller (``world.set_target``), matched by content (each
  setpoint has a unique position), from the bridge's ``--stats-out`` log. Both sides read
  ``time.monotonic`` (one clock for every process on Linux).

Run: ``python benchmarks/bridge_speed.py``. The last line is
``realtime_factor=<x> ratio_to_bare_world=<r> setpoint_median_ms=<m> setpoint_p99_ms=<p>``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from flightstack.core.config import load_config  # noqa: E402
from flightstack.core.frames import ned_to_enu  # noqa: E402
from flightstack.core.sim_clock import decode_tick  # noqa: E402
from flightstack.core.zenoh_config import connect_config, open_session  # noqa: E402
from sim_px4_bridge.px4.control import PositionTarget  # noqa: E402
from sim_px4_bridge.sitl.bridge_process import BridgeProcess, start_vision  # noqa: E402


def bare_rtf(cfg_path: Path, sim_s: float) -> float:
    from sim_px4_bridge.world.perching_world import PerchingWorld  # pybullet: the optional sim extra

    world = PerchingWorld(load_config(cfg_path), seed=0)
    start = world.reset()
    world.set_target(PositionTarget(position=start.drone_pos, yaw=math.pi))
    n = int(sim_s / world.dt)
    t0 = time.perf_counter()
    world.step(n)
    wall = time.perf_counter() - t0
    world.close()
    return n * world.dt / wall


async def fly(cfg_path: Path, window_s: float, stats_path: Path,
              speed: float = 0.0) -> tuple[float, list[tuple[float, tuple]]]:
    from mavsdk.asyncio import Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.component_type import ComponentType
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.plugins.offboard import OffboardError, PositionNedYaw, VelocityNedYaw

    bridge = BridgeProcess(config=cfg_path, speed=speed, quiet=True, lockstep_timeout_s=5.0,
                           extra=["--stats-out", str(stats_path)])
    bridge.start()
    sent: list[tuple[float, tuple]] = []
    ticks: list[tuple[float, float]] = []
    try:
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)) as m:
            await m.add_any_connection(bridge.ports.mavsdk_url)
            system = await m.first_autopilot(timeout_s=15.0)
            assert system is not None, "no autopilot"
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            vision = await start_vision(load_config(cfg_path), system, bridge.ports.zenoh_endpoint, hz=50.0)
            zenoh = open_session(connect_config(bridge.ports.zenoh_endpoint))
            clock_sub = zenoh.declare_subscriber(
                "sim/clock", lambda s: ticks.append((time.monotonic(), decode_tick(s.payload.to_bytes()).t)))
            try:
                for _ in range(100):
                    if (await tel.health()).is_local_position_ok:
                        break
                    await asyncio.sleep(0.05)
                # unpaced, 1 s of simulated time is a fraction of a wall second: keep PX4's
                # simulated-time timeouts (preflight auto-disarm, offboard loss) out of the way
                param = ParamAsync(system)
                await param.set_param_float("COM_DISARM_PRFLT", -1.0)
                await param.set_param_float("COM_OF_LOSS_T", 60.0)
                await act.arm()
                period = 1.0 / 50.0
                i = 0

                async def send(k: int) -> None:
                    # a unique position per setpoint (mm steps) so the bridge's log can be matched
                    north, east, down = 0.001 * (k % 200), 2.0 + 0.001 * (k // 200 % 200), -3.2
                    t = time.monotonic()
                    await off.set_position_velocity_ned(PositionNedYaw(north, east, down, -90.0),
                                                        VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
                    sent.append((t, tuple(round(v, 5) for v in ned_to_enu((north, east, down)))))

                for attempt in range(10):  # a loaded machine can break the stream: try again
                    for _ in range(30):
                        await send(i)
                        i += 1
                        await asyncio.sleep(period)
                    try:
                        await off.start()
                        break
                    except OffboardError:
                        if attempt == 9:
                            raise
                ticks.clear()
                sent.clear()
                w0 = time.monotonic()
                nxt = w0
                while time.monotonic() - w0 < window_s:
                    await send(i)
                    i += 1
                    nxt += period
                    await asyncio.sleep(max(0.0, nxt - time.monotonic()))
                rtf_window = list(ticks)
            finally:
                clock_sub.undeclare()
                zenoh.close()
                await vision.close()
    finally:
        bridge.stop()
    (w_a, t_a), (w_b, t_b) = rtf_window[0], rtf_window[-1]
    return (t_b - t_a) / (w_b - w_a), sent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(ROOT / "mission_configs/nominal.toml"))
    ap.add_argument("--bare-s", type=float, default=10.0, help="simulated seconds of the bare world")
    ap.add_argument("--window-s", type=float, default=10.0, help="wall seconds of 50 Hz setpoints")
    ap.add_argument("--speed", type=float, default=0.0,
                    help="bridge --speed (0: as fast as it can, which the real-time factor needs; 1: paced, "
                         "where a setpoint waits for the next 4.2 ms physics step)")
    args = ap.parse_args(argv)
    cfg_path = Path(args.config).resolve()

    rtf_bare = bare_rtf(cfg_path, args.bare_s)
    print(f"bare world: realtime_factor={rtf_bare:.2f} over {args.bare_s:g} simulated s", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        stats_path = Path(tmp) / "stats.json"
        rtf_bridge, sent = asyncio.run(fly(cfg_path, args.window_s, stats_path, args.speed))
        stats = json.loads(stats_path.read_text())
    applied: dict[tuple, float] = {}
    for _t_rx, t_apply, key in stats["setpoint_log"]:
        k = tuple(round(v, 5) for v in key[:3])
        applied.setdefault(k, t_apply)
    lat = sorted((applied[k] - t) * 1e3 for t, k in sent if k in applied)
    if not lat:
        print("no setpoint was matched between MAVSDK and the bridge", file=sys.stderr)
        return 1
    med = statistics.median(lat)
    p99 = lat[min(len(lat) - 1, int(math.ceil(0.99 * len(lat))) - 1)]
    print(f"bridge --speed {args.speed:g} + MAVSDK (50 Hz setpoints, 100 Hz mocap, vision at 50 Hz): "
          f"realtime_factor={rtf_bridge:.2f}; "
          f"{len(lat)}/{len(sent)} setpoints matched; MAVLink rx bad={stats['mavlink']['rx_bad']}", flush=True)
    print(f"realtime_factor={rtf_bridge:.2f} ratio_to_bare_world={rtf_bridge / rtf_bare:.2f} "
          f"setpoint_median_ms={med:.2f} setpoint_p99_ms={p99:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
