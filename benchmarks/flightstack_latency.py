"""Flight-stack latency: a mocap sample's arrival -> the setpoint that used it leaving the process.

Set-up (all real processes on loopback): ``sim-px4-bridge`` (``--no-lockstep``, real time)
publishes mocap at 100 Hz per body over Zenoh and answers MAVLink like PX4; this process runs
the flight stack's own parts as ``flightstack run`` wires them: ``MocapIngest`` (Zenoh callback
thread -> ``call_soon_threadsafe`` -> the asyncio loop), the per-body Kalman filters, the
mocap-triggered ``MocapTicker`` at the 50 Hz setpoint rate, the MAVSDK ``Vehicle`` adapter, the
vision forwarder at ``approach.vision_hz``, the telemetry subscriptions and the MCAP flight log
with the records the mission writes (every raw sample and every estimate, every setpoint).

Each control step does the approach step's work: it reads the drone's estimate, checks the age
of the drone and weight estimates and the tracking error against 16 samples of a 20-waypoint
path (as ``Mission._health`` does), and sends a position + velocity setpoint *made from the
estimate* (so the setpoint really used the sample), through the same ``Vehicle`` call.

What is measured, per control step, all on ``time.perf_counter`` (CLOCK_MONOTONIC):

* ``arrival``: the sample the step used (``ingest.last_arrival_perf`` read with the estimate:
  the newest accepted drone sample, not necessarily the one that woke the ticker), stamped on
  the Zenoh callback thread once its bytes are copied. Time spent inside Zenoh before the
  Python callback ran (socket -> Rust -> waiting for the GIL) is *not* included: the transport
  itself is about 0.6 ms median, 2 ms p99 between two processes here (shared notes).
* ``sent``: the SET_POSITION_TARGET_LOCAL_NED datagram carrying this setpoint's position left
  the process: stamped at its ``sendto`` on the vehicle adapter's own UDP socket
  (``Vehicle._raw``, which the adapter owns on the bridge's ``udpin://`` link).
* ``mocap_to_setpoint`` = sent - arrival (the number of the last line). ``... -> loop``: until
  the step resumes after the call (what ``Mission`` records in ``latencies_ms``).
* The breakdown: hand-off (Zenoh thread -> the loop running ``_on_raw``), ingest (decode +
  Kalman), wake (ingest done -> the control step runs: listeners, the ticker, other
  callbacks queued on the loop), step (the step's own work up to the call), call (the MAVSDK
  call, including the executor hop if any).
* ``loop_lag``: a task sleeping 5 ms records how late it wakes (event-loop responsiveness).
* ``cpu_percent``: this process's CPU time over the run's wall time (100 = one core).
* ``optimiser_ms``: median solve of the velocity optimiser on a 20-waypoint approach.

Clock: by default (``--clock onboard``) the stack runs on its onboard time base, the monotonic
clock, and subscribes to no simulation clock; the bridge stamps its mocap on that clock
(``sim-px4-bridge --mocap-clock monotonic``), as a lab's mocap on the companion computer is
stamped. ``--clock sim`` runs it as a simulated mission does instead: on the bridge's clock ticks,
taking the bridge's frame messages (a frame's samples, ground truth and tick in one Zenoh message,
``flightstack.core.sim_clock.frame_key``) instead of the keys one by one.

Load: by default the machine as it is (other work shares its 2 cores: the load average is
printed); ``--hogs N`` starts N busy-looping processes for the run (one = a training job on one
core; two = both cores saturated). On the bridge's ``udpin://`` link the adapter owns the socket
and sends the stack's own setpoint frames from the loop thread (``approach.setpoint_inline``
applies only where MAVSDK owns it).

The floor, measured in the same run on the same bridge before the stack's window: a process of
its own doing the least a mocap-to-setpoint loop can do in Python (the Zenoh callback decodes the
sample, packs a SET_POSITION_TARGET_LOCAL_NED with pymavlink and ``sendto``s it, every second
sample); the stack's latency and CPU are printed as ratios to it. ``CPU by thread`` splits the
stack's CPU by thread kind (the asyncio loop, Zenoh's threads, MAVSDK's native threads, the
adapter's MAVLink receiver, the log writer, the executors).

Run: ``python benchmarks/flightstack_latency.py [--seconds 10] [--hogs N] [--clock onboard|sim]``; the
last line is ``mocap_to_setpoint_median_ms=<m> mocap_to_setpoint_p99_ms=<p> loop_lag_p99_ms=<l>
cpu_percent=<c> optimiser_ms=<o> floor_median_ms=<fm> floor_p99_ms=<fp> floor_cpu_percent=<fc>
ratio_median=<x> ratio_p99=<y> ratio_cpu=<z>``.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from flightstack.adapters.clock import BridgeClock, MonotonicClock  # noqa: E402
from flightstack.core.config import CONFIG_DIR, load_config  # noqa: E402
from flightstack.adapters.flightlog import FlightLog, NullLog  # noqa: E402
from flightstack.core.frames import enu_to_ned  # noqa: E402
from flightstack.mission.phases.health_checks import PathWindow, path_tracking_error  # noqa: E402
from flightstack.mission.tickers import MocapTicker  # noqa: E402
from flightstack.adapters.mocap_ingest import MocapIngest, VisionForwarder  # noqa: E402
from flightstack.planning.optimiser import Limits, optimise  # noqa: E402
from flightstack.planning.planner import make_plan, scripted_policy  # noqa: E402
from flightstack.adapters.vehicle import Vehicle  # noqa: E402
from sim_px4_bridge.sitl.bridge_process import BridgeProcess  # noqa: E402

STAGES = ("handoff", "ingest", "wake", "step", "call", "total", "total_loop")


def thread_cpu() -> dict[int, tuple[str, float]]:
    """CPU seconds of each thread of this process so far, by native id, with a name: Python's for
    its own threads, the kernel's for native ones (Zenoh names its threads rx-N, tx-N, app-N;
    MAVSDK's are unnamed and show as ``native``)."""
    import threading

    names = {t.native_id: t.name for t in threading.enumerate()}
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[int, tuple[str, float]] = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            comm = Path(f"/proc/self/task/{tid}/comm").read_text().strip()
            fields = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        name = names.get(int(tid)) or ("native" if comm == Path("/proc/self/comm").read_text().strip() else comm)
        out[int(tid)] = (name, (int(fields[11]) + int(fields[12])) / tick)
    return out


