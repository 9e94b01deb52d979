"""Mission configuration: one TOML schema shared by the simulator, training and the flight stack.

Why one schema: the policy is trained for a tether length and a weight, the bridge simulates a
vehicle, and the flight stack flies it; if each read its own file format they would drift apart.
Every value is SI (degrees only where a key ends in ``_deg``), every key has a range, and a bad
value is reported with the file, the ``[section] key`` and the allowed range before anything
connects or simulates.

The schema is a set of frozen dataclasses; each field's metadata carries its range and unit.
``load_config(path)`` validates a file; ``MissionConfig.replace(...)`` derives variants (for
sweeps and randomisation) and re-validates them.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from flightstack.core.errors import ConfigError
from flightstack.core.policy_contract import OBSERVATION_MODES, PATH_OBSERVATION_MODES
from flightstack.core.px4_params import validate_overrides
from flightstack.core.waypoint_step import OFFSET_ACTIONS

__all__ = [
    "ConfigError",
    "MissionConfig",
    "load_config",
    "config_from_dict",
    "CONFIG_DIR",
    "PX4_THRUST_FLOORS",
    "ROLLOUT_VEHICLES",
]

#: The repository's bundled mission configs (``mission_configs/`` beside the packages).
CONFIG_DIR = Path(__file__).resolve().parents[2] / "mission_configs"


def _f(default: Any, lo: float | None = None, hi: float | None = None, unit: str = "", doc: str = "",
       length: int | None = None, choices: tuple[str, ...] | None = None) -> Any:
    """A schema field: default, inclusive range, unit and (for vectors) the element count."""
    meta = {"lo": lo, "hi": hi, "unit": unit, "doc": doc, "length": length, "choices": choices}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda d=default: type(d)(d), metadata=meta)
    return field(default=default, metadata=meta)


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VehicleConfig:
    """The quadrotor's rigid body and propulsion (X configuration)."""

    name: str = _f("racing-3inch-px4", doc="free text")
    mass_kg: float = _f(0.230, 0.005, 5.0, "kg")
    inertia_kg_m2: list[float] = _f([3.0e-4, 3.0e-4, 5.5e-4], 1e-7, 1.0, "kg m^2", "diagonal Ixx Iyy Izz", 3)
    arm_length_m: float = _f(0.065, 0.01, 1.0, "m", "centre to motor")
    max_thrust_n: float = _f(9.0, 0.05, 200.0, "N", "all four motors at full throttle")
    motor_time_constant_s: float = _f(0.02, 0.0, 0.2, "s", "first-order motor lag")
    yaw_moment_coeff_m: float = _f(0.006, 0.0, 0.1, "m", "rotor drag torque per newton of thrust")
    rotor_drag_per_s: float = _f(0.15, 0.0, 2.0, "1/s", "rotor momentum drag: in-plane specific force per m/s "
                                 "(PX4's EKF2_MCOEF default)")
    body_half_extents_m: list[float] = _f([0.065, 0.065, 0.02], 0.001, 1.0, "m", "collision box", 3)
    body_drag_coefficient: float = _f(1.05, 0.0, 5.0, "", "the hull's air drag on the box's projected area along "
                                      "the velocity: 1.05, a cube face-on (Hoerner, Fluid-Dynamic Drag, 1965); 0: none")
    tether_attach_m: list[float] = _f([0.0, 0.0, -0.025], -1.0, 1.0, "m", "body-frame attach point", 3)


@dataclass(frozen=True)
class TetherConfig:
    """The tether: a chain of segments (point masses on inextensible links, or Bullet links)."""

    length_m: float = _f(1.0, 0.05, 5.0, "m")
    mass_kg: float = _f(0.003, 1e-5, 0.1, "kg", "whole tether")
    segments: int = _f(0, 0, 400, "", "segment count; 0 (the default): the fewest the bar allows, min_chain_segments (52 for the nominal 1 m tether on a 10 mm bar), so a tether or bar changed alone stays valid; a count: chain model at least that; the multibody tether needs a count (10: docs/world.md)")
    radius_m: float = _f(0.004, 0.0002, 0.02, "m", "collision radius (thicker than the real cord: see docs/world.md)")
    axial_stiffness_n: float = _f(5000.0, 10.0, 1.0e7, "N", "EA of the cord (chain model): 5 kN stretches 1 m "
                                  "by 0.05 % under the hanging drone's 2.3 N")
    drag_coefficient: float = _f(1.2, 0.0, 5.0, "", "air drag of the cord as a cylinder, chain model: 1.2, "
                                 "a circular cylinder in cross-flow at Re 10^2..10^4 (textbook); 0: none "
                                 "(the multibody tether needs 0)")
    axial_damping_s: float = _f(0.0, 0.0, 0.01, "s", "chain model: the cord's internal axial damping, a "
                                "Kelvin-Voigt retardation time (dashpot over EA); 0: none (docs/world.md)")
    self_contact_radius_m: float = _f(0.0, 0.0, 0.02, "m", "chain model, [sim] tether_self_contact: the cord's "
                                      "radius against itself; 0: its collision radius radius_m (docs/world.md)")
    drag_diameter_m: float = _f(0.002, 0.0001, 0.02, "m", "the cord's real diameter, for its drag (the collision "
                                "radius is thicker)")


@dataclass(frozen=True)
class WeightConfig:
    """The perching weight at the tether's end."""

    mass_kg: float = _f(0.010, 1e-5, 0.5, "kg")
    radius_m: float = _f(0.01, 0.001, 0.1, "m")
    drag_coefficient: float = _f(0.47, 0.0, 5.0, "", "air drag of the weight as a sphere, chain model: 0.47, a "
                                 "smooth sphere at Re 10^3..10^5 (textbook); 0: none (the multibody tether needs 0)")


@dataclass(frozen=True)
class BranchConfig:
    """The branch: a static cylinder (the lab's round bar)."""

    position_m: list[float] = _f([0.0, 0.0, 2.7], -50.0, 50.0, "m", "centre, world ENU", 3)
    axis: list[float] = _f([0.0, 1.0, 0.0], -1.0, 1.0, "", "unit vector along the branch", 3)
    radius_m: float = _f(0.01, 0.002, 0.3, "m")
    length_m: float = _f(2.0, 0.1, 20.0, "m")
    friction: float = _f(0.3, 0.0, 5.0, "", "Coulomb coefficient, tether on bar")
    kinetic_friction_ratio: float = _f(1.0, 0.0, 1.0, "", "chain model: the sliding cord's (kinetic) friction "
                                       "coefficient over ``friction`` (the static one, the capstan hold's); 1: one "
                                       "coefficient (docs/world.md)")


@dataclass(frozen=True)
class StartConfig:
    """Where the mission starts (the hold point before the approach)."""

    position_m: list[float] = _f([2.0, 0.0, 3.15], -50.0, 50.0, "m", "world ENU", 3)
    yaw_deg: float = _f(180.0, -180.0, 180.0, "deg", "heading, ENU (0 = +x)")


