"""Export the deterministic SAC actor of an SB3 model to a self-describing ONNX policy.

The graph (SB3's documented export: wrap the policy, call it with ``deterministic=True``, export
with ``torch.onnx.export`` at the exporter's current opset) computes, for observations
``[batch, n]`` (the env's ``[training] observation_mode``: ``n`` = 5 for ``"paper"``, 8 for
``"path"``, 9 for ``"path_tether"``, 11 for ``"path_lag"``, ``flightstack.core.policy_contract.observation_layout``,
recorded in the contract)::

    obs      = clip(observation, obs_low, obs_high)    # the env clips its observations the same way
    action   = policy(obs, deterministic=True)         # tanh-squashed, in [-1, 1]^3 (SB3's actor)
    waypoint = action * scale + offset                 # the env's own affine map (env.action_output)

and returns ``waypoint_m`` (m) and ``action``. For a ``"box"`` policy ``waypoint_m`` is the
waypoint (world ENU) and ``flightstack.planning.policy`` applies nothing; for an ``"offset"``
policy it is the requested step, and the flight stack makes the waypoint with the step rule
(``flightstack.core.waypoint_step``, the env's own). The mode, the box, the formula and reference
probes are in the metadata too (``flightstack.core.policy_contract``). The map is not re-derived
from the config here: it is read from the env the model was trained in (``env.action_output`` at
-1, 0 and +1), so the exported map is the env's map whatever the env does with the config.

The export checks itself before it writes anything: ONNX (through onnxruntime, from the bytes
that will be written) against the torch actor on ``n_random`` (default 10,000) observations drawn
inside the bounds plus every observation of ``rollout_episodes`` episodes flown in the training
env, and whole episodes flown with the ONNX policy against the same episodes flown with the SB3
model (same seeds, same waypoints). A failure writes no file and raises ``ExportError``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import logging
import os
import platform
import tempfile
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from flightstack.core.config import MissionConfig, to_dict
from flightstack.core.policy_contract import (
    ACTION_LAYOUT,
    INPUT_NAME,
    OBSERVATION_MODES,
    OFFSET_FORMULA,
    RESCALING_FORMULA,
    OUTPUT_ACTION,
    OUTPUT_WAYPOINT,
    PARITY_TOLERANCE,
    FieldSpec,
    PolicyContract,
    Probe,
    accepted_ranges_for,
    contract_to_metadata,
    observation_layout,
)
from flightstack.planning.policy import load_policy
from policy_export.errors import ExportError
from policy_export.model_io import ModelInfo, RunInfo, load_sac, read_model_info, read_run_info
from sim_px4_bridge.training.agents import label_of
from sim_px4_bridge.training.provenance import changed_code
from sim_px4_bridge.training.rollout import rollout

__all__ = ["export_policy", "ExportResult", "default_env_factory", "build_actor_module", "fly_episode"]

EXPORTER = "policy_export 1"
N_ACT = len(ACTION_LAYOUT)


def default_env_factory(config: MissionConfig) -> Any:
    """The training env (``sim_px4_bridge.training.env.PerchingEnv``) for a mission config."""
    try:
        from sim_px4_bridge.training.env import PerchingEnv  # optional [sim] dependency: pybullet, to fly this env
    except ImportError as exc:
        raise ExportError(f"cannot import the training env sim_px4_bridge.training.env ({exc})") from None
    return PerchingEnv(config)


@dataclass
class ExportResult:
    output: Path
    contract: PolicyContract
    parity: dict[str, Any]
    seconds: float
    log: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------------------------
# The graph
# --------------------------------------------------------------------------------------------


def build_actor_module(policy: Any, obs_low: np.ndarray, obs_high: np.ndarray,
                       box_min: np.ndarray, box_max: np.ndarray) -> Any:
    """The exported module: clip -> SB3 policy (deterministic) -> affine map to the box."""
    import torch as th

    class ExportedActor(th.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.policy = policy
            self.register_buffer("obs_low", th.as_tensor(obs_low, dtype=th.float32))
            self.register_buffer("obs_high", th.as_tensor(obs_high, dtype=th.float32))
            scale = (np.asarray(box_max, np.float64) - np.asarray(box_min, np.float64)) / 2.0
            self.register_buffer("scale", th.as_tensor(scale, dtype=th.float32))
            self.register_buffer("offset", th.as_tensor(np.asarray(box_min, np.float64) + scale, dtype=th.float32))

        def forward(self, observation: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
            obs = th.minimum(th.maximum(observation, self.obs_low), self.obs_high)
            action = self.policy(obs, deterministic=True)
            return action * self.scale + self.offset, action

    return ExportedActor().eval()


@contextlib.contextmanager
def _quiet_torch_export():
    """torch.onnx's dynamo exporter prints progress and warnings: keep them for error messages."""
    import torch as th

    buf = io.StringIO()
    old_validate = th.distributions.Distribution._validate_args
    loggers = [logging.getLogger(n) for n in ("torch.onnx", "torch._dynamo", "torch.export", "torch._export",
                                              "onnxscript", "torch.fx")]
    levels = [lg.level for lg in loggers]
    # SB3's actor builds a Normal distribution even for the deterministic action; its argument
    # validation is data-dependent control flow that torch.export cannot trace. Validation only
    # checks the std is positive (it is: exp of a clamped log-std), so it is off during export.
    th.distributions.Distribution.set_default_validate_args(False)
    try:
        for lg in loggers:
            lg.setLevel(logging.ERROR)
        with warnings.catch_warnings(), contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            warnings.simplefilter("ignore")
            yield buf
    finally:
        th.distributions.Distribution.set_default_validate_args(old_validate)
        for lg, lv in zip(loggers, levels):
            lg.setLevel(lv)


