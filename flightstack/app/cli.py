"""``flightstack``: run | check | plan | monitor | log | replay-mocap.

Exit codes: 0 success (``run``: only when the vehicle ended disarmed and hanging); 1 the mission
aborted or a check failed; 2 bad input (config, policy file, arguments).
The last line of ``run``, ``check`` and ``plan`` is one JSON object. A simulated mission end to
end (bridge and stack together) is ``sim-mission`` (``sim_px4_bridge.sitl.mission``).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys

from flightstack.app import commands, lab
from flightstack.app.commands import EXIT_FAIL, EXIT_INPUT
from flightstack.app.logplot import main as log_main
from flightstack.core.errors import ConfigError, PolicyError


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



def _add_allow_untrained(p: argparse.ArgumentParser, verb: str) -> None:
    p.add_argument("--allow-untrained-mission", action="store_true",
                   help=f"{verb} the policy on mission values it was not trained for (robustness studies): "
                        "each mismatch becomes a WARN line instead of a failure")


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
    _add_allow_untrained(p, "fly")
    p = sub.add_parser("check", help="the preflight checks alone")
    _add_common(p)
    _add_allow_untrained(p, "check")
    p.add_argument("--mocap-only", action="store_true",
                   help="only the config and the mocap items (no policy, no vehicle): the stream before a flight")
    p.add_argument("--mocap-wait", type=float, default=1.2, help="seconds of mocap the mocap items judge")
    p = sub.add_parser("plan", help="roll out the policy and time the path, without flying")
    p.add_argument("--config", required=True)
    p.add_argument("--policy")
    p.add_argument("--scripted", action="store_true")
    p.add_argument("--plot", metavar="FILE.png")
    _add_allow_untrained(p, "plan")
    p = sub.add_parser("log", help="summarise a flight log (MCAP); --plot writes PNGs")
    p.add_argument("log", help="flight log (.mcap)")
    p.add_argument("--plot", action="store_true", help="write the path, speed heatmap and descent PNGs")
    p.add_argument("--config", default=None, help="mission TOML for the branch (default: the log's)")
    p.add_argument("--out-dir", default=None, help="where the PNGs go (default: beside the log)")
    p.add_argument("--tracking", action="store_true",
                   help="with --config: how well the rollout's tracking model predicted the approach")
    p = sub.add_parser("monitor", help="print each body's estimated state as JSON lines")
    _add_common(p, policy=False, vehicle=False)
    p.add_argument("--hz", type=float, default=10.0)
    p.add_argument("--duration", type=float, default=0.0, help="seconds (0 = until Ctrl-C)")
    p.add_argument("--count", type=int, default=0, help="stop after this many rounds")
    p = sub.add_parser("replay-mocap", help="publish a recorded mocap stream on Zenoh at its real timing (the lab's "
                                            "mocap stand-in: run monitor or check --mocap-only against it)")
    p.add_argument("recording", help="a Vicon recording (.csv, .csv.gz) or a flight log (.mcap)")
    p.add_argument("--config", help="mission TOML: keys, topics, endpoint (default: mission_configs/lab_vicon.toml)")
    p.add_argument("--format", choices=("codec", "ros2"), help="payload (default: the config's [mocap] format)")
    p.add_argument("--ros2-keys", choices=("rmw_zenoh", "zenoh_bridge_ros2dds"),
                   help="ros2: whose key expressions (default: the config's [mocap] ros2_keys)")
    p.add_argument("--zenoh", help="listen here (loopback only; default: the config's [mocap] zenoh_endpoint)")
    p.add_argument("--speed", type=float, default=1.0, help="time scale (1: the recorded timing)")
    p.add_argument("--start", type=float, help="from this recording time (s)")
    p.add_argument("--end", type=float, help="to this recording time (s)")
    p.add_argument("--branch", help="X,Y,Z (m): the branch position, for a recording that does not track it")
    p.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a subscriber on every body's key before starting")
    p.add_argument("--loop", action="store_true", help="start over at the end, until Ctrl-C")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.cmd == "plan":
            return commands.plan(args)
        if args.cmd == "replay-mocap":
            return lab.replay_mocap(args)
        if args.cmd == "log":
            return log_main(args)
        fn = {"check": commands.check, "run": commands.run_mission, "monitor": commands.monitor}[args.cmd]
        return asyncio.run(fn(args))
    except (ConfigError, PolicyError) as exc:
        print(f"flightstack: {exc}", file=sys.stderr)
        print(json.dumps({"ok": False, "error": str(exc)}))
        return EXIT_INPUT
    except KeyboardInterrupt:
        return EXIT_FAIL


if __name__ == "__main__":
    sys.exit(main())
