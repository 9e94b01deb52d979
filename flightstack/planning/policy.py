"""The onboard policy: an exported ONNX actor, its contract checked, run by onnxruntime.

Why this module is strict: the companion computer has onnxruntime and numpy, nothing else, and
the policy it loads decides where a drone on a tether flies next. Everything the network's
numbers mean (observation order and units, the waypoint box, the timing, the tether and weight
it was trained for) is read from the file's own metadata (``flightstack.core.policy_contract``), and
the file is refused, with its name and the reason, when

* it cannot be read or is not an ONNX model,
* it has no policy metadata, or metadata of another schema version,
* its graph's inputs or outputs are not the ``[batch, n] -> [batch, 3]`` float32 the contract
  describes (names included; ``n`` the length of the contract's observation, 5 for
  ``observation_mode = "paper"``, 8 for ``"path"``, 9 for ``"path_tether"``, 11 for ``"path_lag"``),
* onnxruntime here does not reproduce the exporter's reference outputs (the stored probes),
* or (``load_policy(path, config)``) the mission differs from what the policy accepts.

The rescaling from the actor's [-1, 1] to the waypoint box happens inside the graph; this module
applies nothing on top, so the flight stack never guesses a box.

The single-observation call (``OnnxPolicy.waypoint`` / ``__call__``) is the 100 Hz path: one
preallocated float32 input buffer, onnxruntime writing straight into a preallocated output buffer
through an IO binding, one thread. It is not thread-safe (one policy object per caller).

Use::

    from flightstack.core.config import load_config
    from flightstack.planning.policy import load_policy

    cfg = load_config("mission_configs/nominal.toml")
    policy = load_policy("policies/sacfd_A_Aminus.onnx", cfg)   # raises PolicyError on any doubt
    wp = policy.waypoint([x, y, z, w, eta])                      # (3,) float64 ("paper"; see contract.observation)
    action, _ = policy.predict(obs_batch, deterministic=True)    # env action, SB3-style
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import onnxruntime as ort

from flightstack.core.errors import PolicyError
from flightstack.core.policy_contract import (
    ACTION_LAYOUT,
    PARITY_TOLERANCE,
    PolicyContract,
    contract_from_metadata,
    format_contract,
    mission_mismatches,
)

__all__ = ["OnnxPolicy", "load_policy", "read_contract", "PolicyError"]

N_ACT = len(ACTION_LAYOUT)


def _fields(c: PolicyContract) -> str:
    """The contract's observation fields by name, for error messages."""
    return ", ".join(f.name for f in c.observation)


def _short(exc: BaseException) -> str:
    """onnxruntime's messages carry C++ file paths and stack bits: keep the first useful line."""
    text = str(exc).strip().splitlines()
    first = text[0] if text else type(exc).__name__
    if "] : " in first:  # "[ONNXRuntimeError] : 7 : INVALID_PROTOBUF : Load model ... failed:..."
        first = first.split("] : ", 1)[1]
    return first[:300]


def _session(path: Path, threads: int) -> ort.InferenceSession:
    if not path.exists():
        raise PolicyError(f"{path}: policy file not found")
    if not path.is_file():
        raise PolicyError(f"{path}: not a file")
    so = ort.SessionOptions()
    so.intra_op_num_threads = int(threads)
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.log_severity_level = 3  # errors only: a refusal is reported by us, with the file name
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own C-extension classes
        hint = ""
        if zipfile.is_zipfile(path):
            hint = "; it is a zip archive, perhaps an SB3 model: export it with `policy-export MODEL.zip -o POLICY.onnx`"
        raise PolicyError(f"{path}: not a loadable ONNX model ({_short(exc)}){hint}") from None


def _dims(shape: Sequence[Any]) -> list[Any]:
    """A graph tensor's shape as onnxruntime reports it: fixed sizes as numbers, symbolic ones
    by their own symbol (``dim_param``, e.g. ``'N'``), and ``'?'`` for a dimension the graph
    leaves unnamed and unknown."""
    return [d if isinstance(d, int) else (d if isinstance(d, str) and d else "?") for d in shape]


