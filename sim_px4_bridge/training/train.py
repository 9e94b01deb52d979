"""``perch-train``: SAC and the paper's three SACfD agents on ``PerchingEnv``, one command.

Agents (paper): ``sac`` (no demonstrations), ``sacfd_A`` (the two optimal flights),
``sacfd_AA-`` (optimal + the three sub-optimal), ``sacfd_AA-F`` (all six): ``agents.py``'s table;
the flights' labels: ``demos.py``.

Every run writes into ``--out`` (default ``runs/<agent>_s<seed>``):
``run.json`` (exact command, seed, hyper-parameters, the whole mission config, versions, git
commit: ``provenance.py``), ``monitor.csv`` (SB3 Monitor of the training env), ``tb/`` (TensorBoard),
``evaluations.npz`` and ``best_model.zip`` (SB3 EvalCallback on a separate, separately seeded env,
deterministic actions, keeps the best policy), ``checkpoints/`` and ``final_model.zip``.

Training uses random starts on the arc (``randomise_start``) unless ``--nominal-start``; the
evaluation env draws its own starts the same way, re-seeded with ``10_000 + seed`` before every
evaluation, so each evaluation flies the same starts and the curve compares policies, not luck.
Besides SB3's reward-best ``best_model.zip`` the run keeps ``best_success_model.zip``: the policy
with the highest evaluation success rate (ties: the higher mean reward), the issue's measure.

``--set SECTION.KEY=VALUE`` (repeatable) changes any mission-config value for this run (TOML
syntax for the value), e.g. ``--set sim.tether_max_joint_rate_radps=60``, the world's tether
joint-rate clamp that this env needs (env.py's docstring); the effective config goes into
``run.json``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from flightstack.core.cli_errors import run_cli
from flightstack.core.config import to_dict
from flightstack.core.overrides import mission_config, parse_sets
from sim_px4_bridge.training.agents import AGENTS, DEFAULT_AGENT
from sim_px4_bridge.training.anchor import PolicyAnchor
from sim_px4_bridge.training.demo_bc import DemoCloning
from sim_px4_bridge.training.callbacks import SuccessEnv, SuccessEvalCallback, WallClockStop
from sim_px4_bridge.training.demos import DEMO_TIME_SCALE, build_demos
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.provenance import command_line, utc_now, versions, write_run_record
from sim_px4_bridge.training.sacfd import SACfD, DualReplayBuffer, demos_to_buffer_dict

__all__ = ["Hyper", "add_hyper_arguments", "hyper_from_args", "make_env_fn", "demo_overrides", "build_model",
           "untrained_sac",
           "init_from", "anchor_if_asked", "main"]


@dataclass
class Hyper:
    """SAC / SACfD hyper-parameters (recorded in run.json)."""

    learning_rate: float = 3e-4
    buffer_size: int = 300_000
    batch_size: int = 256
    gamma: float = 0.98
    tau: float = 0.005
    learning_starts: int = 1000
    train_freq: int = 1
    gradient_steps: int = 1
    net_arch: tuple[int, ...] = (128, 128)  # 256x256 trains at half the speed on this machine
    n_critics: int = 2  # SB3's clipped double-Q takes the minimum over this many critics
    n_steps: int = 1  # n-step returns in the critics' targets (SB3's NStepReplayBuffer; 1: one-step TD)
    ent_coef: str = "auto"  # SB3: "auto" (learnt, from 1.0), "auto_X" (learnt, from X) or a fixed number
    lam: float = 2.0  # SACfD: N_o = floor(N / lambda) online per batch
    pretrain_steps: int = 3000  # SACfD: gradient steps on the demonstrations before interacting
    demo_copies: int = 1  # demonstrations replayed this many times (identical: 1 is enough)
    anchor_weight: float = 0.0  # > 0: pull the actor back towards the policy learning starts from (anchor.py)
    demo_bc_weight: float = 0.0  # > 0, SACfD: the Q-filtered cloning term on the demonstrations (demo_bc.py)
    # the 3 s episode is the task (its progress is in the observation): its time limit ends the
    # return, no bootstrap from a state with progress 1, which no transition ever starts from
    finite_horizon: bool = False
    demo_time_scale: float = DEMO_TIME_SCALE  # SACfD: the recorded paths flown this much faster (demos)


def make_env_fn(config: Any, overrides: dict[str, Any], seed: int, monitor_file: str | None = None):
    """A picklable env factory (SubprocVecEnv needs one)."""

    def _make():
        env = PerchingEnv(config, training_overrides=overrides)
        env.reset(seed=seed)
        env.action_space.seed(seed)
        return Monitor(env, filename=monitor_file, info_keywords=("success", "wraps"))

    return _make


def add_hyper_arguments(ap: argparse.ArgumentParser) -> None:
    """One option per ``Hyper`` field (``--learning-rate``, ``--net-arch 128 128``, ...): perch-train's,
    and any benchmark's that trains with other hyper-parameters."""
    for f, v in asdict(Hyper()).items():
        if isinstance(v, bool):
            ap.add_argument("--" + f.replace("_", "-"), action=argparse.BooleanOptionalAction, default=v)
        elif isinstance(v, tuple):
            ap.add_argument("--" + f.replace("_", "-"), type=int, nargs="+", default=list(v))
        else:
            ap.add_argument("--" + f.replace("_", "-"), type=type(v), default=v)