#: ``[sim] px4_thrust_floor``: where MPC_THR_MIN floors the thrust (the world's rule; PX4's)
PX4_THRUST_FLOORS: tuple[str, ...] = ("vertical", "collective")

#: ``[approach] rollout_vehicle``: where the open-loop rollout has the vehicle (the model's; the waypoint's)
ROLLOUT_VEHICLES: tuple[str, ...] = ("tracked", "waypoint")


@dataclass(frozen=True)
class SimConfig:
    """Physics settings of the simulated world (chosen by the convergence test)."""

    physics_hz: float = _f(240.0, 60.0, 4000.0, "Hz", "control and stepSimulation rate")
    tether_model: str = _f("chain", doc="chain: point masses solved by sim_px4_bridge.world.tether_chain (exact length, "
                           "exact bar contact and friction); multibody: Bullet links on spherical joints (docs/world.md)",
                           choices=("chain", "multibody"))
    px4_thrust_floor: str = _f("vertical", doc="the PX4-like position controller's MPC_THR_MIN floor: vertical = on the "
                               "collective and again on its vertical part (what the world's policies were trained "
                               "with), collective = on the collective only, as PX4's PositionControl "
                               "(_accelerationControl; _velocityControl caps the vertical part from above only): "
                               "docs/world.md, 'Known limits'", choices=PX4_THRUST_FLOORS)
    tether_substeps: int = _f(10, 1, 200, "", "chain model: tether substeps per step")
    tether_iterations: int = _f(2, 1, 50, "", "chain model: Newton steps of the chain solve per substep")
    tether_drone_contact: bool = _f(False, doc="chain model: the cord and the weight collide with the drone's "
                                    "collision box (two-way: the drone takes the reaction, force and torque; "
                                    "frictionless), so they cannot pass through it; off by default (docs/world.md)")
    tether_self_contact: bool = _f(False, doc="chain model: the cord collides with itself and the weight with the "
                                   "cord (a wrap lying on an earlier turn; frictionless, position-based); off by "
                                   "default (docs/world.md)")
    tether_static_friction: bool = _f(True, doc="chain model: stick-slip friction on the bar and floor; "
                                      "off: kinetic friction only, a wrapped tether then slides off under load (docs/world.md)")
    substeps: int = _f(1, 1, 32, "", "Bullet substeps per step (the chain model's drone needs 1; the multibody tether 8)")
    tether_max_joint_rate_radps: float = _f(1.0e4, 1.0, 1.0e5, "rad/s",
                                            "Bullet's per-joint rate clamp on tether links (1e4: off; docs/world.md)")
    solver_iterations: int = _f(30, 1, 500, "")
    gravity_mps2: float = _f(9.81, 0.0, 20.0, "m/s^2")
    seed: int = _f(0, 0, 2**31 - 1, "")


@dataclass(frozen=True)
class FlightVolumeConfig:
    """The box the vehicle may fly in (world ENU); a setpoint outside it is refused."""

    min_m: list[float] = _f([-3.5, -2.5, 0.2], -100.0, 100.0, "m", "", 3)
    max_m: list[float] = _f([3.5, 2.5, 5.0], -100.0, 100.0, "m", "", 3)


@dataclass(frozen=True)
class MocapConfig:
    """The Vicon-like mocap stream (published by the bridge, read by the flight stack)."""

    rate_hz: float = _f(100.0, 1.0, 1000.0, "Hz")
    noise_std_m: float = _f(0.0005, 0.0, 0.1, "m")
    latency_s: float = _f(0.0, 0.0, 1.0, "s")
    dropout_prob: float = _f(0.0, 0.0, 1.0, "", "per sample")
    drone_key: str = _f("mocap/drone/pose")
    weight_key: str = _f("mocap/weight/pose")
    branch_key: str = _f("mocap/branch/pose")
    clock_key: str = _f("sim/clock")
    zenoh_endpoint: str = _f("tcp/127.0.0.1:7447", doc="the bridge listens, the flight stack connects")
    # ---- a lab's ROS 2 mocap driver (flightstack/adapters/ros2_mocap.py; README "Flying in a lab") ----
    format: str = _f("codec", doc="what the ingest reads: codec = this project's payload on *_key "
                     "(flightstack/core/mocap_codec.py, the simulator's); ros2 = a ROS 2 driver's messages "
                     "on the ros2_* topics, CDR on Zenoh", choices=("codec", "ros2"))
    ros2_keys: str = _f("rmw_zenoh", doc="whose Zenoh key expressions carry the topics: rmw_zenoh "
                        "(<domain_id>/<topic>/<type>/<type hash>) or zenoh_bridge_ros2dds ([<namespace>/]<topic>)",
                        choices=("rmw_zenoh", "zenoh_bridge_ros2dds"))
    ros2_domain_id: int = _f(0, 0, 232, "", "rmw_zenoh: the driver's ROS_DOMAIN_ID")
    ros2_namespace: str = _f("/", doc="zenoh_bridge_ros2dds: the bridge's `namespace` setting, prefixed to its keys "
                             "(\"/\": none)")
    ros2_message: str = _f("PoseStamped", doc="the driver's message: PoseStamped (geometry_msgs, one topic per body: "
                           "vrpn_mocap), NamedPoseArray (motion_capture_tracking_interfaces, all bodies on one topic, by "
                           "name: motion_capture_tracking) or RigidBodies (mocap4r2_msgs, by rigid_body_name: mocap4r2)",
                           choices=("PoseStamped", "NamedPoseArray", "RigidBodies"))
    ros2_drone_topic: str = _f("/vrpn_mocap/drone/pose", doc="fully qualified ROS 2 topic of the drone's poses")
    ros2_weight_topic: str = _f("/vrpn_mocap/weight/pose", doc="the weight's (a single marker: orientation ignored)")
    ros2_branch_topic: str = _f("/vrpn_mocap/branch/pose", doc="the branch's (its body +y along the bar)")
    ros2_drone_name: str = _f("drone", doc="NamedPoseArray / RigidBodies: the drone's body name in the message")
    ros2_weight_name: str = _f("weight", doc="NamedPoseArray / RigidBodies: the weight's body name")
    ros2_branch_name: str = _f("branch", doc="NamedPoseArray / RigidBodies: the branch's body name")


@dataclass(frozen=True)
class MavlinkConfig:
    """Where the PX4 link is (PX4 SITL's offboard-API ports by default)."""

    bridge_listen_port: int = _f(14580, 1024, 65535, "", "the bridge receives here")
    bridge_send_port: int = _f(14540, 1024, 65535, "", "the bridge sends here (MAVSDK listens)")
    connect_url: str = _f("udpin://127.0.0.1:14540", doc="what the flight stack hands MAVSDK")
    origin_lat_deg: float = _f(51.4988, -90.0, 90.0, "deg", "global origin of the local frame (world 0, 0, 0)")
    origin_lon_deg: float = _f(-0.1749, -180.0, 180.0, "deg", "global origin of the local frame")
    origin_alt_m: float = _f(30.0, -500.0, 9000.0, "m", "AMSL altitude of the local origin (the floor)")