def _check_graph(sess: ort.InferenceSession, c: PolicyContract, where: str) -> None:
    """The graph's real inputs and outputs must be what the contract (and this code) expects."""
    ins = sess.get_inputs()
    if len(ins) != 1 or ins[0].name != c.input_name:
        raise PolicyError(f"{where}: graph inputs {[i.name for i in ins]}: expected one input {c.input_name!r}")
    shape = ins[0].shape
    n_obs = len(c.observation)
    if ins[0].type != "tensor(float)" or len(shape) != 2 or shape[1] != n_obs or (
        isinstance(shape[0], int) and shape[0] != 1
    ):
        raise PolicyError(
            f"{where}: graph input {c.input_name!r} is {ins[0].type} {_dims(shape)}: the flight stack "
            f"feeds float32 [batch, {n_obs}] ({_fields(c)}; observation_mode {c.observation_mode!r}); "
            f"expected tensor(float) of 2 dimensions: the batch (symbolic or 1) and {n_obs}"
        )
    outs = {o.name: o for o in sess.get_outputs()}
    for name in (c.output_waypoint, c.output_action):
        o = outs.get(name)
        if o is None:
            raise PolicyError(f"{where}: graph has no output {name!r} (outputs: {sorted(outs)})")
        if o.type != "tensor(float)" or len(o.shape) != 2 or o.shape[1] != N_ACT:
            raise PolicyError(
                f"{where}: graph output {name!r} is {o.type} {_dims(o.shape)}: the flight stack reads "
                f"float32 [batch, {N_ACT}] ({', '.join(f.name for f in ACTION_LAYOUT)}); "
                f"expected tensor(float) of 2 dimensions: the batch (any size) and {N_ACT}"
            )


def read_contract(path: str | Path) -> PolicyContract:
    """Only the contract of a policy file (loads the graph, checks nothing against a mission)."""
    p = Path(path)
    sess = _session(p, 1)
    return contract_from_metadata(sess.get_modelmeta().custom_metadata_map, str(p))


