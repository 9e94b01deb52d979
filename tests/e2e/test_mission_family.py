"""``sim-mission-family`` end to end: a two-mission family flown through the full loop (bridge,
MAVSDK, flight stack, one ``sim-mission`` each, on loopback) by the bundled policy, its table and
summary."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim_px4_bridge.sitl.batch import BUNDLED_POLICY, CLASSES

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
SEED = 2


@pytest.mark.slow
def test_a_two_mission_family_flies_and_reports_each_mission(tmp_path):
    ranges = tmp_path / "near.toml"
    # the start and the branch anywhere in the lab's ranges, a little mocap latency: the approach
    # begins at the policy's own start, relative to the branch (flightstack.core.policy_frame), the
    # take-off brings it there. The tether stays nominal: this policy was trained for 1 m alone, and
    # from 1.005 m its wrap is a coin's toss (docs/missions.md, "A mission family")
    ranges.write_text('config = "mission_configs/nominal.toml"\n[ranges]\n"mocap.latency_s" = [0.0, 0.005]\n'
                      'branch_height_m = [2.0, 3.5]\nstart_distance_m = [1.5, 2.5]\nstart_bearing_deg = [-30.0, 30.0]\n')
    out, logs = tmp_path / "out", tmp_path / "logs"
    # seed 2: these ranges with `--missions 10 --seed 0` perch 8 of 10 with the bundled policy, and
    # that draw's first two are the two whose cord slides in the descent (the tethered letdown ends them)
    r = subprocess.run([sys.executable, "-m", "sim_px4_bridge.sitl.family", "--ranges", str(ranges), "--missions", "2",
                        "--seed", str(SEED), "--policy", BUNDLED_POLICY, "--allow-untrained-mission", "--out", str(out),
                        "--log-dir", str(logs)],
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["missions"] == 2 and len(s["rows"]) == 2 and "--log-dir" not in s["command"]
    assert s["FALSE PERCH"] == 0 and s["unsafe"] == 0
    for k, row in enumerate(s["rows"]):
        assert row["class"] in CLASSES and row["seed"] == SEED + k
        assert -30.0 <= row["values"]["start_bearing_deg"] <= 30.0 and 0.0 <= row["values"]["mocap.latency_s"] <= 0.005
        # each mission flew the drawn config: the copy in its log folder holds the drawn latency
        flown = (logs / f"mission_{k:03d}" / "mission.toml").read_text()
        assert f"latency_s = {row['values']['mocap.latency_s']}" in flown
    # near nominal the bundled policy, open loop as the main job flies it, perches and hangs
    assert s["hanging_truth"] >= 1 and s["perched"] >= 1, s["why_not_perched"]
    # the approach's setpoints, as each mission's flight log has them: a path, at most 0.2 m a step
    steps = [row["max_approach_setpoint_step_m"] for row in s["rows"]]
    assert all(x is not None and 0.0 < x <= 0.2 for x in steps) and s["max_approach_setpoint_step_m"] == max(steps)
    # the perch definition counted apart from the stack's perch: every perched row that fails it is named
    assert s["perched_by_definition"] == sum(row["class"] == "perched" and row["by_definition"] is True for row in s["rows"])
    assert len(s["perched_off_definition"]) == s["perched"] - s["perched_by_definition"]
    table = (out / "table.md").read_text()
    last = r.stdout.strip().splitlines()[-1]
    assert table.count("\n| ") >= 3 and last.startswith("missions=2 perched=")
    assert last.endswith(f"perched_by_definition={s['perched_by_definition']}")