def hyper_from_args(a: argparse.Namespace) -> Hyper:
    """The ``Hyper`` of parsed ``add_hyper_arguments`` options; a bad ``--ent-coef`` or
    ``--n-steps`` fails here, before a run folder is made."""
    hyper = Hyper(**{f: (tuple(getattr(a, f)) if isinstance(v, tuple) else getattr(a, f))
                     for f, v in asdict(Hyper()).items()})
    _ent_coef(hyper.ent_coef)
    if hyper.n_steps < 1:
        raise SystemExit(f"perch-train: --n-steps {hyper.n_steps}: n-step returns need n >= 1 (1: one-step TD)")
    if not (math.isfinite(hyper.anchor_weight) and hyper.anchor_weight >= 0.0):
        raise SystemExit(f"perch-train: --anchor-weight {hyper.anchor_weight}: must be a finite number >= 0 (0: no anchor)")
    if not (math.isfinite(hyper.demo_bc_weight) and hyper.demo_bc_weight >= 0.0):
        raise SystemExit(f"perch-train: --demo-bc-weight {hyper.demo_bc_weight}: must be a finite number >= 0 "
                         "(0: no cloning term)")
    return hyper


def _ent_coef(text: str) -> str | float:
    """SB3's ent_coef from the command line: "auto", "auto_X", or a fixed positive number."""
    try:
        v = float(text)
    except ValueError:
        head, sep, init = text.partition("_")
        if head == "auto" and (not sep or _positive(init)):
            return text
        raise SystemExit(f"perch-train: --ent-coef {text!r}: expected auto, auto_X or a number > 0") from None
    if v <= 0.0:
        raise SystemExit(f"perch-train: --ent-coef {text!r}: a fixed coefficient must be > 0")
    return v


def _positive(text: str) -> bool:
    try:
        return float(text) > 0.0
    except ValueError:
        return False


WORLD_RANDOMISATION = ("randomise_tether", "randomise_mass", "randomise_branch_radius")


def demo_overrides(overrides: dict[str, Any]) -> dict[str, Any]:
    """The env overrides the demonstrations are replayed under: the run's, but in the nominal
    world. The recorded flights carried the nominal tether and weight round the nominal bar; a
    randomised env would replay every one of them with the tether its seed draws (1.46 m and
    11.5 g for a uniform tether 0.5-2x, mass 0.1-4x)."""
    return {**overrides, **{k: False for k in WORLD_RANDOMISATION}}


def build_model(agent: str, env: Any, hyper: Hyper, seed: int, tb_dir: str | None, config: str | None,
                overrides: dict[str, Any], verbose: int = 0):
    """The SB3 model for an agent: plain SAC, or SACfD with a dual buffer of its demonstration sets."""
    torch.set_num_threads(1)
    kw = dict(learning_rate=hyper.learning_rate, buffer_size=hyper.buffer_size, batch_size=hyper.batch_size,
              gamma=hyper.gamma, tau=hyper.tau, learning_starts=hyper.learning_starts, train_freq=hyper.train_freq,
              gradient_steps=hyper.gradient_steps, ent_coef=_ent_coef(hyper.ent_coef),
              policy_kwargs={"net_arch": list(hyper.net_arch), "n_critics": hyper.n_critics},
              tensorboard_log=tb_dir, seed=seed, verbose=verbose, device="cpu")
    sets = AGENTS[agent].demo_sets
    timeouts = not hyper.finite_horizon  # SB3's: bootstrap past the time limit
    info: dict[str, Any] = {"demo_sets": list(sets)}
    if sets:
        denv = PerchingEnv(config, training_overrides=demo_overrides(overrides))
        demo = build_demos(sets, env=denv, time_scale=hyper.demo_time_scale)
        denv.close()
        off = demos_to_buffer_dict(demo)
        if hyper.demo_copies > 1:
            off = {k: np.concatenate([v] * hyper.demo_copies) for k, v in off.items()}
        info["demo_flights"] = demo.flights
        info["demo_transitions"] = len(demo)
        model = SACfD("MlpPolicy", env, replay_buffer_class=DualReplayBuffer,
                      replay_buffer_kwargs={"offline": off, "lam": hyper.lam, "n_steps": hyper.n_steps,
                                            "gamma": hyper.gamma, "handle_timeout_termination": timeouts}, **kw)
    else:  # SACfD without demonstrations is SB3's SAC
        model = SACfD("MlpPolicy", env, n_steps=hyper.n_steps,
                      replay_buffer_kwargs={"handle_timeout_termination": timeouts}, **kw)
    return model, info