class OnnxPolicy:
    """A loaded, checked policy. Build it with ``load_policy``."""

    def __init__(self, path: Path, session: ort.InferenceSession, contract: PolicyContract):
        self.path = path
        self.contract = contract
        self._sess = session
        self._in_name = contract.input_name
        self._wp_name = contract.output_waypoint
        self._act_name = contract.output_action
        self.obs_low = np.array([-np.inf if f.low is None else f.low for f in contract.observation])
        self.obs_high = np.array([np.inf if f.high is None else f.high for f in contract.observation])
        self.box_min_m = np.array(contract.box_min_m, dtype=np.float64)
        self.box_max_m = np.array(contract.box_max_m, dtype=np.float64)
        self.n_obs = len(contract.observation)  # the contract's observation (observation_mode), validated at load
        # The fast path: fixed buffers bound once; onnxruntime reads _obs and writes _wp in place.
        self._obs = np.zeros((1, self.n_obs), dtype=np.float32)
        self._wp = np.zeros((1, N_ACT), dtype=np.float32)
        self._act = np.zeros((1, N_ACT), dtype=np.float32)
        self._bind_wp = self._bind(self._wp_name, self._wp)
        self._bind_act = self._bind(self._act_name, self._act)

    def _bind(self, output: str, buf: np.ndarray) -> Any:
        b = self._sess.io_binding()
        b.bind_cpu_input(self._in_name, self._obs)
        b.bind_output(output, "cpu", 0, np.float32, list(buf.shape), buf.ctypes.data)
        return b

    # ---- the 100 Hz path ----
    def waypoint(self, observation: Sequence[float] | np.ndarray) -> np.ndarray:
        """The graph's ``waypoint_m`` (3,) float64 for one observation (``n_obs``,): for a ``"box"`` policy
        the next waypoint (absolute, world ENU, m); for an ``"offset"`` one the requested step (m),
        which only the step rule turns into a waypoint (``flightstack.core.waypoint_step``: the
        closed loop and the rollout ask ``action`` and apply it).

        The observation is the contract's (drone_x, drone_y, drone_z, wraps, progress, and for
        the path modes path_vx, path_vy, path_vz, and for ``"path_tether"`` tether_length_m:
        ``policy_contract.policy_observation``). The
        graph clips it to the trained bounds (as the env does); a NaN in it gives NaN waypoints,
        which the caller must refuse (``flightstack.planning.planner.rollout`` does), since no finite
        answer would be honest.
        """
        try:
            self._obs[0] = observation
        except (ValueError, TypeError):
            raise self._bad_obs(observation) from None
        self._sess.run_with_iobinding(self._bind_wp)
        return self._wp[0].astype(np.float64)

    __call__ = waypoint

    def action(self, observation: Sequence[float] | np.ndarray) -> np.ndarray:
        """The env's action (3,) in [-1, 1] for one observation (what ``PerchingEnv.step`` takes)."""
        try:
            self._obs[0] = observation
        except (ValueError, TypeError):
            raise self._bad_obs(observation) from None
        self._sess.run_with_iobinding(self._bind_act)
        return self._act[0].astype(np.float64)

    def _bad_obs(self, observation: Any) -> PolicyError:
        return PolicyError(f"{self.path}: observation of shape {np.shape(observation)}: expected {self.n_obs} numbers "
                           f"({_fields(self.contract)}; observation_mode {self.contract.observation_mode!r})")

    # ---- batches and SB3 compatibility (evaluation in the training env) ----
    def run(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(waypoints [n, 3], actions [n, 3]) for observations [n, n_obs] (float32 results)."""
        x = np.asarray(observations, dtype=np.float32)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.n_obs:
            raise PolicyError(f"{self.path}: observation shape {tuple(np.shape(observations))}: expected "
                              f"({self.n_obs},) or (n, {self.n_obs}) ({_fields(self.contract)}; observation_mode "
                              f"{self.contract.observation_mode!r})")
        wp, act = self._sess.run([self._wp_name, self._act_name], {self._in_name: x})
        return wp, act

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """SB3's ``model.predict`` signature: (env action, None); batched or single observation.

        Only the deterministic actor is exported: ``deterministic=False`` is refused rather than
        silently giving the deterministic action.
        """
        if not deterministic:
            raise PolicyError(f"{self.path}: the exported policy is the deterministic actor only")
        obs = np.asarray(observation)
        _, act = self.run(obs)
        return (act[0] if obs.ndim == 1 else act), None

    # ---- checks ----
    def mission_mismatches(self, config: Any) -> list[str]:
        """Every way ``config`` (a MissionConfig) differs from what this policy accepts."""
        return mission_mismatches(self.contract, config)

    def check_mission(self, config: Any) -> None:
        """Raise ``PolicyError`` naming this file and every mismatch, if there is any."""
        problems = self.mission_mismatches(config)
        if problems:
            src = getattr(config, "source", "<config>")
            raise PolicyError(
                f"{self.path}: policy does not fit the mission {src}:\n  " + "\n  ".join(problems)
            )

    def observation_in_bounds(self, observation: Sequence[float] | np.ndarray) -> bool:
        """Whether an observation lies inside the bounds the policy was trained on."""
        o = np.asarray(observation, dtype=np.float64)
        return bool(np.all(o >= self.obs_low) and np.all(o <= self.obs_high))

    def self_test(self) -> float:
        """Run the stored probes; refuse the file if onnxruntime here does not reproduce them.

        Returns the largest absolute error seen (m).
        """
        c = self.contract
        if not c.probes:
            raise PolicyError(f"{self.path}: metadata holds no reference probes: cannot verify the graph")
        worst = 0.0
        lo, hi, what = c.output_range  # an offset graph gives the requested step, a box one the waypoint
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        for i, p in enumerate(c.probes):
            got = self.waypoint(p.observation)
            err = float(np.max(np.abs(got - np.asarray(p.waypoint_m))))
            worst = max(worst, err)
            if not err <= PARITY_TOLERANCE:
                raise PolicyError(
                    f"{self.path}: probe {i}: the graph gives waypoint {got.tolist()} for observation "
                    f"{list(p.observation)}, the exporter recorded {list(p.waypoint_m)} "
                    f"(error {err:.3g} > {PARITY_TOLERANCE:g}): graph and metadata disagree"
                )
            if np.any(got < lo - PARITY_TOLERANCE) or np.any(got > hi + PARITY_TOLERANCE):
                raise PolicyError(f"{self.path}: probe {i}: {what} {got.tolist()} is outside "
                                  f"{lo.tolist()} .. {hi.tolist()} of the metadata")
        return worst

    def describe(self) -> str:
        return format_contract(self.contract, str(self.path))

    def __repr__(self) -> str:
        return f"OnnxPolicy({str(self.path)!r}, algorithm={self.contract.algorithm!r})"


def load_policy(path: str | Path, config: Any = None, *, threads: int = 1, self_test: bool = True) -> OnnxPolicy:
    """Load an exported policy and check it; the one entry point for the flight stack.

    ``config``: a ``MissionConfig`` to check the policy against (tether, weight, branch, vehicle,
    action box, timing); ``None`` skips that check (evaluation sweeps that vary the world on
    purpose). ``self_test``: run the stored probes (a few tens of microseconds).
    Raises ``PolicyError`` naming the file and what is wrong.
    """
    p = Path(path)
    sess = _session(p, threads)
    try:
        meta = sess.get_modelmeta().custom_metadata_map
    except Exception as exc:
        raise PolicyError(f"{p}: cannot read the model metadata ({_short(exc)})") from None
    contract = contract_from_metadata(meta, str(p))
    _check_graph(sess, contract, str(p))
    policy = OnnxPolicy(p, sess, contract)
    if self_test:
        policy.self_test()
    if config is not None:
        policy.check_mission(config)
    return policy