def cpu_by_thread(before: dict, after: dict, wall: float) -> list[tuple[str, float]]:
    """Per-thread CPU over a window (% of one core), threads of one kind summed (rx-0 + rx-1 ...)."""
    acc: dict[str, float] = {}
    for tid, (name, t) in after.items():
        kind = name.rstrip("0123456789").rstrip("-_") or name
        acc[kind] = acc.get(kind, 0.0) + (t - before.get(tid, (name, 0.0))[1]) / wall * 100.0
    return sorted(acc.items(), key=lambda kv: -kv[1])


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


class _StampedSocket:
    """The adapter's own UDP socket (``Vehicle._raw.sock``, where the adapter owns it), stamping the
    ``sendto`` of the SET_POSITION_TARGET_LOCAL_NED datagram that carries the expected position
    (float32 north, east, down at payload bytes 4..16). That is the packet leaving the process."""

    def __init__(self, sock) -> None:
        self._sock = sock
        self.want: tuple[float, float, float] | None = None
        self.sent_perf: float | None = None

    def sendto(self, data, peer):
        r = self._sock.sendto(data, peer)
        want = self.want
        if want is not None and len(data) >= 10 and data[0] == 0xFD \
                and (data[7] | (data[8] << 8) | (data[9] << 16)) == 84:
            pay = bytes(data[10:10 + data[1]]).ljust(16, b"\0")
            if struct.unpack_from("<3f", pay, 4) == want:
                self.sent_perf = time.perf_counter()
                self.want = None
        return r

    def __getattr__(self, name):
        return getattr(self._sock, name)


