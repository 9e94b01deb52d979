"""The policy contract: the metadata an exported ONNX policy carries, defined once for both sides.

Why it exists: the exporter (``policy_export``, with torch) and the flight stack
(``flightstack.planning.policy``, onnxruntime only) must agree on what the numbers going into and coming
out of the network mean. If each side kept its own idea of the observation order, the units or
the action box, a policy trained for a 1 m tether could fly a 0.5 m tether, or a waypoint could
be read in the wrong frame, and nothing would notice. So the exporter writes this contract into
the ONNX file's ``metadata_props`` and the flight stack reads it back with the same code, checks
it field by field and refuses to fly on any doubt. This module is pure: no onnx, no numpy, no
torch, only dataclasses and JSON, so it can be read and tested anywhere.

Storage: two ``metadata_props`` entries.

* ``tethered_perching.schema_version`` = ``"1"`` (read first, so a future layout is refused
  with a clear message instead of a confusing key error);
* ``tethered_perching.policy`` = the JSON document of ``PolicyContract.to_dict()``.

The graph itself: one float32 input ``observation`` of shape ``[batch, n]`` (``n`` the length of
``observation_layout(observation_mode)``: 5 for ``"paper"``, 8 for ``"path"``, 9 for
``"path_tether"``, 11 for ``"path_lag"``) and two float32
outputs of shape ``[batch, 3]``: ``waypoint_m`` (the next waypoint, absolute, world ENU, metres:
the rescaling from the actor's [-1, 1] to the action box is done *inside the graph*) and
``action`` (the env's action, in the env's action space [-1, 1]^3, which is what ``env.step``
takes and what SB3's ``predict`` returns). The box and the formula are in the metadata too, so a
reader can check the graph against them (the flight stack does, on the stored probe vectors).

The observation is defined here once (``observation_layout`` and its builder ``policy_observation``):
the training env, the flight stack's closed loop and the open-loop rollout all make it with
``policy_observation``, so what a policy was trained on and what it is fed in flight cannot drift
apart. ``"paper"`` is the paper's ``[x, y, z, wraps, progress]``; ``"path"`` appends the path's own
velocity (the previous step of the path over the waypoint interval): with an ``"offset"`` action
each step flown is the previous step moved toward the requested one by at most the acceleration
bound, so what an action does depends on the previous step, which the paper's observation does
not contain. ``"path_tether"`` appends the mission's tether length to ``"path"`` (``TETHER_LAYOUT``:
one policy for a range of tethers, which the flight stack knows from its config). ``"path_lag"``
appends to ``"path"`` where the path is (``LAG_LAYOUT``: the current waypoint minus the position):
the action steps from that waypoint, which on an agile path is up to half a metre from the
vehicle, so without it the policy does not see where its own path stands.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping, Sequence

from flightstack.core.errors import PolicyError
from flightstack.core.policy_frame import PolicyFrame, approach_start
from flightstack.core.px4_params import default_params
from flightstack.core.waypoint_step import ACTION_MODES, StepLimits

__all__ = [
    "SCHEMA_NAME",
    "SCHEMA_VERSION",
    "META_SCHEMA_VERSION_KEY",
    "META_CONTRACT_KEY",
    "INPUT_NAME",
    "OUTPUT_WAYPOINT",
    "OUTPUT_ACTION",
    "OBSERVATION_LAYOUT",
    "OBSERVATION_MODES",
    "PATH_VELOCITY_LAYOUT",
    "PATH_OBSERVATION_MODES",
    "TETHER_LAYOUT",
    "LAG_LAYOUT",
    "ACTION_LAYOUT",
    "PARITY_TOLERANCE",
    "FieldSpec",
    "Probe",
    "observation_layout",
    "policy_observation",
    "task_progress",
    "PolicyContract",
    "contract_from_metadata",
    "contract_to_metadata",
    "accepted_ranges_for",
    "drawn_tether_range",
    "mission_mismatches",
    "sim_mismatches",
    "px4_mismatches",
    "tune_mismatches",
    "SIM_KEYS_NOT_COMPARED",
    "format_contract",
]

SCHEMA_NAME = "tethered-perching-policy"
SCHEMA_VERSION = 1
META_SCHEMA_VERSION_KEY = "tethered_perching.schema_version"
META_CONTRACT_KEY = "tethered_perching.policy"

INPUT_NAME = "observation"
OUTPUT_WAYPOINT = "waypoint_m"
OUTPUT_ACTION = "action"

#: The largest |ONNX - torch| the exporter accepts, and the flight stack accepts on the probes.
PARITY_TOLERANCE = 1e-5


@dataclass(frozen=True)
class FieldSpec:
    """One element of a vector: name, unit, inclusive bounds (None = unbounded) and meaning."""

    name: str
    unit: str
    low: float | None = None
    high: float | None = None
    doc: str = ""


#: What the flight stack feeds the network, in this order (the paper's observation).
OBSERVATION_LAYOUT: tuple[FieldSpec, ...] = (
    FieldSpec("drone_x", "m", doc="drone position x, world ENU"),
    FieldSpec("drone_y", "m", doc="drone position y, world ENU"),
    FieldSpec("drone_z", "m", doc="drone position z, world ENU (up)"),
    FieldSpec("wraps", "turns", doc="wrap count w(t) of the weight about the branch (flightstack.core.wraps)"),
    FieldSpec("progress", "1", doc="task progress eta = waypoints flown so far / max_steps, in [0, 1]"),
)

#: What ``observation_mode = "path"`` appends to the paper's observation, in this order: the
#: path's own velocity, the step flown to the current waypoint over the waypoint interval (zero at
#: the start: every path starts at rest). The flight stack knows it exactly (it commands the path).
PATH_VELOCITY_LAYOUT: tuple[FieldSpec, ...] = (
    FieldSpec("path_vx", "m/s", doc="path velocity x: the previous step of the path / waypoint interval, world ENU"),
    FieldSpec("path_vy", "m/s", doc="path velocity y: the previous step of the path / waypoint interval, world ENU"),
    FieldSpec("path_vz", "m/s", doc="path velocity z: the previous step of the path / waypoint interval, world ENU"),
)

#: What ``observation_mode = "path_tether"`` appends to the path observation: the mission's tether
#: length, which the flight stack knows from its config (``[tether] length_m``). Why: the policy of
#: the path observation is one path for every tether it meets, and the wrap is a swing of the cord:
#: flown closed loop over the lab's missions (tether 0.7 to 1.5 m) the nominal policy perches with
#: tethers of 0.92 to 1.35 m and fails at both ends (docs/missions.md, "A mission family").
TETHER_LAYOUT: tuple[FieldSpec, ...] = (
    FieldSpec("tether_length_m", "m", doc="the tether's length ([tether] length_m), as the mission config gives it"),
)

#: What ``observation_mode = "path_lag"`` appends to the path observation: the current waypoint
#: (the one being flown, the start before the first) minus the position. Why: the offset action
#: steps from that waypoint, and the position loop's lag puts the vehicle up to 0.55 m from it on
#: the policy's approach where the vehicle tracks its path (``experiments/tracking_model_fit.py``,
#: ``free_max_lag_m``); the flight stack knows it exactly (it commands the path). Positions differ
#: by it in every frame the policy is flown in (``policy_frame`` translates).
LAG_LAYOUT: tuple[FieldSpec, ...] = (
    FieldSpec("lag_x", "m", doc="current waypoint minus the position, x, world ENU"),
    FieldSpec("lag_y", "m", doc="current waypoint minus the position, y, world ENU"),
    FieldSpec("lag_z", "m", doc="current waypoint minus the position, z, world ENU"),
)

#: The observations this flight stack can make (``[training] observation_mode``, the contract's
#: ``observation_mode``; a contract without one is ``"paper"``).
OBSERVATION_MODES: tuple[str, ...] = ("paper", "path", "path_tether", "path_lag")
#: the modes that carry the path's velocity (and so need an offset policy)
PATH_OBSERVATION_MODES: tuple[str, ...] = ("path", "path_tether", "path_lag")
LEGACY_OBSERVATION_MODE = "paper"


def observation_layout(mode: str) -> tuple[FieldSpec, ...]:
    """The observation's fields for ``mode`` (``OBSERVATION_MODES``), in the order the network sees them."""
    if mode == "paper":
        return OBSERVATION_LAYOUT
    if mode == "path":
        return OBSERVATION_LAYOUT + PATH_VELOCITY_LAYOUT
    if mode == "path_tether":
        return OBSERVATION_LAYOUT + PATH_VELOCITY_LAYOUT + TETHER_LAYOUT
    if mode == "path_lag":
        return OBSERVATION_LAYOUT + PATH_VELOCITY_LAYOUT + LAG_LAYOUT
    raise ValueError(f"observation mode {mode!r}: one of {', '.join(OBSERVATION_MODES)}")


