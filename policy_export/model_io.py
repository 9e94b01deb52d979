"""Reading an SB3 model file and the record of the run that trained it, with clear refusals.

Why the zip is opened by hand before SB3 sees it: ``SAC.load`` on a file that is not a model, or
on a PPO or TD3 model, fails deep inside zipfile, pickle or torch with a trace that names neither
the file nor the problem. Reading the zip's ``data`` JSON first lets the exporter say "this is a
PPO model" or "this is not an SB3 model zip" in one line.

Why provenance is read from the run directory and not guessed: the ONNX file must say which
command and seed trained it and for which mission. ``perch-train`` writes that record beside the
model; an export without it is refused unless the caller supplies the command, seed and config.
"""

from __future__ import annotations

import hashlib
import json
import sys
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flightstack.core.config import ConfigError, MissionConfig, config_from_dict, load_config
from policy_export.errors import ExportError
from sim_px4_bridge.training.provenance import RunRecordError, find_run_record, read_run_record, run_config_candidates

__all__ = ["ModelInfo", "read_model_info", "load_sac", "RunInfo", "read_run_info", "sha256_of"]

#: Keys only an algorithm's own ``data`` holds: how a foreign model is recognised by name.
_SIGNATURES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("SAC", ("target_entropy", "ent_coef")),
    ("TD3", ("policy_delay", "target_policy_noise")),
    ("DDPG", ("policy_delay",)),
    ("PPO", ("n_epochs", "clip_range")),
    ("A2C", ("normalize_advantage", "rms_prop_eps")),
    ("DQN", ("exploration_fraction", "target_update_interval")),
)


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass(frozen=True)
class ModelInfo:
    """What the model zip says about itself, before anything is unpickled."""

    path: Path
    algorithm: str  # the SB3 family recognised from ``data``: "SAC", "PPO", ...
    policy_module: str
    replay_buffer_module: str
    seed: int | None
    num_timesteps: int | None
    sb3_version: str
    sha256: str


def read_model_info(path: str | Path) -> ModelInfo:
    """Open ``path`` as an SB3 model zip; refuse anything else with a one-line reason."""
    p = Path(path)
    if not p.exists():
        raise ExportError(f"{p}: model file not found")
    if not p.is_file():
        raise ExportError(f"{p}: not a file")
    if not zipfile.is_zipfile(p):
        hint = ""
        with open(p, "rb") as f:
            head = f.read(64)
        if p.suffix == ".onnx" or b"pytorch" in head or b"onnx" in head.lower():
            hint = "; it looks like an ONNX file: `policy-export inspect` reads those"
        raise ExportError(f"{p}: not a stable-baselines3 model (an SB3 model is a .zip archive; this is not a zip "
                          f"file){hint}")
    try:
        with zipfile.ZipFile(p) as z:
            names = set(z.namelist())
            missing = {"data", "policy.pth"} - names
            if missing:
                raise ExportError(f"{p}: not a stable-baselines3 model (the archive lacks {', '.join(sorted(missing))})")
            raw = z.read("data")
            version = z.read("_stable_baselines3_version").decode().strip() if "_stable_baselines3_version" in names else "?"
    except (zipfile.BadZipFile, OSError) as exc:
        raise ExportError(f"{p}: cannot read the model archive ({exc})") from None
    try:
        data = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise ExportError(f"{p}: not a stable-baselines3 model (its 'data' entry is not JSON)") from None
    if not isinstance(data, dict) or "policy_class" not in data:
        raise ExportError(f"{p}: not a stable-baselines3 model (its 'data' has no policy_class)")
    algo = "unknown"
    for name, keys in _SIGNATURES:
        if all(k in data for k in keys):
            algo = name
            break
    policy_module = str((data.get("policy_class") or {}).get("__module__", "?"))
    rb_module = str((data.get("replay_buffer_class") or {}).get("__module__", "")) if isinstance(
        data.get("replay_buffer_class"), dict) else ""
    if algo != "SAC":
        raise ExportError(
            f"{p}: a {algo} model (policy {policy_module}); policy-export exports SAC and SACfD models "
            f"only (the flight stack flies the deterministic SAC actor)"
        )
    seed = data.get("seed")
    steps = data.get("num_timesteps")
    return ModelInfo(p, algo, policy_module, rb_module, seed if isinstance(seed, int) else None,
                     steps if isinstance(steps, int) else None, version, sha256_of(p))