def _to_onnx(module: Any, opset: int | None, where: str, n_obs: int) -> Any:
    import torch as th

    dummy = th.zeros(2, n_obs, dtype=th.float32)
    with _quiet_torch_export() as buf:
        try:
            prog = th.onnx.export(
                module, (dummy,), None, dynamo=True, opset_version=opset,
                input_names=[INPUT_NAME], output_names=[OUTPUT_WAYPOINT, OUTPUT_ACTION],
                dynamic_shapes={"observation": {0: th.export.Dim("batch", min=1, max=1 << 20)}},
            )
        except Exception as exc:
            tail = " | ".join(buf.getvalue().strip().splitlines()[-3:])
            first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise ExportError(f"{where}: torch.onnx.export failed ({type(exc).__name__}: {first[:200]}) {tail[:300]}") from None
    return prog.model_proto


# --------------------------------------------------------------------------------------------
# Episodes
# --------------------------------------------------------------------------------------------


def fly_episode(env: Any, act: Callable[[np.ndarray], np.ndarray], seed: int) -> dict[str, Any]:
    """One episode (``rollout``, float32 actions): the observations each action was chosen from,
    the waypoints commanded (``info["waypoint"]``, else the env's map of the action), outcome."""
    ep = rollout(env, lambda o: np.asarray(act(o), dtype=np.float32), seed=seed)
    waypoints = []
    for st in ep.steps:
        wp = st.info.get("waypoint")
        waypoints.append(np.asarray(wp if wp is not None else env.action_to_waypoint(st.action), dtype=np.float64))
    return {"seed": seed, "observations": np.array([st.obs for st in ep.steps], dtype=np.float32),
            "actions": np.array([st.action for st in ep.steps]), "waypoints": np.array(waypoints),
            "outputs": np.array([_graph_output(env, st.action) for st in ep.steps]),
            "return": ep.total_return, "wraps": float(ep.info.get("wraps", float("nan"))), "steps": len(waypoints)}


# --------------------------------------------------------------------------------------------
# The export
# --------------------------------------------------------------------------------------------


def _action_mode(env: Any) -> str:
    """The env's action mode (``[training] action_mode``; an env without one is a box env)."""
    tc = getattr(getattr(env, "config", None), "training", None)
    return str(getattr(tc, "action_mode", "box"))