def task_progress(k: int, max_steps: int) -> float:
    """The observation's progress for waypoint index ``k`` of a ``max_steps`` horizon: k / max_steps,
    at most 1 (a closed loop can run past the trained horizon)."""
    return min(1.0, k / max(1, max_steps))


def policy_observation(mode: str, position: Sequence[float], wraps: float, progress: float,
                       previous_step: Sequence[float] | None = None,
                       interval_s: float | None = None, tether_length_m: float | None = None,
                       waypoint: Sequence[float] | None = None) -> tuple[float, ...]:
    """The policy's observation, the one definition (env, closed loop, open-loop rollout).

    ``position``: the drone's position (world ENU, m; as the caller measures it: mocap in the env
    and in flight, the previous waypoint in the open-loop rollout); ``wraps``: the wrap count;
    ``progress``: ``task_progress(k, max_steps)``; ``previous_step``: the step flown to the current
    waypoint (m, zero at the start) and ``interval_s`` the waypoint interval, used by the path
    modes only; ``tether_length_m``: the mission's tether, used by ``"path_tether"`` only;
    ``waypoint``: the waypoint being flown (the start before the first, in the frame of
    ``position``), used by ``"path_lag"`` only. Plain floats, unclipped (the env clips to its
    bounds, the exported graph does the same).
    """
    obs = (float(position[0]), float(position[1]), float(position[2]), float(wraps), float(progress))
    if mode == "paper":
        return obs
    if mode in PATH_OBSERVATION_MODES:
        if previous_step is None or interval_s is None or not interval_s > 0:
            raise ValueError(f"the path observation needs the previous step and a positive interval "
                             f"(got {previous_step!r}, {interval_s!r})")
        obs = obs + tuple(float(previous_step[i]) / float(interval_s) for i in range(3))
        if mode == "path":
            return obs
        if mode == "path_lag":
            if waypoint is None:
                raise ValueError("the path_lag observation needs the waypoint being flown")
            return obs + tuple(float(waypoint[i]) - float(position[i]) for i in range(3))
        if tether_length_m is None or not float(tether_length_m) > 0:
            raise ValueError(f"the path_tether observation needs the tether's length (got {tether_length_m!r})")
        return obs + (float(tether_length_m),)
    raise ValueError(f"observation mode {mode!r}: one of {', '.join(OBSERVATION_MODES)}")


