"""perch-sweep (the sweep package): the grid, seeding, pool against Ray, and resuming after a real kill."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_px4_bridge.training.sweep import cli, runner, store
from sim_px4_bridge.training.sweep.grid import build_cells, cell_config, episode_seed, paper_percents
from sim_px4_bridge.training.sweep.schedule import run_sweep, signature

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


def test_cell_config_keeps_a_valid_discretisation():
    from sim_px4_bridge.training.env import default_config

    from flightstack.core.config import min_chain_segments

    base = default_config()  # the chain tether: every cell has the segments its tether needs on this bar
    assert base.sim.tether_model == "chain"
    assert cell_config(base, 0.05, 0.01).tether_segments == 3
    assert cell_config(base, 3.0, 0.01).tether_segments == 154  # 3 m at the nominal 52 would be refused
    assert cell_config(base, 3.0, 0.01).tether_segments == min_chain_segments(3.0, base.branch.radius_m,
                                                                              base.tether.radius_m)
    assert cell_config(base, 0.5, 0.02).tether_segments == 26
    assert cell_config(base, 0.5, 0.02).weight.mass_kg == 0.02
    mb = base.replace(sim={"tether_model": "multibody", "substeps": 8}, tether={"segments": 10, "drag_coefficient": 0.0},
                          weight={"drag_coefficient": 0.0})
    assert cell_config(mb, 0.05, 0.01).tether.segments == 6  # 8.3 mm segments >= the 8 mm diameter
    assert cell_config(mb, 0.5, 0.02).tether.segments == 10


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
    agents = {"baseline": "baseline", "random": "random"}
    cells = build_cells(1.0, 0.010, **SMALL, full=True)
    # randomised tether length and weight mass per episode: each episode's world comes from its seed
    # (the env's np_random), so a worker that seeded from its process, its order or a shared RNG
    # would fly other worlds than the serial run (the baseline's fixed start alone would not show it)
    # box actions: in 8 steps from rest an offset path barely leaves the start, and the random
    # agent's episodes would not differ enough to show whose seed flew which
    over = {"max_steps": 8, "randomise_tether": True, "randomise_mass": True, "action_mode": "box"}
    kw = dict(episodes=2, overrides=over, log=QUIET)
    pool = run_sweep(agents, cells, tmp_path / "pool", workers=2, **kw)
    run_sweep(agents, cells[::-1], tmp_path / "serial", workers=1, **kw)
    a, b = (_episodes(tmp_path / d) for d in ("pool", "serial"))
    assert len(a) == 8 and a == b  # every episode bit for bit, whatever ran it and in what order
    # the random agent's actions come from each episode's seed: no two of its episodes fly alike
    rnd = [e for k, eps in a.items() if k.startswith("random|") for e in eps]
    assert len(rnd) == 8 and len({e["return"] for e in rnd}) == 8
    eps = [e for k, v in a.items() if k.startswith("baseline|") for e in v]
    # the randomisation is live: 8 different worlds, and they change the episode (not only the record)
    assert len({(e["episode_tether_m"], e["episode_mass_kg"]) for e in eps}) == 8
    assert len({e["return"] for e in eps}) == 8
    assert len(pool) == 8 and all(r["episodes"] == 2 for r in pool)
    csv_rows = (tmp_path / "pool" / "sweep.csv").read_text().splitlines()
    assert csv_rows[0].startswith("agent,axis,tether_pct,mass_pct,tether_m,mass_kg,episodes,successes_strict,"
                              "success_ci95_lo,success_ci95_hi,successes_loose")
    assert len(csv_rows) == 1 + 8


def test_random_agent_has_its_own_stream_not_the_envs():
    """gymnasium's ``reset(seed=s)`` seeds the env from ``default_rng(s)``'s stream; the random
    agent's actions must not replay the draws that placed the start."""
    import numpy as np

    from sim_px4_bridge.training.env import PerchingEnv

    env = PerchingEnv(training_overrides={"randomise_start": True})
    try:
        seed = episode_seed("random", 1.0, 0.01, 0)
        predict, start = runner.agent_policy("random", env, seed)
        env.reset(seed=seed)
        first = predict(None)
        again, _ = runner.agent_policy("random", env, seed)
        assert start is None and np.array_equal(again(None), first)  # seeded: the same episode twice
        twin = np.random.default_rng(seed).uniform(env.action_space.low, env.action_space.high)
        assert not np.allclose(first, twin.astype(np.float32))
        assert np.all(first >= env.action_space.low) and np.all(first <= env.action_space.high)
    finally:
        env.close()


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