@dataclass(frozen=True)
class ApproachConfig:
    """Phase I: the policy's path and its timing."""

    waypoints: int = _f(20, 2, 200, "", "planned waypoints")
    mean_speed_min_mps: float = _f(1.15, 0.1, 10.0, "m/s", "the optimiser's mean-speed window: the widest run of "
                                   "mean speeds at each of which at least four of the six demonstrations' approaches, "
                                   "timed under this vehicle's limits, perch in this world (python "
                                   "experiments/speed_window.py; the paper's lab quad's window was 1.90 to 2.07)")
    mean_speed_max_mps: float = _f(1.25, 0.1, 10.0, "m/s")
    max_speed_mps: float = _f(3.5, 0.1, 20.0, "m/s")
    max_accel_mps2: float = _f(20.0, 0.1, 100.0, "m/s^2")
    setpoint_hz: float = _f(50.0, 5.0, 500.0, "Hz")
    tracking_error_max_m: float = _f(0.6, 0.01, 5.0, "m", "distance to the setpoint (take-off hold) or the path (approach) that aborts")
    tracking_lag_s: float = _f(0.3, 0.0, 2.0, "s", "tracking error: distance to the path's last this-many seconds")
    tracking_caught_wraps: float = _f(0.5, 0.0, 10.0, "turns", "from this many turns the cord lies over the bar and "
                                      "pulls the vehicle off its path: the approach's tracking limit is then the "
                                      "wrapping hold's ([wrapping] tracking_error_max_m; health_checks.approach_tracking_limit)")
    rollout_vehicle: str = _f("waypoint", doc="where the open-loop rollout has the vehicle when it feeds a path "
                              "policy its position: tracked = where PX4's position loop would have it, flying the "
                              "path so far (flightstack.planning.tracking_model: the policy was trained on the "
                              "measured position, which lags its waypoints); waypoint = at its previous waypoint",
                              choices=ROLLOUT_VEHICLES)
    settle_tolerance_m: float = _f(0.10, 0.005, 2.0, "m", "at the start point")
    settle_time_s: float = _f(1.0, 0.0, 30.0, "s")
    mean_speed_target_mps: float = _f(1.20, 0.1, 10.0, "m/s", "optimiser's mean speed, clipped to the window (its middle)")
    crossing_speed_min_mps: float = _f(1.25, 0.0, 20.0, "m/s", "speed where the path passes over the branch: below the "
                                       "slowest crossing of the demonstrations' perching timings in the window (1.30 m/s, "
                                       "experiments/speed_window.py)")
    path_samples: int = _f(160, 20, 5000, "", "optimiser grid points along the path")
    takeoff_timeout_s: float = _f(20.0, 1.0, 300.0, "s", "to reach and settle at the start point")
    prestream_s: float = _f(1.2, 0.5, 10.0, "s", "setpoints streamed before the switch to offboard")
    mocap_timeout_s: float = _f(0.1, 0.01, 5.0, "s", "drone or weight sample older than this: health fails")
    vision_hz: float = _f(40.0, 30.0, 50.0, "Hz", "vision estimate rate forwarded to PX4")
    setpoint_inline: bool = _f(False, doc="where MAVSDK owns the link (not udpin://, whose setpoints are the stack's own frames): call MAVSDK's setpoint on the loop thread instead of its own executor")
    mocap_max_speed_mps: float = _f(15.0, 0.5, 100.0, "m/s", "a sample implying a faster jump is rejected")
    mocap_rate_tolerance: float = _f(0.2, 0.01, 0.9, "", "warn when a body's rate leaves rate_hz x (1 +- this)")
    tilt_accel_margin: float = _f(0.7, 0.1, 1.0, "", "path acceleration <= this x g tan(MPC_TILTMAX_AIR): the rest is for tracking")
    takeoff_speed_mps: float = _f(0.8, 0.05, 5.0, "m/s", "setpoint speed towards the start point")
    takeoff_clearance_m: float = _f(0.5, 0.0, 10.0, "m", "with from_policy_start, the take-off's move from the stand to the approach start stays on the approach start's side of the branch's vertical plane, both ends at least this far from it (the weight hangs a tether's length below the vehicle: a move across the bar would sweep it into the bar)")
    from_policy_start: bool = _f(True, doc="a path (offset) policy's approach begins at the start it was trained from, placed relative to this mission's branch (flightstack.core.policy_frame); the take-off climbs from the stand ([start] position_m) to it. false: the approach begins at [start] position_m")
    abort_hold_s: float = _f(2.0, 0.0, 600.0, "s", "offboard hold streamed after an abort before handing PX4 its HOLD mode")
    tethered_wraps: float = _f(0.5, 0.0, 10.0, "turns", "an abort in the air with at least this many wraps is tethered: its hold moves clear of the branch, then the stack lets it down on the tether (flightstack/mission/phases/abort.py)")
    tethered_land_timeout_s: float = _f(20.0, 1.0, 600.0, "s", "the tethered letdown (the stack's, or PX4's LAND without an estimate) has this long to end disarmed (on the tether or the floor); then PX4's HOLD")
    tethered_letdown_mps: float = _f(0.3, 0.05, 2.0, "m/s", "the stack's tethered letdown: its setpoint goes down this fast")
    tethered_letdown_lead_m: float = _f(0.3, 0.05, 2.0, "m", "and never more than this below the vehicle, so a wrap that gives way is caught within it")
    tethered_held_s: float = _f(2.0, 0.0, 60.0, "s", "held by the tether this long (and the perch check agreeing) before the letdown's kill")
    kf_accel_std_mps2: float = _f(8.0, 0.1, 500.0, "m/s^2", "Kalman process noise (white acceleration)")
    mocap_latency_max_s: float = _f(0.03, 0.001, 1.0, "s", "mocap latency (freshest sample age over mocap_latency_window_s, flightstack/mission/health.py) above this: health fails; 0.03 s is above the 0.02 s the policy was trained with ([training] mocap_latency_range_s) and 6 cm of lag at the 2 m/s approach")
    mocap_latency_window_s: float = _f(0.2, 0.02, 5.0, "s", "window of the latency minimum: a late sample or short gap does not count, a stream late for this long does")
    link_stream_hz: float = _f(50.0, 5.0, 200.0, "Hz", "ATTITUDE_QUATERNION rate the stack requests; its loss is the MAVLink link quality (flightstack/mission/health.py)")
    link_loss_max: float = _f(0.10, 0.0, 0.9, "", "fraction of that stream lost over link_loss_window_s (sender timestamps) above this: health fails; a wired companion link loses ~0")
    mode_confirm_s: float = _f(3.0, 0.5, 30.0, "s", "wall s to see OFFBOARD by telemetry once the switch was accepted (PX4 sends a heartbeat at once on a mode change, else at 1 Hz)")
    link_loss_window_s: float = _f(1.0, 0.2, 10.0, "s", "sender-time window of the loss estimate (50 messages at 50 Hz: 20 % loss reads above 10 % in 95 % of windows, 0 % never does)")


