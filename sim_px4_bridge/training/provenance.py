"""A run's provenance: the code it ran (git state, file hashes, versions) and its run card.

Why one module: perch-train writes the record of a run, and perch-eval, perch-sweep and
policy-export read it back (the ``--set`` values a model must be flown with, the command, seed
and config the ONNX file must name, the code hashes that say whether the world changed since).
Each reader used to look for the record in its own list of files; a model whose card one tool
found and another missed was measured in one world and exported as trained in another. Here is
the one list, the one reader and the one hashing scheme.

Where a model's record is (``run_record_candidates``, first existing file wins): its card
``<stem>.json`` beside it (a committed model), then ``run.json`` (perch-train's) and the other
common names in its folder, then, for a checkpoint (``<run>/checkpoints/model_N_steps.zip``), the
same names in the run's folder. A record that exists but holds no entry asked for is still the
answer: a card never falls through to another run's record. ``run_config_candidates``: a mission
TOML beside the model, for a model that has no record with a config.
"""

from __future__ import annotations

import hashlib
import json
import platform
import shlex
import subprocess
import time
from pathlib import Path
from typing import Any

from flightstack.core.overrides import Sets, mission_config
from flightstack.planning.policy import read_contract
from sim_px4_bridge.training.agents import REFERENCE_AGENTS

__all__ = ["REPO_ROOT", "TRACKED_PACKAGES", "TRAINED_CODE", "RUN_RECORD", "RUN_RECORD_NAMES", "RUN_CONFIG_NAMES",
           "RunRecordError", "git_state", "code_hash", "changed_code", "versions", "command_line", "utc_now",
           "run_record_candidates", "find_run_record", "read_run_record", "write_run_record",
           "run_config_candidates", "recorded_sets", "trained_action_mode", "trained_observation_mode",
           "trained_task", "trained_px4", "recorded_training", "task_of", "policy_world", "STEP_BOUND_KEYS"]

REPO_ROOT = Path(__file__).resolve().parents[2]
#: what ``git_dirty`` looks at: the packages whose code a run executes
TRACKED_PACKAGES = ("sim_px4_bridge", "flightstack", "policy_export")
#: the files whose hashes a run records (``sha256:<path>`` in its versions): the physics and the
#: task it trained on, the code that changes and would make a model's numbers another world's
TRAINED_CODE = ("sim_px4_bridge/world/perching_world.py", "sim_px4_bridge/px4/control.py", "flightstack/core/wraps.py",
                "flightstack/core/config.py", "sim_px4_bridge/training/env.py", "sim_px4_bridge/training/rewards.py",
                "flightstack/core/waypoint_step.py")
RUN_RECORD = "run.json"  # the name perch-train writes
RUN_RECORD_NAMES = (RUN_RECORD, "run_info.json", "metadata.json", "provenance.json")
RUN_CONFIG_NAMES = ("config.toml", "mission.toml")


class RunRecordError(ValueError):
    """A run record that exists but cannot be read (not JSON); the message names the file."""


