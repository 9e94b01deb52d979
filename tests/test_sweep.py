"""perch-sweep (sweep.py): the grid, seeding, pool against Ray, and resuming after a real kill."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_px4_bridge.training import sweep
from sim_px4_bridge.training.sweep import build_cells, episode_seed, paper_percents, run_sweep

SMALL = dict(tether_pct=[-50.0, 0.0], mass_pct=[0.0, 100.0])  # the tests' 2 x 2 grid
QUIET = lambda m: None  # noqa: E731


def test_paper_grid_and_clamping():
    p = paper_percents(300.0)
    assert p[:3] == [-100.0, -95.0, -90.0] and 100.0 in p and p[-1] == 300.0
    assert len(p) == 41 + 10  # 5 % steps to +100 %, then +20 % steps to +300 %
    cells = build_cells(1.0, 0.010, paper_percents(200.0), paper_percents(300.0))
    t = [c for c in cells if c.axis == "tether"]
    m = [c for c in cells if c.axis == "mass"]
    assert sum(c.axis == "nominal" for c in cells) == 1
    # -100 % and -95 % of 1 m both give the config's 0.05 m minimum: one cell, labelled -100 %
    assert min(c.tether_m for c in t) == 0.05 and len(t) == 45 - 1
    assert min(c.mass_kg for c in m) == 1e-5  # 0 kg is clamped to the config's minimum
    assert all(c.mass_pct == 0.0 for c in t) and all(c.tether_pct == 0.0 for c in m)
    full = build_cells(1.0, 0.010, **SMALL, full=True)
    assert [(c.tether_m, c.mass_kg) for c in full] == [(0.5, 0.01), (0.5, 0.02), (1.0, 0.01), (1.0, 0.02)]


def test_cell_config_short_tether_gets_fewer_segments():
    from sim_px4_bridge.training.env import default_config

    base = default_config()
    assert sweep.cell_config(base, 0.05, 0.01).tether.segments == 6  # 8.3 mm segments >= the 8 mm diameter
    assert sweep.cell_config(base, 0.5, 0.02).tether.segments == base.tether.segments
    assert sweep.cell_config(base, 0.5, 0.02).weight.mass_kg == 0.02


def test_episode_seed_depends_only_on_agent_cell_and_index():
    a = episode_seed("sac", 1.0, 0.01, 0)
    assert a == episode_seed("sac", 1.0, 0.01, 0)
    assert len({a, episode_seed("sac", 1.0, 0.01, 1), episode_seed("sacfd", 1.0, 0.01, 0),
                episode_seed("sac", 0.5, 0.01, 0), episode_seed("sac", 1.0, 0.02, 0)}) == 5
    assert 0 <= a < 2 ** 31


@pytest.fixture(scope="module")
def random_policy(tmp_path_factory):
    """An untrained, seeded SB3 SAC policy: deterministic, and its actions depend on the (seeded) start."""
    import torch
    from stable_baselines3 import SAC

    from sim_px4_bridge.training.env import PerchingEnv

    torch.set_num_threads(1)
    env = PerchingEnv()
    path = tmp_path_factory.mktemp("pol") / "random_sac.zip"
    SAC("MlpPolicy", env, seed=0, device="cpu", learning_starts=0, buffer_size=10,
        policy_kwargs={"net_arch": [16, 16]}).save(str(path))
    env.close()
    return str(path)


def _episodes(table_dir: Path) -> dict:
    out = {}
    for line in (table_dir / "episodes.jsonl").read_text().splitlines():
        r = json.loads(line)
        out[r["key"]] = r["per_episode"]
    return out


def test_pool_and_serial_in_reverse_order_give_identical_results(tmp_path):
    agents = {"baseline": "baseline"}
    cells = build_cells(1.0, 0.010, **SMALL, full=True)
    kw = dict(episodes=2, overrides={"max_steps": 8}, log=QUIET)
    pool = run_sweep(agents, cells, tmp_path / "pool", workers=2, **kw)
    run_sweep(agents, cells[::-1], tmp_path / "serial", workers=1, **kw)
    a, b = (_episodes(tmp_path / d) for d in ("pool", "serial"))
    assert len(a) == 4 and a == b  # every episode bit for bit, whatever ran it and in what order
    assert len(pool) == 4 and all(r["episodes"] == 2 for r in pool)
    csv_rows = (tmp_path / "pool" / "sweep.csv").read_text().splitlines()
    assert csv_rows[0].startswith("agent,axis,tether_pct,mass_pct,tether_m,mass_kg,episodes,successes_strict,successes_loose")
    assert len(csv_rows) == 1 + 4


@pytest.mark.slow  # starting Ray takes 20-100 s on the shared 2-core machine, and torch loads in every worker
def test_ray_local_gives_the_process_pool_results(tmp_path, random_policy):
    pytest.importorskip("ray")
    agents = {"baseline": "baseline", "random": random_policy}
    cells = build_cells(1.0, 0.010, **SMALL, full=True)
    kw = dict(episodes=2, overrides={"max_steps": 8}, log=QUIET)
    run_sweep(agents, cells, tmp_path / "pool", workers=2, **kw)
    run_sweep(agents, cells, tmp_path / "ray", workers=2, ray_address="local", **kw)
    a, c = (_episodes(tmp_path / d) for d in ("pool", "ray"))
    assert len(a) == 8 and a == c  # every episode bit for bit
    # the seeds really vary the episodes: the policy's episodes all start differently
    starts = [e["start"] for k, eps in a.items() if k.startswith("random|") for e in eps]
    assert len({tuple(s) for s in starts}) == len(starts) == 8


def test_resume_after_kill_does_not_redo_finished_cells(tmp_path):
    out = tmp_path / "sw"
    args = [sys.executable, "-m", "sim_px4_bridge.training.sweep", "--agent", "baseline", "--episodes", "1",
            "--tether-pct=-50,-25,0", "--mass-pct=0,100", "--full-grid", "--max-steps", "25", "--workers", "1",
            "--out", str(out), "--no-plot", "--no-trajectories"]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    jl = out / "episodes.jsonl"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if jl.exists() and len(jl.read_text().splitlines()) >= 2:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the sweep finished before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)  # a real kill, mid-sweep
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    before = _episodes(out)
    assert 2 <= len(before) < 6
    logs = []
    cells = build_cells(1.0, 0.010, [-50.0, -25.0, 0.0], [0.0, 100.0], full=True)
    run_sweep({"baseline": "baseline"}, cells, out, episodes=1, overrides={"max_steps": 25}, workers=1, log=logs.append)
    assert f"{len(before)} already done, {6 - len(before)} to run" in logs[0]
    lines = jl.read_text().splitlines()
    assert len(lines) == 6 and len({json.loads(l)["key"] for l in lines}) == 6  # nothing ran twice
    after = _episodes(out)
    assert all(after[k] == v for k, v in before.items())
    # and the resumed sweep equals one that was never interrupted
    run_sweep({"baseline": "baseline"}, cells, tmp_path / "fresh", episodes=1, overrides={"max_steps": 25}, workers=1,
              log=QUIET)
    assert _episodes(tmp_path / "fresh") == after


def test_torn_last_line_is_ignored(tmp_path):
    p = tmp_path / "episodes.jsonl"
    p.write_text('{"key": "a", "x": 1}\n{"key": "b", "x"')
    assert [r["key"] for r in sweep._read_jsonl(p)] == ["a"]
