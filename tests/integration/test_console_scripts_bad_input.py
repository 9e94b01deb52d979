"""Every console script over bad input: one line naming the file or argument, exit 2, no traceback.

Each script is run as its entry point in ``pyproject.toml`` runs it (``module:function``, in a
subprocess, with the arguments a user would type), over the inputs a new user gets wrong: missing
files, files of the wrong type, a malformed ``--set``, values out of range, truncated logs.
"""

from __future__ import annotations

import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from flightstack.adapters.flightlog import FlightLog

REPO = Path(__file__).resolve().parents[2]
SCRIPTS = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
NOMINAL = str(REPO / "mission_configs/nominal.toml")


@pytest.fixture(scope="module")
def bad(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    files = {"text": d / "notes.onnx", "zip": d / "notes.zip", "notsb3": d / "other.zip", "cfg": d / "bad.toml",
             "notmcap": d / "notes.mcap", "cut": d / "cut.mcap", "header": d / "header.mcap"}
    files["text"].write_text("not a model")
    files["zip"].write_text("not a zip")
    with zipfile.ZipFile(files["notsb3"], "w") as z:
        z.writestr("readme.txt", "a zip, not an SB3 model")
    files["cfg"].write_text('name = "bad"\n[vehicle]\nmass_kg = -1\n')
    files["notmcap"].write_text("hello")
    whole = d / "whole.mcap"
    log = FlightLog(whole)
    for k in range(3000):
        log.log("/estimate/drone", 0.01 * k, {"position": [0.0, 0.0, 1.0], "seq": k})
    log.close()
    data = whole.read_bytes()
    files["cut"].write_bytes(data[: len(data) // 2])
    files["header"].write_bytes(data[:40])
    return files


def run(script: str, *args: str) -> subprocess.CompletedProcess:
    mod, fn = SCRIPTS[script].split(":")
    code = f"import sys; from {mod} import {fn}; sys.argv[0] = {script!r}; sys.exit({fn}())"
    return subprocess.run([sys.executable, "-c", code, *args], cwd=REPO, capture_output=True, text=True, timeout=240)


# (script, arguments, a word the line must have); {name} is a file of the fixture
CASES = [
    ("flightstack", ["run", "--config", "/nonexistent/m.toml"], "/nonexistent/m.toml"),
    ("flightstack", ["check", "--config", "{cfg}"], "mass_kg"),
    ("flightstack", ["log", "{notmcap}"], "not an MCAP flight log"),
    ("flightstack", ["log", "/nonexistent/f.mcap"], "no such file"),
    ("sim-mission", ["--config", "/nonexistent/m.toml", "--scripted"], "/nonexistent/m.toml"),
    ("sim-mission", ["--config", NOMINAL, "--policy", "{text}"], "--policy"),
    ("sim-mission", ["--config", NOMINAL, "--policy", "/nonexistent/p.onnx"], "no such file"),
    ("sim-mission-family", ["--ranges", "/nonexistent/r.toml", "--scripted"], "/nonexistent/r.toml"),
    ("sim-mission-family", ["--ranges", "{cfg}", "--scripted"], "[ranges]"),
    ("sim-mission-family", ["--ranges", str(REPO / "mission_configs/families/lab.toml"), "--policy",
                            "/nonexistent/p.onnx"], "no such file"),
    ("sim-px4-bridge", ["--config", "/nonexistent/m.toml"], "/nonexistent/m.toml"),
    ("perch-train", ["--config", "/nonexistent/m.toml"], "/nonexistent/m.toml"),
    ("perch-train", ["--set", "nonsense"], "--set"),
    ("perch-eval", ["--policy", "random", "--episodes", "0"], "--episodes"),
    ("perch-eval", ["--policy", "random", "--episodes", "-3"], "--episodes"),
    ("perch-eval", ["--policy", "/nonexistent/p.zip"], "no such file"),
    ("perch-eval", ["--policy", "{text}"], "--policy"),
    ("perch-eval", ["--policy", "{zip}"], "--policy"),
    ("perch-eval", ["--policy", "{notsb3}"], "--policy"),
    ("perch-eval", ["--policy", "random", "--config", "{cfg}"], "mass_kg"),
    ("perch-eval", ["--policy", "random", "--set", "nonsense"], "--set"),
    ("perch-eval", ["--policy", "random", "--set", "vehicle.mass_kg=abc"], "mass_kg"),
    ("perch-campaign", ["--agents", "nope"], "--agents"),
    ("perch-campaign", ["--timesteps", "0"], "--timesteps"),
    ("perch-campaign", ["--", "--set", "nonsense"], "--set"),
    ("perch-campaign", ["--", "--config", "/nonexistent/m.toml"], "/nonexistent/m.toml"),
    ("perch-sweep", ["--agent", "a=/nonexistent/a.zip", "--episodes", "1"], "/nonexistent/a.zip"),
    ("perch-sweep", ["--agent", "random", "--config", "/nonexistent/m.toml"], "/nonexistent/m.toml"),
    ("policy-export", ["/nonexistent/m.zip", "-o", "out.onnx"], "/nonexistent/m.zip"),
    ("policy-export", ["{notsb3}", "-o", "out.onnx"], "not a stable-baselines3 model"),
    ("perch-demo", ["--config", "{cfg}"], "mass_kg"),
    ("perch-replay", ["--config", "/nonexistent/m.toml"], "/nonexistent/m.toml"),
    ("perch-replay", ["--set", "nonsense"], "--set"),
    ("perch-replay", ["--flight", "no-such-flight"], "no recording matches"),
]


def test_every_console_script_is_covered():
    assert {c[0] for c in CASES} == set(SCRIPTS)


@pytest.mark.parametrize("script, args, word", CASES, ids=[f"{c[0]} {' '.join(c[1])}" for c in CASES])
def test_bad_input_is_one_line_exit_2(bad, script, args, word):
    argv = [a.format(**{k: str(v) for k, v in bad.items()}) for a in args]
    r = run(script, *argv)
    out = r.stdout + r.stderr
    assert "Traceback" not in out, out[-3000:]
    assert r.returncode == 2, (r.returncode, out[-2000:])
    assert word in out, out[-2000:]


@pytest.mark.parametrize("name", ["cut", "header"])
def test_flightstack_log_reads_what_a_crashed_flight_left(bad, name):
    r = run("flightstack", "log", str(bad[name]))
    assert "Traceback" not in r.stdout + r.stderr and r.returncode == 0, r.stderr[-2000:]
    assert "the log ends early" in r.stdout and str(bad[name]) in r.stdout