#: What ``waypoint_m`` holds, in this order.
ACTION_LAYOUT: tuple[FieldSpec, ...] = (
    FieldSpec("waypoint_x", "m", doc="next waypoint x, world ENU"),
    FieldSpec("waypoint_y", "m", doc="next waypoint y, world ENU"),
    FieldSpec("waypoint_z", "m", doc="next waypoint z, world ENU (up)"),
)

#: what the written contracts say of their positions. An offset (path) policy is flown in the
#: branch's frame whatever its file says (``flightstack.core.policy_frame``): at the trained branch,
#: the frame of this string
OBSERVATION_FRAME = "world ENU, z up, absolute (the branch at trained.branch.position_m)"
RESCALING = "in_graph"
RESCALING_FORMULA = "waypoint_m = box_min_m + (action + 1) / 2 * (box_max_m - box_min_m)"
#: ``action_mode = "offset"``: the graph's ``waypoint_m`` is the requested step, and the flight
#: stack makes the waypoint of it with the step rule (``flightstack.core.waypoint_step``)
OFFSET_FORMULA = ("waypoint_m = action * scale (step_max_m, or the step's largest change for offset_action "
                  "'change'): the requested step or change; waypoint = previous waypoint + "
                  "flightstack.core.waypoint_step.next_step(action, previous step), inside box_min_m .. box_max_m")
#: a file written before the action modes existed holds a box policy
LEGACY_ACTION_MODE = "box"


@dataclass(frozen=True)
class Probe:
    """A reference pair written by the exporter from the torch actor (float64 numbers).

    The flight stack runs these through the loaded graph at start-up: if onnxruntime on the
    companion computer does not reproduce them within ``PARITY_TOLERANCE``, the file is refused.
    """

    observation: tuple[float, ...]
    waypoint_m: tuple[float, ...]