async def measure(cfg, br: BridgeProcess, seconds: float, log_kind: str = "flightlog", clock_kind: str = "onboard") -> dict:
    if clock_kind == "onboard":  # the monotonic clock, no simulation clock subscribed: as on the vehicle
        ingest = MocapIngest(cfg, MonotonicClock(), sim_clock=None)
    else:  # the bridge's clock ticks, as a simulated mission runs
        bridge_clock = BridgeClock()
        ingest = MocapIngest(cfg, bridge_clock, sim_clock=bridge_clock, frames=True)
    await ingest.start()
    clock = ingest.clock
    path = Path(tempfile.mkdtemp()) / "bench.mcap"
    log = FlightLog(path) if log_kind == "flightlog" else NullLog()
    vehicle = Vehicle(br.ports.mavsdk_url, clock, on_telemetry=lambda k, v: log.log("/telemetry", clock.now(), v),
)
    await vehicle.connect(10.0)
    # what the preflight does once connected: the link's attitude stream at its rate, the
    # streams the stack does not read off, and (after its checks) those only the preflight reads
    await vehicle.request_link_stream(cfg.approach.link_stream_hz, cfg.approach.link_loss_window_s)
    refused = await vehicle.stop_unread_streams()
    refused += await vehicle.stop_preflight_streams()
    if refused:
        print(f"streams left on: {refused}")
    raw = vehicle._raw  # the adapter owns the socket on the bridge's udpin:// link: stamp the datagram
    stamped = _StampedSocket(raw.sock)
    raw.sock = stamped
    fwd = VisionForwarder(ingest, vehicle, cfg.approach.vision_hz)
    fwd_task = asyncio.create_task(fwd.run())

    def log_like_mission(body, est, ok, perf) -> None:  # what Mission._on_mocap writes per sample
        now = clock.now()
        s = est.last_sample
        if s is not None:
            log.log(f"/mocap/{body}", now, {"accepted": ok, "seq": s.seq, "t_capture": s.t_capture,
                                            "position": s.position, "quat": s.quat})
        if ok:
            log.log(f"/estimate/{body}", now, est.estimate(now).as_dict())

    ingest.listeners.append(log_like_mission)
    ticker = MocapTicker(ingest, cfg.approach.setpoint_hz)
    path = make_plan(scripted_policy(cfg), cfg).trajectory
    st: dict[str, list[float]] = {k: [] for k in STAGES}
    lags: list[float] = []
    stop = asyncio.Event()

    async def lag_probe() -> None:
        while not stop.is_set():
            t0 = time.perf_counter()
            await asyncio.sleep(0.005)
            lags.append((time.perf_counter() - t0 - 0.005) * 1e3)

    probe = asyncio.create_task(lag_probe())
    await asyncio.sleep(1.0)  # warm up: filters, discovery, telemetry
    lags.clear()
    cpu0, wall0, threads0 = time.process_time(), time.perf_counter(), thread_cpu()
    steps = 0
    n_drone0 = ingest.est["drone"].accepted
    unmatched = 0
    lim = cfg.approach.mocap_timeout_s
    while time.perf_counter() - wall0 < seconds:
        await ticker.wait()
        t_step = time.perf_counter()
        now = clock.now()
        est = ingest.est["drone"]
        e = est.estimate(now)
        if e is None:
            continue
        # the sample this setpoint uses, and its trip so far
        arr = ingest.last_arrival_perf["drone"]
        pick = ingest.last_pickup_perf["drone"]
        done = ingest.last_ingested_perf["drone"]
        # the approach step's checks (Mission._health): ages, tracking error against the path
        stale = [b for b in ("drone", "weight") if ingest.est[b].age(now) > lim]
        pos = np.asarray(e.position)
        tp = (steps * 0.02) % path.duration
        err = path_tracking_error(pos, path.sample(tp)[0], PathWindow(path, tp, 0.3))
        stamped.sent_perf = None
        stamped.want = tuple(float(np.float32(x)) for x in enu_to_ned(e.position))
        t_call = time.perf_counter()
        await vehicle.set_position_velocity(e.position, (0.0, 0.0, 0.0), np.pi)
        t_back = time.perf_counter()
        sent = stamped.sent_perf
        if sent is None:  # the datagram was not seen (a MAVSDK re-send carried it, or it was dropped)
            unmatched += 1
            continue
        for k, v in (("handoff", pick - arr), ("ingest", done - pick), ("wake", t_step - done),
                     ("step", t_call - t_step), ("call", sent - t_call), ("total", sent - arr),
                     ("total_loop", t_back - arr)):
            st[k].append(v * 1e3)
        log.log("/setpoint", clock.now(), {"kind": "position_velocity", "position": e.position,
                                           "velocity": [0.0, 0.0, 0.0], "stale": stale, "tracking_error": err})
        steps += 1
    wall = time.perf_counter() - wall0
    cpu = (time.process_time() - cpu0) / wall * 100.0
    by_thread = cpu_by_thread(threads0, thread_cpu(), wall)
    mocap_hz = (ingest.est["drone"].accepted - n_drone0) / wall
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
    return {"st": {k: np.array(v) for k, v in st.items()}, "lags": np.array(lags), "cpu": cpu, "steps": steps,
            "seconds": wall, "vision": fwd.sent, "mocap_hz": mocap_hz,
            "load": os.getloadavg()[0], "unmatched": unmatched, "by_thread": by_thread}