# ---- the code a run executed ---------------------------------------------------------------
def git_state(root: Path) -> dict[str, Any]:
    """``git_commit`` (HEAD) and ``git_dirty`` (uncommitted or untracked changes in the packages)
    of the checkout at ``root``; empty outside a git checkout.

    Why from the root: git reads a pathspec relative to its working directory; from anywhere else
    ``sim_px4_bridge`` names no folder, and every run would record ``git_dirty: false`` whatever
    its tree held."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=root, timeout=5)
        if head.returncode != 0:
            return {}
        st = subprocess.run(["git", "status", "--porcelain", "--", *TRACKED_PACKAGES], capture_output=True,
                            text=True, cwd=root, timeout=5)
    except (OSError, subprocess.SubprocessError):  # no git, or it hung
        return {}
    return {"git_commit": head.stdout.strip(), "git_dirty": bool(st.stdout.strip())}


def code_hash(rel: str, digits: int = 16) -> str | None:
    """The first ``digits`` hex digits of a repository file's sha256 (None: no such file).

    One scheme for the run record's ``sha256:<path>`` entries and for anyone checking them later
    (``changed_code``, policy-export's ``code_changed_since_training``).
    """
    f = REPO_ROOT / rel
    return hashlib.sha256(f.read_bytes()).hexdigest()[:digits] if f.is_file() else None


def changed_code(versions: dict[str, Any]) -> list[str] | None:
    """Files whose hash in a run's versions (``sha256:<path>``) differs from the file today.

    None: the run recorded no hashes."""
    recorded = {k[len("sha256:"):]: str(v) for k, v in versions.items() if k.startswith("sha256:")}
    if not recorded:
        return None
    return [rel for rel, h in sorted(recorded.items()) if code_hash(rel, len(h)) != h]


def versions() -> dict[str, str]:
    """Python, platform and library versions, the checkout's git state and the ``TRAINED_CODE``
    hashes: what a run record's ``versions`` holds."""
    # the training libraries are the optional [train] dependencies: only a training run asks
    import gymnasium
    import numpy
    import pybullet  # noqa: F401
    import stable_baselines3
    import torch

    out = {"python": platform.python_version(), "platform": platform.platform(), "torch": torch.__version__,
           "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
           "numpy": numpy.__version__}
    try:
        out["pybullet"] = str(pybullet.getAPIVersion())
    except Exception:  # pragma: no cover
        pass
    out.update(git_state(REPO_ROOT))
    # the world is shared code that changes: record exactly which physics this run trained on
    for rel in TRAINED_CODE:
        h = code_hash(rel)
        if h is not None:
            out["sha256:" + rel] = h
    return out


def command_line(prog: str, argv: list[str]) -> str:
    """The command as a shell would take it back (``perch-train --agent ...``)."""
    return prog + " " + " ".join(shlex.quote(x) for x in argv)


def utc_now() -> str:
    """The time a record is written, ISO 8601 UTC to the second."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


# ---- the run card ---------------------------------------------------------------------------
def run_record_candidates(model_path: str | Path) -> list[Path]:
    """Where a model's run record may be, in the order they are tried (see the module docstring)."""
    p = Path(model_path)
    out = [p.with_suffix(".json"), *(p.parent / n for n in RUN_RECORD_NAMES)]
    if p.parent.name == "checkpoints":
        out += [p.parent.parent / n for n in RUN_RECORD_NAMES]
    return out


def find_run_record(model_path: str | Path) -> Path | None:
    """The model's run record: the first candidate that is a file (and not the model itself)."""
    p = Path(model_path)
    for c in run_record_candidates(p):
        if c.is_file() and c.resolve() != p.resolve():
            return c
    return None


def read_run_record(path: str | Path) -> Any:
    """The parsed JSON of a run record (any JSON value: the caller says what it accepts)."""
    c = Path(path)
    try:
        return json.loads(c.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise RunRecordError(f"{c}: run record is not valid JSON ({exc})") from None


def write_run_record(out_dir: str | Path, run: dict[str, Any]) -> Path:
    """Write ``run`` as ``out_dir/run.json`` (indented; values JSON cannot hold as their ``str``)."""
    path = Path(out_dir) / RUN_RECORD
    path.write_text(json.dumps(run, indent=2, default=str))
    return path


def run_config_candidates(model_path: str | Path) -> list[Path]:
    """Mission TOML files beside a model (``<stem>.toml``, ``config.toml``, ``mission.toml``)."""
    p = Path(model_path)
    return [p.parent / n for n in (p.with_suffix(".toml").name, *RUN_CONFIG_NAMES)]


def recorded_sets(path: str | Path, sections: tuple[str, ...] = ("sim",)) -> tuple[Sets, str | None]:
    """The ``--set`` overrides of ``sections`` that the policy's training run recorded, and where.

    Why: a model flown in a world configured otherwise than the one it learnt in (e.g. without the
    tether joint-rate clamp, ``sim.tether_max_joint_rate_radps``) is measured in the wrong world.
    perch-train writes its ``--set`` values into ``run.json`` as ``"sets"``; the record is found
    as every tool finds it (``find_run_record``), and an exported ONNX file without one beside it
    carries the run record's small entries in its contract (``provenance["run"]``). The first
    record found is the answer, even when it holds no ``"sets"`` (then ``{}``). Only ``sections``
    are returned ([sim] by default: the world's numerics, which the tether and weight cells of a
    sweep must not inherit). A reference agent (``baseline``, ``random``) has none. Raises
    ``RunRecordError`` for a record that is not JSON.
    """
    p = Path(path)
    if str(path) in REFERENCE_AGENTS or not p.is_file():
        return {}, None
    found = find_run_record(p)
    rec: Any = None
    where: str | None = None
    if found is not None:
        rec, where = read_run_record(found), str(found)
    elif p.suffix == ".onnx":
        rec, where = read_contract(p).provenance.get("run") or {}, f"{p} [provenance.run]"
    if not isinstance(rec, dict):
        return {}, where
    sets = rec.get("sets") or {}
    return {k: dict(v) for k, v in sets.items() if k in sections and isinstance(v, dict) and v}, where


#: the ``[training]`` keys of a path policy's step bounds (``trained_task`` gives them)
STEP_BOUND_KEYS = ("waypoint_step_max_m", "waypoint_accel_max_mps2")
#: the task keys an evaluation may set otherwise than the policy was trained with: how its path is
#: bounded and flown, not what its actions and observations mean (the modes, ``offset_action``)
EVALUATION_CHOSEN_KEYS = STEP_BOUND_KEYS + ("path_accel_feedforward",)


def recorded_training(path: str | Path) -> dict[str, Any] | None:
    """What a policy's training recorded of its task and world, read once: ``action_mode``,
    ``observation_mode``, ``step_bounds`` (``STEP_BOUND_KEYS`` that are recorded), ``path_rule``
    (an offset policy's ``offset_action`` and ``path_accel_feedforward``: what its actions name
    and the feed-forward its path was flown with; a record without them: "step" and true), ``px4`` and
    ``config_path`` (None where not recorded). From an ONNX file's contract, else the run
    record's config; a record that predates a mode holds the box action and the paper's
    observation. None for a reference agent or a model without a record."""
    p = Path(path)
    if str(path) in REFERENCE_AGENTS or not p.is_file():
        return None
    if p.suffix == ".onnx":
        c = read_contract(p)
        lim = c.step_limits
        run = c.provenance.get("run")
        px4 = c.trained.get("px4")
        return {"action_mode": str(c.action_mode), "observation_mode": str(c.observation_mode),
                "step_bounds": {} if lim is None else {"waypoint_step_max_m": float(lim.step_max_m),
                                                       "waypoint_accel_max_mps2": float(lim.accel_max_mps2)},
                "path_rule": {} if lim is None else {"offset_action": str(lim.action),
                                                     "path_accel_feedforward": bool(lim.accel_feedforward)},
                "px4": dict(px4) if isinstance(px4, dict) else None,
                "config_path": run.get("config_path") if isinstance(run, dict) else None}
    found = find_run_record(p)
    rec = read_run_record(found) if found is not None else None
    if not isinstance(rec, dict) or not isinstance(rec.get("config"), dict):
        return None
    tc = rec["config"].get("training") or {}
    px4 = rec["config"].get("px4")
    return {"action_mode": str(tc.get("action_mode", "box")), "observation_mode": str(tc.get("observation_mode", "paper")),
            "step_bounds": {k: float(tc[k]) for k in STEP_BOUND_KEYS
                            if isinstance(tc.get(k), (int, float)) and not isinstance(tc.get(k), bool)},
            "path_rule": {"offset_action": str(tc.get("offset_action", "step")),
                          "path_accel_feedforward": bool(tc.get("path_accel_feedforward", True))},
            "px4": dict(px4) if isinstance(px4, dict) else None, "config_path": rec.get("config_path")}


def trained_action_mode(path: str | Path) -> str | None:
    """What the policy's actions mean (``[training] action_mode``), as its training recorded it:
    an ONNX file's contract, else the run record's config; a record from before the action modes
    (no ``action_mode`` in it) holds a box policy. None for a reference agent or a model without a
    record (the caller's config then decides).

    Why: an SB3 zip does not say whether its actions are places or steps, and flown with the
    other meaning a policy is measured on a task it never saw."""
    r = recorded_training(path)
    return None if r is None else r["action_mode"]


def trained_observation_mode(path: str | Path) -> str | None:
    """What the policy sees (``[training] observation_mode``), as its training recorded it: an ONNX
    file's contract, else the run record's config; a record without one saw the paper's
    observation. None for a reference agent or a model without a record (the caller's config then
    decides). Why: flown in an env of the other mode a policy gets observations of another size."""
    r = recorded_training(path)
    return None if r is None else r["observation_mode"]


def trained_px4(path: str | Path) -> tuple[dict[str, float] | None, str | None]:
    """(the PX4 parameters the policy's world ran with, the mission file it was trained on): an
    ONNX contract's ``trained.px4``, else the run record's ``config.px4`` and ``config_path``;
    (None, None) where neither records them. Why: the vehicle's tune is part of the world, and
    a policy evaluated under another tune is measured in a world it never saw (the evaluation
    may mean it: it is told, not changed)."""
    r = recorded_training(path)
    return (None, None) if r is None else (r["px4"], r["config_path"])


def trained_task(path: str | Path) -> dict[str, Any]:
    """The ``[training]`` overrides that fly a policy with the action and the observation it was
    trained for (``trained_action_mode``, ``trained_observation_mode``) and, for a path (offset)
    policy, the step bounds and the path rule it was trained with: a path trained at 9.8 m/s^2
    and flown at the default 38, or without the acceleration feed-forward it was flown with, is
    another task. Empty where none is recorded."""
    return task_of(recorded_training(path))


def policy_world(path: str | Path, sets: Sets | None = None, config: str | Path | None = None) -> Any:
    """The mission config (``config``, default the nominal one) with the policy's own task
    (``trained_task``) and then ``sets`` (``parse_sets`` of ``--set`` lines) over it: the world
    an experiment flies a policy in, the user's changes winning."""
    cfg = mission_config(config, {}).replace(training=trained_task(path))
    return cfg.replace(**sets) if sets else cfg


def task_of(record: dict[str, Any] | None) -> dict[str, Any]:
    """``trained_task`` of a ``recorded_training`` result (one read of the file for a caller that
    also wants the record's ``px4``)."""
    if record is None:
        return {}
    out: dict[str, Any] = {"action_mode": record["action_mode"], "observation_mode": record["observation_mode"]}
    if record["action_mode"] == "offset":
        out.update(record["step_bounds"])
        out.update(record.get("path_rule") or {})
    return out
