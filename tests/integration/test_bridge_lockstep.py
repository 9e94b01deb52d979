"""Mocap over Zenoh, the lockstep handshake, and a seed's reproducibility with a CPU hog beside."""

import json
import math
import os
import queue
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

pytest.importorskip("pybullet")
os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav2  # noqa: E402

from flightstack.adapters.flightlog import read_log  # noqa: E402
from flightstack.core.frames import enu_to_ned, yaw_enu_to_ned  # noqa: E402
from flightstack.core.mocap_codec import branch_axis_of, decode  # noqa: E402
from flightstack.core.sim_clock import ack_key, decode_tick, encode_ack  # noqa: E402
from flightstack.core.zenoh_config import connect_config, open_session  # noqa: E402
from sim_px4_bridge.sitl.batch import BUNDLED_POLICY  # noqa: E402
from sim_px4_bridge.sitl.bridge_process import BridgeProcess  # noqa: E402

pytestmark = pytest.mark.integration


class ZenohClient:
    """Ticks and mocap samples in arrival order, and an ack publisher."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(connect_config(endpoint))
        self.events: "queue.Queue[tuple[str, object]]" = queue.Queue()
        # direct callbacks (on Zenoh's receiving thread, in arrival order): zenoh-python's default
        # runs each subscriber's callback on a thread of its own, which reorders samples across keys
        direct = zenoh.handlers.Callback
        self.subs = [
            self.session.declare_subscriber("sim/clock", direct(lambda s: self.events.put(("tick", decode_tick(s.payload.to_bytes()))), indirect=False)),
            self.session.declare_subscriber("mocap/*/pose", direct(lambda s: self.events.put((str(s.key_expr), decode(s.payload.to_bytes()))), indirect=False)),
        ]
        self.ack_pub = self.session.declare_publisher(ack_key("sim/clock"))

    def next_tick(self, timeout: float = 5.0, on_sample=None):
        end = time.monotonic() + timeout
        while True:
            kind, v = self.events.get(timeout=max(0.001, end - time.monotonic()))
            if kind == "tick":
                return v
            if on_sample is not None:
                on_sample(kind, v)

    def ack(self, tick, leaving=False) -> None:
        self.ack_pub.put(encode_ack(tick, leaving=leaving))

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.ack_pub.undeclare()
        self.session.close()


def test_mocap_stream_and_lockstep_handshake():
    with BridgeProcess(speed=0, extra=["--lockstep-timeout", "1.0"]) as bridge:
        z = ZenohClient(bridge.ports.zenoh_endpoint)
        try:
            samples: dict[str, list] = {}
            first = z.next_tick(on_sample=lambda k, v: samples.setdefault(k, []).append(v))
            assert not first.lockstep  # free running until someone acks
            z.ack(first)
            bridge.wait_for(r"lockstep: engaged")
            # engaged, the bridge holds at its latest tick: drain what it sent while free running
            # (a quiet gap is not proof the held tick has arrived: on a loaded machine a frame's
            # sample can come in and its tick only after the gap; wait for the tick of the newest
            # sample seen, or the first ack below would go to an older tick)
            time.sleep(0.3)
            tick = first
            newest_capture = -1.0
            drain_end = time.monotonic() + 10.0
            while True:
                try:
                    kind, v = z.events.get(timeout=0.2)
                except queue.Empty:
                    if newest_capture <= tick.t + 1e-9:
                        break
                    assert time.monotonic() < drain_end, f"no tick for the capture at {newest_capture}"
                    continue
                if kind == "tick":
                    tick = v
                elif kind == "mocap/drone/pose":
                    newest_capture = max(newest_capture, v.t_capture)
            samples.clear()
            held_start = tick
            # exactly one tick per ack, none ahead of it
            ticks = []
            per_tick: list[list[float]] = []  # drone captures that arrived before each tick
            for _ in range(60):
                z.ack(tick)
                before = len(samples.get("mocap/drone/pose", []))
                nxt = z.next_tick(on_sample=lambda k, v: samples.setdefault(k, []).append(v))
                per_tick.append([s.t_capture for s in samples.get("mocap/drone/pose", [])[before:]])
                ticks.append(nxt)
                tick = nxt
            assert ticks[0].step > held_start.step, "the first tick after the ack is not newer than the held one"
            # each frame's own capture (latency 0) arrived before its tick
            assert [len(c) for c in per_tick] == [1] * 60, [(t.step, round(t.t, 4), c) for t, c in zip(ticks, per_tick)]
            assert all(c[0] <= t.t + 1e-9 for c, t in zip(per_tick, ticks))
            deltas = {b.step - a.step for a, b in zip(ticks, ticks[1:])}
            assert deltas <= {2, 3}  # 240 Hz physics, 100 Hz frames
            assert all(t.lockstep for t in ticks)
            gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{bridge.ports.listen}", source_system=255)
            gcs.mav.heartbeat_send(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            with pytest.raises(queue.Empty):  # no ack: the bridge holds
                while True:
                    kind, v = z.events.get(timeout=0.6)
                    assert kind != "tick", f"tick {v} ran ahead of the ack"
            held_at = tick
            # held in lockstep, it still serves MAVLink on the wall clock (heartbeats, params)
            gcs.mav.param_request_read_send(1, 1, b"MPC_Z_P", -1)
            # both within 2.5 s (heartbeats are 1 Hz): waiting for one type first discards the other
            # (recv_match drops what does not match), which once missed a heartbeat in CI
            seen: set[str] = set()
            until = time.monotonic() + 2.5
            while seen != {"PARAM_VALUE", "HEARTBEAT"} and time.monotonic() < until:
                m = gcs.recv_match(type=["PARAM_VALUE", "HEARTBEAT"], blocking=True, timeout=0.2)
                if m is not None:
                    seen.add(m.get_type())
            assert seen == {"PARAM_VALUE", "HEARTBEAT"}, seen
            gcs.close()
            # the mocap of each frame arrived before its tick; captures every 10 ms
            drone = samples["mocap/drone/pose"]
            caps = [round(s.t_capture * 100) for s in drone]
            assert caps == list(range(caps[0], caps[0] + len(caps))) and len(caps) == 60
            assert all(s.t_capture <= held_at.t + 1e-9 for s in drone)
            assert drone[-1].t_capture > held_at.t - 0.0101
            assert drone[-1].position == pytest.approx((2.0, 0.0, 3.15), abs=0.005)  # on the stand, 0.5 mm noise
            weight = samples["mocap/weight/pose"][-1]
            assert weight.position[2] < 2.2 and abs(weight.position[0] - 2.0) < 0.01  # hanging below
            # timeout: reported, then free running; an ack re-engages; leaving disengages
            bridge.wait_for(r"lockstep: no ack for tick %d within 1 s" % held_at.step, 3.0)
            later = z.next_tick(on_sample=lambda k, v: samples.setdefault(k, []).append(v))
            while later.t <= held_at.t + 1.5:  # free running again: the 1 Hz branch comes by
                later = z.next_tick(on_sample=lambda k, v: samples.setdefault(k, []).append(v))
            branch = samples["mocap/branch/pose"]
            assert branch[0].position == pytest.approx((0.0, 0.0, 2.7), abs=0.005)
            assert branch_axis_of(branch[0].quat) == pytest.approx((0.0, 1.0, 0.0), abs=1e-9)
            assert all(abs(b.t_capture - round(b.t_capture)) < 1e-9 for b in branch)
            z.ack(later)
            bridge.wait_for(r"lockstep: engaged.*", 3.0)
            time.sleep(0.2)
            assert bridge.count(r"lockstep: engaged") == 2
            z.ack(later, leaving=True)
            bridge.wait_for(r"lockstep: flight stack left", 3.0)
        finally:
            z.close()


def _lockstep_flight(seed: int, hog: bool) -> dict:
    """A scripted lockstep client: vision, arm, setpoints, OFFBOARD, a diagonal move, hold.

    Everything it sends depends only on the tick's simulated time, and it acks each tick after
    sending, so the outcome must not depend on the machine's load. (The move stays clear of the
    branch and the floor: see the report on the world's contact stability.)"""
    hog_proc = None
    if hog:
        hog_proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        with BridgeProcess(speed=0, seed=seed, extra=["--wait-for-ack", "10", "--duration", "5", "--quiet"]) as bridge:
            z = ZenohClient(bridge.ports.zenoh_endpoint)
            c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{bridge.ports.listen}", source_system=255,
                                           source_component=191)
            armed = offboard = False
            try:
                latest = {}
                k = 0
                while bridge.proc.poll() is None:
                    try:
                        tick = z.next_tick(timeout=2.0, on_sample=lambda key, v: latest.__setitem__(key, v))
                    except queue.Empty:
                        continue
                    if tick.final:
                        break
                    t = tick.t
                    d = latest.get("mocap/drone/pose")
                    if d is not None and d.is_finite:
                        n, e, dn = enu_to_ned(d.position)
                        c.mav.vision_position_estimate_send(int(d.t_capture * 1e6), n, e, dn, 0.0, 0.0, 0.0)
                    if t >= 0.2 and not armed:
                        c.mav.command_long_send(1, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                        armed = True
                    if t >= 0.2 and k % 2 == 0:
                        # hold the stand, then move 0.7 m diagonally away from the branch and up
                        s = min(max(t - 2.0, 0.0) * 1.0, 0.7)
                        mv = 1.0 if 0.0 < s < 0.7 else 0.0
                        pos = (2.0 + 0.7 * s, 0.7 * s, 3.15 + 0.3 * s)
                        vel = (0.7 * mv, 0.7 * mv, 0.3 * mv)
                        c.mav.set_position_target_local_ned_send(
                            int(t * 1000), 1, 1, mav2.MAV_FRAME_LOCAL_NED, 0x9C0, *enu_to_ned(pos), *enu_to_ned(vel),
                            0, 0, 0, yaw_enu_to_ned(math.pi), 0)
                    if t >= 1.5 and not offboard:
                        c.mav.command_long_send(1, 1, mav2.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
                        offboard = True
                    k += 1
                    z.ack(tick)
                bridge.proc.wait(20)
            finally:
                z.close()
                c.close()
            bridge.stop()  # it exited by itself (--duration): this reads the rest of its output
            assert bridge.count(r"Mode OFFBOARD") == 1, "\n".join(bridge.lines)
            assert bridge.count(r"lockstep: engaged \(first ack for step 0,") == 1, "\n".join(bridge.lines)
            assert bridge.exit_report is not None, "\n".join(bridge.lines[-20:])
            return bridge.exit_report
    finally:
        if hog_proc is not None:
            hog_proc.kill()
            hog_proc.wait()


def _parse(report: dict) -> tuple[float, tuple[float, float, float], float]:
    """(t, position, wraps) from the bridge's exit report."""
    x, y, z = report["pos"]
    return report["t"], (x, y, z), report["wraps"]


def test_the_bridge_alone_is_bit_for_bit_with_a_cpu_hog():
    """The bridge's side of reproducibility, with a bare pymavlink client (clear of the branch)."""
    t1, p1, w1 = _parse(_lockstep_flight(seed=3, hog=False))
    t2, p2, w2 = _parse(_lockstep_flight(seed=3, hog=True))
    assert t1 == pytest.approx(5.0, abs=0.01) and t2 == t1
    assert p1[0] > 2.3 and p1[2] > 3.25  # it did fly
    assert math.dist(p1, p2) < 0.01 and abs(w1 - w2) < 0.01, (p1, p2, w1, w2)
    assert p1 == p2  # in fact bit for bit: same setpoints at the same simulated instants


def _perch(log_dir, seed: int, hog: bool) -> dict:
    """The nominal scripted perch (its path wraps the branch, the stack disarms on the tether), as
    a user runs it: ``sim-mission`` in lockstep, optionally beside a busy-looping CPU
    hog. Adds the world's ground truth at the disarm from the flight log: the simulated tether
    diverges a few tenths of a second after the disarm (docs/missions.md), so the bridge's exit
    position is not a physical result to compare."""
    hog_proc = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if hog else None
    try:
        r = subprocess.run([sys.executable, "-u", "-m", "sim_px4_bridge.sitl.mission", "--config",
                            "mission_configs/nominal.toml", "--scripted", "--seed", str(seed), "--speed", "0",
                            "--log-dir", str(log_dir)], cwd=Path(__file__).resolve().parents[2],
                           capture_output=True, text=True, timeout=240)
    finally:
        if hog_proc is not None:
            hog_proc.kill()
            hog_proc.wait()
    js = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    assert js, r.stdout[-2000:] + r.stderr[-2000:]
    out = json.loads(js[-1])
    # the stack perches (whether the simulated wrap then holds the drone is the world's, docs/world.md)
    assert out["disarm_time_s"] is not None and out["hanging_truth"] is not None, out["outcome"]
    truth = [rec for t, rec in read_log(out["log"]) if t == "/truth" and rec["t"] <= out["disarm_time_s"] + 1e-9]
    out["truth_at_disarm"] = truth[-1]
    return out


def test_same_seed_same_outcome_with_a_cpu_hog(tmp_path):
    """A mission's outcome is reproducible from a seed, also with a CPU hog beside it: the
    same wraps and final position within 1 cm. The flight stack runs on the lockstep clock only
    (docs/missions.md, Decisions), so the mission that wraps the branch is flown twice."""
    a = _perch(tmp_path / "alone", seed=3, hog=False)
    b = _perch(tmp_path / "hog", seed=3, hog=True)
    for o in (a, b):
        assert o["wraps_end_of_wrapping"] >= 1.0 and o["truth_at_disarm"]["wraps"] >= 1.0  # it wrapped the branch
        assert not o["diverged_before_disarm"]
    # every wall-time wait happens with simulated time held: the phases start at the same ticks
    assert a["phase_durations_s"]["preflight"] == b["phase_durations_s"]["preflight"] == 2.4
    assert abs(a["wraps_end_of_wrapping"] - b["wraps_end_of_wrapping"]) < 0.01
    assert abs(a["wraps_final"] - b["wraps_final"]) < 0.01
    assert abs(a["truth_at_disarm"]["wraps"] - b["truth_at_disarm"]["wraps"]) < 0.01
    pa, pb = a["truth_at_disarm"]["drone_pos"], b["truth_at_disarm"]["drone_pos"]
    assert math.dist(pa, pb) < 0.01, (pa, pb)
    assert math.dist(a["hang_position_m"], b["hang_position_m"]) < 0.01
    print(f"\nalone: {a['phase_durations_s']} wraps {a['wraps_end_of_wrapping']:.4f}/{a['wraps_final']:.4f} at {pa}"
          f"\nhog:   {b['phase_durations_s']} wraps {b['wraps_end_of_wrapping']:.4f}/{b['wraps_final']:.4f} at {pb}"
          f"\ndistance {math.dist(pa, pb) * 1e3:.3f} mm")


def _mission(log_dir, *extra: str) -> dict:
    """The main job (the bundled policy, open loop, seed 0) as ``sim-mission`` runs it."""
    r = subprocess.run([sys.executable, "-u", "-m", "sim_px4_bridge.sitl.mission", "--config",
                        "mission_configs/nominal.toml", "--policy", BUNDLED_POLICY, "--seed", "0", "--speed", "0",
                        "--log-dir", str(log_dir), *extra],
                       cwd=Path(__file__).resolve().parents[2], capture_output=True, text=True, timeout=240)
    js = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    assert js, r.stdout[-2000:] + r.stderr[-2000:]
    return json.loads(js[-1])


def test_a_flight_acked_by_udp_is_the_flight_acked_on_zenoh(tmp_path):
    """Acks by UDP to the port the bridge's frames name (``sim_clock`` rule 6, the default) and
    acks on ``sim/clock/ack`` (``sim-mission --zenoh-acks``: the bridge names no port) are the
    same handshake: the same mission, bit for bit (its summary, and the flight log's ground truth,
    setpoints, estimates and phases, record for record)."""
    udp = _mission(tmp_path / "udp")
    zen = _mission(tmp_path / "zenoh", "--zenoh-acks")
    assert "(first ack for step 0, t=0.000 s, by UDP)" in Path(udp["bridge_log"]).read_text()
    zenoh_log = Path(zen["bridge_log"]).read_text()
    assert "(first ack for step 0, t=0.000 s, on Zenoh)" in zenoh_log and "by UDP" not in zenoh_log
    wall = {"wall_time_s", "wall_marks_s", "log", "bridge_log"}
    assert {k: v for k, v in udp.items() if k not in wall} == {k: v for k, v in zen.items() if k not in wall}
    assert udp["outcome"] == "perched"
    topics = ("/truth", "/setpoint", "/phase", "/descent", "/estimate/drone", "/estimate/weight", "/mocap/drone")
    a = [(t, rec) for t, rec in read_log(udp["log"]) if t in topics]
    b = [(t, rec) for t, rec in read_log(zen["log"]) if t in topics]
    assert len(a) > 1000 and a == b


def test_exit_on_disarm_after_a_landed_disarm():
    with BridgeProcess(speed=1, extra=["--exit-on-disarm", "--exit-delay", "0.5", "--duration", "30"]) as bridge:
        c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{bridge.ports.listen}", source_system=255,
                                       source_component=190)
        try:
            for _ in range(20):  # vision for the arming check
                c.mav.vision_position_estimate_send(0, 0.0, 2.0, -3.15, 0.0, 0.0, 0.0)
                time.sleep(0.005)
            c.mav.command_long_send(1, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            bridge.wait_for(r"Armed", 5.0)
            c.mav.command_long_send(1, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
            bridge.wait_for(r"Disarmed by command", 5.0)
            bridge.wait_for(r"mission end: disarmed", 10.0)
            assert bridge.proc.wait(10) == 0
        finally:
            c.close()


def test_a_configured_mocap_latency_is_what_a_stack_on_the_ticks_sees():
    """15 ms of ``[mocap] latency_s``: at every tick the newest drone sample that came before it
    is 15 ms old, to one physics step (the bridge ticks at the samples' release; ticking at the
    capture, a sample released between two ticks waited for the next: 20 to 22.5 ms)."""
    latency, dt = 0.015, 1.0 / 240.0
    with BridgeProcess(config="mission_configs/latency/mocap_15ms.toml", speed=1.0, extra=["--quiet"]) as bridge:
        z = ZenohClient(bridge.ports.zenoh_endpoint)
        try:
            newest = -math.inf
            ages = []

            def on_sample(kind, v):
                nonlocal newest
                if kind == "mocap/drone/pose":
                    assert latency - 1e-9 <= v.t_publish - v.t_capture <= latency + dt + 1e-9, v
                    newest = max(newest, v.t_capture)

            while len(ages) < 150:  # about 1.5 s of frames
                tick = z.next_tick(on_sample=on_sample)
                if math.isfinite(newest):
                    ages.append(round(tick.t - newest, 6))
        finally:
            z.close()
    assert min(ages) >= latency - 1e-6 and max(ages) <= latency + dt + 1e-6, sorted(set(ages))


def test_a_bridge_that_ends_by_itself_has_written_everything_when_its_process_ends(tmp_path):
    """``python -m sim_px4_bridge.cli`` leaves without the interpreter's finalization: by then its
    exit report, final line and stats file are complete, and its exit code is the run's."""
    stats = tmp_path / "stats.json"
    b = BridgeProcess(speed=0, extra=["--duration", "0.5", "--quiet", "--stats-out", str(stats)])
    with b:
        assert b.wait(30.0) == 0
    assert b.exit_report is not None and b.exit_report["t"] == pytest.approx(0.5, abs=0.01)
    assert b.lines[-2].startswith("sim-px4-bridge: exit t=")
    assert json.loads(stats.read_text())["steps"] == b.exit_report["steps"]


def test_mocap_stamped_on_the_monotonic_clock_reads_as_onboard_mocap():
    """``--mocap-clock monotonic`` (``--no-lockstep --speed 1``): each sample is stamped on this
    machine's monotonic clock, as a lab's mocap on the companion computer is, so a stack on its
    onboard clock sees it a transport's delay old; the samples keep their 100 Hz spacing."""
    with BridgeProcess(speed=1.0, extra=["--quiet", "--no-lockstep", "--mocap-clock", "monotonic"]) as bridge:
        z = ZenohClient(bridge.ports.zenoh_endpoint)
        try:
            ages, stamps = [], []
            while len(ages) < 100:
                kind, v = z.events.get(timeout=5.0)
                if kind == "mocap/drone/pose":
                    ages.append(time.monotonic() - v.t_capture)
                    stamps.append(v.t_capture)
        finally:
            z.close()
    ages.sort()
    assert 0.0 <= ages[0] and ages[len(ages) // 2] < 0.02, ages  # on this clock, and fresh
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    assert all(abs(g - 0.01) < 1e-6 for g in gaps), gaps  # the capture grid, unchanged


def test_mocap_on_the_monotonic_clock_needs_wall_time():
    """In lockstep or at another speed, simulated time is not wall time: refused before start."""
    for extra in (["--mocap-clock", "monotonic"], ["--no-lockstep", "--speed", "2", "--mocap-clock", "monotonic"]):
        r = subprocess.run([sys.executable, "-m", "sim_px4_bridge.cli", "--config", "mission_configs/nominal.toml",
                            *extra], capture_output=True, text=True, timeout=120,
                           cwd=Path(__file__).resolve().parents[2])
        assert r.returncode == 2, r.stderr
        assert "--mocap-clock monotonic needs --no-lockstep and --speed 1" in r.stderr, r.stderr
        assert "Traceback" not in r.stderr