def floor_child(endpoint: str, key: str, seconds: float, every: int) -> int:
    """The floor (``--floor-child``, a process of its own): the least a mocap-to-setpoint loop can
    do in Python. On the Zenoh callback thread itself, every ``every``-th sample of ``key``: copy
    the payload, stamp it (where the stack stamps its arrival), decode it, encode a
    SET_POSITION_TARGET_LOCAL_NED (position + velocity + yaw, as the stack's setpoint) made from it
    with pymavlink and ``sendto`` it to a local sink. No loop, no filter, no log, no MAVSDK.
    Prints one JSON line: latency median and p99 (ms), CPU (% of one core), setpoints."""
    import json
    import socket
    import threading

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mav2

    from flightstack.core.mocap_codec import decode
    from flightstack.core.zenoh_config import connect_config, open_session

    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer = sink.getsockname()
    mav = mav2.MAVLink(None, 245, 191)
    lat: list[float] = []
    state = {"n": 0, "on": False}
    lock = threading.Lock()

    def on_sample(sample) -> None:
        raw = sample.payload.to_bytes()
        t0 = time.perf_counter()
        state["n"] += 1
        if state["n"] % every:
            return
        m = decode(raw)
        n, e, d = enu_to_ned(m.position)
        msg = mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0x9C0, n, e, d, 0.0, 0.0, 0.0,
                                                       0.0, 0.0, 0.0, 0.0, 0.0)
        out.sendto(msg.pack(mav), peer)
        if state["on"]:
            with lock:
                lat.append(time.perf_counter() - t0)

    session = open_session(connect_config(endpoint))
    sub = session.declare_subscriber(key, on_sample)
    time.sleep(1.0)  # as the stack's warm-up
    state["on"] = True
    cpu0, wall0 = time.process_time(), time.perf_counter()
    time.sleep(seconds)
    cpu = (time.process_time() - cpu0) / (time.perf_counter() - wall0) * 100.0
    state["on"] = False
    sub.undeclare()
    session.close()
    a = np.array(lat) * 1e3
    print(json.dumps({"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "cpu_percent": cpu,
                      "setpoints": len(a)}))
    return 0


def measure_floor(cfg, br: BridgeProcess, seconds: float) -> dict:
    """The floor on the same bridge's sample stream, in its own process (so its CPU is its own)."""
    import json

    every = max(1, round(cfg.mocap.rate_hz / cfg.approach.setpoint_hz))
    r = subprocess.run([sys.executable, __file__, "--floor-child", br.ports.zenoh_endpoint, "--seconds", str(seconds),
                        "--floor-every", str(every), "--floor-key", cfg.mocap.drone_key],
                       capture_output=True, text=True, timeout=seconds + 60)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if r.returncode != 0 or not lines:
        raise RuntimeError(f"the floor loop failed (exit {r.returncode}): {r.stderr[-2000:]}")
    return json.loads(lines[-1])


def set_sched(how: str) -> None:
    """Raise this process's priority before any thread starts (Zenoh's, MAVSDK's and the pools'
    threads inherit it), as a companion computer would start its flight stack (``nice -n -10
    flightstack run ...``). The bridge and the hogs stay as they are. (SCHED_RR was tried: this
    machine's cgroup gives real-time threads almost no runtime, 270 ms median latency.)"""
    if how == "nice":
        os.nice(-10)


def run_once(args, base) -> dict:
    """The floor loop, then the stack's parts, against one bridge (the floor's result under the
    key ``floor``)."""
    extra = ["--no-lockstep"] + (["--mocap-clock", "monotonic"] if args.clock == "onboard" else [])
    with BridgeProcess(config=Path(args.config).resolve(), quiet=True, extra=extra) as br:
        cfg = base.replace(mocap={"zenoh_endpoint": br.ports.zenoh_endpoint})
        fl = measure_floor(cfg, br, args.seconds)
        r = asyncio.run(measure(cfg, br, args.seconds, args.log, args.clock))
        r["floor"] = fl
        return r