@dataclass(frozen=True)
class WrappingConfig:
    """Phase II: wraps counted from the weight's track."""

    target_wraps: float = _f(1.0, 0.1, 10.0, "turns")
    timeout_s: float = _f(3.0, 0.1, 60.0, "s")
    contact_margin_m: float = _f(0.02, 0.0, 0.5, "m", "tether-line to branch distance taken as contact")
    slip_margin_turns: float = _f(0.25, 0.0, 5.0, "turns", "in the descent, wraps may settle back this far below the target")
    settle_s: float = _f(1.0, 0.0, 30.0, "s", "after the target is reached, hold this long (moving to the descent entry) while the weight winds on: one turn does not hold the vehicle")
    entry_distance_fraction: float = _f(0.45, 0.05, 1.0, "x tether length", "the descent entry: level with the branch, this far from its axis (flightstack/mission/descent.py)")
    entry_clearance_margin_m: float = _f(0.04, 0.0, 1.0, "m", "and at least this far outside the descent's clearance end (branch radius + [descent] hull_radius_m + clearance_min_m from the axis): nearer, the descent law ends at its first step (phases.wrapping.entry_distance_m)")
    entry_speed_mps: float = _f(0.6, 0.05, 5.0, "m/s", "speed of the move to the descent entry")
    hold_brake_mps2: float = _f(4.0, 0.5, 50.0, "m/s^2", "a closed-loop approach ends at speed: the hold is where the vehicle stops braking this hard (as PX4's own hold)")
    tracking_error_max_m: float = _f(0.75, 0.01, 5.0, "m", "distance to the wrapping hold's setpoint that aborts (the approach's speed is still being braked off; 1.3 x the largest of 80 latency missions, docs/missions.md)")


@dataclass(frozen=True)
class DescentConfig:
    """Phase III: the attitude-tension descent (paper's numbers)."""

    thrust_hold_fraction: float = _f(0.70, 0.05, 1.5, "x T_hover")
    hold_s: float = _f(3.0, 0.0, 60.0, "s")
    thrust_end_fraction: float = _f(0.30, 0.0, 1.5, "x T_hover")
    ramp_s: float = _f(4.0, 0.0, 60.0, "s")
    tension_ref_n: float = _f(0.75, 0.0, 50.0, "N", "tether tension to hold; 0.75 N gives a 23 deg tilt at 0.70 T_hover for the nominal vehicle (0.5 N is below the vertical deficit m g - T and clips the tilt to 0)")
    tilt_max_deg: float = _f(25.0, 0.0, 60.0, "deg")
    swing_damping_per_s: float = _f(4.0, 0.0, 50.0, "1/s", "the law leans its thrust against the vehicle's swing about the bar: a horizontal force of -(mass) x this x the swing's velocity, within tilt_max_deg (0: none); 4/s is a damping ratio of about 0.5 on the 0.6 m pendulum the vehicle hangs on (flightstack/mission/descent.py)")
    clearance_min_m: float = _f(0.3, 0.0, 5.0, "m", "gap between the hull and the branch that ends the descent")
    low_thrust_fraction: float = _f(0.18, 0.0, 1.0, "x T_hover")
    low_thrust_s: float = _f(0.5, 0.0, 10.0, "s")
    still_thrust_fraction: float = _f(0.55, 0.0, 1.5, "x T_hover", "at or below it a slow vehicle is one PX4's land detector counts as landed (MPC_THR_MIN + 10 % of the hover margin: 0.51 T_hover for the nominal vehicle), and PX4 disarms it COM_DISARM_LAND later by itself: the descent ends first")
    still_vz_mps: float = _f(0.5, 0.0, 10.0, "m/s", "vertical speed under which the vehicle counts as still (PX4's LNDMC_Z_VEL_MAX)")
    still_vxy_mps: float = _f(1.5, 0.0, 10.0, "m/s", "horizontal speed under which the vehicle counts as still (PX4's LNDMC_XY_VEL_MAX)")
    still_s: float = _f(0.5, 0.0, 10.0, "s", "still that long at or below still_thrust_fraction ends the descent (PX4 needs 1 s to declare a landing)")
    extend_ramp: bool = _f(True, doc="after ramp_s keep lowering thrust at the ramp's slope (else hold thrust_end)")
    hull_radius_m: float = _f(0.09, 0.0, 2.0, "m", "vehicle radius (arm + prop), taken off the branch clearance")
    sink_rate_max_mps: float = _f(0.6, 0.01, 10.0, "m/s", "moving away from the branch axis faster than this: the tether is not holding")
    sink_time_s: float = _f(0.25, 0.0, 5.0, "s", "for this long (a transient as the tether takes the load is allowed)")
    slack_tolerance_m: float = _f(0.05, 0.0, 5.0, "m", "moving away counts only within this of the cord's reach (descent.cord_reach): nearer, the cord is slack and the vehicle takes it up")
    timeout_s: float = _f(15.0, 0.5, 120.0, "s", "no end criterion by then: abort to hold")
    # the perch check (flightstack.mission.phases.perch_check): the kill needs all of these to agree;
    # the values and the missions they were measured on: docs/missions.md, "The perch check"
    perch_taut_min_n: float = _f(0.3, 0.0, 50.0, "N", "the tether's vertical pull m (g + a_z) - T cos(tilt) at least this")
    perch_accel_window_s: float = _f(0.1, 0.02, 2.0, "s", "the vertical acceleration is the vertical speed's slope over this")
    perch_fall_vz_mps: float = _f(0.9, 0.0, 10.0, "m/s", "sinking faster than this: falling, not hanging")
    perch_rise_vz_mps: float = _f(0.8, 0.0, 10.0, "m/s", "rising faster than this: not hanging either")
    perch_level_margin_m: float = _f(0.05, -1.0, 2.0, "m", "the vehicle no higher than this above the branch axis")
    perch_reach_margin_m: float = _f(0.3, 0.0, 5.0, "m", "and no farther from the axis than the tether and its attach offset plus this")
    perch_wrap_drift_turns: float = _f(0.9, 0.0, 10.0, "turns", "the wrap count's highest less lowest over perch_wrap_window_s at most this")
    perch_wrap_window_s: float = _f(1.0, 0.05, 10.0, "s")
    perch_unwound_max_turns: float = _f(1.2, 0.0, 10.0, "turns", "the wrap count at most this below its highest since the descent began: a wrap that gave back more is unwinding")
    perch_payout_max_m: float = _f(0.03, 0.0, 5.0, "m", "the distance from the branch axis grew at most this over perch_wrap_window_s: a cord that pays out is sliding round the bar")
    perch_still_speed_max_mps: float = _f(0.3, 0.0, 10.0, "m/s", "the vehicle's swing speed (its velocity about the bar, less the parts away from the axis and along it) at most this: a cord that holds a swinging vehicle can lose it when the motors stop and it turns over on the swing (measured: a kill at 0.8 m/s in a +-0.4 m swing, 1.9 turns, came off the bar; damped, the descents' kills are at most 0.17 m/s: docs/missions.md)")
    perch_capstan_load_factor: float = _f(1.25, 1.0, 10.0, "x (M g)", "the capstan count the check asks is the one that holds this many times the vehicle and tether's weight: a margin on [branch] friction, which is one number for a bar's whole surface, and on the swing's and the kill's transient (measured: a kill at 1.03 x the static count, 1.69 turns, load test passed, unwound 2 s later; the kill's peak load is 3 M g, a count taken there refuses kills that hold: docs/missions.md, \"The kill's own load\")")
    perch_agree_s: float = _f(0.3, 0.0, 10.0, "s", "all signals agree for this long: the kill")
    perch_latency_max_s: float = _f(0.05, 0.0, 1.0, "s", "mocap latency (measured) above this: the check does not confirm")
    perch_confirm_timeout_s: float = _f(1.5, 0.0, 30.0, "s", "after the law's end criterion the thrust is held this long for the check to agree; then a position hold (no kill). Held at or below still_thrust_fraction, where PX4's land detector would count the vehicle as landed, it stays under the detector's 1 s plus COM_DISARM_LAND's 2 s")
    perch_confirm_hover_timeout_s: float = _f(4.5, 0.0, 30.0, "s", "the same window when the held thrust is above still_thrust_fraction (the land detector cannot fire there): a law that ended in its hold (a short tether's gap under clearance_min_m as the descent begins) holds the vehicle swinging, and its damping needs the law's hold_s and more to still it (measured: 3 lab-family missions, docs/missions.md)")
    load_test_fraction: float = _f(0.0, 0.0, 1.0, "x T_hover", "before the kill the thrust goes down to this, armed: the tether then carries all but this share, and a slide is still caught")
    load_test_ramp_s: float = _f(1.5, 0.0, 10.0, "s", "the load test's ramp from the law's end thrust")
    load_test_hold_s: float = _f(1.0, 0.0, 10.0, "s", "and its hold at load_test_fraction, the perch check agreeing throughout: then the kill")
    load_test_settle_s: float = _f(1.5, 0.0, 10.0, "s", "in a load test (the descent's, the tethered letdown's), a cord that pays out, or a vehicle that swings, while every other signal agrees is settling (the turns tighten round the bar as it takes the whole vehicle; taking the thrust away can start a swing): the hold starts again, up to this long past ramp and hold; still paying out then, it is sliding, still swinging, no kill: no kill either way")
    record_after_disarm_s: float = _f(2.5, 0.0, 30.0, "s", "after the kill the flight log records on (mocap, telemetry) for up to this, so a fall is in it")
    record_still_mps: float = _f(0.05, 0.0, 5.0, "m/s", "or until the vehicle's speed stays under this ...")
    record_still_s: float = _f(0.5, 0.0, 10.0, "s", "... for this long")