def untrained_sac(cfg: Any, seed: int) -> Any:
    """perch-train's plain SAC for ``seed`` before any update, as a deterministic policy: the
    reference a short run must beat (its actor starts near one waypoint beside the bar)."""
    venv = DummyVecEnv([lambda: PerchingEnv(cfg)])
    model, _ = build_model("sac", venv, Hyper(buffer_size=1000), seed, None, cfg, {})
    venv.close()
    return lambda o: model.predict(o, deterministic=True)[0]

def init_from(model: Any, path: Path) -> dict[str, str]:
    """Copy a trained SAC model's networks (actor, critics, target critics) and its entropy
    coefficient into ``model``; the replay buffers and optimiser states start fresh.

    Why the entropy coefficient too: SB3 keeps it outside the policy's state dict, and a fresh
    one (1.0) makes the first updates undo the policy being fine-tuned."""
    if not path.is_file():
        raise SystemExit(f"perch-train: --init-from {path}: no such model file")
    try:
        src = SAC.load(str(path), device="cpu")
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the user's input error
        raise SystemExit(f"perch-train: --init-from {path}: not an SB3 SAC model ({type(exc).__name__}: {exc})")
    try:
        model.policy.load_state_dict(src.policy.state_dict())
    except RuntimeError as exc:
        raise SystemExit(f"perch-train: --init-from {path}: its networks do not fit this run's ({exc})") from None
    if getattr(src, "log_ent_coef", None) is not None and getattr(model, "log_ent_coef", None) is not None:
        model.log_ent_coef.data.copy_(src.log_ent_coef.data)
    return {"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}


def anchor_if_asked(model: Any, hyper: Hyper):
    """``--anchor-weight`` > 0: a ``PolicyAnchor`` to the model's actor as it is now (call it after
    ``init_from`` and pre-training: the reference is the policy the online phase starts from)."""
    if hyper.anchor_weight <= 0.0:
        return None
    return PolicyAnchor(model, hyper.anchor_weight)


def _main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(prog="perch-train", description=__doc__.split("\n")[0])
    ap.add_argument("--agent", choices=sorted(AGENTS), default=DEFAULT_AGENT)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", default=None, help="mission TOML (default mission_configs/nominal.toml)")
    ap.add_argument("--timesteps", type=int, default=100_000)
    ap.add_argument("--out", default=None)
    ap.add_argument("--n-envs", type=int, default=1, help=">1: SubprocVecEnv")
    ap.add_argument("--eval-freq", type=int, default=5000, help="timesteps between evaluations")
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--checkpoint-freq", type=int, default=25_000)
    ap.add_argument("--nominal-start", action="store_true", help="train from the nominal start only")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--max-minutes", type=float, default=0.0,
                    help="stop learning after this many wall-clock minutes (0: run all timesteps); "
                         "the timestep reached goes into run.json")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="change a mission-config value (repeatable), e.g. sim.tether_max_joint_rate_radps=60")
    ap.add_argument("--init-from", metavar="MODEL.zip",
                    help="start from a trained SB3 SAC model's networks and entropy coefficient (fine-tuning, "
                         "e.g. a nominal agent trained on under randomisation); its path and sha256 go into run.json")
    add_hyper_arguments(ap)
    a = ap.parse_args(argv)
    hyper = hyper_from_args(a)
    if hyper.demo_bc_weight > 0.0 and not AGENTS[a.agent].demo_sets:
        raise SystemExit(f"perch-train: --demo-bc-weight {hyper.demo_bc_weight}: agent {a.agent} has no demonstrations")

    out = Path(a.out or f"runs/{a.agent}_s{a.seed}")
    out.mkdir(parents=True, exist_ok=True)
    overrides: dict[str, Any] = {"randomise_start": not a.nominal_start}
    sets = parse_sets(a.set)
    cfg = mission_config(a.config, sets, overrides)
    run = {"command": command_line("perch-train", argv), "argv": argv, "cwd": os.getcwd(),
           "agent": a.agent, "seed": a.seed, "timesteps": a.timesteps, "config_path": a.config or "mission_configs/nominal.toml",
           "training_overrides": overrides, "sets": sets, "hyper": asdict(hyper), "n_envs": a.n_envs, "eval_freq": a.eval_freq,
           "eval_episodes": a.eval_episodes, "versions": versions(), "config": to_dict(cfg),
           "started_utc": utc_now()}

    fns = [make_env_fn(cfg, overrides, a.seed * 1000 + i, str(out / f"monitor_{i}" if a.n_envs > 1 else out / "monitor"))
           for i in range(a.n_envs)]
    venv = SubprocVecEnv(fns) if a.n_envs > 1 else DummyVecEnv(fns)
    # validation by the whole perch definition, the descent flown (training itself skips it for speed)
    eval_env = DummyVecEnv([lambda: Monitor(SuccessEnv(PerchingEnv(cfg, training_overrides={"check_descent": True})))])
    eval_env.seed(10_000 + a.seed)
    model, info = build_model(a.agent, venv, hyper, a.seed, str(out / "tb"), cfg, overrides)
    run.update(info)
    if a.init_from:
        run["init_from"] = init_from(model, Path(a.init_from))
    write_run_record(out, run)

    t0 = time.time()
    pretrains = bool(AGENTS[a.agent].demo_sets) and hyper.pretrain_steps > 0  # SACfD pre-trains on its demonstrations
    if pretrains:
        model.pretrain(hyper.pretrain_steps, logger=configure(None, [""]))
    run["pretrain_s"] = time.time() - t0
    anchor = anchor_if_asked(model, hyper)
    if anchor is not None:
        parts = (["init_from"] if a.init_from else []) + (["pretrained"] if pretrains else [])
        run["anchor_reference"] = "+".join(parts) or "initial"  # e.g. init_from+pretrained: M, then pre-trained
    cloning = DemoCloning(model, hyper.demo_bc_weight) if hyper.demo_bc_weight > 0.0 else None  # after the pre-training
    eval_cb = SuccessEvalCallback(eval_env, eval_seed=10_000 + a.seed, best_model_save_path=str(out),
                                  log_path=str(out), eval_freq=max(1, a.eval_freq // a.n_envs),
                                  n_eval_episodes=a.eval_episodes, deterministic=True, verbose=1)
    ckpt = CheckpointCallback(save_freq=max(1, a.checkpoint_freq // a.n_envs), save_path=str(out / "checkpoints"),
                              name_prefix="model")
    # evaluate the pre-trained policy at step 0 too (the learning curve's first point)
    eval_cb.init_callback(model)
    cbs = [eval_cb, ckpt]
    if a.max_minutes > 0:
        cbs.append(WallClockStop(a.max_minutes * 60.0))
    model.learn(total_timesteps=a.timesteps, callback=CallbackList(cbs), progress_bar=not a.no_progress,
                tb_log_name=a.agent, reset_num_timesteps=True)
    model.save(out / "final_model")
    run["train_s"] = time.time() - t0
    run["timesteps_reached"] = int(model.num_timesteps)
    run["best_mean_reward"] = float(eval_cb.best_mean_reward)
    run["best_success_rate"] = float(eval_cb.best_success[0])
    run["best_success_timestep"] = int(eval_cb.best_success_timestep)
    if cloning is not None:
        run["demo_bc_steps"] = cloning.steps
        run["demo_bc_last_kept"] = cloning.last_kept
    if anchor is not None:
        run["anchor_steps"] = anchor.steps
        run["anchor_last_deviation"] = anchor.last_deviation
    run["finished_utc"] = utc_now()
    write_run_record(out, run)
    venv.close()
    eval_env.close()
    print(json.dumps({"out": str(out), "train_s": round(run["train_s"], 1), "best_mean_reward": run["best_mean_reward"],
                      "best_success_rate": run["best_success_rate"]}))
    return 0



def main(argv: list[str] | None = None) -> int:
    """The console script ``perch-train``: bad input is one line naming it, exit 2 (``flightstack.core.cli_errors``)."""
    return run_cli("perch-train", _main, argv)

if __name__ == "__main__":
    raise SystemExit(main())
