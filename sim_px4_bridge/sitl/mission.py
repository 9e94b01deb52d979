"""``sim-mission``: one simulated perching mission, end to end, in one command.

What it does: starts ``sim-px4-bridge`` as a subprocess on free loopback ports (``--wait-for-ack``,
``--exit-on-disarm``, the given seed, speed and fault file) with the one bridge launcher
(``sim_px4_bridge.sitl.bridge_process.BridgeProcess``), imports the flight stack while the
bridge boots (this module imports none of the stack's heavy parts itself), waits for its
``ready`` report, runs ``flightstack run --lockstep`` in this process against it
(``flightstack.app.commands.run_mission`` with the arguments a user would type,
``flightstack_run_args``: the same code path as onboard, MAVSDK over UDP, mocap over Zenoh,
the bridge's clock), logs the bridge's ground truth
(``sim/truth``) into the same MCAP, reads where the vehicle ended from the bridge's ``exit``
report, then prints a summary and, last, one JSON line.

Why the bridge is a subprocess and not imported: the flight stack never imports pybullet; the
bridge is the vehicle, and killing it (a fault scenario) must look to the stack exactly like a
vehicle that vanished.

Fault files (``--faults``) are the bridge's format, read by its one parser
(``sim_px4_bridge.faults.load_faults``); the stack-side kinds (``bridge_kill``, ``sigterm``,
``policy_out_of_volume``: ``FaultSchedule.stack_side()``) are carried out here, triggered by
simulated time or by the phase the stack is in (``phase`` + ``delay_s``).

After an abort the vehicle is left to PX4 (its HOLD, or the failsafe once the vision stream
stopped with the stack) for ``TAIL_S`` *simulated* seconds, still in lockstep, and the bridge is
stopped while held at that tick: its exit report (``bridge_final``, ``sim_time_s``) is then the
same in every run of a seed, as is the flight log, which ends at the tick the stack held (not
wherever the bridge got in some seconds of wall time). After a perch the bridge exits by itself
EXIT_DELAY_S (3) simulated seconds after the disarm (``--exit-on-disarm``).

``truth_perch`` applies the perch definition the env and perch-eval use (``sim_px4_bridge.perch``:
the cord on the bar, the hull never within propeller reach of the branch and no body contact,
no fouling, over the armed flight up to the descent; and the hang) to the ground truth. It is
reported beside the outcome and printed, not yet part of the exit code: the scripted stand-in
path fouls on the seeds tried (its weight, still winding, swings through the drone as the
wrapping phase moves it to the descent entry), so the code would fail every scripted mission.

The stack's verdict is checked against the truth in every run (``verdict_against_truth``): the
JSON has ``stack_verdict``, ``truth`` (``truth_state``), ``verdict_agrees``, and ``false_perch``
(the stack disarmed and the drone does not hang) and ``missed_perch`` apart; a disagreement fails
the run (exit 1) and is named on stderr.

Exit code: 0 only on a perch (the stack's ``run`` rule: disarmed by its own decision, hanging)
that the ground truth confirms (``hanging_truth``: the drone hangs below the branch, off the
floor, EXIT_DELAY_S after the disarm); 1 an abort, a fault, or a perch that did not hold ("fell after the
disarm: ..."); 2 bad input (config, fault file, arguments, a bridge that did not start). The JSON
line's ``outcome`` is ``perched`` or the reason, prefixed by the injected fault's name when there
is one.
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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flightstack.core.config import load_config
from flightstack.core.errors import ConfigError, PolicyError
from flightstack.planning.policy import read_contract
from flightstack.mission.state_machine import Phase
from sim_px4_bridge.faults import STACK_KINDS, Fault, FaultError, load_faults
from sim_px4_bridge.perch import FLOOR_CLEARANCE_M, clearance_limit_m, hangs_from_the_branch
from sim_px4_bridge.sitl.bridge_process import BridgeNotReady, BridgeProcess

__all__ = ["run", "main", "build_parser", "SimHooks", "StackFault", "flightstack_run_args", "bridge_final",
           "STACK_KINDS", "truth_state", "truth_perch", "verdict_against_truth", "WALL_MARKS"]

#: simulated seconds the bridge runs on after an aborted mission, before it is stopped
TAIL_S = 3.0
#: simulated seconds the bridge runs on after a disarm (``--exit-delay``): longer than the stack's
#: recording after the kill (``[descent] record_after_disarm_s``), so the bridge still ticks for it
EXIT_DELAY_S = 3.0
#: the exit report's fields the summary keeps as ``bridge_final``: where the run ended, all on
#: simulated time (its ``rtf`` and ``lockstep_timeouts`` are wall-time facts: a seed's summary
#: must be the same in every run)
BRIDGE_FINAL_KEYS = ("t", "pos", "wraps", "armed", "mode", "diverged", "diverged_at", "perch")
#: the summary's ``wall_marks_s``: wall seconds from the start of ``run`` to each of these (None:
#: the run did not get there). ``bridge_ready``: its ready report; ``first_tick``: the stack's
#: first clock tick; ``preflight_end``, ``disarm``: the first tick at or after the simulated time
#: the mission's phases started (``phase_times``' ``preflight``) and the disarm (``hanging``);
#: ``mission_end``: ``flightstack run`` returned; ``bridge_exit``: the bridge process ended;
#: ``end``: the summary. Wall-time facts, like ``wall_time_s``: they differ from run to run.
WALL_MARKS = ("bridge_ready", "first_tick", "preflight_end", "disarm", "mission_end", "bridge_exit", "end")


@dataclass
class StackFault:
    """A stack-side fault of the scenario, and whether it has fired (the harness's state)."""

    fault: Fault
    fired: bool = False

    @property
    def kind(self) -> str:
        return self.fault.kind

    def name(self) -> str:
        f = self.fault
        where = f" in {f.phase} +{f.delay_s:g} s" if f.phase else f" at {f.start_s:g} s"
        return f.kind + ("" if f.kind == "policy_out_of_volume" else where)


def bridge_final(exit_report: dict[str, Any] | None) -> dict[str, Any] | None:
    """The summary's ``bridge_final`` from the bridge's exit report (None: it sent none)."""
    if exit_report is None:
        return None
    return {k: exit_report.get(k) for k in BRIDGE_FINAL_KEYS}


def flightstack_run_args(args: argparse.Namespace, bridge: BridgeProcess) -> argparse.Namespace:
    """``flightstack run``'s arguments for this mission, parsed by its own parser from the
    command line a user would type against this bridge (``--lockstep --clock sim``)."""
    from flightstack.app.cli import build_parser as flightstack_parser  # deferred: after the bridge is spawned

    argv = ["run", "--config", str(args.config), "--zenoh", bridge.ports.zenoh_endpoint,
            "--connect", bridge.ports.mavsdk_url, "--vehicle-timeout", "10", "--clock", "sim",
            "--log-dir", str(Path(args.log_dir)), "--lockstep"]
    if args.policy:
        argv += ["--policy", str(args.policy)]
    if args.scripted:
        argv.append("--scripted")
    if args.closed_loop:
        argv.append("--closed-loop")
    if args.allow_untrained_mission:
        argv.append("--allow-untrained-mission")
    return flightstack_parser().parse_args(argv)


class _OutOfVolume:
    """A policy whose waypoints from index ``k`` on are moved by ``offset`` (fault scenario)."""

    def __init__(self, policy, k: int, offset, max_steps: int) -> None:
        self.policy, self.k, self.offset, self.max_steps = policy, k, np.asarray(offset, float), max_steps
        self.contract = getattr(policy, "contract", None)

    def __call__(self, obs):
        wp = np.asarray(self.policy(obs), float)
        idx = int(round(float(obs[4]) * (self.contract.max_steps if self.contract else self.max_steps))) + 1
        return wp + self.offset if idx >= self.k else wp


class SimHooks:
    """What ``flightstack run`` calls back into in a simulated mission: truth, faults, statistics."""

    def __init__(self, cfg, faults: list[StackFault], bridge: BridgeProcess) -> None:
        self.cfg = cfg
        self.faults = faults
        self.bridge = bridge
        self.mission = None
        self.result: dict[str, Any] | None = None
        self.log_path: str | None = None
        self.last_truth: dict[str, Any] | None = None
        #: the last ground truth of the mission itself (before ``after_mission``'s tail)
        self.mission_truth: dict[str, Any] | None = None
        self.truth_diverged_at: float | None = None
        self.fault_fired: list[str] = []
        self.approach_speeds: list[float] = []
        self.descent: list[tuple[float, float, float, float]] = []  # thrust fraction, tilt, tension, clearance
        self._clock = None
        self._log = None
        self._t_pre = 0.0
        #: (simulated t, wall time.monotonic()) of each new tick the stack saw, for ``wall_marks_s``
        self.tick_walls: list[tuple[float, float]] = []

    # ---- preflight
    def wrap_policy(self, policy):
        for f in self.faults:
            if f.kind == "policy_out_of_volume":
                self.fault_fired.append(f.name())
                return _OutOfVolume(policy, int(f.fault.start_s), f.fault.offset_m, self.cfg.training.max_steps)
        return policy

    def preflight_started(self) -> None:
        pass  # the preflight's faults are timed by the bridge's ticks (``_preflight_tick``)

    def _preflight_tick(self, tick) -> None:
        """Faults timed before the mission exists (preflight phase, or by simulated time), on
        each tick before it is acked: the same simulated instant in every run (a wall-time poll
        fired them at load-dependent times)."""
        if self.mission is not None:
            return
        for f in self.faults:
            if f.fired or f.kind == "policy_out_of_volume":
                continue
            if f.fault.phase == "preflight" and tick.t >= f.fault.delay_s:
                self._fire(f)
            elif f.fault.phase is None and tick.t >= f.fault.start_s and tick.t > 0:
                self._fire(f)

    def _tick_wall(self, tick) -> None:
        if not self.tick_walls or tick.t > self.tick_walls[-1][0]:
            self.tick_walls.append((tick.t, time.monotonic()))

    def wall_at(self, t: float | None) -> float | None:
        """Wall time of the first tick the stack saw at or after simulated time ``t``."""
        if t is None:
            return None
        for t_tick, wall in self.tick_walls:
            if t_tick >= t - 1e-9:
                return wall
        return None

    def attach_ingest(self, ingest, log) -> None:
        self._clock = ingest.clock
        self._log = log
        if ingest.sim_clock is not None:
            ingest.tick_listeners.append(self._tick_wall)
            ingest.subscribe_truth(self._on_truth)
            if any(f.fault.phase == "preflight" or (f.fault.phase is None and f.kind in ("bridge_kill", "sigterm")) for f in self.faults):
                ingest.tick_listeners.append(self._preflight_tick)

    def _on_truth(self, rec: dict[str, Any]) -> None:
        # a bridge held at a tick re-sends it (and its truth) until it is acked: one record a step
        step = rec.get("step")
        if step is not None and self.last_truth is not None and step <= self.last_truth.get("step", -1):
            return
        self.last_truth = rec
        if rec.get("diverged") and self.truth_diverged_at is None:
            self.truth_diverged_at = rec["t"]
        if self._log is not None:
            self._log.log("/truth", rec["t"], rec)

    # ---- after the mission
    async def after_mission(self, ingest) -> None:
        """An abort: run the bridge ``TAIL_S`` simulated seconds on in lockstep (nothing sent,
        the vision stream already stopped), then stop it while it is held at that tick, so its
        end state does not depend on wall time. A perch, a dead bridge or no sim clock: nothing."""
        self.mission_truth = self.last_truth
        if (self.result or {}).get("outcome") == "perched" or ingest.sim_clock is None or not self.bridge.running:
            return
        clock = ingest.clock
        release = getattr(clock, "release_held_tick", None)
        start = (release() if release is not None else None) or ingest.sim_clock.last_tick
        if start is None:
            return
        t_end = start.t + TAIL_S
        reached = asyncio.Event()

        def listener(tick) -> None:
            if reached.is_set():
                return
            if tick.t >= t_end - 1e-9 or tick.final:
                reached.set()  # not acked: the bridge holds here
                return
            ingest.ack(tick)

        ingest.auto_ack = False
        ingest.tick_listeners.append(listener)
        try:
            ingest.ack(start)
            w_end = time.monotonic() + 10.0 * TAIL_S + 5.0
            while not reached.is_set() and self.bridge.running and time.monotonic() < w_end:
                try:
                    await asyncio.wait_for(reached.wait(), 0.1)
                except asyncio.TimeoutError:
                    pass
            if self.bridge.running:  # SIGTERM at the held tick (SIGKILL after 10 s)
                await asyncio.get_running_loop().run_in_executor(None, self.bridge.stop, 10.0)
        finally:
            ingest.tick_listeners.remove(listener)

    # ---- the mission's steps
    def _fire(self, f: StackFault) -> None:
        f.fired = True
        self.fault_fired.append(f.name())
        now = self._clock.now() if self._clock is not None else 0.0
        if self._log is not None:
            self._log.log("/event", now, {"event": "fault_injected", "fault": f.name()})
        print(f"[{now:9.3f}] fault injected: {f.name()}", flush=True)
        if f.kind == "bridge_kill":
            self.bridge.kill()
        elif f.kind == "sigterm":
            os.kill(os.getpid(), signal.SIGTERM)

    def on_step(self, mission) -> None:
        now = mission.clock.now()
        ph = mission.sm.phase
        for f in self.faults:
            if f.fired or f.kind == "policy_out_of_volume":
                continue
            if (f.fault.phase == ph.value and now - mission.t_phase >= f.fault.delay_s) or (f.fault.phase is None and now >= f.fault.start_s):
                self._fire(f)
        if ph is Phase.APPROACH:
            d = mission.drone_estimate()
            if d is not None:
                self.approach_speeds.append(float(np.linalg.norm(d.velocity)))
        elif ph is Phase.DESCENT and mission.last_descent is not None:
            o = mission.last_descent
            self.descent.append((o.thrust_fraction, o.tilt, o.tension_n, o.clearance_m))


def truth_state(final, armed: bool | None, cfg, on_stand: bool = False, wraps: float | None = None) -> str | None:
    """Where the ground truth left the vehicle, in words: ``on the launch stand`` (it never left
    it), ``hanging`` (disarmed, hanging from the branch), ``hanging armed`` (on the tether under
    power), ``on the floor``, ``disarmed elsewhere``, ``armed in the air``; None without a ground
    truth (a killed bridge, a diverged world). ``wraps``: the world's wrap count at the end; with
    fewer than ``[approach] tethered_wraps`` turns the tether is not round the branch, so a
    vehicle where a hanging one would be is in the air, not hanging (PX4 holding or landing it
    after an abort that never wrapped)."""
    if final is None or armed is None:
        return None
    if on_stand:
        return "on the launch stand" + (", armed" if armed else "")
    hangs = hangs_from_the_branch(final, cfg) and (wraps is None or abs(wraps) >= cfg.approach.tethered_wraps)
    if final[2] <= FLOOR_CLEARANCE_M:
        return "armed on the floor" if armed else "on the floor"
    if hangs:
        return "hanging armed" if armed else "hanging"
    return "armed in the air" if armed else "disarmed elsewhere"


def verdict_against_truth(stack_perched: bool, final, armed: bool | None, cfg, on_stand: bool = False,
                          stack_end: str | None = None, wraps: float | None = None) -> dict[str, Any]:
    """The stack's own verdict beside the ground truth. ``stack_perched``: it disarmed the vehicle
    hanging (its kill); ``stack_end``: its words for where the vehicle ended (``MissionResult``'s;
    ``hanging, disarmed by the stack`` after a tethered letdown's kill, ``hanging, disarmed by
    PX4`` after PX4's LAND without an estimate). The vehicle hangs disarmed by
    the stack's account when it perched or said so; that is compared with the truth's hang.
    ``false_perch``: the stack cut the motors in the air (its perch, or the letdown's kill) and the
    drone does not hang (the worst outcome);
    ``missed_perch``: the drone hangs disarmed and the stack did not say so (PX4 disarmed it, say).
    ``verdict_agrees`` None: no ground truth to compare with, or no verdict (``stack_blind``: the
    stack's mocap had stopped and it says it does not know where the vehicle ended)."""
    from flightstack.mission.phases.abort import UNKNOWN_NO_MOCAP  # deferred: the stack loads after the bridge is spawned

    state = truth_state(final, armed, cfg, on_stand, wraps)
    truth_perched = None if state is None else state == "hanging"
    said = stack_end or ""
    stack_hangs = stack_perched or said in ("hanging, disarmed by PX4", "hanging, disarmed by the stack")
    # the stack cut the motors in the air itself: its perch, or a tethered letdown's kill
    stack_killed = stack_perched or said == "hanging, disarmed by the stack" or said.startswith("fell after the stack's")
    # a stack whose mocap had stopped says it does not know where the vehicle is: no verdict to compare
    blind = not stack_perched and bool(stack_end) and stack_end.startswith(UNKNOWN_NO_MOCAP)
    agrees = None if truth_perched is None or blind else truth_perched == stack_hangs
    return {"stack_verdict": "perched" if stack_perched else (stack_end or "not perched") if stack_hangs else "not perched",
            "stack_end": stack_end,
            "truth": {"state": state, "perched": truth_perched},
            "verdict_agrees": agrees,
            "false_perch": bool(stack_killed and truth_perched is False),
            "missed_perch": bool(not stack_hangs and not blind and truth_perched is True),
            "stack_blind": blind}


def truth_perch(bridge_perch: dict[str, Any] | None, final, cfg) -> dict[str, Any] | None:
    """The perch definition by the ground truth: the bridge's sub-criteria of the armed flight
    (``on_bar``, ``clearance``, ``no_fouling``) and ``descends`` (the run flew its own descent:
    hanging below the branch at the exit), ``success`` all of them and ``failed`` the ones that
    are not, in words; None without the bridge's verdict."""
    if bridge_perch is None or final is None:
        return None
    v = {k: bool(bridge_perch[k]) for k in ("on_bar", "clearance", "no_fouling")}
    v["descends"] = bool(hangs_from_the_branch(final, cfg))
    words = {"on_bar": "the cord is not on the bar", "descends": "the drone does not hang below the branch",
             "clearance": (f"the hull came within {bridge_perch.get('min_hull_axis_m')} m of the branch axis "
                           f"(limit {clearance_limit_m(cfg.descent.hull_radius_m, cfg.branch.radius_m):.2f} m)"
                           + (", body contact" if bridge_perch.get("body_contact") else "")),
             "no_fouling": "the weight or the cord touched the drone"}
    failed = [words[k] for k, ok in v.items() if not ok]
    return {**v, "success": not failed, "failed": "; ".join(failed) or None,
            "min_hull_axis_m": bridge_perch.get("min_hull_axis_m")}


def _summary(cfg, out: dict[str, Any], hooks: SimHooks, bridge_exit: dict[str, Any] | None, wall: float,
             fault_names: list[str]) -> dict[str, Any]:
    pt = out.get("phase_times") or {}
    names = list(pt)
    durations = {n: round((pt[names[i + 1]] if i + 1 < len(names) else (bridge_exit or {}).get("t", pt[n])) - pt[n], 3)
                 for i, n in enumerate(names) if n not in ("hanging", "abort")}
    if "preflight" in pt:  # the checks run before the mission's clock of phases starts; the bridge starts at t = 0
        durations["preflight"] = round(pt["preflight"], 3)
    b = np.asarray(cfg.branch.position_m, float)
    mission_truth = hooks.mission_truth or hooks.last_truth  # the stack's view ended there
    truth_pos = mission_truth.get("drone_pos") if mission_truth else None
    # where the vehicle came to rest: the bridge's ground truth EXIT_DELAY_S after the disarm, unless the
    # world diverged (then that position is not physical: the stack's estimate at its end instead)
    world_diverged = bool((bridge_exit or {}).get("diverged")) or hooks.truth_diverged_at is not None
    if bridge_exit is not None and not world_diverged:
        final, final_src = bridge_exit["pos"], "ground truth at the bridge's exit"
    elif out.get("hang_position") is not None:
        final, final_src = out["hang_position"], "flight stack estimate at the end of the mission"
    else:
        final, final_src = truth_pos, "last ground truth seen by the stack"
    offset = (np.asarray(final, float) - b).round(4).tolist() if final is not None else None
    sp = hooks.approach_speeds
    de = np.asarray(hooks.descent) if hooks.descent else None
    outcome = out.get("outcome", "no result")
    exit_code = int(out.get("exit_code", 1))
    # The stack's "perched" is its own belief (on hardware it has nothing else); the simulator knows
    # where the drone came to rest, so a perch that did not hold is reported as what it was.
    hanging = None
    by_definition = truth_perch((bridge_exit or {}).get("perch"), final, cfg) \
        if final_src == "ground truth at the bridge's exit" else None
    if outcome == "perched" and final_src == "ground truth at the bridge's exit":
        hanging = hangs_from_the_branch(final, cfg)
        if not hanging:
            outcome = (f"fell after the disarm: the perch did not hold (ground truth: the drone at "
                       f"z = {final[2]:.2f} m, the branch at {b[2]:.2f} m)")
            exit_code = 1
    verdict = verdict_against_truth(out.get("outcome") == "perched", final if final_src == "ground truth at the bridge's exit" else None,
                                    (bridge_exit or {}).get("armed"), cfg, bool((hooks.last_truth or {}).get("on_stand")),
                                    out.get("stack_end"), (bridge_exit or {}).get("wraps"))
    if verdict["verdict_agrees"] is False:
        exit_code = 1
        if outcome == "perched":  # cannot be (a false perch is "fell after the disarm" above): kept for safety
            outcome = "the stack's perch disagrees with the ground truth"
    if fault_names and outcome != "perched":
        outcome = f"fault {'+'.join(fault_names)}: {outcome}"
    diverged = world_diverged
    diverged_at = (bridge_exit or {}).get("diverged_at")
    if diverged_at is None:
        diverged_at = hooks.truth_diverged_at
    disarm_t = pt.get("hanging")
    return {
        "outcome": outcome,
        "exit_code": exit_code,
        "hanging_truth": hanging,  # after a perch: does the drone hang from the branch (ground truth)
        "truth_perch": by_definition,  # the perch definition's sub-criteria by the ground truth (sim_px4_bridge.perch)
        **verdict,
        "safe_end": out.get("safe_end"),  # a tethered abort's end (the letdown, or PX4's without an estimate), or None
        "phase": out.get("phase"),
        "faults": fault_names,
        "faults_fired": hooks.fault_fired,
        "phase_durations_s": durations,
        "wraps_end_of_wrapping": out.get("wraps_end_of_wrapping"),
        "wraps_final": out.get("wraps_final"),
        "wraps_truth_final": (bridge_exit or {}).get("wraps"),
        "disarmed": bool(out.get("disarmed")) and (bridge_exit is None or not bridge_exit["armed"]),
        "disarm_time_s": disarm_t,
        "hang_offset_m": offset,  # final drone position (ground truth) minus the branch axis point
        "hang_position_m": final,
        "hang_position_source": final_src,
        "approach_mean_speed": out.get("approach_mean_speed"),
        "approach_measured_mean_speed": round(float(np.mean(sp)), 3) if sp else None,
        "approach_peak_speed": round(float(np.max(sp)), 3) if sp else None,
        "descent_thrust_fraction_range": [round(float(de[:, 0].min()), 3), round(float(de[:, 0].max()), 3)] if de is not None else None,
        "descent_tilt_deg_max": round(math.degrees(float(de[:, 1].max())), 2) if de is not None else None,
        "descent_tilt_deg_mean": round(math.degrees(float(de[:, 1].mean())), 2) if de is not None else None,
        "descent_tension_n_mean": round(float(de[:, 2].mean()), 3) if de is not None else None,
        "descent_tension_n_max": round(float(de[:, 2].max()), 3) if de is not None else None,
        "max_tracking_error_m": out.get("max_tracking_error_m"),
        "max_tracking_error_by_phase_m": out.get("max_tracking_error_by_phase_m"),
        "max_approach_setpoint_step_m": out.get("max_approach_setpoint_step_m"),
        "max_mocap_latency_s": out.get("max_mocap_latency_s"),
        "max_link_loss": out.get("max_link_loss"),
        "setpoints_unconfirmed": out.get("setpoints_unconfirmed"),
        "bridge_final": bridge_exit,
        "diverged": diverged,
        "diverged_at_s": diverged_at,
        # the stack's view ended with its last ground-truth sample (its ingest closed)
        "diverged_during_mission": bool(diverged and diverged_at is not None and mission_truth is not None
                                        and diverged_at <= mission_truth["t"] + 1e-9),
        "diverged_before_disarm": bool(diverged and diverged_at is not None and disarm_t is not None and diverged_at < disarm_t),
        "sim_time_s": (bridge_exit or {}).get("t") or (hooks.last_truth or {}).get("t"),
        "wall_time_s": round(wall, 2),
        "log": out.get("log") or hooks.log_path,
    }



def _print_summary(s: dict[str, Any]) -> None:
    print("---- simulated mission ----")
    print(f"outcome: {s['outcome']} (exit {s['exit_code']})")
    if s["faults"]:
        print(f"faults: {', '.join(s['faults'])}; fired: {', '.join(s['faults_fired']) or 'none'}")
    print("phases: " + ", ".join(f"{k} {v:.2f} s" for k, v in s["phase_durations_s"].items()))
    print(f"wraps: {s['wraps_end_of_wrapping']} at the end of wrapping, {s['wraps_final']} at the end "
          f"(ground truth {s['wraps_truth_final']})")
    planned = ("closed loop (no planned timing)" if s['approach_mean_speed'] is None
               else f"planned mean {s['approach_mean_speed']} m/s")
    print(f"approach: {planned}; measured mean {s['approach_measured_mean_speed']} m/s, "
          f"peak {s['approach_peak_speed']} m/s; max tracking error {s['max_tracking_error_m']}")
    print(f"descent: thrust {s['descent_thrust_fraction_range']} x T_hover, tilt max {s['descent_tilt_deg_max']} deg "
          f"(mean {s['descent_tilt_deg_mean']}), tension estimate mean {s['descent_tension_n_mean']} N "
          f"(max {s['descent_tension_n_max']})")
    print(f"disarmed: {s['disarmed']} at t = {s['disarm_time_s']} s; final position relative to the branch "
          f"{s['hang_offset_m']} m ({s['hang_position_source']})"
          + ("" if s["hanging_truth"] is None else f"; hanging from the branch: {s['hanging_truth']}"))
    bf = s["bridge_final"] or {}
    print(f"vehicle at the end (bridge): mode {bf.get('mode')}, armed {bf.get('armed')}; "
          f"world diverged: {s['diverged']} (at {s['diverged_at_s']} s)")
    if s["diverged_during_mission"] or s["diverged_before_disarm"]:
        print(f"WARNING: the simulated tether diverged at t = {s['diverged_at_s']} s, before the mission ended: "
              "from there on the world is not physical, and so is this outcome (docs/world.md)")
    tp = s.get("truth_perch")
    if tp is not None:
        print("perch definition (ground truth): " + ", ".join(f"{k} {'yes' if tp[k] else 'no'}" for k in
              ("on_bar", "clearance", "no_fouling", "descends")) + f"; closest hull to the branch axis {tp['min_hull_axis_m']} m")
    print(f"verdict: the stack {s['stack_verdict']}, the ground truth {s['truth']['state']}: "
          + {True: "they agree", False: "THEY DISAGREE" + (" (false perch)" if s["false_perch"] else ""),
             None: "the stack does not know where it ended (its mocap had stopped)" if s.get("stack_blind")
             else "no ground truth to compare"}[s["verdict_agrees"]])
    print(f"sim {s['sim_time_s']} s in {s['wall_time_s']} s wall; log {s['log']}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sim-mission", description="start the bridge and fly one simulated mission in lockstep")
    p.add_argument("--config", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--speed", type=float, default=0.0, help="bridge --speed (0: as fast as lockstep sustains; 1: real time)")
    p.add_argument("--faults", help="fault scenario TOML (sim_px4_bridge/faults.py; scenarios in mission_configs/faults/)")
    p.add_argument("--gui", action="store_true", help="PyBullet GUI (use with --speed 1)")
    p.add_argument("--policy", help="exported ONNX policy")
    p.add_argument("--scripted", action="store_true", help="the scripted stand-in path instead of a policy")
    p.add_argument("--log-dir", default="logs")
    p.add_argument("--timeout", type=float, default=300.0, help="wall seconds for the whole mission")
    p.add_argument("--closed-loop", action="store_true", help="fly the approach closed loop (flightstack run --closed-loop)")
    p.add_argument("--zenoh-acks", action="store_true",
                   help="the stack acks the bridge's ticks on Zenoh (sim/clock/ack), not by UDP (the bridge names no "
                        "UDP ack port): the same mission, the slower path a third-party lockstep client takes")
    p.add_argument("--allow-untrained-mission", action="store_true",
                   help="fly the policy on mission values it was not trained for (flightstack run --allow-untrained-mission)")
    return p


def _prepare_stack() -> None:
    """Import the flight stack (``flightstack run`` and everything it loads), while the bridge
    boots in its own process: also what the stack imports only when it first needs it (the MCAP
    writer, Zenoh, MAVSDK and its plugins: about 0.1 s), which would otherwise come after the
    bridge is ready, the flight log's and MAVSDK's while simulated time is held."""
    import flightstack.app.cli  # noqa: F401  (deferred: this is where the stack loads)
    import flightstack.app.commands  # noqa: F401  (deferred: as above)
    import zenoh  # noqa: F401  (the ingest's session: flightstack.core.zenoh_config imports it when it opens one)
    from flightstack.adapters import flightlog, vehicle  # deferred: as above, while the bridge boots

    flightlog.preload()
    vehicle.preload()


async def _fly(args, hooks: SimHooks) -> int:
    from flightstack.app.commands import run_mission  # deferred: loaded by _prepare_stack

    return await run_mission(args, hooks)


def _bridge_did_not_start(bridge: BridgeProcess, why: str) -> int:
    print("\n".join(bridge.lines[-20:]), file=sys.stderr)
    print(f"sim-mission: the bridge did not start ({why})", file=sys.stderr)
    bridge.stop()
    print(json.dumps({"outcome": "bridge did not start", "exit_code": 2, "bridge_log": str(bridge.log_path)}))
    return 2


def run(args) -> int:
    t0 = time.monotonic()
    if not args.policy and not args.scripted:
        print("sim-mission: give --policy FILE.onnx or --scripted", file=sys.stderr)
        return 2
    cfg = load_config(args.config)
    contract = None
    if args.policy:  # before the bridge starts: a policy file that is not one is bad input (exit 2)
        if not Path(args.policy).is_file():
            raise ConfigError(f"--policy {args.policy}: no such file")
        try:
            contract = read_contract(args.policy)
        except PolicyError as exc:
            raise ConfigError(f"--policy {args.policy}: {exc}") from None
    scenario = load_faults(args.faults) if args.faults else None
    if scenario and contract is not None and contract.action_mode == "offset" \
            and any(f.kind == "policy_out_of_volume" for f in scenario.faults):
        # the fault moves the waypoints a box policy names; a path policy names steps, and the
        # stack's step rule holds its waypoints inside the policy's box: there is nothing to move
        raise ConfigError(f"--faults {args.faults}: policy_out_of_volume moves a box policy's waypoints; "
                          f"--policy {args.policy} is a path (offset) policy, whose waypoints the step rule "
                          f"keeps inside its box: fly the scenario with a box policy or --scripted")
    faults = [StackFault(f) for f in scenario.stack_side()] if scenario else []
    fault_names = [f.kind for f in scenario.faults] if scenario else []
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    bridge = BridgeProcess(
        config=Path(args.config).resolve(), speed=args.speed, seed=args.seed,
        faults=Path(args.faults).resolve() if args.faults else None, gui=args.gui, exit_on_disarm=True,
        wait_for_ack_s=60.0, quiet=True,
        extra=["--exit-delay", f"{EXIT_DELAY_S:g}"] + (["--no-udp-acks"] if args.zenoh_acks else []),
        # the stack holds the bridge while it awaits wall-time things (MAVSDK discovery,
        # commands, the first heartbeats): a loaded machine must not make the bridge give up
        # on it and run free (that would make the outcome depend on the load)
        lockstep_timeout_s=30.0,
        log_path=log_dir / f"bridge_{time.strftime('%Y%m%d_%H%M%S')}_{os.getpid()}.log", own_session=True)
    cfg = cfg.replace(mocap={"zenoh_endpoint": bridge.ports.zenoh_endpoint})
    marks: dict[str, float | None] = dict.fromkeys(WALL_MARKS)
    bridge.spawn()  # it boots (imports, world, kernels) while this process imports the stack
    try:
        _prepare_stack()
        stack_args = flightstack_run_args(args, bridge)
        bridge.wait_ready(timeout=60.0)
    except BridgeNotReady:
        return _bridge_did_not_start(bridge, f"exit {bridge.proc.returncode if bridge.proc else None}")
    except BaseException:
        bridge.stop()
        raise
    if not bridge.running:
        return _bridge_did_not_start(bridge, f"exit {bridge.proc.returncode}")
    marks["bridge_ready"] = time.monotonic()
    hooks = SimHooks(cfg, faults, bridge)
    rc = 1  # also what the finally below sees if _fly raises
    result_seen = False
    try:
        rc = asyncio.run(asyncio.wait_for(_fly(stack_args, hooks), args.timeout))
        result_seen = True
    except asyncio.TimeoutError:
        rc = 1
    finally:
        marks["mission_end"] = time.monotonic()
        # a perch: the bridge exits EXIT_DELAY_S simulated s after the disarm (where the vehicle came to rest);
        # an abort: SimHooks.after_mission stopped it after TAIL_S simulated s (this is the
        # fallback when the mission did not get that far)
        bridge.wait(30.0 if rc == 0 else 3.0)
        bridge.stop()
        marks["bridge_exit"] = time.monotonic()
    final = bridge_final(bridge.exit_report)
    out = (hooks.result if result_seen else None) or {"outcome": f"no result within {args.timeout} s", "exit_code": 1}
    pt = out.get("phase_times") or {}
    marks["first_tick"] = hooks.tick_walls[0][1] if hooks.tick_walls else None
    marks["preflight_end"] = hooks.wall_at(pt.get("preflight"))
    marks["disarm"] = hooks.wall_at(pt.get("hanging"))
    marks["end"] = time.monotonic()
    s = _summary(cfg, out, hooks if result_seen else SimHooks(cfg, [], bridge), final, marks["end"] - t0, fault_names)
    s["wall_marks_s"] = {k: None if v is None else round(v - t0, 3) for k, v in marks.items()}
    s["bridge_log"] = str(bridge.log_path)
    s["seed"] = args.seed
    _print_summary(s)
    if s["verdict_agrees"] is False:
        print(f"sim-mission: the stack's verdict ({s['stack_verdict']}) disagrees with the ground truth "
              f"({s['truth']['state']}){': FALSE PERCH' if s['false_perch'] else ''}", file=sys.stderr, flush=True)
    print(json.dumps(s, default=float), flush=True)
    return 0 if (rc == 0 and s["outcome"] == "perched" and s["verdict_agrees"] is not False) else 1


def main(argv: list[str] | None = None) -> int:
    """``sim-mission``: the console script (exit 0 perched and hanging, 1 not, 2 bad input)."""
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except (ConfigError, FaultError) as exc:
        print(f"sim-mission: {exc}", file=sys.stderr)
        print(json.dumps({"ok": False, "error": str(exc)}))
        return 2
    except KeyboardInterrupt:
        return 1


if __name__ == "__main__":
    sys.exit(main())