@dataclass(frozen=True)
class TrainingConfig:
    """The gymnasium env: action box, timing, reward constants and randomisation."""

    action_min_m: list[float] = _f([-2.5, -0.5, 1.5], -50.0, 50.0, "m", "waypoint box, absolute world ENU (not relative to the branch)", 3)
    action_max_m: list[float] = _f([2.5, 0.5, 4.0], -50.0, 50.0, "m", "", 3)
    waypoint_interval_s: float = _f(0.05, 0.005, 2.0, "s", "time each waypoint is tracked")
    max_steps: int = _f(60, 5, 10000, "", "waypoints per episode")
    early_stop_distance_m: float = _f(5.0, 0.5, 100.0, "m")
    c_threshold_m: float = _f(1.0, 0.01, 10.0, "m", "r_proximity threshold (paper)")
    zone_upper_center_height_m: float = _f(1.8, 0.0, 10.0, "m", "p_zone upper arc centre above the branch")
    zone_upper_radius_m: float = _f(1.1, 0.0, 10.0, "m", "chosen (not in the paper): 1.1 leaves the real flights' 0.6 m crossing height outside the upper arc")
    zone_lower_radius_m: float = _f(0.5, 0.0, 10.0, "m", "chosen: not given by the paper")
    zone_penalty: float = _f(-1.0, -100.0, 0.0, "")
    collision_penalty: float = _f(-5.0, -1000.0, 0.0, "")
    tether_streak_steps: int = _f(3, 1, 100, "", "contact streak for r_tether (chosen)")
    hang_box_half_m: list[float] = _f([0.3, 0.5, 0.5], 0.0, 10.0, "m", "R_hang box below the branch", 3)
    randomise_start: bool = _f(False)
    start_arc_deg: float = _f(20.0, 0.0, 180.0, "deg", "start elevation spread")
    randomise_start_distance: bool = _f(False, doc="with randomise_start: the start's horizontal distance from the "
                                        "branch axis drawn per episode from start_distance_range_m (its height above "
                                        "the branch kept), before the elevation arc turns it")
    start_distance_range_m: list[float] = _f([1.5, 2.5], 0.1, 20.0, "m", "", 2)
    randomise_tether: bool = _f(False)
    tether_scale_range: list[float] = _f([0.8, 1.2], 0.05, 5.0, "", "", 2)
    randomise_mass: bool = _f(False)
    mass_scale_range: list[float] = _f([0.5, 2.0], 0.0, 10.0, "", "", 2)
    scale_sampling: str = _f("uniform", doc="how the tether and mass scales are drawn: uniform, or log_uniform "
                             "(as many episodes below x1 as above it; needs scales > 0)",
                             choices=("uniform", "log_uniform"))
    check_descent: bool = _f(False, doc="at an episode's end, fly the flight stack's descent from the end state and "
                             "require a hang for success (sim_px4_bridge.perch; perch-eval and the sweep always do, "
                             "training skips it for speed)")
    randomise_branch_radius: bool = _f(False)
    branch_radius_range_m: list[float] = _f([0.008, 0.02], 0.002, 0.3, "m", "", 2)
    # ---- added by the training issue (3); "chosen" = the paper leaves the value open ----
    approach_weight: float = _f(2.0, 0.0, 100.0, "", "phase I reward = approach_weight * R_approach + R_wrap (chosen, as the paper's code)")
    wrap_phase_w: float = _f(0.5, 0.0, 5.0, "", "w from which phase II (wrapping) rewards apply (chosen, as the paper's code)")
    hang_phase_w: float = _f(1.0, 0.0, 5.0, "", "w from which phase IV (hanging) adds R_hang (paper: one full wrap)")
    wrap_phase_offset: float = _f(2.0, 0.0, 100.0, "", "phase II/IV base reward above phase I's maximum (chosen)")
    wrap_weight: float = _f(2.0, 0.0, 100.0, "", "phase II/IV reward per unit R_wrap (chosen)")
    wrap_k: float = _f(2.0, 0.01, 100.0, "", "R_wrap = (1 + tanh(k (w - 1)))/2 (paper: 2)")
    endwaypoint_x_range_m: list[float] = _f([0.3, 1.0], 0.0, 10.0, "m", "r_endwaypoint: past-the-branch distance band (chosen, from the real flights' stop points)", 2)
    endwaypoint_z_range_m: list[float] = _f([0.2, 1.0], -10.0, 10.0, "m", "r_endwaypoint: height band above the branch (chosen)", 2)
    endwaypoint_steps: list[float] = _f([0.5, 1.0], -10.0, 10.0, "", "r_endwaypoint: past the branch / inside both bands (chosen)", 2)
    tether_streak_reward: float = _f(0.5, 0.0, 10.0, "", "r_tether at a full contact streak (chosen)")
    tether_last_third_reward: float = _f(0.5, 0.0, 10.0, "", "r_tether when the contact point is in the tether's last third (chosen)")
    hang_box_center_m: list[float] = _f([-0.5, 0.0, 0.0], -10.0, 10.0, "m", "R_hang box centre relative to the branch, far side (chosen)", 3)
    hang_distance_scale_m: float = _f(0.5, 0.01, 10.0, "m", "R_hang = 1 - 2 tanh(d_box / scale) outside the box (chosen)")
    waypoint_velocity_ff_max_mps: float = _f(4.0, 0.0, 20.0, "m/s", "velocity feed-forward of a waypoint (its difference / interval), clipped")
    blowup_speed_mps: float = _f(25.0, 1.0, 1000.0, "m/s", "drone speed treated as a physics fault (episode ends)")
    mocap_noise: bool = _f(False, doc="add mocap noise and latency (the [mocap] section's values) to the observation")
    mocap_latency_range_s: list[float] = _f([0.0, 0.02], 0.0, 1.0, "s", "latency drawn per episode when mocap_noise", 2)
    waypoint_ff_mode: str = _f("reach", doc="velocity feed-forward: reach = (waypoint - position) / interval, difference = (waypoint - previous) / interval", choices=("reach", "difference"))
    action_mode: str = _f("offset", doc="what an action is (flightstack.core.waypoint_step): box = a waypoint anywhere in "
                          "action_min_m .. action_max_m; offset = a bounded step from the previous waypoint, so the "
                          "waypoints are a path", choices=("box", "offset"))
    waypoint_step_max_m: float = _f(0.2, 0.001, 10.0, "m", "offset action: the longest step between waypoints, in norm "
                                    "(4 m/s at 0.05 s; the real flights' longest step is 0.125 m, and in this world they "
                                    "wrap only flown about 1.5x as fast: docs/training.md)")
    offset_action: str = _f("step", doc="offset action: what an action names (flightstack.core.waypoint_step): step = "
                            "the step wanted (the acceleration bound lets through only its change's direction at "
                            "the vehicle's 9.8 m/s^2), change = the change of the step, the action box spanning the "
                            "acceleration bound linearly", choices=OFFSET_ACTIONS)
    path_accel_feedforward: bool = _f(True, doc="offset action: each waypoint's acceleration feed-forward is its step's "
                                      "change over interval^2 (false: zero; the velocity feed-forward already steps to "
                                      "each interval's velocity at its start, so the change is commanded twice: "
                                      "docs/world.md, 'Known limits'). A policy's own value is in its contract")
    waypoint_accel_max_mps2: float = _f(38.0, 0.1, 1000.0, "m/s^2", "offset action: the largest change of the step "
                                        "per interval, over interval^2 (below the paper's real flights' 40 m/s^2 peak)")
    hand_over_at_target_wraps: bool = _f(True, doc="as the flight stack does: from the step the wrap count reaches "
                                         "[wrapping] target_wraps the policy's actions are no longer flown and the env "
                                         "flies the stack's wrapping hold (brake, then to the descent entry); rewards as ever")
    hand_over_ends_episode: bool = _f(False, doc="with hand_over_at_target_wraps: the episode ends at the hand-over "
                                      "(the verdict's descent check then flies the mission's settle and descent from "
                                      "there) and the steps it cuts off are paid at the hand-over step's reward")
    observation_mode: str = _f("paper", doc="what the policy sees (flightstack.core.policy_contract.observation_layout, "
                               "recorded in the exported contract): paper = drone position, wraps, progress; path = "
                               "those and the path's own velocity (the step flown to the current waypoint over the "
                               "interval, m/s, bounds +-waypoint_step_max_m / interval): with the offset action the "
                               "step flown depends on the previous one (waypoint_accel_max_mps2), which the paper's "
                               "observation does not hold; needs action_mode = offset; path_tether = path and the tether's "
                               "length ([tether] length_m: one policy for the tethers a lab meets, trained with "
                               "randomise_tether); path_lag = path and the waypoint being flown minus the position "
                               "(where the path is: the action steps from that waypoint, which the vehicle lags: "
                               "docs/training.md)", choices=OBSERVATION_MODES)
    abort_on_tracking_error: bool = _f(False, doc="end the episode where the flight stack's closed loop would abort "
                                       "its approach: the drone farther than [approach] tracking_error_max_m from the "
                                       "path commanded over the last [approach] tracking_lag_s "
                                       "(flightstack.mission.closed_loop.commanded_path_error), checked while the "
                                       "policy flies; a failure (info tracking_abort, success false), charged "
                                       "terminal_penalty_per_remaining_step as any early end")
    fouling_ends_episode: bool = _f(False, doc="the weight or the cord touching the drone (the perch definition's "
                                    "fouling, sim_px4_bridge.perch.PerchTracker) ends the episode as a body collision "
                                    "does (collision_penalty and the terminal charge): on a vehicle the cord in the "
                                    "propellers is a crash, and a reward blind to it pays the wrap a fouled pass makes")
    terminal_penalty_per_remaining_step: float = _f(-2.5, -100.0, 0.0, "", "charged per step an early termination cuts off (chosen: below phase I's worst step)")


