"""MAVProxy, a ground station nobody on the project wrote, against the bridge on loopback: it
connects, downloads every parameter, lists the (empty) mission, is refused ``arm throttle`` and
a switch to LAND without an estimate (PX4's answer and its whole refusal text), switches to LAND
once vision streams, and its ``link`` shows no loss.

Driven through its console on stdin, as a user types. Two things of MAVProxy's own are worked
around, not the bridge's: ``mode NAME`` passes pymavlink's PX4 mode tuple where a number is
expected ("required argument is not a float", with real PX4 too), so the mode is set with
``long DO_SET_MODE``; and its MAVLink-FTP parameter download times out (the bridge has no FTP),
after which it falls back to PARAM_REQUEST_LIST, as it does with a PX4 built without FTP.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import threading
import time

import pytest

from flightstack.core.px4_params import PX4_PARAMS
from sim_px4_bridge.sitl.bridge_process import BridgeProcess, PymavlinkVision

pytestmark = pytest.mark.integration
MAVPROXY = shutil.which("mavproxy.py")


class Console:
    """mavproxy.py with its console on pipes: ``send`` a command, ``wait_for`` a regex."""

    def __init__(self, port: int, state_dir) -> None:
        self.proc = subprocess.Popen(
            [MAVPROXY, f"--master=udpout:127.0.0.1:{port}", "--source-system=255", "--nowait",
             f"--state-basedir={state_dir}", f"--logfile={state_dir}/mav.tlog"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def send(self, command: str) -> None:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_for(self, pattern: str, timeout: float = 15.0) -> re.Match:
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < end:
            fresh = self.lines[seen:]  # a snapshot: lines the reader adds meanwhile come next round
            seen += len(fresh)
            for line in fresh:
                m = rx.search(line)
                if m:
                    return m
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never printed {pattern!r}; last lines:\n" + "\n".join(self.lines[-25:]))

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait(10)


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy is installed by ./run setup")
def test_mavproxy_connects_downloads_lists_switches_is_refused_and_loses_nothing(tmp_path):
    with BridgeProcess() as bridge:
        con = Console(bridge.ports.listen, tmp_path)
        try:
            con.wait_for(r"Detected vehicle 1:1")
            con.send("param fetch")
            n = int(con.wait_for(r"Received (\d+) parameters", 30.0).group(1))
            assert n == len(PX4_PARAMS)
            con.send("wp list")
            con.wait_for(r"Requesting 0 waypoints")
            con.send("long DO_SET_MODE 1 4 6")  # AUTO.LAND: refused without a local altitude
            con.wait_for(r"DO_SET_MODE: TEMPORARILY_REJECTED")
            con.send("arm throttle")
            con.wait_for(r"COMPONENT_ARM_DISARM: TEMPORARILY_REJECTED")
            con.wait_for(r"AP: Preflight Fail: HOLD requires a valid local position")
            text = con.wait_for(r"AP: (Arming denied: .*)").group(1)
            assert text == "Arming denied: Resolve system health failures first"  # 51 bytes: chunked, whole
            vision = PymavlinkVision(bridge.ports)  # now an estimate: the same switch is accepted
            try:
                time.sleep(1.0)
                con.send("long DO_SET_MODE 1 4 6")
                con.wait_for(r"DO_SET_MODE: ACCEPTED")
                con.wait_for(r"Mode LAND")
            finally:
                vision.close()
            con.send("link")
            m = con.wait_for(r"link 1 OK \((\d+) packets.* (\d+) lost, ([\d.]+)% loss")
            assert int(m.group(1)) > 500 and int(m.group(2)) == 0 and float(m.group(3)) == 0.0
        finally:
            con.close()