def report(r: dict, hz: float) -> None:
    st = r["st"]
    print(f"[the stack] control steps: {r['steps']} in {r['seconds']:.1f} s ({r['steps'] / r['seconds']:.1f} Hz, "
          f"target {hz:g}); drone mocap at {r['mocap_hz']:.1f} Hz; vision estimates sent: {r['vision']}; "
          f"load average {r['load']:.2f}")
    print(f"  'sent' = the datagram's sendto on the adapter's socket; steps whose datagram was not seen: "
          f"{r['unmatched']}")
    labels = {"handoff": "hand-off (Zenoh thread -> loop)", "ingest": "ingest (decode + Kalman)",
              "wake": "wake (ingest done -> step runs)", "step": "step's own work", "call": "setpoint call (packet out)",
              "total": "mocap -> setpoint sent", "total_loop": "mocap -> step resumes after the call"}
    for k in STAGES:
        a = st[k]
        print(f"  {labels[k]:38s} median {np.median(a):7.3f} ms  p90 {np.percentile(a, 90):7.3f}  "
              f"p99 {np.percentile(a, 99):7.3f}  max {a.max():7.3f}")
    g = r["lags"]
    print(f"  event-loop lag (5 ms sleeps): median {np.median(g):.3f} ms, p99 {np.percentile(g, 99):.3f} ms; "
          f"CPU {r['cpu']:.1f} % of one core")
    print("  CPU by thread (% of one core): " + ", ".join(f"{k} {v:.1f}" for k, v in r["by_thread"] if v >= 0.05)
          + " (MainThread: the asyncio loop; rx/tx/app: Zenoh; native: MAVSDK's; fs-mavlink-rx: the adapter's "
          "MAVLink socket; fs-log: the flight log's writer; fs-setpoint/fs-vision: the MAVSDK call executors)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--config", default=str(CONFIG_DIR / "nominal.toml"))
    ap.add_argument("--hogs", type=int, default=0, help="busy-looping processes to run alongside (0: the machine as it is)")
    ap.add_argument("--sched", choices=("normal", "nice"), default="normal",
                    help="this process's scheduling: as started, or nice -10 (root)")
    ap.add_argument("--log", choices=("flightlog", "none"), default="flightlog",
                    help="the flight log as the stack has it, or none")
    ap.add_argument("--clock", choices=("onboard", "sim"), default="onboard",
                    help="onboard: the stack on its monotonic clock, the bridge stamping mocap on it "
                         "(--mocap-clock monotonic); sim: the bridge's clock ticks, as in a simulated mission")
    ap.add_argument("--floor-child", metavar="ENDPOINT", help=argparse.SUPPRESS)
    ap.add_argument("--floor-every", type=int, default=2, help=argparse.SUPPRESS)
    ap.add_argument("--floor-key", default="mocap/drone/pose", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.floor_child:
        return floor_child(args.floor_child, args.floor_key, args.seconds, args.floor_every)
    base = load_config(args.config)
    set_sched(args.sched)
    opt = optimiser_ms(base)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.hogs)]
    try:
        print(f"load: {args.hogs} busy-loop hog process(es) added; load average before {os.getloadavg()[0]:.2f} "
              f"on {os.cpu_count()} cores (shared with other work); scheduling of this process: {args.sched}; "
              f"flight log: {args.log}; clock: {args.clock}")
        r = run_once(args, base)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    report(r, base.approach.setpoint_hz)
    print(f"optimiser (20 waypoints): {opt:.3f} ms median")
    lat, lags, fl = r["st"]["total"], r["lags"], r["floor"]
    med, p99 = float(np.median(lat)), float(np.percentile(lat, 99))
    print(f"[floor] Zenoh callback -> pymavlink encode -> sendto, its own process, the same sample stream before the "
          f"stack's run: {fl['setpoints']} setpoints, median {fl['median_ms']:.3f} ms, p99 {fl['p99_ms']:.3f} ms, "
          f"CPU {fl['cpu_percent']:.1f} %; the stack against it: median x{med / fl['median_ms']:.1f}, "
          f"p99 x{p99 / fl['p99_ms']:.1f}, CPU x{r['cpu'] / max(fl['cpu_percent'], 1e-9):.1f}")
    print(f"mocap_to_setpoint_median_ms={med:.3f} mocap_to_setpoint_p99_ms={p99:.3f} "
          f"loop_lag_p99_ms={np.percentile(lags, 99):.3f} cpu_percent={r['cpu']:.1f} optimiser_ms={opt:.3f} "
          f"floor_median_ms={fl['median_ms']:.3f} floor_p99_ms={fl['p99_ms']:.3f} floor_cpu_percent={fl['cpu_percent']:.1f} "
          f"ratio_median={med / fl['median_ms']:.2f} ratio_p99={p99 / fl['p99_ms']:.2f} "
          f"ratio_cpu={r['cpu'] / max(fl['cpu_percent'], 1e-9):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