@dataclass(frozen=True)
class MissionConfig:
    """A whole mission. ``px4`` holds PX4 parameter overrides by their PX4 names."""

    name: str = "nominal"
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    tether: TetherConfig = field(default_factory=TetherConfig)
    weight: WeightConfig = field(default_factory=WeightConfig)
    branch: BranchConfig = field(default_factory=BranchConfig)
    start: StartConfig = field(default_factory=StartConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    flight_volume: FlightVolumeConfig = field(default_factory=FlightVolumeConfig)
    mocap: MocapConfig = field(default_factory=MocapConfig)
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    approach: ApproachConfig = field(default_factory=ApproachConfig)
    wrapping: WrappingConfig = field(default_factory=WrappingConfig)
    descent: DescentConfig = field(default_factory=DescentConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    px4: dict[str, float] = field(default_factory=dict)
    source: str = "<defaults>"

    # ---- derived quantities (one place, so nobody recomputes them differently) ----
    @property
    def total_mass_kg(self) -> float:
        """Everything the propellers lift at hover: vehicle, tether and weight."""
        return self.vehicle.mass_kg + self.tether.mass_kg + self.weight.mass_kg

    @property
    def tether_segments(self) -> int:
        """The segments the world builds the tether of: ``[tether] segments``, or where it is 0 the
        fewest this tether on this bar allows (``min_chain_segments``). Read this, not the key."""
        if self.tether.segments:
            return int(self.tether.segments)
        return min_chain_segments(self.tether.length_m, self.branch.radius_m, self.tether.radius_m)

    @property
    def hover_thrust_fraction(self) -> float:
        """Normalised collective thrust that holds the whole system (PX4's MPC_THR_HOVER)."""
        if "MPC_THR_HOVER" in self.px4:
            return float(self.px4["MPC_THR_HOVER"])
        return self.total_mass_kg * self.sim.gravity_mps2 / self.vehicle.max_thrust_n

    def replace(self, **sections: Any) -> "MissionConfig":
        """A validated copy with whole sections replaced, or some keys of one (``section={"key":
        value}``; ``px4={"NAME": value}`` sets those PX4 parameters and keeps the file's others, so
        ``--set px4.NAME=VALUE`` changes one parameter of the vehicle's tune, not the whole tune)."""
        data = to_dict(self)
        for name, value in sections.items():
            if isinstance(value, dict) and isinstance(data.get(name), dict):
                data[name].update(value)
            elif dataclasses.is_dataclass(value):
                data[name] = to_dict(value)
            else:
                data[name] = value
        return config_from_dict(data, source=f"{self.source} (modified)")


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------

_SECTIONS: dict[str, type] = {
    f.name: f.default_factory  # type: ignore[misc]
    for f in fields(MissionConfig)
    if f.name not in ("name", "px4", "source")
}


def _check_number(value: Any, kind: type, where: str, meta: dict[str, Any]) -> float | int:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} = {value!r}: expected a number")
    if kind is int and not float(value).is_integer():
        raise ConfigError(f"{where} = {value!r}: expected an integer")
    if not math.isfinite(value):
        raise ConfigError(f"{where} = {value!r}: must be finite")
    lo, hi, unit = meta.get("lo"), meta.get("hi"), meta.get("unit") or ""
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(f"{where} = {value!r}: allowed range is [{lo}, {hi}] {unit}".rstrip())
    return int(value) if kind is int else float(value)


def _check_value(value: Any, hint: Any, where: str, meta: dict[str, Any]) -> Any:
    if get_origin(hint) is list:
        (elem,) = get_args(hint)
        n = meta.get("length")
        if not isinstance(value, list) or (n is not None and len(value) != n):
            raise ConfigError(f"{where} = {value!r}: expected a list of {n} numbers")
        return [_check_number(v, elem, f"{where}[{i}]", meta) for i, v in enumerate(value)]
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r}: expected true or false")
        return value
    if hint is str:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{where} = {value!r}: expected a non-empty string")
        choices = meta.get("choices")
        if choices and value not in choices:
            raise ConfigError(f"{where} = {value!r}: allowed values are {', '.join(choices)}")
        return value
    return _check_number(value, hint, where, meta)


