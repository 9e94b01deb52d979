"""Every example in the README runs as written (as gym-pybullet-drones runs its examples in CI):
the Python block, each ``./run mission ...`` line and ``flightstack log LOG --plot`` on the log
the mission wrote. ``./run tests`` is this suite itself and ``./run setup`` is what CI ran first.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pybullet")

REPO = Path(__file__).resolve().parents[2]
README = (REPO / "README.md").read_text()
PYTHON_BLOCKS = re.findall(r"```python\n(.*?)```", README, re.S)
#: ``./run mission ...`` as the README writes it, in a code block or inline
MISSION_LINES = sorted({m.strip() for m in re.findall(r"(\./run mission(?: --?[\w.-]+(?: [^\s`\-][^\s`]*)?)*)", README)})

pytestmark = [pytest.mark.slow, pytest.mark.integration]


def test_the_readme_has_examples() -> None:
    assert PYTHON_BLOCKS and "./run mission" in MISSION_LINES


@pytest.mark.parametrize("code", PYTHON_BLOCKS, ids=lambda c: c.splitlines()[0][:40])
def test_python_example_runs(code: str) -> None:
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip(), "the example printed nothing"


@pytest.mark.parametrize("line", MISSION_LINES)
def test_mission_example_perches_and_its_log_reads(line: str, tmp_path: Path) -> None:
    env = dict(os.environ)
    env.setdefault("VENV", str(Path(sys.executable).resolve().parents[1]))  # the environment running the tests
    args = shlex.split(line) + (["--log-dir", str(tmp_path)] if len(shlex.split(line)) > 2 else [])
    r = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=600, env=env)
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert r.returncode == 0 and out["outcome"] == "perched", (line, out.get("outcome"), r.stderr[-1500:])
    assert out["hanging_truth"] is True
    log = Path(out["log"])
    if not log.is_absolute():
        log = REPO / log
    p = subprocess.run([sys.executable, "-m", "flightstack.app.cli", "log", str(log), "--plot", "--out-dir",
                        str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-1500:]
    assert list(tmp_path.glob("*.png")), "flightstack log --plot wrote no figure"