def load_sac(info: ModelInfo) -> Any:
    """Load the model with SB3 on the CPU, without its replay buffer or optimiser schedules.

    ``custom_objects`` replaces what inference does not need and what may not unpickle in another
    process (SACfD's dual-buffer class, learning-rate schedules), and keeps the replay buffer SB3
    allocates on load to one transition.
    """
    from stable_baselines3 import SAC
    from stable_baselines3.sac.policies import SACPolicy

    custom = {
        "learning_rate": 0.0,
        "lr_schedule": lambda _: 0.0,
        "replay_buffer_class": None,
        "replay_buffer_kwargs": {},
        "buffer_size": 1,
    }
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = SAC.load(str(info.path), device="cpu", custom_objects=custom)
    except Exception as exc:  # pickle, torch and SB3 raise many kinds; the message is what matters
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ExportError(f"{info.path}: stable-baselines3 cannot load this SAC model ({type(exc).__name__}: {msg[:200]})") from None
    if not isinstance(model.policy, SACPolicy):
        raise ExportError(f"{info.path}: the policy is {type(model.policy).__name__}, not an SB3 SACPolicy")
    model.policy.set_training_mode(False)
    return model


@dataclass
class RunInfo:
    """The training run: its command, seed, mission config and versions (from ``perch-train``)."""

    command: str | None = None
    seed: int | None = None
    agent: str | None = None  # e.g. "SACfD [A, A-]"
    config: MissionConfig | None = None
    config_source: str | None = None
    versions: dict[str, Any] = field(default_factory=dict)
    source_files: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)


_NOT_EXTRA = ("config", "versions", "command", "seed", "agent", "algorithm", "demo_flights")


def _small_json(v: Any) -> bool:
    try:
        return len(json.dumps(v)) <= 2000
    except (TypeError, ValueError):
        return False


def _as_config(value: Any, where: str) -> MissionConfig:
    try:
        if isinstance(value, dict):
            # a recorded config: keys retired since the model was trained are dropped, and said
            dropped: list[str] = []
            cfg = config_from_dict(value, source=where, dropped=dropped)
            if dropped:
                print(f"policy-export: {where}: the run's config has keys retired since it was trained, "
                      f"ignored: {', '.join(dropped)}", file=sys.stderr)
            return cfg
        return load_config(value)
    except ConfigError as exc:
        raise ExportError(f"{where}: the training run's mission config is invalid: {exc}") from None


def read_run_info(model_path: Path, run_json: Path | None = None) -> RunInfo:
    """The run record of a model: ``run_json`` if given, else the one every tool finds
    (``provenance.find_run_record``: ``<stem>.json``, ``run.json``, ..., a checkpoint's run folder),
    and a config TOML beside the model (``provenance.run_config_candidates``) if no record has one.

    Recognised JSON keys: ``command`` (string or argv list), ``seed``, ``agent``/``algorithm``,
    ``config`` (a dict or a TOML path), ``config_path``, ``versions``.
    """
    info = RunInfo()
    d = model_path.parent
    if run_json is not None:
        if not run_json.is_file():
            raise ExportError(f"{run_json}: run record not found")
        found: Path | None = run_json
    else:
        found = find_run_record(model_path)
    if found is not None:
        c = found
        try:
            rec = read_run_record(c)
        except RunRecordError as exc:
            raise ExportError(str(exc)) from None
        if not isinstance(rec, dict):
            raise ExportError(f"{c}: run record must be a JSON object")
        info.source_files.append(str(c))
        cmd = rec.get("command")
        if isinstance(cmd, list):
            cmd = " ".join(map(str, cmd))
        info.command = cmd if isinstance(cmd, str) and cmd else info.command
        if isinstance(rec.get("seed"), int):
            info.seed = rec["seed"]
        for k in ("agent", "algorithm", "name"):
            if isinstance(rec.get(k), str) and info.agent is None:
                info.agent = rec[k]
        if isinstance(rec.get("versions"), dict):
            info.versions = rec["versions"]
        cfg = rec.get("config", rec.get("config_path"))
        if cfg is not None:
            if isinstance(cfg, str) and not Path(cfg).is_absolute():
                rel = d / cfg
                cfg = str(rel) if rel.exists() else cfg
            info.config = _as_config(cfg, str(c))
            info.config_source = cfg if isinstance(cfg, str) else f"{c} [config]"
        info.extra = {k: v for k, v in rec.items() if k not in _NOT_EXTRA and _small_json(v)}
    if info.config is None:
        for t in run_config_candidates(model_path):
            if t.is_file():
                info.config = _as_config(str(t), str(t))
                info.config_source = str(t)
                info.source_files.append(str(t))
                break
    return info