#: Keys an earlier version had, and why they went. A mission file that sets one is refused with
#: the reason; a config *recorded* with a trained model (its run card) loads without it
#: (``config_from_dict(..., dropped=[])``), so an old model can still be exported.
RETIRED_KEYS: dict[tuple[str, str], str] = {
    ("descent", "hull_half_height_m"): "retired: the branch clearance is the gap between the hull "
                                       "and the branch (hull_radius_m), not the height above the branch top",
    ("training", "tether_max_joint_velocity_radps"): "retired: the tether joint-rate clamp is the world's, "
                                                     "[sim] tether_max_joint_rate_radps",
}


def _build_section(cls: type, raw: Any, src: str, section: str, dropped: list[str] | None = None) -> Any:
    if not isinstance(raw, dict):
        raise ConfigError(f"{src}: [{section}] must be a table")
    hints = get_type_hints(cls)
    known = {f.name: f for f in fields(cls)}
    for key in raw:
        if key not in known:
            why = RETIRED_KEYS.get((section, key))
            if why is not None and dropped is not None:
                dropped.append(f"[{section}] {key}")
                continue
            if why is not None:
                raise ConfigError(f"{src}: [{section}] {key}: {why}")
            raise ConfigError(f"{src}: [{section}] {key}: unknown key (known: {', '.join(known)})")
    values = {}
    for name, f in known.items():
        if name in raw:
            values[name] = _check_value(raw[name], hints[name], f"{src}: [{section}] {name}", dict(f.metadata))
    return cls(**values)


#: a fully qualified ROS 2 name: "/" then tokens of letters, digits and "_" (not starting with a
#: digit), separated by single "/" (design.ros2.org "Topic and Service name mapping"; no "~" or
#: substitutions: the config names the topic as the driver's node resolved it)
_ROS2_NAME = re.compile(r"(/[A-Za-z_][A-Za-z0-9_]*)+")


def _check_ros2_mocap(m: MocapConfig, src: str) -> None:
    """[mocap] ros2_*: topic names a ROS 2 graph can have, one topic per body for PoseStamped."""
    if m.format != "ros2":
        return
    topics = {b: getattr(m, f"ros2_{b}_topic") for b in ("drone", "weight", "branch")}
    for body, topic in topics.items():
        if not _ROS2_NAME.fullmatch(topic) or "__" in topic:
            raise ConfigError(f"{src}: [mocap] ros2_{body}_topic = {topic!r}: expected a fully qualified ROS 2 topic "
                              "name (e.g. \"/vrpn_mocap/drone/pose\": \"/\" then letters, digits and single \"_\" "
                              "tokens, no digit first)")
    if m.ros2_namespace != "/" and (not _ROS2_NAME.fullmatch(m.ros2_namespace) or "__" in m.ros2_namespace):
        raise ConfigError(f"{src}: [mocap] ros2_namespace = {m.ros2_namespace!r}: expected \"/\" or a ROS 2 namespace "
                          "such as \"/lab\"")
    if m.ros2_message == "PoseStamped" and len(set(topics.values())) < 3:
        raise ConfigError(f"{src}: [mocap] ros2_drone_topic, ros2_weight_topic, ros2_branch_topic = "
                          f"{list(topics.values())}: ros2_message = \"PoseStamped\" carries one body per topic, so the "
                          "three must differ (one topic for all bodies: ros2_message = \"NamedPoseArray\" or \"RigidBodies\")")
    if m.ros2_message != "PoseStamped":
        for a in ("drone", "weight", "branch"):
            for b in ("drone", "weight", "branch"):
                if a < b and topics[a] == topics[b] and getattr(m, f"ros2_{a}_name") == getattr(m, f"ros2_{b}_name"):
                    raise ConfigError(f"{src}: [mocap] ros2_{a}_name = ros2_{b}_name = {getattr(m, f'ros2_{a}_name')!r} "
                                      f"on the same topic {topics[a]!r}: each body needs its own name")