@dataclass(frozen=True)
class PolicyContract:
    """Everything the flight stack must know to use a policy, and nothing it has to guess."""

    algorithm: str  # "SAC" or "SACfD" (SACfD is SAC with a demonstration buffer)
    observation: tuple[FieldSpec, ...]
    action: tuple[FieldSpec, ...]  # the waypoint fields, with the box as bounds
    action_normalized_low: tuple[float, ...]
    action_normalized_high: tuple[float, ...]
    box_min_m: tuple[float, ...]  # world ENU at the trained branch: training.action_min_m as it is (a path policy's is moved with the branch: policy_frame)
    box_max_m: tuple[float, ...]
    waypoint_interval_s: float
    max_steps: int  # the episode horizon in waypoints
    trained: dict[str, Any]  # mission sections the policy was trained with (plain dicts)
    accepted: dict[str, Any]  # "section.key" -> [lo, hi] (numbers) or a string (exact)
    provenance: dict[str, Any]  # training command, seed, config, versions, model file + sha256
    probes: tuple[Probe, ...] = ()
    parity: dict[str, Any] = field(default_factory=dict)
    export: dict[str, Any] = field(default_factory=dict)  # exporter, opset, time
    observation_frame: str = OBSERVATION_FRAME
    rescaling: str = RESCALING
    rescaling_formula: str = RESCALING_FORMULA
    input_name: str = INPUT_NAME
    output_waypoint: str = OUTPUT_WAYPOINT
    output_action: str = OUTPUT_ACTION
    schema: str = SCHEMA_NAME
    schema_version: int = SCHEMA_VERSION
    action_mode: str = LEGACY_ACTION_MODE  # "box" or "offset" (flightstack.core.waypoint_step)
    observation_mode: str = LEGACY_OBSERVATION_MODE  # OBSERVATION_MODES: what ``observation`` lays out

    @property
    def horizon_s(self) -> float:
        """Episode length the policy was trained for, in seconds."""
        return self.waypoint_interval_s * self.max_steps

    @property
    def step_limits(self) -> StepLimits | None:
        """The step rule's bounds for an ``"offset"`` policy (from its recorded ``[training]``),
        None for a ``"box"`` one."""
        if self.action_mode != "offset":
            return None
        return StepLimits.from_training(self.trained["training"], self.waypoint_interval_s)

    @property
    def output_range(self) -> tuple[tuple[float, ...], tuple[float, ...], str]:
        """(low, high, what) the graph's ``waypoint_m`` spans for actions -1 .. +1: an offset
        policy's requested step (+-``waypoint_step_max_m`` per axis) or change (+- its largest, for
        ``offset_action`` ``"change"``: ``OFFSET_FORMULA``), else the
        action box's waypoint (``RESCALING_FORMULA``)."""
        limits = self.step_limits
        if limits is not None:
            b = limits.action_scale_m
            return (-b, -b, -b), (b, b, b), limits.action
        return tuple(self.box_min_m), tuple(self.box_max_m), "waypoint"

    @property
    def training_command(self) -> str:
        return str(self.provenance.get("command", ""))

    @property
    def training_seed(self) -> int | None:
        seed = self.provenance.get("seed")
        return None if seed is None else int(seed)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["horizon_s"] = self.horizon_s
        return _json_safe(d)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=None, sort_keys=True, allow_nan=False)

    def validate(self, where: str = "<contract>") -> "PolicyContract":
        """Internal consistency: layouts as the flight stack expects, bounds ordered, finite."""
        if self.observation_mode not in OBSERVATION_MODES:
            raise PolicyError(f"{where}: metadata observation_mode = {self.observation_mode!r}: this flight stack "
                              f"knows {', '.join(OBSERVATION_MODES)}")
        layout = observation_layout(self.observation_mode)
        _check_layout(self.observation, layout, "observation", where, f" for observation_mode {self.observation_mode!r}")
        _check_layout(self.action, ACTION_LAYOUT, "action", where)
        for name, vec, n in (
            ("action_normalized_low", self.action_normalized_low, 3),
            ("action_normalized_high", self.action_normalized_high, 3),
            ("box_min_m", self.box_min_m, 3),
            ("box_max_m", self.box_max_m, 3),
        ):
            if len(vec) != n or not all(_finite(v) for v in vec):
                raise PolicyError(f"{where}: metadata {name} = {list(vec)}: expected {n} finite numbers")
        for i in range(3):
            if not self.box_min_m[i] < self.box_max_m[i]:
                raise PolicyError(f"{where}: metadata box_min_m[{i}] must be below box_max_m[{i}]")
            if not self.action_normalized_low[i] < self.action_normalized_high[i]:
                raise PolicyError(f"{where}: metadata action_normalized_low[{i}] must be below the high bound")
        for f in self.observation:
            if f.low is not None and f.high is not None and not f.low <= f.high:
                raise PolicyError(f"{where}: metadata observation {f.name}: low {f.low} above high {f.high}")
        if not (_finite(self.waypoint_interval_s) and self.waypoint_interval_s > 0):
            raise PolicyError(f"{where}: metadata waypoint_interval_s = {self.waypoint_interval_s}: must be > 0")
        if self.max_steps < 1:
            raise PolicyError(f"{where}: metadata max_steps = {self.max_steps}: must be >= 1")
        if self.action_mode not in ACTION_MODES:
            raise PolicyError(f"{where}: metadata action_mode = {self.action_mode!r}: this flight stack knows "
                              f"{', '.join(ACTION_MODES)}")
        if self.observation_mode in PATH_OBSERVATION_MODES and self.action_mode != "offset":
            raise PolicyError(f"{where}: metadata observation_mode = {self.observation_mode!r} with action_mode = {self.action_mode!r}: "
                              f"the path observation is the velocity of an offset policy's path")
        if self.action_mode == "offset":
            tr = self.trained.get("training")
            try:
                self.step_limits
            except (KeyError, TypeError, ValueError) as exc:
                raise PolicyError(f"{where}: metadata trained.training has no valid waypoint_step_max_m and "
                                  f"waypoint_accel_max_mps2 for an offset policy ({type(exc).__name__}: {exc}; "
                                  f"recorded: {sorted(tr) if isinstance(tr, dict) else tr!r})") from None
        if self.rescaling != RESCALING:
            raise PolicyError(f"{where}: metadata rescaling = {self.rescaling!r}: this flight stack only "
                              f"knows {RESCALING!r} (the waypoint box applied inside the graph)")
        names = (self.input_name, self.output_waypoint, self.output_action)
        if names != (INPUT_NAME, OUTPUT_WAYPOINT, OUTPUT_ACTION):
            raise PolicyError(f"{where}: metadata graph names {names}: expected "
                              f"{(INPUT_NAME, OUTPUT_WAYPOINT, OUTPUT_ACTION)}")
        for key in ("command", "seed"):
            if self.provenance.get(key) in (None, ""):
                raise PolicyError(f"{where}: metadata provenance.{key} is missing: the training run is unknown")
        for section in ("vehicle", "tether", "weight", "branch"):
            if not isinstance(self.trained.get(section), dict):
                raise PolicyError(f"{where}: metadata trained.{section} is missing")
        for i, p in enumerate(self.probes):
            if len(p.observation) != len(layout) or len(p.waypoint_m) != len(ACTION_LAYOUT):
                raise PolicyError(f"{where}: metadata probes[{i}] has {len(p.observation)} observation and "
                                  f"{len(p.waypoint_m)} waypoint numbers: expected {len(layout)} "
                                  f"(observation_mode {self.observation_mode!r}) and {len(ACTION_LAYOUT)}")
        return self


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_layout(got: Sequence[FieldSpec], want: Sequence[FieldSpec], what: str, where: str, note: str = "") -> None:
    got_names = [(f.name, f.unit) for f in got]
    want_names = [(f.name, f.unit) for f in want]
    if got_names != want_names:
        raise PolicyError(
            f"{where}: {what} layout {got_names} does not match what the flight stack feeds/reads{note} "
            f"{want_names} (names, order and units must be identical)"
        )


def _json_safe(x: Any) -> Any:
    """Tuples to lists, non-finite floats to None (JSON has no inf)."""
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# --------------------------------------------------------------------------------------------
# Metadata <-> contract
# --------------------------------------------------------------------------------------------


def contract_to_metadata(contract: PolicyContract) -> dict[str, str]:
    """The ``metadata_props`` entries (string to string) for an ONNX file."""
    contract.validate("<export>")
    return {META_SCHEMA_VERSION_KEY: str(contract.schema_version), META_CONTRACT_KEY: contract.to_json()}