def test_a_fresh_sweep_runs_every_cell_again_and_keeps_the_old_records_aside(tmp_path):
    """A resume skips cells by the config's signature only, so a re-run after a code change must
    say so (``--fresh``); the records it replaces are kept, not lost."""
    cells = build_cells(1.0, 0.010, [0.0], [0.0, 100.0], full=True)
    kw = dict(episodes=1, overrides={"max_steps": 25}, workers=1)
    run_sweep({"baseline": "baseline"}, cells, tmp_path, log=QUIET, **kw)
    old = (tmp_path / "episodes.jsonl").read_text()
    logs: list[str] = []
    run_sweep({"baseline": "baseline"}, cells, tmp_path, log=logs.append, **kw)
    assert "2 already done, 0 to run" in logs[0]
    logs.clear()
    run_sweep({"baseline": "baseline"}, cells, tmp_path, log=logs.append, fresh=True, **kw)
    assert "0 already done, 2 to run" in logs[0]
    aside = list(tmp_path.glob("episodes.jsonl.*.old"))
    assert len(aside) == 1 and aside[0].read_text() == old
    assert len((tmp_path / "episodes.jsonl").read_text().splitlines()) == 2


def test_the_signature_sees_the_flight_stack_sections_an_episode_flies():
    """The env flies the stack's approach lag, wrapping hold and descent check: a change to any of
    them is another episode, so a resumed sweep must redo the cell."""
    base = signature(None, {})
    for section, key, value in (("descent", "load_test_hold_s", 2.0), ("wrapping", "target_wraps", 2.0),
                                ("approach", "tracking_lag_s", 0.2)):
        assert signature(None, {}, {section: {key: value}}) != base, key
    assert signature(None, {}, {"mavlink": {"connect_url": "udpin://127.0.0.1:14541"}}) == base


def test_torn_last_line_is_ignored(tmp_path):
    p = tmp_path / "episodes.jsonl"
    p.write_text('{"key": "a", "x": 1}\n{"key": "b", "x"')
    assert [r["key"] for r in store.read_jsonl(p)] == ["a"]


# ---- a diverged episode's record ------------------------------------------------------------------
def _diverging_env(mass_pct: float = -75.0):
    """The baseline's env in a cell whose world really diverges (measured: mass -75 %, flag at world
    step 571 of the multibody tether, with PX4's default position gains; the world model is pinned
    where the config offers a choice)."""
    from flightstack.core.config import SimConfig
    from sim_px4_bridge.training.env import PerchingEnv, default_config

    import dataclasses

    base = dataclasses.replace(default_config(), px4={"MPC_XY_VEL_I_ACC": 0.2})  # PX4's default position gains
    if "tether_model" in SimConfig.__dataclass_fields__:
        # the multibody tether at its own settings (the chain tether does not diverge)
        base = base.replace(sim={"tether_model": "multibody", "substeps": 8}, tether={"segments": 10, "drag_coefficient": 0.0},
                          weight={"drag_coefficient": 0.0}, vehicle={"body_drag_coefficient": 0.0})
    cfg = cell_config(base, 1.0, round(0.010 * (1.0 + mass_pct / 100.0), 9))
    # the baseline's own trajectory as places (box): the measured divergence is of that flight
    env = PerchingEnv(cfg, training_overrides={"randomise_start": True, "action_mode": "box"})
    return env, *runner.agent_policy("baseline", env)


def _logged(env, force_at: int | None = None) -> list:
    """Put a thin recorder (and optionally a forced divergence flag) under the world's ``step``."""
    import dataclasses

    world, log = env.world, []
    cls_step = world.step

    def step(n: int = 1):
        s = cls_step(n)
        if force_at is not None and world.steps >= force_at:
            world.diverged = True
            s = dataclasses.replace(s, diverged=True)
        log.append((world.steps, s.t, s.diverged, s.wraps, world.wrap_counter.started))
        return s

    world.step = step
    return log


def _env_wraps(env, predict, seed, start) -> tuple[float, bool, int]:
    """The env's own report of the same episode (what perch-eval records)."""
    obs, _ = env.reset(seed=seed, options={"start": start})
    n = 0
    while True:
        obs, _, te, tr, info = env.step(predict(obs))
        n += 1
        if te or tr:
            return info["wraps"], info["diverged"], n


@pytest.mark.parametrize("force_at", [None, 400], ids=["real", "forced"])
def test_diverged_episode_records_the_last_physical_wraps(force_at):
    env, predict, start = _diverging_env()
    try:
        log = _logged(env, force_at)
        rec = runner.run_episode(env, predict, 7, start)
        assert "step" in vars(env.world)  # run_episode left the world's step alone: the recorder is still there
        i = next(j for j, e in enumerate(log) if e[2])  # the first flagged world step
        n_sub = env.n_sub
        assert rec["diverged"] is True and rec["strict"] is False and rec["loose"] is False
        assert rec["env_success"] is False and rec["diverged_t"] == round(log[i][1], 6)
        assert rec["steps"] == log[i][0] // n_sub + (log[i][0] % n_sub > 0)  # the episode ended at the flag
        # the last physical value: the wrap count at the end of the last env step before the flagged one
        boundary = next(e for e in log if e[0] == (rec["steps"] - 1) * n_sub)
        assert rec["final_wraps"] == boundary[3] and rec["tether_contact"] == boundary[4]
        assert log[-1][3] == float(env.world.wrap_counter.wraps) == log[i][3]  # the flagged step ended the episode
        assert rec["final_wraps"] != log[i][3]  # not the count after the flag (real case: -1.24, the flagged step -1.14)
        # the same episode run by the env alone reports the same number (perch-eval's)
        log.clear()
        w, diverged, n = _env_wraps(env, predict, 7, start)
        assert diverged and n == rec["steps"] and w == rec["final_wraps"]
    finally:
        env.close()


