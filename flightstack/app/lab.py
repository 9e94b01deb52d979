"""``flightstack replay-mocap RECORDING``: a real recording (or a flight log) back on Zenoh, in
place of a lab's mocap (``flightstack.adapters.mocap_replay``).

Why in the flight stack's CLI: with it, the commands a lab runs on the companion computer before
a flight (``flightstack check --mocap-only``, ``flightstack monitor``) run on real data with the
same config and the same ingest, without a lab. Light on purpose (no planner, no policy runtime):
tests start it as a process per recording.
"""

from __future__ import annotations

import json
import sys
import time

from flightstack.adapters.mocap_recording import load_recording
from flightstack.adapters.mocap_replay import ReplayPublisher, replay
from flightstack.app import commands
from flightstack.core.config import CONFIG_DIR, load_config

__all__ = ["replay_mocap", "LAB_CONFIG"]

#: the bundled config of the lab the Vicon recordings come from (its bar, ROS 2 topics)
LAB_CONFIG = CONFIG_DIR / "lab_vicon.toml"


def _branch_arg(text: str | None) -> list[float] | None:
    if text is None:
        return None
    try:
        xyz = [float(v) for v in text.split(",")]
    except ValueError:
        xyz = []
    if len(xyz) != 3:
        raise ValueError(f"--branch {text!r}: expected X,Y,Z in metres")
    return xyz


def replay_mocap(args) -> int:
    """``flightstack replay-mocap RECORDING``: returns an exit code (the JSON summary is the last line)."""
    cfg = load_config(args.config or LAB_CONFIG)
    endpoint = args.zenoh or cfg.mocap.zenoh_endpoint
    fmt = args.format or cfg.mocap.format
    try:
        rec = load_recording(args.recording, _branch_arg(args.branch)).window(args.start, args.end)
        pub = ReplayPublisher(cfg, fmt, endpoint, args.ros2_keys)
    except (OSError, ValueError) as exc:
        print(f"replay-mocap: {exc}", file=sys.stderr)
        print(json.dumps({"ok": False, "error": str(exc)}))
        return commands.EXIT_INPUT
    pub.open()
    try:
        print(json.dumps({"recording": rec.name, "format": fmt, "endpoint": endpoint, "keys": pub.keys,
                          "frames": len(rec.frames), "duration_s": round(rec.duration, 3), "speed": args.speed,
                          "branch": rec.branch_from, "notes": rec.notes}), flush=True)
        if args.wait_for_subscribers > 0:
            t0 = time.monotonic()
            while not pub.matched() and time.monotonic() - t0 < args.wait_for_subscribers:
                time.sleep(0.01)
            if not pub.matched():
                print(f"replay-mocap: no subscriber on every body's key within {args.wait_for_subscribers:g} s; "
                      "replaying anyway", file=sys.stderr, flush=True)
        n = 0
        while True:
            stats = replay(rec, pub, args.speed)
            n += 1
            if not args.loop:
                break
        time.sleep(0.2)  # the last samples leave before the session closes
        print(json.dumps({"ok": True, "loops": n, **stats.summary()}), flush=True)
        return commands.EXIT_OK
    except KeyboardInterrupt:
        return commands.EXIT_OK
    finally:
        pub.close()