def _req(d: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in d:
        raise PolicyError(f"{where}: metadata key {key!r} is missing")
    v = d[key]
    if kind in (float, (int, float)) and isinstance(v, int) and not isinstance(v, bool):
        v = float(v)
    if not isinstance(v, kind) or isinstance(v, bool) and kind is not bool:
        raise PolicyError(f"{where}: metadata {key!r} = {v!r}: expected {getattr(kind, '__name__', kind)}")
    return v


def _floats(v: Any, key: str, where: str) -> tuple[float, ...]:
    if not isinstance(v, list) or not all(_finite(x) for x in v):
        raise PolicyError(f"{where}: metadata {key!r} = {v!r}: expected a list of finite numbers")
    return tuple(float(x) for x in v)


def _fields(v: Any, key: str, where: str) -> tuple[FieldSpec, ...]:
    if not isinstance(v, list):
        raise PolicyError(f"{where}: metadata {key!r}: expected a list of fields")
    out = []
    for i, f in enumerate(v):
        if not isinstance(f, dict) or not isinstance(f.get("name"), str) or not isinstance(f.get("unit"), str):
            raise PolicyError(f"{where}: metadata {key}[{i}] = {f!r}: expected {{name, unit, low, high}}")
        lo, hi = f.get("low"), f.get("high")
        for b in (lo, hi):
            if b is not None and not _finite(b):
                raise PolicyError(f"{where}: metadata {key}[{i}] bound {b!r}: expected a number or null")
        out.append(FieldSpec(f["name"], f["unit"], None if lo is None else float(lo),
                             None if hi is None else float(hi), str(f.get("doc", ""))))
    return tuple(out)


def contract_from_metadata(meta: Mapping[str, str], where: str) -> PolicyContract:
    """Parse and validate the contract from an ONNX file's metadata map; ``where`` names the file.

    Raises ``PolicyError`` for missing metadata, an unknown schema version, bad JSON, a missing or
    mistyped key, or a layout other than the one the flight stack feeds.
    """
    if META_SCHEMA_VERSION_KEY not in meta and META_CONTRACT_KEY not in meta:
        raise PolicyError(
            f"{where}: no policy metadata ({META_SCHEMA_VERSION_KEY!r} and {META_CONTRACT_KEY!r} are absent): "
            f"not a policy exported by policy-export; export it with `policy-export MODEL.zip -o {where}`"
        )
    version = meta.get(META_SCHEMA_VERSION_KEY)
    if version != str(SCHEMA_VERSION):
        raise PolicyError(
            f"{where}: policy metadata schema version {version!r}; this flight stack reads version "
            f"{SCHEMA_VERSION} only (re-export the model with this project's policy-export)"
        )
    text = meta.get(META_CONTRACT_KEY)
    if not text:
        raise PolicyError(f"{where}: metadata key {META_CONTRACT_KEY!r} is missing")
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PolicyError(f"{where}: metadata {META_CONTRACT_KEY!r} is not valid JSON ({exc.msg} at {exc.pos})") from None
    if not isinstance(d, dict):
        raise PolicyError(f"{where}: metadata {META_CONTRACT_KEY!r} must be a JSON object")
    if d.get("schema") != SCHEMA_NAME:
        raise PolicyError(f"{where}: metadata schema = {d.get('schema')!r}: expected {SCHEMA_NAME!r}")
    if d.get("schema_version") != SCHEMA_VERSION:
        raise PolicyError(f"{where}: metadata schema_version {d.get('schema_version')!r} disagrees with "
                          f"{META_SCHEMA_VERSION_KEY} = {version}")
    probes = []
    for i, p in enumerate(_req(d, "probes", list, where)):
        if not isinstance(p, dict):
            raise PolicyError(f"{where}: metadata probes[{i}]: expected an object")
        probes.append(Probe(_floats(p.get("observation"), f"probes[{i}].observation", where),
                            _floats(p.get("waypoint_m"), f"probes[{i}].waypoint_m", where)))
    max_steps = _req(d, "max_steps", int, where)
    c = PolicyContract(
        algorithm=_req(d, "algorithm", str, where),
        observation=_fields(_req(d, "observation", list, where), "observation", where),
        action=_fields(_req(d, "action", list, where), "action", where),
        action_normalized_low=_floats(_req(d, "action_normalized_low", list, where), "action_normalized_low", where),
        action_normalized_high=_floats(_req(d, "action_normalized_high", list, where), "action_normalized_high", where),
        box_min_m=_floats(_req(d, "box_min_m", list, where), "box_min_m", where),
        box_max_m=_floats(_req(d, "box_max_m", list, where), "box_max_m", where),
        waypoint_interval_s=_req(d, "waypoint_interval_s", (int, float), where),
        max_steps=max_steps,
        trained=_req(d, "trained", dict, where),
        accepted=_req(d, "accepted", dict, where),
        provenance=_req(d, "provenance", dict, where),
        probes=tuple(probes),
        parity=d.get("parity", {}) or {},
        export=d.get("export", {}) or {},
        observation_frame=_req(d, "observation_frame", str, where),
        rescaling=_req(d, "rescaling", str, where),
        rescaling_formula=_req(d, "rescaling_formula", str, where),
        input_name=_req(d, "input_name", str, where),
        output_waypoint=_req(d, "output_waypoint", str, where),
        output_action=_req(d, "output_action", str, where),
        schema=d["schema"],
        schema_version=d["schema_version"],
        action_mode=str(d.get("action_mode", LEGACY_ACTION_MODE)),
        observation_mode=str(d.get("observation_mode", LEGACY_OBSERVATION_MODE)),
    )
    return c.validate(where)


# --------------------------------------------------------------------------------------------
# The mission check
# --------------------------------------------------------------------------------------------

#: Mission values a policy depends on: (section, key). Vectors are compared element-wise.
CHECKED_KEYS: tuple[tuple[str, str], ...] = (
    ("vehicle", "name"),
    ("vehicle", "mass_kg"),
    ("vehicle", "max_thrust_n"),
    ("tether", "length_m"),
    ("tether", "mass_kg"),
    ("weight", "mass_kg"),
    ("branch", "position_m"),
    ("branch", "axis"),
    ("branch", "radius_m"),
    ("training", "action_min_m"),
    ("training", "action_max_m"),
    ("training", "waypoint_interval_s"),
    ("training", "max_steps"),
)  # not action_mode (nor the feed-forward keys): what the policy's output means is the policy's, read from its contract

_REL_TOL = 1e-6
_ABS_TOL = 1e-9


def drawn_tether_range(length_m: float, randomise: bool, scale_range: Sequence[float]) -> tuple[float, float]:
    """The tether lengths a training draws (m): ``length_m`` times ``scale_range`` with
    ``randomise_tether``, else the one length. The env's observation bounds and the accepted
    range (``accepted_ranges_for``) both read it."""
    L = float(length_m)
    if not randomise:
        return L, L
    return L * float(scale_range[0]), L * float(scale_range[1])


def accepted_ranges_for(trained: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """What mission values a policy accepts, from the config it was trained with.

    A value the training randomised is accepted over the randomised range (tether length over
    ``tether_scale_range`` x the nominal length, weight mass over ``mass_scale_range``, branch
    radius over ``branch_radius_range_m``, and with ``mocap_noise`` the mocap latency over the
    trained latency plus ``mocap_latency_range_s`` and the noise up to the trained one);
    everything else must equal the trained value (to a relative 1e-6). Strings must be identical. The exporter stores the result, so the flight
    stack applies exactly these ranges and decides nothing itself.
    """
    tr = trained.get("training", {})
    out: dict[str, Any] = {}
    for section, key in CHECKED_KEYS:
        v = trained.get(section, {}).get(key)
        if v is None:
            continue
        name = f"{section}.{key}"
        if isinstance(v, str):
            out[name] = v
        elif isinstance(v, list):
            for i, x in enumerate(v):
                out[f"{name}[{i}]"] = _tol_range(float(x))
        else:
            out[name] = _tol_range(float(v))
    if tr.get("randomise_tether") and "tether.length_m" in out:
        out["tether.length_m"] = list(drawn_tether_range(trained["tether"]["length_m"], True, tr["tether_scale_range"]))
    if tr.get("randomise_mass") and "weight.mass_kg" in out:
        lo, hi = tr["mass_scale_range"]
        m = float(trained["weight"]["mass_kg"])
        out["weight.mass_kg"] = [m * float(lo), m * float(hi)]
    if tr.get("randomise_branch_radius") and "branch.radius_m" in out:
        lo, hi = tr["branch_radius_range_m"]
        out["branch.radius_m"] = [float(lo), float(hi)]
    mocap = trained.get("mocap", {})
    if tr.get("mocap_noise") and "latency_s" in mocap and "noise_std_m" in mocap:
        # trained on noisy, late observations (PerchingEnv: the [mocap] noise on every position,
        # the [mocap] latency plus one drawn from mocap_latency_range_s per episode): a mission's
        # latency inside that span and noise up to the trained one. A policy trained without them
        # has no mocap entry (it was never tested against either)
        base = float(mocap["latency_s"])
        lo, hi = tr.get("mocap_latency_range_s", [0.0, 0.0])
        out["mocap.latency_s"] = [base + float(lo), base + float(hi)]
        out["mocap.noise_std_m"] = [0.0, float(mocap["noise_std_m"])]
    return out


def _tol_range(x: float) -> list[float]:
    d = max(abs(x) * _REL_TOL, _ABS_TOL)
    return [x - d, x + d]


def _mission_value(cfg: Any, dotted: str) -> Any:
    """Read ``section.key`` or ``section.key[i]`` from a MissionConfig (or None if absent)."""
    base, _, idx = dotted.partition("[")
    section, _, key = base.partition(".")
    obj = getattr(getattr(cfg, section, None), key, None)
    if idx:
        i = int(idx.rstrip("]"))
        return obj[i] if isinstance(obj, (list, tuple)) and i < len(obj) else None
    return obj


def mission_mismatches(contract: PolicyContract, cfg: Any) -> list[str]:
    """Every way the mission ``cfg`` (a ``MissionConfig``) differs from what the policy accepts.

    Empty means the policy may fly this mission. Each entry names the key, the mission's value
    and what the policy was trained for, so an operator can see why a flight was refused.
    """
    problems: list[str] = []
    offset = contract.action_mode == "offset"
    framed = PolicyFrame.applies(contract)
    for name, want in contract.accepted.items():
        if framed and name.startswith("branch.position_m["):
            continue  # a path policy flies in the branch's frame (flightstack.core.policy_frame)
        got = _mission_value(cfg, name)
        if got is None:
            problems.append(f"{name}: the mission config has no such value (policy expects {want})")
        elif isinstance(want, str):
            if got != want:
                problems.append(f"{name} = {got!r}: the policy was trained for {want!r}")
        elif isinstance(want, list) and len(want) == 2:
            if isinstance(got, bool) or not isinstance(got, (int, float)):
                problems.append(f"{name} = {got!r}: expected a number in [{want[0]:.6g}, {want[1]:.6g}]")
            elif not float(want[0]) <= float(got) <= float(want[1]):
                problems.append(f"{name} = {got:.6g}: the policy accepts [{want[0]:.6g}, {want[1]:.6g}] "
                                f"(trained for {_trained_value(contract, name)})")
        else:
            problems.append(f"{name}: unreadable accepted range {want!r} in the policy metadata")
    # The start must be an observation the policy has seen the bounds of (in its frame).
    start = getattr(getattr(cfg, "start", None), "position_m", None)
    if start is not None:
        frame = PolicyFrame.for_mission(contract, cfg)
        seen = [float(v) for v in frame.to_policy(approach_start(contract, cfg) if hasattr(cfg, "approach") else start)]
        same = all(abs(a - float(b)) <= 1e-9 for a, b in zip(seen, start))
        what = "start.position_m" if same else "the approach start in the policy's frame"
        for i, f in enumerate(contract.observation[:3]):
            if (f.low is not None and seen[i] < f.low) or (f.high is not None and seen[i] > f.high):
                problems.append(f"{what}[{i}] = {seen[i]:.6g}: outside the policy's observation "
                                f"bounds for {f.name} [{f.low}, {f.high}]")
    if offset and hasattr(cfg, "flight_volume") and hasattr(cfg, "tether"):
        # translated, the task is the trained one but for the floor: the hang must clear it
        reach = float(cfg.tether.length_m) + abs(float(cfg.vehicle.tether_attach_m[2]))
        low = float(cfg.branch.position_m[2]) - reach
        if low < float(cfg.flight_volume.min_m[2]):
            problems.append(f"branch.position_m[2] = {float(cfg.branch.position_m[2]):.6g}: the vehicle hanging on "
                            f"its {float(cfg.tether.length_m):.3g} m tether would reach {low:.3g} m, under the "
                            f"flight volume's floor {float(cfg.flight_volume.min_m[2]):.3g} m")
    return problems


#: ``[sim]`` keys the world check leaves out: the seed picks random draws, not the world a policy
#: was trained in (evaluating on other seeds is the point of an evaluation)
SIM_KEYS_NOT_COMPARED: tuple[str, ...] = ("seed",)

#: ``[sim]`` settings added after policies were trained, each with the value that is the world
#: as it was before the setting existed: a policy recording nothing for one was trained there
SIM_BEFORE_THE_SETTING: dict[str, Any] = {"px4_thrust_floor": "vertical"}


def sim_mismatches(contract: PolicyContract, cfg: Any) -> list[str]:
    """Each ``[sim]`` setting the policy's training recorded (``trained.sim``) that the mission's
    ``[sim]`` differs from, named by key with both values; then the mission's ``[sim]`` keys the
    policy recorded nothing for (a setting added after it was trained: the policy saw that
    setting's default of its day, which need not be today's).

    Why a separate list from ``mission_mismatches``, and why its entries are warnings, not
    refusals: ``[sim]`` is the simulated world (physics rate, substeps, solver, tether model),
    not the vehicle, the tether or the policy's frame. A real flight does not use it at all, and
    a simulated mission in another world is a legitimate experiment (sim-to-sim transfer, a new
    tether model). But a policy that flies a world it was not trained in should not do so
    silently: the result may not be the policy's. Numbers are compared to a relative 1e-9
    (JSON round trip), anything else exactly.
    """
    recorded = contract.trained.get("sim")
    if not isinstance(recorded, Mapping):
        return ["sim: the policy's metadata records no [sim] settings (trained.sim): its world is unknown"]
    rec = {**SIM_BEFORE_THE_SETTING, **recorded}  # a setting newer than the policy: the world before it
    mission = getattr(cfg, "sim", None)
    out: list[str] = []
    for key in sorted(rec):
        if key in SIM_KEYS_NOT_COMPARED:
            continue
        want = rec[key]
        if mission is None or not hasattr(mission, key):
            out.append(f"sim.{key}: the mission config has no such setting (the policy was trained with {want!r})")
            continue
        got = getattr(mission, key)
        if not _same_setting(got, want):
            out.append(f"sim.{key} = {got!r} in the mission, the policy was trained with {want!r}"
                       + ("" if key in recorded else " (before the setting existed)"))
    if mission is not None and hasattr(mission, "__dataclass_fields__"):
        for key in mission.__dataclass_fields__:
            if key not in rec and key not in SIM_KEYS_NOT_COMPARED:
                out.append(f"sim.{key} = {getattr(mission, key)!r} in the mission: not recorded by the policy "
                           f"(a setting newer than its training)")
    return out


def px4_mismatches(contract: PolicyContract, cfg: Any) -> list[str]:
    """Each PX4 parameter the mission's ``[px4]`` sets otherwise than the policy's training did
    (``trained.px4``: the vehicle's tune the policy's world ran, PX4's defaults for every other
    parameter), named with both values. Warnings, as ``sim_mismatches``: the position loop's gains
    decide how the vehicle follows the policy's path (``docs/world.md``, "The vehicle's
    position-loop tune"), and a mission flown under another tune is a legitimate experiment, but
    not a silent one. A parameter one side leaves unset is PX4's default there
    (``px4_params.default_params``): set to the default on the other side it is the same tune.
    Nothing for a policy whose metadata records no ``[px4]``."""
    return tune_mismatches(contract.trained.get("px4"), getattr(cfg, "px4", None))


def tune_mismatches(trained: Mapping[str, Any] | None, mission_px4: Mapping[str, Any] | None) -> list[str]:
    """``px4_mismatches`` on the two ``[px4]`` tables themselves (a policy's recorded one, a
    mission's): what perch-eval compares for a model whose record is not an ONNX contract."""
    if not isinstance(trained, Mapping):
        return []
    rec = dict(trained)
    mission = dict(mission_px4 or {})
    defaults = default_params()
    out: list[str] = []
    for name in sorted(set(rec) | set(mission)):
        want, got = rec.get(name), mission.get(name)
        if _same_setting(defaults.get(name) if got is None else got, defaults.get(name) if want is None else want):
            continue
        out.append(f"px4.{name} = {'PX4 default' if got is None else repr(got)} in the mission, the policy was "
                   f"trained with {'PX4 default' if want is None else repr(want)}")
    return out


def _same_setting(got: Any, want: Any) -> bool:
    if isinstance(got, bool) or isinstance(want, bool):
        return got is want or got == want and type(got) is type(want)
    if isinstance(got, (int, float)) and isinstance(want, (int, float)):
        return math.isclose(float(got), float(want), rel_tol=1e-9, abs_tol=1e-12)
    if isinstance(got, (list, tuple)) and isinstance(want, (list, tuple)):
        return len(got) == len(want) and all(_same_setting(a, b) for a, b in zip(got, want))
    return got == want


def _trained_value(contract: PolicyContract, name: str) -> str:
    base, _, idx = name.partition("[")
    section, _, key = base.partition(".")
    v = contract.trained.get(section, {}).get(key)
    if idx and isinstance(v, list):
        i = int(idx.rstrip("]"))
        v = v[i] if i < len(v) else None
    return "?" if v is None else f"{v:.6g}" if isinstance(v, float) else repr(v)


# --------------------------------------------------------------------------------------------
# Human-readable
# --------------------------------------------------------------------------------------------


def _b(v: float | None) -> str:
    return "-inf/inf" if v is None else f"{v:.6g}"


def _format_parity(pa: Mapping[str, Any]) -> list[str]:
    def g(key: str) -> str:
        v = pa.get(key)
        return f"{v:.3g}" if isinstance(v, (int, float)) else "?"

    out = [f"  parity at export (tolerance {g('tolerance')}): {pa.get('n_observations')} observations "
           f"({pa.get('n_random')} random in bounds + {pa.get('n_rollout')} from rollouts): max |action| error "
           f"{g('max_abs_action_error')}, max |waypoint| error {g('max_abs_waypoint_error_m')} m"]
    for e in pa.get("episodes", []) or []:
        if not isinstance(e, Mapping):
            continue
        if e.get("identical"):
            out.append(f"    episode seed {e.get('seed')}: ONNX and SB3 fly the same {e.get('steps_sb3')} waypoints")
        else:
            out.append(f"    episode seed {e.get('seed')}: same waypoints for {e.get('closed_loop_identical_steps')} of "
                       f"{e.get('steps_sb3')} until the simulation parted (step {e.get('observations_diverge_step')}; "
                       f"SB3 with 1-ulp nudged actions parts at {e.get('control_1ulp_diverge_step')}); on SB3's "
                       f"observations max error {e.get('teacher_forced_max_waypoint_error_m', float('nan')):.3g} m")
    return out


def format_contract(c: PolicyContract, where: str = "") -> str:
    """A readable summary (what ``policy-export inspect`` prints)."""
    lines = [
        f"policy: {where}" if where else "policy:",
        f"  schema: {c.schema} v{c.schema_version}",
        f"  algorithm: {c.algorithm}",
        f"  graph: input {c.input_name!r} float32 [batch, {len(c.observation)}] -> "
        f"{c.output_waypoint!r} float32 [batch, {len(c.action)}] (world ENU m), "
        f"{c.output_action!r} float32 [batch, {len(c.action)}] (env action)",
        f"  observation ({c.observation_mode}; {c.observation_frame}):",
    ]
    for i, f in enumerate(c.observation):
        lines.append(f"    [{i}] {f.name:<10} {f.unit:<6} [{_b(f.low)}, {_b(f.high)}]  {f.doc}")
    lines.append(f"  action: rescaling {c.rescaling}: {c.rescaling_formula}")
    for i, f in enumerate(c.action):
        lines.append(f"    [{i}] {f.name:<10} {f.unit:<6} [{_b(c.box_min_m[i])}, {_b(c.box_max_m[i])}]  {f.doc}")
    lines.append(f"    normalized action in [{', '.join(map(_b, c.action_normalized_low))}] .. "
                 f"[{', '.join(map(_b, c.action_normalized_high))}]")
    lines.append(f"  timing: waypoint interval {c.waypoint_interval_s:g} s, horizon {c.max_steps} waypoints "
                 f"({c.horizon_s:g} s)")
    t = c.trained
    v, te, w, br = (t.get(k, {}) for k in ("vehicle", "tether", "weight", "branch"))
    lines.append(f"  trained for: vehicle {v.get('name')!r} {v.get('mass_kg')} kg, max thrust {v.get('max_thrust_n')} N; "
                 f"tether {te.get('length_m')} m / {te.get('mass_kg')} kg; weight {w.get('mass_kg')} kg; "
                 f"branch at {br.get('position_m')} along {br.get('axis')}, radius {br.get('radius_m')} m")
    lines.append("  accepted mission values:")
    for k, val in c.accepted.items():
        shown = repr(val) if isinstance(val, str) else f"[{val[0]:.6g}, {val[1]:.6g}]"
        lines.append(f"    {k}: {shown}")
    p = c.provenance
    lines.append(f"  training: command: {p.get('command')}")
    lines.append(f"            seed: {p.get('seed')}  timesteps: {p.get('num_timesteps')}  config: {p.get('config_source')}")
    if p.get("model_file"):
        lines.append(f"            model: {p.get('model_file')} sha256 {p.get('model_sha256')}")
    if p.get("code_changed_since_training"):
        lines.append(f"            changed since training (at export): {', '.join(p['code_changed_since_training'])}")
    if p.get("versions"):
        lines.append(f"            versions: {json.dumps(p['versions'], sort_keys=True)}")
    if c.parity:
        lines.extend(_format_parity(c.parity))
    if c.export:
        lines.append("  export: " + ", ".join(f"{k} {v}" for k, v in sorted(c.export.items())))
    lines.append(f"  probes: {len(c.probes)} reference pairs checked at load")
    return "\n".join(lines)