def max_chain_segment_m(branch_radius_m: float, tether_radius_m: float) -> float:
    """The longest chain segment whose chord between two nodes resting on the bar stays outside
    the bar: 2 sqrt((R + r)^2 - R^2) for bar radius R and cord radius r.

    Why: the chain's bar contact is a node's (a node's centre is kept R + r from the axis), and
    ``tether_chain`` keeps every segment's centre line out of the bar between its nodes. A wrap
    laid node by node on the bar is a polygon; with longer segments its chords cut into the bar,
    and that guard would lift the wrap off the bar it is meant to hold. At the rule's length a
    chord's middle just touches the bar's surface. Nominal (R 10 mm, r 4 mm): 19.6 mm, 52 segments
    for 1 m; a 5 mm bar: 15.0 mm."""
    return 2.0 * math.sqrt(tether_radius_m * (2.0 * branch_radius_m + tether_radius_m))


def min_chain_segments(length_m: float, branch_radius_m: float, tether_radius_m: float) -> int:
    """The fewest chain segments for a tether of ``length_m`` on this bar (``max_chain_segment_m``)."""
    return math.ceil(length_m / max_chain_segment_m(branch_radius_m, tether_radius_m) - 1e-9)


def _cross_checks(cfg: MissionConfig, src: str) -> None:
    """Relations between keys that no single range can express."""
    axis = cfg.branch.axis
    if abs(math.sqrt(sum(a * a for a in axis)) - 1.0) > 1e-6:
        raise ConfigError(f"{src}: [branch] axis = {axis}: must be a unit vector")
    for i, (lo, hi) in enumerate(zip(cfg.flight_volume.min_m, cfg.flight_volume.max_m)):
        if lo >= hi:
            raise ConfigError(f"{src}: [flight_volume] min_m[{i}] = {lo} must be below max_m[{i}] = {hi}")
    for i, (lo, hi) in enumerate(zip(cfg.training.action_min_m, cfg.training.action_max_m)):
        if lo >= hi:
            raise ConfigError(f"{src}: [training] action_min_m[{i}] = {lo} must be below action_max_m[{i}] = {hi}")
    tr = cfg.training
    for name in ("tether_scale_range", "mass_scale_range"):
        lo, hi = getattr(tr, name)
        if lo > hi:
            raise ConfigError(f"{src}: [training] {name} = {[lo, hi]}: the lower bound must not exceed the upper")
        if tr.scale_sampling == "log_uniform" and lo <= 0.0:
            raise ConfigError(f"{src}: [training] {name} = {[lo, hi]}: scale_sampling = \"log_uniform\" needs "
                              "both bounds > 0")
    if tr.observation_mode in PATH_OBSERVATION_MODES and tr.action_mode != "offset":
        raise ConfigError(f"{src}: [training] observation_mode = \"{tr.observation_mode}\" needs action_mode = \"offset\" (the path "
                          f"observation is the velocity of the path an offset action makes; a box action has none)")
    _check_ros2_mocap(cfg.mocap, src)
    if cfg.approach.mean_speed_min_mps > cfg.approach.mean_speed_max_mps:
        raise ConfigError(f"{src}: [approach] mean_speed_min_mps must not exceed mean_speed_max_mps")
    hover = cfg.hover_thrust_fraction
    if not 0.05 <= hover <= 0.9:
        raise ConfigError(
            f"{src}: [vehicle] max_thrust_n = {cfg.vehicle.max_thrust_n}: hover thrust fraction "
            f"{hover:.3f} of the whole system ({cfg.total_mass_kg:.4f} kg) must be in [0.05, 0.9]"
        )
    if cfg.tether.segments == 1:
        raise ConfigError(f"{src}: [tether] segments = 1: a tether needs at least 2 segments (0: the fewest the bar allows)")
    if cfg.sim.tether_model == "multibody" and cfg.tether.segments == 0:
        raise ConfigError(f"{src}: [tether] segments = 0 (derived) is the chain model's: the multibody tether needs "
                          f"a count (10 is the one measured, docs/world.md)")
    seg_len = cfg.tether.length_m / cfg.tether_segments
    need = min_chain_segments(cfg.tether.length_m, cfg.branch.radius_m, cfg.tether.radius_m)
    if cfg.sim.tether_model == "chain" and cfg.tether_segments < need:
        raise ConfigError(
            f"{src}: [tether] segments = {cfg.tether_segments}: segments of {seg_len:.4f} m are longer than "
            f"{max_chain_segment_m(cfg.branch.radius_m, cfg.tether.radius_m):.4f} m, the longest whose chord "
            f"between two nodes on the bar stays outside it (branch radius {cfg.branch.radius_m} m, tether "
            f"radius {cfg.tether.radius_m} m; flightstack.core.config.max_chain_segment_m): use at least {need} segments")
    if cfg.sim.tether_model == "multibody" and seg_len < 2.0 * cfg.tether.radius_m:
        raise ConfigError(
            f"{src}: [tether] segments = {cfg.tether_segments}: segments of {seg_len:.4f} m are shorter "
            f"than the tether's diameter {2 * cfg.tether.radius_m:.4f} m"
        )
    if cfg.sim.tether_model == "multibody":
        for section, cd in (("tether", cfg.tether.drag_coefficient), ("weight", cfg.weight.drag_coefficient)):
            if cd > 0.0:
                raise ConfigError(f"{src}: [{section}] drag_coefficient = {cd}: air drag is modelled on the chain "
                                  f"tether only ([sim] tether_model = \"chain\"), the multibody one would ignore it: set it to 0 "
                                  f"with the multibody tether (the defaults are 1.2 and 0.47)")
    validate_overrides(cfg.px4, src)


def config_from_dict(data: dict[str, Any], source: str = "<dict>",
                     dropped: list[str] | None = None) -> MissionConfig:
    """Validate a parsed TOML document (or an equivalent dict) into a ``MissionConfig``.

    ``dropped`` (for configs recorded with trained models): given a list, keys in ``RETIRED_KEYS``
    are skipped and named in it instead of refused; any other unknown key is still an error.
    """
    known = set(_SECTIONS) | {"name", "px4"}
    for key in data:
        if key not in known:
            raise ConfigError(f"{source}: {key}: unknown section or key (known: {', '.join(sorted(known))})")
    sections = {name: _build_section(cls, data.get(name, {}), source, name, dropped) for name, cls in _SECTIONS.items()}
    px4 = data.get("px4", {})
    if not isinstance(px4, dict):
        raise ConfigError(f"{source}: [px4] must be a table of PX4 parameter names")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{source}: name = {name!r}: expected a non-empty string")
    cfg = MissionConfig(name=name, px4=dict(px4), source=source, **sections)
    _cross_checks(cfg, source)
    return cfg


def load_config(path: str | Path) -> MissionConfig:
    """Read and validate a mission TOML file; errors name the file, the key and the range."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read mission config: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    return config_from_dict(data, source=str(p))


def to_dict(cfg: Any) -> dict[str, Any]:
    """A plain dict of a config (for metadata, logs and ``replace``)."""
    out = dataclasses.asdict(cfg)
    out.pop("source", None)
    return out