def _observation_mode(env: Any, where: str) -> str:
    """The env's observation mode (``[training] observation_mode``; an env without one makes the
    paper's observation), refused if this flight stack cannot make it."""
    tc = getattr(getattr(env, "config", None), "training", None)
    mode = str(getattr(tc, "observation_mode", "paper"))
    if mode not in OBSERVATION_MODES:
        raise ExportError(f"{where}: the env's observation_mode {mode!r}: the flight stack makes "
                          f"{', '.join(OBSERVATION_MODES)}")
    return mode


def _graph_output(env: Any, action: np.ndarray) -> np.ndarray:
    """What the graph's ``waypoint_m`` must give for ``action``: the env's ``action_output``
    (the waypoint for a box env, the requested step for an offset one)."""
    return np.asarray(env.action_output(action), dtype=np.float64)


def _output_map_of(env: Any, where: str) -> tuple[np.ndarray, np.ndarray]:
    """The env's own action -> graph output map, read at -1, +1 and checked affine at 0."""
    if not hasattr(env, "action_output"):
        raise ExportError(f"{where}: the env has no action_output(action): cannot read what the graph must output")
    lo = _graph_output(env, -np.ones(N_ACT))
    hi = _graph_output(env, np.ones(N_ACT))
    mid = _graph_output(env, np.zeros(N_ACT))
    if lo.shape != (N_ACT,) or not np.all(lo < hi) or not np.allclose(mid, (lo + hi) / 2, atol=1e-12):
        raise ExportError(f"{where}: the env's action_output is not an affine map of [-1, 1]^3 onto a box "
                          f"(-1 -> {lo.tolist()}, 0 -> {mid.tolist()}, +1 -> {hi.tolist()})")
    return lo, hi


def _check_spaces(model: Any, env: Any, where: str, obs_mode: str) -> tuple[np.ndarray, np.ndarray]:
    os_, as_ = model.observation_space, model.action_space
    layout = observation_layout(obs_mode)
    if getattr(os_, "shape", None) != (len(layout),):
        raise ExportError(
            f"{where}: the model's observation shape is {getattr(os_, 'shape', None)}: with observation_mode "
            f"{obs_mode!r} (the env's [training]) the flight stack feeds ({len(layout)},) = "
            f"({', '.join(f.name for f in layout)}): wrong config?")
    if getattr(as_, "shape", None) != (N_ACT,):
        raise ExportError(f"{where}: the model's action shape is {getattr(as_, 'shape', None)}: the flight stack "
                          f"reads ({N_ACT},) = a waypoint (x, y, z)")
    if not (np.all(as_.low == -1.0) and np.all(as_.high == 1.0)):
        raise ExportError(f"{where}: the model's action space is {as_.low.tolist()} .. {as_.high.tolist()}: "
                          f"expected [-1, 1]^3 (the env scales it to the waypoint box)")
    eo = env.observation_space
    if eo.shape != os_.shape or not (np.allclose(eo.low, os_.low) and np.allclose(eo.high, os_.high)):
        raise ExportError(
            f"{where}: the model was trained with observation bounds {os_.low.tolist()} .. {os_.high.tolist()}, "
            f"the env built from the run's config has {eo.low.tolist()} .. {eo.high.tolist()}: wrong config?")
    return np.asarray(os_.low, np.float64), np.asarray(os_.high, np.float64)