# ---- --set and the model's recorded overrides ---------------------------------------------------------
def test_set_is_parsed_and_validated_as_perch_train(tmp_path, capsys):
    base = ["--agent", "baseline", "--out", str(tmp_path), "--no-plot", "--no-trajectories"]
    for sets, message in [("substeps=4", r"expected SECTION.KEY=VALUE"), ("sim.nope=1", r"\[sim\] nope: unknown key"),
                          ("sim.substeps=99", r"substeps = 99: allowed range")]:
        assert cli.main(base + ["--set", sets]) == 2  # one line, exit 2
        assert re.search(message, capsys.readouterr().err), sets
    assert not (tmp_path / "episodes.jsonl").exists()  # refused before anything ran


def test_sweep_applies_recorded_sim_sets_and_explicit_set_wins(tmp_path, random_policy, capsys):
    import shutil

    model_dir = tmp_path / "run"
    model_dir.mkdir()
    model = model_dir / "best_model.zip"
    shutil.copy(random_policy, model)
    # a [sim] value that plainly changes the flight, so the episodes show which world was flown
    (model_dir / "run.json").write_text(json.dumps({"sets": {"sim": {"gravity_mps2": 7.0}}}))
    common = ["--agent", f"pol={model}", "--episodes", "1", "--tether-pct=0", "--mass-pct=0", "--max-steps", "6",
              "--workers", "1", "--no-plot", "--no-trajectories", "--set", 'training.action_mode="box"']

    def sweep_once(name, *extra):
        assert cli.main(common + ["--out", str(tmp_path / name), *extra]) == 0
        (row,) = [json.loads(l) for l in (tmp_path / name / "episodes.jsonl").read_text().splitlines()]
        return row, capsys.readouterr().out

    rec, out = sweep_once("recorded")
    assert "recorded overrides from" in out and "sim.gravity_mps2=7.0" in out
    box = {"training": {"action_mode": "box"}}
    assert rec["sets"] == {"sim": {"gravity_mps2": 7.0}, **box}
    off, out = sweep_once("off", "--no-recorded-sets")
    assert "recorded overrides" not in out and off["sets"] == box
    won, out = sweep_once("won", "--set", "sim.gravity_mps2=9.81")
    assert "(--set wins: 9.81)" in out and won["sets"] == {"sim": {"gravity_mps2": 9.81}, **box}
    assert rec["per_episode"] != off["per_episode"]  # the recorded value really changed the world
    # --set 9.81 is the nominal value: the same world as no overrides, bit for bit, and the same signature
    assert won["per_episode"] == off["per_episode"] and won["signature"] == off["signature"] != rec["signature"]


def test_the_wilson_interval_and_its_range_rule_beside_the_papers():
    from sim_px4_bridge.training.sweep.store import promising_range, wilson_interval

    lo, hi = wilson_interval(10, 10)
    assert lo == pytest.approx(10 / (10 + 1.959964 ** 2), abs=1e-6) and hi == 1.0  # n / (n + z^2) at k = n
    assert wilson_interval(9, 10)[0] == pytest.approx(0.5958, abs=1e-4)
    assert wilson_interval(0, 10) == (0.0, pytest.approx(0.2775, abs=1e-4)) and wilson_interval(0, 0) == (0.0, 1.0)

    def row(pct: float, k: int, axis: str = "tether") -> dict:
        return {"agent": "a", "axis": "nominal" if pct == 0.0 else axis, "tether_pct": pct, "mass_pct": 0.0,
                "episodes": 10, "successes_strict": k}

    # 9 and 8 of 10 pass the paper's 80 % but not the interval rule; 10 of 10 passes both
    table = [row(-10.0, 8), row(-5.0, 10), row(0.0, 10), row(5.0, 9), row(10.0, 10)]
    paper = promising_range(table, "a", "tether", rule="paper")
    wilson = promising_range(table, "a", "tether", rule="wilson")
    assert paper["contiguous"] == [-10.0, 10.0] and paper["rule"] == "paper"
    assert wilson["contiguous"] == [-5.0, 0.0] and wilson["promising_cells"] == [-5.0, 0.0, 10.0]
    with pytest.raises(ValueError, match="rule 'median'"):
        promising_range(table, "a", "tether", rule="median")
