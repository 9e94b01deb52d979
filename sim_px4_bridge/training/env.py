"""``PerchingEnv``: the gymnasium env over the simulated perching world and its PX4-like control.

Why this shape (paper Sec. III):

* Observation ``[x, y, z, w, eta]``: the drone's world position (from mocap: optionally noisy and
  late), the wrap count w(t) and the task progress eta = step / max_steps in [0, 1]; with
  ``[training] observation_mode = "path"`` also the path's own velocity (the step flown to the
  current waypoint over the interval, 3 numbers in m/s): with the offset action the step flown
  depends on the previous one, which the paper's observation does not hold. Made by
  ``flightstack.core.policy_contract.policy_observation``, the builder the flight stack's closed
  loop and open-loop rollout use, and clipped to the observation space's bounds.
* Action: the next waypoint, ``[-1, 1]^3`` scaled to the config's box (``action_min_m`` ..
  ``action_max_m``: absolute world ENU coordinates, not offsets from the branch; the nominal box
  x -2.5..2.5, y -0.5..0.5, z 1.5..4.0 m surrounds the branch at (0, 0, 2.7)). The waypoint is tracked for
  ``waypoint_interval_s`` (12 world steps at 240 Hz for 0.05 s) by the same ``Px4Controller`` the
  PX4 bridge runs, as an offboard position setpoint with a velocity feed-forward clipped to
  ``waypoint_velocity_ff_max_mps``: ``waypoint_ff_mode = "reach"`` (default) feeds
  (waypoint - position) / interval, "fly there within this interval"; ``"difference"`` feeds
  (waypoint - previous waypoint) / interval, the way a path is streamed to PX4 (the rule is
  ``flightstack.core.waypoint_ff``, shared with the flight stack's closed loop). Without any
  feed-forward PX4's 0.95/s position gain lags a 2 m/s path by 2 m and no agile path can be
  flown; replaying the real flights, "reach" perched with both A flights and "difference" with
  none.
* Hand-over (``[training] hand_over_at_target_wraps``, on by default): the flight stack ends its
  approach when the wrap count reaches ``[wrapping] target_wraps`` and holds (it brakes to a
  stop, then moves to the descent entry at ``entry_speed_mps``: ``flightstack.mission.phases.
  wrapping``). The env does the same: from the step after the count first reaches the target the
  actions are ignored and the position target is that hold, the rewards are paid as ever on the
  state flown, and ``info["policy_flying"]`` is False. So what an episode ends in is what a
  mission would hand to its descent, and the policy is not trained for a flight after the
  target that no mission flies.
  With ``hand_over_ends_episode`` the episode ends at the hand-over instead (the verdict's descent
  check then flies the mission's settle and descent from that state), the steps it cuts off paid
  at the hand-over step's reward.
* Reward: ``rewards.total_reward`` (pure, tested), phases by w.
* Episode: at most ``max_steps`` waypoints (60, i.e. 3 s; truncation); terminated early on a
  collision of the drone's body (with ``[training] fouling_ends_episode``, also of the weight or
  the cord with the drone: the perch definition's fouling, a crash on a vehicle), when the drone
  is ``early_stop_distance_m`` from the branch,
  on a physics fault (non-finite or > ``blowup_speed_mps`` drone state), or when the world
  flags its tether integration as diverged (``WorldState.diverged``: the weight moved faster
  than 30 m/s, docs/world.md). A diverged step is a failure (``info["diverged"]``, never a
  success) and pays only ``collision_penalty`` plus the terminal charge below: none of the shaped
  terms, which would be computed from a state that is not physical. An early termination is
  charged ``terminal_penalty_per_remaining_step`` for every step it cuts off: phase I rewards
  are negative far from the branch, and without the charge a crash paid better than flying on.
  With ``[training] abort_on_tracking_error`` an episode also ends where the flight stack's closed
  loop would abort its approach (while the policy flies: the drone farther than the approach's
  limit (``health_checks.approach_tracking_limit``: ``[approach] tracking_error_max_m``, the
  wrapping hold's once the cord is over the bar) from the path of the last ``tracking_lag_s``,
  ``flightstack.mission.closed_loop.commanded_path_error``): ``info["tracking_abort"]``, never a
  success, charged as any early end. That error is in every step's ``info["tracking_error_m"]``
  while the policy flies (None after the hand-over): perch-eval's ``max_tracking_error_m``.
* Success (``info["success"]``, at the episode's end): the physical perch of ``sim_px4_bridge.perch``
  (``PerchTracker``), the one definition evaluation, sweeps and missions use too, with each
  sub-criterion in the info: ``on_bar`` (final w >= 1 and the cord still on the bar),
  ``clearance`` (the hull kept propeller reach + branch radius + 5 cm from the axis, no body
  contact, fault or divergence), ``no_fouling`` (weight and cord kept off the drone) and
  ``descends`` (with ``[training] check_descent``: the flight stack's descent flown from the end
  state hangs; None when skipped, as in training); ``info["two_wraps"]`` success with w >= 2.
* Observers: ``world_step_hook`` (None, or a callable given each ``WorldState``) is called after
  every world step inside ``step``: ``rollout.rollout`` sets it for an episode's observer (the
  sweep checks the weight-tether overlap at every control step); the env itself never sets it.
* Randomisation (each switch in ``[training]``): start on an arc about the branch, tether
  length, weight mass, branch radius, mocap noise and latency. Draws use the env's own
  ``np_random``, so ``reset(seed=s)`` gives the same episode bit for bit.

Tether joint-rate clamp: the world's ``[sim] tether_max_joint_rate_radps`` is the one place
(the env sets no clamp of its own). With the multibody tether the world's default (1e4: off)
diverges in nearly every episode of this env: measured with random actions from random starts,
10 of 10 episodes and all six demonstrations diverged; with 60 rad/s 7 of 10 and 5 of 6. Runs on
that tether therefore pass ``--set sim.tether_max_joint_rate_radps=60`` (recorded in each run's
config).
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from flightstack.core.config import MissionConfig
from flightstack.core.overrides import NOMINAL_CONFIG, mission_config
from flightstack.core.policy_contract import (PATH_OBSERVATION_MODES, drawn_tether_range, observation_layout,
                                              policy_observation, task_progress)
from flightstack.core.waypoint_ff import waypoint_feedforward
from flightstack.core.waypoint_step import StepLimits, action_for_step, next_waypoint, path_feedforward
from flightstack.mission.closed_loop import braking_point, commanded_path_error, lag_steps
from flightstack.mission.phases.health_checks import approach_tracking_limit
from flightstack.mission.phases.wrapping import descent_entry
from flightstack.mission.phases.motion import move_toward
from sim_px4_bridge.perch import TWO_WRAPS, PerchTracker
from sim_px4_bridge.px4.control import PositionTarget
from sim_px4_bridge.training.registration import ENV_ID, register_envs
from sim_px4_bridge.training.rewards import RewardInputs, total_reward
from sim_px4_bridge.world.descent_check import descent_outcome
from sim_px4_bridge.world.perching_world import PerchingWorld, tether_of_length

__all__ = ["PerchingEnv", "ENV_ID", "register_envs", "default_config"]

DEFAULT_CONFIG = NOMINAL_CONFIG


def default_config(path: str | Path | None = None) -> MissionConfig:
    """The mission config the env uses (nominal unless a path is given)."""
    return mission_config(path)


def tether_length_range(cfg: MissionConfig) -> tuple[float, float]:
    """The tether lengths an env of ``cfg`` draws (m): ``policy_contract.drawn_tether_range``."""
    tc = cfg.training
    return drawn_tether_range(cfg.tether.length_m, tc.randomise_tether, tc.tether_scale_range)


class PerchingEnv(gym.Env):
    """Waypoint-level tethered perching. See the module docstring."""

    metadata = {"render_modes": []}

    def __init__(self, config: MissionConfig | str | Path | None = None, seed: int | None = None,
                 training_overrides: dict[str, Any] | None = None) -> None:
        super().__init__()
        cfg = config if isinstance(config, MissionConfig) else default_config(config)
        if training_overrides:
            cfg = cfg.replace(training=dict(training_overrides))
        self.config = cfg
        self.tcfg = tc = cfg.training
        self.world = PerchingWorld(cfg, seed=0 if seed is None else seed)
        self.branch = np.asarray(cfg.branch.position_m, dtype=np.float64)
        self.act_lo = np.asarray(tc.action_min_m, dtype=np.float64)
        self.act_hi = np.asarray(tc.action_max_m, dtype=np.float64)
        self.n_sub = max(1, int(round(tc.waypoint_interval_s / self.world.dt)))
        self.interval = self.n_sub * self.world.dt
        self.offset_action = tc.action_mode == "offset"
        self.step_limits = StepLimits.from_training(tc, self.interval)
        self._track_back = lag_steps(cfg.approach.tracking_lag_s, self.interval)
        self.max_steps = int(tc.max_steps)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        fv_lo = np.minimum(np.asarray(cfg.flight_volume.min_m), self.branch - tc.early_stop_distance_m) - 1.0
        fv_hi = np.maximum(np.asarray(cfg.flight_volume.max_m), self.branch + tc.early_stop_distance_m) + 1.0
        self.obs_lo = np.concatenate([fv_lo, [-10.0, 0.0]]).astype(np.float32)
        self.obs_hi = np.concatenate([fv_hi, [10.0, 1.0]]).astype(np.float32)
        self.observation_mode = tc.observation_mode
        if self.observation_mode in PATH_OBSERVATION_MODES:  # the path's velocity: a step is at most step_max_m long
            vmax = self.step_limits.step_max_m / self.interval
            self.obs_lo = np.concatenate([self.obs_lo, [-vmax] * 3]).astype(np.float32)
            self.obs_hi = np.concatenate([self.obs_hi, [vmax] * 3]).astype(np.float32)
        if self.observation_mode == "path_lag":  # the waypoint's offset: a bound no flown path reaches
            lag = float(tc.early_stop_distance_m)
            self.obs_lo = np.concatenate([self.obs_lo, [-lag] * 3]).astype(np.float32)
            self.obs_hi = np.concatenate([self.obs_hi, [lag] * 3]).astype(np.float32)
        if self.observation_mode == "path_tether":  # the tethers this env draws (randomise_tether), no more
            lo, hi = tether_length_range(cfg)
            self.obs_lo = np.concatenate([self.obs_lo, [lo]]).astype(np.float32)
            self.obs_hi = np.concatenate([self.obs_hi, [hi]]).astype(np.float32)
        assert len(self.obs_lo) == len(observation_layout(self.observation_mode))
        self.observation_space = spaces.Box(self.obs_lo, self.obs_hi, dtype=np.float32)
        self.yaw = math.radians(cfg.start.yaw_deg)
        self._nominal_start = np.asarray(cfg.start.position_m, dtype=np.float64)
        self._steps = 0
        self._streak = 0
        self._prev_wp = self._nominal_start.copy()
        self._prev_step = np.zeros(3)
        self._start = self._nominal_start.copy()
        self._hold: tuple[np.ndarray, np.ndarray, float] | None = None  # the hand-over's hold: from, to, when
        self._pos_hist: deque[np.ndarray] = deque(maxlen=1)
        self._latency_steps = 0
        self._state = None
        self.world_step_hook: Callable[[Any], None] | None = None  # see the module docstring
        if seed is not None:
            self.reset(seed=seed)

    # ---- helpers --------------------------------------------------------------------------
    @property
    def episode_start(self) -> np.ndarray:
        """Where this episode's drone started (the path's first point)."""
        return self._start.copy()

    def action_to_waypoint(self, action: np.ndarray) -> np.ndarray:
        """The waypoint ``action`` makes now: with ``"offset"`` the previous waypoint plus the
        bounded step (``flightstack.core.waypoint_step``), held inside the box (a geofence: a
        path that meets it stops there, the one place where such a path can step harder than
        the acceleration bound); with ``"box"`` the
        [-1, 1]^3 action scaled to the config's box. Pure: the env's state is not changed."""
        if self.offset_action:
            return np.asarray(next_waypoint(action, self._prev_wp, self._prev_step, self.step_limits,
                                            self.act_lo, self.act_hi)[0])
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return self.act_lo + (a + 1.0) * 0.5 * (self.act_hi - self.act_lo)

    def action_output(self, action: np.ndarray) -> np.ndarray:
        """What the exported graph's ``waypoint_m`` gives for ``action`` (an affine map of it, so
        the exporter can put it in the graph): with ``"box"`` the waypoint, with ``"offset"`` the
        requested step or change, ``action`` times ``StepLimits.action_scale_m``, which the flight
        stack turns into the waypoint with the same rule as ``action_to_waypoint``
        (``policy_contract.OFFSET_FORMULA``)."""
        if self.offset_action:
            return np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) * self.step_limits.action_scale_m
        return self.action_to_waypoint(action)

    def waypoint_to_action(self, wp: np.ndarray) -> np.ndarray:
        """The action that flies to ``wp`` from the current state, for demonstrations: with
        ``"offset"`` the step rule's inverse for the step from the previous waypoint
        (``waypoint_step.action_for_step``: exact for a path within the limits,
        ``waypoint_step.path_limits_exceeded``), with ``"box"`` the waypoint's place in the box;
        clipped to [-1, 1]."""
        wp = np.asarray(wp, dtype=np.float64)
        if self.offset_action:
            a = np.asarray(action_for_step(wp - self._prev_wp, self._prev_step, self.step_limits))
        else:
            a = 2.0 * (wp - self.act_lo) / (self.act_hi - self.act_lo) - 1.0
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def sample_start(self) -> np.ndarray:
        """The start position: nominal, or on an arc about the branch (randomise_start)."""
        tc = self.tcfg
        if not tc.randomise_start:
            return self._nominal_start.copy()
        half = math.radians(tc.start_arc_deg) / 2.0
        distance = float(self.np_random.uniform(*tc.start_distance_range_m)) if tc.randomise_start_distance else None
        return self.start_on_arc(float(self.np_random.uniform(-half, half)), distance)

    def start_on_arc(self, offset_rad: float, distance_m: float | None = None) -> np.ndarray:
        """The nominal start turned ``offset_rad`` in elevation about the branch (same radius and
        plane): the arc ``randomise_start`` draws from, for anyone sweeping it on purpose. Radians,
        so that a drawn start is bit for bit what it was before this helper existed.
        ``distance_m``: first move the start to this horizontal distance from the branch axis
        along its own direction, at its height above the branch (the missions' start distance)."""
        rel = self._nominal_start - self.branch
        if distance_m is not None:
            rel = np.array([math.copysign(distance_m, rel[0]), rel[1], rel[2]])
        r = math.hypot(rel[0], rel[2])
        el = math.atan2(rel[2], rel[0]) + offset_rad
        return self.branch + np.array([r * math.cos(el), rel[1], r * math.sin(el)])

    def _scale(self, scale_range: list[float]) -> float:
        """One randomised scale. Log-uniform gives a 0.1-4x mass range as many light episodes as
        heavy ones (uniform gives it 23 % below x1), so an agent keeps what it knew of light weights."""
        lo, hi = (float(x) for x in scale_range)
        if self.tcfg.scale_sampling == "log_uniform":
            return float(math.exp(self.np_random.uniform(math.log(lo), math.log(hi))))
        return float(self.np_random.uniform(lo, hi))

    def _episode_config(self) -> MissionConfig:
        tc, cfg = self.tcfg, self.config
        changes: dict[str, dict[str, float]] = {}
        rng = self.np_random
        length = cfg.tether.length_m
        if tc.randomise_tether:
            length = cfg.tether.length_m * self._scale(tc.tether_scale_range)
        if tc.randomise_mass:
            changes["weight"] = {"mass_kg": cfg.weight.mass_kg * self._scale(tc.mass_scale_range)}
        radius = cfg.branch.radius_m
        if tc.randomise_branch_radius:
            radius = float(rng.uniform(*tc.branch_radius_range_m))
            changes["branch"] = {"radius_m": radius}
        if tc.randomise_tether or tc.randomise_branch_radius:
            # the chain's segments follow the drawn tether and bar (one rule: world.tether_of_length)
            changes["tether"] = tether_of_length(cfg, length, radius)
        return cfg.replace(**changes) if changes else cfg

    def _obs(self) -> np.ndarray:
        pos = self._pos_hist[0] if self._latency_steps > 0 else self._pos_hist[-1]
        if self.tcfg.mocap_noise and self.config.mocap.noise_std_m > 0.0:
            pos = pos + self.np_random.normal(0.0, self.config.mocap.noise_std_m, 3)
        # the one definition (flightstack.core.policy_contract), as the flight stack makes it
        obs = np.array(policy_observation(self.observation_mode, pos, self._state.wraps,
                                          task_progress(self._steps, self.max_steps), self._prev_step,
                                          self.interval, self.world.config.tether.length_m, self._prev_wp),
                   dtype=np.float32)
        return np.clip(obs, self.obs_lo, self.obs_hi)

    def _contact_fraction(self) -> float | None:
        pts = self.world.tether_points()
        ba = self.world.branch_axis
        d = [ba.distance_to(p) for p in pts]
        i = int(np.argmin(d))
        return i / max(1, len(pts) - 1)

    # ---- gymnasium API --------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        start = np.asarray(options["start"], dtype=np.float64) if "start" in options else self.sample_start()
        ep_cfg = self._episode_config()
        self.world.config = ep_cfg  # bodies are rebuilt from it; PX4 keeps its nominal tuning
        s = self.world.reset(drone_pos=tuple(start), yaw=self.yaw)
        self._state = s
        self._steps = 0
        self._streak = 0
        self._prev_wp = start.copy()
        self._prev_step = np.zeros(3)
        self._start = start.copy()
        self._path = [start.copy()]
        self._hold = None
        lat = 0.0
        if self.tcfg.mocap_noise:
            lat = self.config.mocap.latency_s + float(self.np_random.uniform(*self.tcfg.mocap_latency_range_s))
        self._latency_steps = int(round(lat / self.world.dt))
        self._pos_hist = deque([np.asarray(s.drone_pos)] * (self._latency_steps + 1), maxlen=self._latency_steps + 1)
        self._peak = 0.0
        self._perch = PerchTracker.for_config(ep_cfg)
        self._perch.observe(s.drone_pos, s.weight_pos, self.world.tether_positions())
        return self._obs(), {"wraps": 0.0, "start": start.tolist()}

    def step(self, action):
        tc = self.tcfg
        policy_flying = self._hold is None
        if policy_flying:
            wp = self._fly_action(action)
        else:  # handed over: the stack's hold, whatever the action
            start, end, t0 = self._hold
            wp = move_toward(start, end, self.config.wrapping.entry_speed_mps, self._state.t - t0)
            self.world.set_target(PositionTarget(position=tuple(wp), yaw=self.yaw))
        contact = collision = fault = diverged = False
        s = self._state
        wraps_before = float(s.wraps)
        hook = self.world_step_hook
        for _ in range(self.n_sub):
            s = self.world.step(1)
            if hook is not None:
                hook(s)
            if s.diverged:  # the tether's integration blew up: nothing from here on is physics
                diverged = True
                break
            contact |= s.tether_contact
            collision |= s.drone_contact
            self._perch.observe(s.drone_pos, s.weight_pos, self.world.tether_positions())
            collision |= tc.fouling_ends_episode and self._perch.fouled
            self._pos_hist.append(np.asarray(s.drone_pos))
            v = s.drone_vel
            if not (math.isfinite(v[0]) and math.isfinite(s.drone_pos[0])) or \
                    math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) > tc.blowup_speed_mps:
                fault = True
                break
        self._state = s
        self._steps += 1
        if self._hold is None and tc.hand_over_at_target_wraps and not diverged and \
                s.wraps >= self.config.wrapping.target_wraps:
            self._hand_over(s)
        self._streak = self._streak + 1 if contact else 0
        rel = np.asarray(s.drone_pos) - self.branch
        if diverged:
            # no shaped reward from a non-physical state: the failure's penalty only
            reward, terms = float(tc.collision_penalty), {"p_collision": float(tc.collision_penalty)}
            far = False
        else:
            self._peak = max(self._peak, s.wraps)
            frac = self._contact_fraction() if contact and not fault else None
            inp = RewardInputs(rel_x=float(rel[0]), rel_y=float(rel[1]), rel_z=float(rel[2]), wraps=float(s.wraps),
                               contact_streak=self._streak, contact_fraction=frac, collision=collision or fault)
            reward, terms = total_reward(inp, tc)
            far = math.hypot(rel[0], rel[2]) > tc.early_stop_distance_m
        # the flight stack's closed-loop check on the path the policy commanded (perch-eval reports it;
        # with abort_on_tracking_error the episode ends where the stack would abort)
        track_err = commanded_path_error(s.drone_pos, self._path, self._track_back) if policy_flying else None
        tracking_abort = bool(tc.abort_on_tracking_error and track_err is not None and not diverged
                              and track_err > approach_tracking_limit(self.config, float(s.wraps)))
        terminated = bool(collision or fault or far or diverged or tracking_abort)
        if not terminated and policy_flying and self._hold is not None and tc.hand_over_ends_episode:
            # handed over this step and the episode ends here, as the mission's approach does: the
            # steps cut off are paid at this step's rate (the stack holds what the policy reached),
            # so wrapping early never pays less than dawdling
            terms["r_hand_over"] = reward * (self.max_steps - self._steps)
            reward += terms["r_hand_over"]
            terminated = True
        elif terminated:
            # Ending early must never pay: every step the episode loses is charged at the worst
            # phase-I rate, so a crash or a fly-away is worse than any flight that stays.
            pen = tc.terminal_penalty_per_remaining_step * (self.max_steps - self._steps)
            terms["p_terminal"] = pen
            reward += pen
        truncated = bool(not terminated and self._steps >= self.max_steps)
        # after a divergence the counter has integrated a non-physical weight jump: report the last
        # physical count (the step before), which the success test then never counts anyway
        wraps = wraps_before if diverged else float(s.wraps)
        info: dict[str, Any] = {"wraps": wraps, "peak_wraps": self._peak, "tether_contact": contact,
                                "collision": collision, "physics_fault": fault, "diverged": diverged,
                                "waypoint": np.asarray(wp).tolist(), "drone_pos": list(s.drone_pos),
                                "policy_flying": policy_flying, "tracking_error_m": track_err,
                                "tracking_abort": tracking_abort, **terms}
        if terminated or truncated:
            info.update(self._verdict(wraps, collision, fault, diverged, tracking_abort))
        return self._obs(), float(reward), terminated, truncated, info

    def _fly_action(self, action: np.ndarray) -> np.ndarray:
        """Set the world's target for ``action``; returns the waypoint."""
        tc = self.tcfg
        wp = self.action_to_waypoint(action)
        if self.offset_action:
            # the path's own velocity and acceleration (what the optimiser would command), the
            # same in flight (flightstack.mission.closed_loop)
            step = wp - self._prev_wp
            vff, aff = path_feedforward(step, self._prev_step, self.interval, self.step_limits.accel_feedforward)
            self._prev_step = step
        else:
            # the flight stack's closed loop sends the same feed-forward with the same waypoint (one rule)
            vff = waypoint_feedforward(wp, self._state.drone_pos, self._prev_wp, self.interval, tc.waypoint_ff_mode,
                                       tc.waypoint_velocity_ff_max_mps)
        self._prev_wp = wp
        self._path.append(np.asarray(wp, dtype=np.float64))
        self.world.set_target(PositionTarget(position=tuple(wp), velocity=tuple(vff),
                                             acceleration=tuple(aff) if self.offset_action else None, yaw=self.yaw))
        return wp

    def _hand_over(self, s: Any) -> None:
        """The flight stack's hold from here (``flightstack.mission.phases.wrapping``): where the
        vehicle stops braking, then toward the descent entry (across the bar from the weight),
        both inside the flight volume. The episode's own world (its drawn tether and bar), as the
        world's descent check reads it."""
        cfg = self.world.config
        fv_lo, fv_hi = cfg.flight_volume.min_m, cfg.flight_volume.max_m
        start = np.clip(braking_point(s.drone_pos, s.drone_vel, cfg.wrapping.hold_brake_mps2), fv_lo, fv_hi)
        end = descent_entry(cfg, self.world.branch_axis, start, tuple(self._prev_wp - self._start), tuple(s.weight_pos))
        self._hold = (start, end, float(s.t))

    def _verdict(self, wraps: float, collision: bool, fault: bool, diverged: bool,
                 tracking_abort: bool = False) -> dict[str, Any]:
        """The perch definition's sub-criteria at the episode's end (``sim_px4_bridge.perch``); with
        ``check_descent`` the descent is flown from here (the world is changed: the episode is over).
        An approach the stack aborted on its tracking error is no perch, and has no descent to fly."""
        world = self.world
        kw = {"collision": collision, "physics_fault": fault, "diverged": diverged}
        pts, wpos = world.tether_points(), world.state().weight_pos
        v = self._perch.verdict(wraps, pts, wpos, **kw)
        two = self._perch.verdict(wraps, pts, wpos, target=TWO_WRAPS, **kw)
        descends, descent_end = None, None
        if self.tcfg.check_descent:
            # a cord off the bar cannot hold the vehicle: it falls (measured apart from clearance
            # and fouling, so each sub-criterion's rate stands on its own)
            # an episode that ends at the hand-over goes on as the mission does: the stack's wrapping
            # hold from the braking point, the settle timed from the hand-over, then the descent
            hold = self._hold if self.tcfg.hand_over_ends_episode else None
            if tracking_abort:
                descends, descent_end = False, "the approach aborted on its tracking error: no descent"
            elif v.on_bar:
                descends, descent_end = descent_outcome(world, self.yaw, hold)
            else:
                descends, descent_end = False, "the cord is off the bar"
        d = v.to_dict()
        d["descends"] = descends
        d["descent_end"] = descent_end
        d["success"] = not tracking_abort and v.on_bar and v.clearance and v.no_fouling and descends is not False
        d["two_wraps"] = bool(d["success"] and two.on_bar)
        return d

    def close(self) -> None:
        self.world.close()