def _resolve_run(info: ModelInfo, run: RunInfo, config: MissionConfig | None, command: str | None,
                 seed: int | None, agent: str | None) -> tuple[MissionConfig, dict[str, Any], str]:
    p = info.path
    cfg = config if config is not None else run.config
    if cfg is None:
        raise ExportError(f"{p}: no mission config for the training run (no run record with a config beside "
                          f"the model); pass --config FILE with the config it was trained with")
    cmd = command or run.command
    if not cmd:
        raise ExportError(f"{p}: the training command is unknown (no run record beside the model); pass "
                          f"--run-info FILE or --train-command '...'")
    sd = seed if seed is not None else run.seed if run.seed is not None else info.seed
    if sd is None:
        raise ExportError(f"{p}: the training seed is unknown (not in the run record nor the model); pass --seed N")
    name = agent or label_of(run.agent)  # perch-train's agent key -> the paper's name
    if name is None:
        name = "SAC" if not info.replay_buffer_module or info.replay_buffer_module.startswith(
            "stable_baselines3") else f"SAC (replay buffer {info.replay_buffer_module})"
    prov = {
        "command": cmd,
        "seed": int(sd),
        "agent": name,
        "config_source": str(config.source if config is not None else run.config_source or cfg.source),
        "config_given_at_export": config is not None,
        "versions": run.versions,
        "run_record": run.source_files,
        "model_file": p.name,
        "model_sha256": info.sha256,
        "num_timesteps": info.num_timesteps,
        "sb3_version_of_model": info.sb3_version,
        "run_agent": run.agent,
        "run": run.extra,
        # the actor does not depend on them, but the parity episodes are flown in today's env: if
        # the world or env changed since training, the metadata says so (None: no hashes recorded)
        "code_changed_since_training": changed_code(run.versions),
    }
    return cfg, prov, name


def export_policy(
    model_path: str | Path,
    output: str | Path,
    *,
    config: MissionConfig | None = None,
    run_json: str | Path | None = None,
    command: str | None = None,
    seed: int | None = None,
    agent: str | None = None,
    env_factory: Callable[[MissionConfig], Any] | None = None,
    n_random: int = 10_000,
    rollout_episodes: int = 3,
    episode_seed: int = 0,
    opset: int | None = None,
    log: Callable[[str], None] | None = None,
) -> ExportResult:
    """Export ``model_path`` to ``output`` with its contract, after the parity checks pass."""
    t0 = time.perf_counter()
    lines: list[str] = []

    def say(msg: str) -> None:
        lines.append(msg)
        if log is not None:
            log(msg)

    import onnx  # onnx and torch are the optional [train] dependencies: only an export needs them
    import torch as th

    out = Path(output)
    info = read_model_info(model_path)
    run = read_run_info(info.path, Path(run_json) if run_json is not None else None)
    cfg, prov, name = _resolve_run(info, run, config, command, seed, agent)
    model = load_sac(info)
    where = str(info.path)
    env = (env_factory or default_env_factory)(cfg)
    try:
        obs_mode = _observation_mode(env, where)
        layout = observation_layout(obs_mode)
        n_obs = len(layout)
        obs_lo, obs_hi = _check_spaces(model, env, where, obs_mode)
        out_min, out_max = _output_map_of(env, where)
        mode = _action_mode(env)
        if mode == "offset":  # the waypoints stay in the env's box; the graph gives the step
            box_min = np.asarray(cfg.training.action_min_m, np.float64)
            box_max = np.asarray(cfg.training.action_max_m, np.float64)
        else:
            box_min, box_max = out_min, out_max
        interval = float(getattr(env, "interval", cfg.training.waypoint_interval_s))
        max_steps = int(getattr(env, "max_steps", cfg.training.max_steps))
        say(f"model {info.path.name}: {name}, {info.num_timesteps} timesteps, seed {prov['seed']}; "
            f"box {box_min.tolist()} .. {box_max.tolist()} m; {max_steps} waypoints x {interval:g} s; "
            f"observation {obs_mode} ({n_obs} numbers)")
        if prov["code_changed_since_training"]:
            say(f"note: changed since the model was trained (the parity episodes fly today's code): "
                f"{', '.join(prov['code_changed_since_training'])}")

        module = build_actor_module(model.policy, obs_lo, obs_hi, out_min, out_max)

        def torch_action(x: np.ndarray) -> np.ndarray:
            with th.no_grad():
                return model.policy(th.as_tensor(np.clip(x, obs_lo, obs_hi), dtype=th.float32),
                                    deterministic=True).numpy()

        # --- reference rollouts with the SB3 model (real observations, and the episode reference)
        def sb3_act(o: np.ndarray) -> np.ndarray:
            return model.predict(o, deterministic=True)[0]

        sb3_eps = [fly_episode(env, sb3_act, episode_seed + i) for i in range(max(1, rollout_episodes))]
        for e in sb3_eps:
            e["_act"] = sb3_act
        real_obs = np.concatenate([e["observations"] for e in sb3_eps]).astype(np.float32)
        rng = np.random.default_rng(prov["seed"] + 12345)
        rand_obs = rng.uniform(obs_lo, obs_hi, size=(int(n_random), n_obs)).astype(np.float32)
        say(f"parity set: {len(rand_obs)} random observations inside the bounds + {len(real_obs)} from "
            f"{len(sb3_eps)} SB3 episodes (seeds {episode_seed}..{episode_seed + len(sb3_eps) - 1})")

        # --- probes: torch reference pairs the flight stack re-checks at load
        pick = np.concatenate([real_obs[np.linspace(0, len(real_obs) - 1, 6).astype(int)], rand_obs[:4]])
        pick_wp = np.array([_graph_output(env, a) for a in torch_action(pick)])
        probes = tuple(Probe(tuple(float(v) for v in o), tuple(float(v) for v in w)) for o, w in zip(pick, pick_wp))

        obs_fields = tuple(FieldSpec(f.name, f.unit, float(lo), float(hi), f.doc)
                           for f, lo, hi in zip(layout, obs_lo, obs_hi))
        act_fields = tuple(FieldSpec(f.name, f.unit, float(lo), float(hi), f.doc)
                           for f, lo, hi in zip(ACTION_LAYOUT, box_min, box_max))
        trained = to_dict(cfg)
        trained["name"] = cfg.name
        trained["env"] = {"class": f"{type(env).__module__}.{type(env).__name__}",
                          "waypoint_interval_s_effective": interval, "max_steps": max_steps,
                          "observation_clipped_to_bounds": True}
        graph_proto = _to_onnx(module, opset, where, n_obs)
        opset_used = max((o.version for o in graph_proto.opset_import if o.domain in ("", "ai.onnx")), default=None)
        contract = PolicyContract(
            algorithm=name,
            observation=obs_fields,
            action=act_fields,
            action_normalized_low=(-1.0,) * N_ACT,
            action_normalized_high=(1.0,) * N_ACT,
            box_min_m=tuple(map(float, box_min)),
            box_max_m=tuple(map(float, box_max)),
            waypoint_interval_s=interval,
            max_steps=max_steps,
            action_mode=mode,
            observation_mode=obs_mode,
            rescaling_formula=OFFSET_FORMULA if mode == "offset" else RESCALING_FORMULA,
            trained=trained,
            accepted=accepted_ranges_for(trained),
            provenance=prov,
            probes=probes,
            export={"exporter": EXPORTER, "opset": opset_used, "torch": th.__version__, "onnx": onnx.__version__,
                    "onnxruntime": _ort_version(), "python": platform.python_version(),
                    "created_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                    "graph": "clip(obs) -> SB3 SACPolicy(obs, deterministic=True) -> action*scale+offset"},
        )

        def write(c: PolicyContract, dest: Path) -> None:
            proto = onnx.ModelProto()
            proto.CopyFrom(graph_proto)
            del proto.metadata_props[:]
            for k, v in contract_to_metadata(c).items():
                entry = proto.metadata_props.add()
                entry.key, entry.value = k, v
            proto.doc_string = (f"Tethered-perching policy ({c.algorithm}): observation [batch,{len(c.observation)}] "
                                f"({c.observation_mode}) -> "
                                f"waypoint_m [batch,3] world ENU m, action [batch,3]. Contract in metadata "
                                f"'tethered_perching.policy'.")
            try:
                onnx.checker.check_model(proto, full_check=True)
            except Exception as exc:
                raise ExportError(f"{where}: the exported graph fails the ONNX checker ({str(exc)[:200]})") from None
            dest.write_bytes(proto.SerializeToString())

        with tempfile.TemporaryDirectory(prefix="policy-export-") as tmp:
            draft = Path(tmp) / "draft.onnx"
            write(contract, draft)
            policy = load_policy(draft)  # the flight stack's own loader, probes included
            parity = _parity(policy, torch_action, env, rand_obs, real_obs, sb3_eps, episode_seed, where, say)
            final = replace(contract, parity=parity)
            out.parent.mkdir(parents=True, exist_ok=True)
            part = out.with_name(out.name + ".part")
            try:
                write(final, part)
                load_policy(part)  # the file that will be shipped loads and passes its probes
                os.replace(part, out)
            finally:
                part.unlink(missing_ok=True)
    finally:
        with contextlib.suppress(Exception):
            env.close()
    dt = time.perf_counter() - t0
    say(f"wrote {out} ({out.stat().st_size} bytes) in {dt:.1f} s")
    return ExportResult(out, final, parity, dt, lines)


def _ort_version() -> str:
    import onnxruntime

    return onnxruntime.__version__


def _parity(policy: Any, torch_action: Callable[[np.ndarray], np.ndarray], env: Any, rand_obs: np.ndarray,
            real_obs: np.ndarray, sb3_eps: list[dict[str, Any]], episode_seed: int, where: str,
            say: Callable[[str], None]) -> dict[str, Any]:
    """ONNX vs torch on every observation, then whole episodes ONNX vs SB3 (same seeds)."""
    allobs = np.concatenate([rand_obs, real_obs])
    wp_onnx, act_onnx = policy.run(allobs)
    act_torch = torch_action(allobs)
    wp_torch = np.array([_graph_output(env, a) for a in act_torch])
    err_act = float(np.max(np.abs(act_onnx.astype(np.float64) - act_torch)))
    err_wp = float(np.max(np.abs(wp_onnx.astype(np.float64) - wp_torch)))
    err_real = float(np.max(np.abs(act_onnx[len(rand_obs):].astype(np.float64) - act_torch[len(rand_obs):]))) \
        if len(real_obs) else 0.0
    say(f"parity on {len(allobs)} observations: max |action| error {err_act:.3g}, max |waypoint| error "
        f"{err_wp:.3g} m (tolerance {PARITY_TOLERANCE:g})")
    if not (err_act <= PARITY_TOLERANCE and err_wp <= PARITY_TOLERANCE):
        raise ExportError(f"{where}: ONNX and torch actor disagree: max action error {err_act:.3g}, waypoint "
                          f"error {err_wp:.3g} m > {PARITY_TOLERANCE:g}; no file written")
    episodes = [_episode_parity(policy, env, ref, where) for ref in sb3_eps]
    for e in episodes:
        if e["identical"]:
            say(f"episode seed {e['seed']}: ONNX and SB3 fly the same {e['steps_sb3']} waypoints (max difference "
                f"{e['closed_loop_max_waypoint_difference_m']:.3g} m)")
        else:
            say(f"episode seed {e['seed']}: ONNX = SB3 (to {PARITY_TOLERANCE:g} m) for the first "
                f"{e['closed_loop_identical_steps']} of {e['steps_sb3']} waypoints, until the simulated physics "
                f"diverged (observations differ by > {_OBS_DIVERGED:g} from step {e['observations_diverge_step']}); "
                f"the SB3 model itself with 1-ulp perturbed actions diverges from step "
                f"{e['control_1ulp_diverge_step']}: the env amplifies float rounding, the policy does not differ "
                f"(on the SB3 episode's own observations ONNX gives its waypoints to "
                f"{e['teacher_forced_max_waypoint_error_m']:.3g} m)")
    ep_tf = max(e["teacher_forced_max_waypoint_error_m"] for e in episodes)
    return {
        "n_observations": int(len(allobs)),
        "n_random": int(len(rand_obs)),
        "n_rollout": int(len(real_obs)),
        "max_abs_action_error": err_act,
        "max_abs_waypoint_error_m": err_wp,
        "max_abs_action_error_rollout": err_real,
        "episodes_teacher_forced_max_waypoint_error_m": ep_tf,
        "episodes_identical": [bool(e["identical"]) for e in episodes],
        "episodes": episodes,
        "tolerance": PARITY_TOLERANCE,
    }


#: Observations further apart than this (in any element) mean the two simulations have parted.
_OBS_DIVERGED = 1e-6


def _first(mask: np.ndarray) -> int:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if len(idx) else int(len(mask))


def _episode_parity(policy: Any, env: Any, ref: dict[str, Any], where: str) -> dict[str, Any]:
    """ONNX vs SB3 on one episode (the SB3 one is ``ref``), two ways.

    Teacher-forced: ONNX on every observation of the SB3 episode must give the waypoint SB3
    commanded there (strict, the policy's own parity). Closed loop: the ONNX policy flies the same
    seed; its waypoints must equal SB3's for as long as the two simulations see the same
    observations. PerchingEnv is chaotic at tether contact: a difference of one float32 ulp in an
    action (1e-7) can grow to metres within a few waypoints, so a closed-loop episode is identical
    only while the observations are. To show which it is, the SB3 model is flown again with its
    actions moved by one ulp (the control) and its divergence step recorded.
    """
    seed = ref["seed"]
    wp_tf, _ = policy.run(ref["observations"])
    tf_err = float(np.max(np.abs(wp_tf.astype(np.float64) - ref["outputs"])))
    if not tf_err <= PARITY_TOLERANCE:
        raise ExportError(f"{where}: episode seed {seed}: on the SB3 episode's observations the ONNX waypoints "
                          f"differ from SB3's by {tf_err:.3g} m > {PARITY_TOLERANCE:g}; no file written")
    got = fly_episode(env, lambda o: policy.predict(o)[0], seed)
    n = min(got["steps"], ref["steps"])
    d_wp = np.max(np.abs(got["waypoints"][:n] - ref["waypoints"][:n]), axis=1)
    d_obs = np.max(np.abs(got["observations"][:n].astype(np.float64) - ref["observations"][:n]), axis=1)
    diverge = _first(d_obs > _OBS_DIVERGED)
    same = _first(d_wp > PARITY_TOLERANCE)
    if same < diverge:
        raise ExportError(f"{where}: episode seed {seed}: at waypoint {same} the ONNX policy commanded "
                          f"{got['waypoints'][same].tolist()}, SB3 {ref['waypoints'][same].tolist()}, on the same "
                          f"observation (to {_OBS_DIVERGED:g}); no file written")
    identical = got["steps"] == ref["steps"] and same == n
    out: dict[str, Any] = {
        "seed": int(seed), "steps_sb3": int(ref["steps"]), "steps_onnx": int(got["steps"]),
        "identical": bool(identical), "closed_loop_identical_steps": int(same),
        "closed_loop_max_waypoint_difference_m": float(np.max(d_wp)) if n else 0.0,
        "observations_diverge_step": int(diverge) if diverge < n else None,
        "teacher_forced_max_waypoint_error_m": tf_err,
        "wraps_sb3": ref["wraps"], "wraps_onnx": got["wraps"], "control_1ulp_diverge_step": None,
    }
    if not identical:
        rng = np.random.default_rng(seed)
        model_act = ref["_act"]

        def nudged(o: np.ndarray) -> np.ndarray:
            a = np.asarray(model_act(o), dtype=np.float32)
            return np.nextafter(a, (rng.integers(0, 2, a.shape) * 2 - 1).astype(np.float32) * np.float32(2))

        ctl = fly_episode(env, nudged, seed)
        m = min(ctl["steps"], ref["steps"])
        d = np.max(np.abs(ctl["waypoints"][:m] - ref["waypoints"][:m]), axis=1)
        out["control_1ulp_diverge_step"] = _first(d > PARITY_TOLERANCE)
        out["control_1ulp_wraps"] = ctl["wraps"]
    return out
