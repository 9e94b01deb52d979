"""The simulated perching world: a PX4-controlled quadrotor with a tether, a weight and a branch.

Why it is built this way:

* Two tether models, chosen by ``[sim] tether_model``. ``chain``: point masses on inextensible
  segments, solved outside Bullet by ``sim_px4_bridge.world.tether_chain`` (exact lengths by a direct
  chain solve, exact bar contact with Coulomb friction, two-way coupled to the Bullet drone), the
  model that winds and hangs without blowing up. ``multibody``: one articulated Bullet multibody
  with the drone as its base, segments as links on spherical joints (motors off), the weight as
  the last link; reduced coordinates keep its length exact, but Bullet's contact solver blows it
  up when it winds tight or carries the drone (docs/world.md). Either way the tether's pull
  reaches the drone through the constraints: no invented spring forces (the paper's way, separate
  bodies on point-to-point constraints, stretched 6 % to 50 % under the real flights' manoeuvres).
* One world per PyBullet physics client (``bullet_client``-style, every call passes its client
  id), so several worlds live in one process without seeing each other.
* Fixed step, no wall clock, no global random state: the same seed and the same commands give
  the same states bit for bit. ``reset`` rebuilds the bodies and every controller state.
* The controller is ``Px4Controller``, the same code the PX4 bridge runs, so training and
  hardware-in-the-loop tests fly the same vehicle.

Quick use::

    from flightstack.core.config import load_config
    from sim_px4_bridge.world.perching_world import PerchingWorld
    from sim_px4_bridge.px4.control import PositionTarget

    world = PerchingWorld(load_config("mission_configs/nominal.toml"), seed=0)
    world.reset()
    world.set_target(PositionTarget(position=(0.0, 0.0, 3.3)))
    for _ in range(240):
        s = world.step()
    print(s.drone_pos, s.wraps)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import pybullet as pb
from numba import njit

from flightstack.core.config import MissionConfig, min_chain_segments
from flightstack.core.frames import Quat, Vec3, quat_conj, quat_from_xyzw, quat_mul, quat_to_xyzw, rotate, euler_to_quat
from flightstack.core.px4_params import params_for
from flightstack.core.wraps import BranchAxis, WrapCounter
from sim_px4_bridge.px4 import kernels as _k
from sim_px4_bridge.px4.control import AttitudeTarget, MotorModel, PositionTarget, Px4Controller
from sim_px4_bridge.world.tether_chain import GROUND_FRICTION, PARAMS, chain_step, coupled_step, warm_up

__all__ = ["PerchingWorld", "WorldState", "tether_of_length", "warm_up_step"]

#: where step_kinematic's parameters sit in the chain's parameter array
_I_BOX = tuple(PARAMS.index(k) for k in ("box_x", "box_y", "box_z"))
_I_BOX_SKIP, _I_KINETIC, _I_DAMPING, _I_SELF, _I_SELF_SKIP, _I_SELF_RADIUS = (
    PARAMS.index(k) for k in ("box_skip", "kinetic_ratio", "axial_damping", "self_contact", "self_skip", "self_radius"))


@dataclass(frozen=True)
class WorldState:
    """A snapshot of the world after a step (world ENU, SI, quaternions w-x-y-z)."""

    t: float
    drone_pos: Vec3
    drone_vel: Vec3
    drone_quat: Quat
    drone_rate: Vec3  # body FLU, rad/s
    weight_pos: Vec3
    wraps: float
    tether_contact: bool  # any tether segment or the weight touches the branch now
    drone_contact: bool  # the drone's body touches the branch or the ground
    armed: bool
    thrust: float  # normalised collective command of the controller, 0..1
    diverged: bool  # the tether's integration blew up (see PerchingWorld.diverged); the state is not physical


class PerchingWorld:
    """One tethered-perching world in its own PyBullet client. See the module docstring."""

    MAX_WEIGHT_SPEED_MPS = 30.0

    def __init__(self, config: MissionConfig, seed: int = 0, gui: bool = False,
                 measure_tension: bool = False) -> None:
        self.config = config
        self.measure_tension = measure_tension  # Bullet's joint force sensor costs ~40 % of a step
        self.seed = seed
        self.gui = gui
        self._cid = pb.connect(pb.GUI if gui else pb.DIRECT)
        self.dt = 1.0 / config.sim.physics_hz  # control step; Bullet integrates at dt / substeps
        self.params = params_for(config.hover_thrust_fraction, config.px4)
        self.controller = Px4Controller(self.params, config.sim.gravity_mps2, config.sim.px4_thrust_floor)
        v = config.vehicle
        # The airframe's forces, computed with the controller and motors in one compiled call
        # (kernels.fly_wrench), from this array: rotor momentum drag (in-plane specific force
        # rotor_drag_per_s times the in-plane velocity); the hull's quadratic drag, 0.5 rho Cd
        # A(v) |v| v, with A(v) the box's area projected along v (sum over the body axes of
        # |v_body,i| / |v| times the face normal to axis i), which bounds what any command can do
        # (full thrust climbs to a terminal speed instead of without limit); the disturbance.
        hx, hy, hz = v.body_half_extents_m
        self._air = np.zeros(_k.AIR_SIZE)
        self._air[_k.A_ROTOR_DRAG] = v.rotor_drag_per_s * v.mass_kg
        self._air[_k.A_HULL_K] = 0.5 * AIR_DENSITY_KGPM3 * v.body_drag_coefficient
        self._air[_k.A_FACES:_k.A_FACES + 3] = (4.0 * hy * hz, 4.0 * hx * hz, 4.0 * hx * hy)
        self.motors = MotorModel(v.max_thrust_n, v.arm_length_m, v.motor_time_constant_s, v.yaw_moment_coeff_m)
        self._ctrl_mem, self._motor_mem = self.controller._mem, self.motors._mem  # the kernels' arrays
        b = config.branch
        self.branch_axis = BranchAxis.from_point_axis(b.position_m, b.axis)
        self.wrap_counter = WrapCounter(self.branch_axis)
        self.rng = np.random.default_rng(seed)
        self._body = self._branch = self._ground = -1
        self.chain = config.sim.tether_model == "chain"
        # the farthest point of the drone's collision box from its centre, plus Bullet's margin
        self._drone_reach = math.sqrt(sum(h * h for h in config.vehicle.body_half_extents_m)) + 0.01
        if self.chain:
            warm_up()  # the solver's first call loads or compiles it: here, not in a running step
        warm_up_step()
        self.t = 0.0
        self.steps = 0
        self.armed = False
        self.external_force = (0.0, 0.0, 0.0)  # a disturbance the caller may set (world frame)
        self.last_wrench: tuple[Vec3, Vec3] = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        # Divergence guard: a tightly wound rigid-segment tether can wedge on the branch and Bullet's
        # contact solver then blows it up (measured: after most wraps beyond ~1.3 turns, and after
        # every disarm with the tether wrapped: docs/world.md). A weight moving
        # faster than MAX_WEIGHT_SPEED relative to the drone (far above anything a fly-past gives it) is flagged
        # so callers end the episode instead of learning from, or reporting, a non-physical state.
        self._max_step_sq = (self.MAX_WEIGHT_SPEED_MPS * self.dt) ** 2
        self.diverged = False
        # what the end of a chain step tests in one compiled call (_after_physics): the divergence
        # limit, the branch's axis (as BranchAxis.distance_to reads it), the distance from it within
        # which the drone's box can touch the bar, the height below which it can touch the floor
        ax = self.branch_axis
        self._after_k = np.array([self._max_step_sq, *ax.point, *ax.axis,
                                  self._drone_reach + config.branch.radius_m, self._drone_reach])

    # ---- lifecycle ----------------------------------------------------------------------------
    def reset(self, seed: int | None = None, drone_pos: Sequence[float] | None = None,
              yaw: float | None = None, armed: bool = True, hold: bool = True) -> WorldState:
        """Rebuild the world: drone at ``drone_pos`` (default: the config's start) with the tether
        hanging straight down, motors at hover, every controller state cleared.

        ``armed`` and ``hold`` start it flying and holding its position (training's default);
        the bridge resets with ``armed=False, hold=False`` and lets PX4's arming rules decide.
        """
        if seed is not None:
            self.seed = seed
        self.rng = np.random.default_rng(self.seed)
        cfg = self.config
        cid = self._cid
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0.0, 0.0, -cfg.sim.gravity_mps2, physicsClientId=cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=self.dt, numSubSteps=cfg.sim.substeps, numSolverIterations=cfg.sim.solver_iterations,
            deterministicOverlappingPairs=1, physicsClientId=cid)
        start = tuple(float(x) for x in (drone_pos if drone_pos is not None else cfg.start.position_m))
        yaw = math.radians(cfg.start.yaw_deg) if yaw is None else yaw
        self._ground = self._build_ground()
        self._branch = self._build_branch()
        self.chain = cfg.sim.tether_model == "chain"
        if self.chain:
            self._body = self._build_drone(start, euler_to_quat(0.0, 0.0, yaw))
            self._build_chain(start, euler_to_quat(0.0, 0.0, yaw))
        else:
            self._body = self._build_vehicle(start, euler_to_quat(0.0, 0.0, yaw))
        self.n_links = cfg.tether_segments + 1
        self.weight_link = cfg.tether_segments
        self.t, self.steps = 0.0, 0
        self.controller.reset()
        self.wrap_counter.reset()
        self.external_force = (0.0, 0.0, 0.0)
        self.diverged = False
        self.armed = armed
        self.motors.reset(self.params["MPC_THR_HOVER"] if armed else 0.0)
        if hold:
            self.controller.target = PositionTarget(position=start, yaw=yaw)
        self._tether_contact = self._drone_branch_contact = self._drone_contact = False
        self._refresh()
        return self.state()

    def close(self) -> None:
        """Disconnect this world's physics client."""
        if self._cid >= 0:
            pb.disconnect(physicsClientId=self._cid)
            self._cid = -1

    def __enter__(self) -> "PerchingWorld":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- commands -----------------------------------------------------------------------------
    @property
    def external_force(self) -> Vec3:
        """A disturbance force on the drone's centre of mass (world frame, N), from the next step on."""
        return self._external_force

    @external_force.setter
    def external_force(self, force: Sequence[float]) -> None:
        f = (float(force[0]), float(force[1]), float(force[2]))
        self._external_force = f
        self._air[_k.A_EXTERNAL:_k.A_EXTERNAL + 3] = f

    def set_target(self, target: PositionTarget | AttitudeTarget | None) -> None:
        """The setpoint the PX4-like controller tracks from the next step on (None: motors idle)."""
        self.controller.target = target

    def arm(self) -> None:
        self.armed = True

    def disarm(self) -> None:
        """Stop the motors (as PX4's disarm: outputs to zero at once)."""
        self.armed = False
        self.motors.reset(0.0)

    def set_params(self, params: dict[str, float]) -> None:
        """Change PX4 parameters of the running controller (the bridge's PARAM_SET)."""
        self.params.update(params)
        self.controller.set_params(self.params)

    # ---- stepping -----------------------------------------------------------------------------
    def step(self, n: int = 1) -> WorldState:
        """Advance n control steps of ``dt``: control, motors, physics, wrap counting."""
        step = self._step_once
        for _ in range(n):
            step()
        return self.state()

    def _step_once(self) -> None:
        # Per step: two compiled calls besides the tether solve's (the vehicle's control, motors
        # and airframe forces; the end-of-step tests), seven Bullet calls (positional arguments:
        # keywords cost Bullet's argument parser ~0.2 us a call) and no Python arithmetic loops.
        cid, body = self._cid, self._body
        pos = self._pos
        # controller (armed: on the body rates; disarmed: zero commands), motors, rotor and hull
        # drag and the disturbance: the force and the world-frame torque, one compiled call
        f, tau_w = _fly_wrench(self._ctrl_mem, self._motor_mem, self.armed, pos, self._vel, self._quat,
                               self._rate_w, self.dt, self._air)
        pb.applyExternalForce(body, -1, f, pos, _WORLD_FRAME, cid)
        # LINK_FRAME torques are applied in the world frame by PyBullet: it is rotated in the kernel
        pb.applyExternalTorque(body, -1, tau_w, _WORLD_FRAME, cid)
        #: the force and torque (world frame, at the drone's centre of mass) applied in the last
        #: step: with the velocities they give the work done on the system (experiments/tether_energy.py)
        self.last_wrench = (f, tau_w)
        self.steps += 1
        self.t = self.steps * self.dt
        prev_weight = self._weight_pos
        self._physics()
        if self.chain:
            # the weight's step relative to the drone's (a tether blown up by the solver whips the
            # weight away from the attach point; a vehicle that is merely fast carries it along),
            # the chain's bar contact, and whether the drone's box is near enough to the bar or the
            # floor for Bullet's contact queries (~2 us each) to find anything
            w, self._quat, self._rate_b, diverged, self._tether_contact, near_bar, near_floor = _after_physics(
                self._x, self._chain_out, self._pos, self._quat_xyzw, self._rate_w, prev_weight, pos,
                self._after_k)
            self._weight_pos = w
            if diverged:
                self.diverged = True
            self._drone_branch_contact = near_bar and bool(
                pb.getContactPoints(body, self._branch, physicsClientId=cid))
            self._drone_contact = self._drone_branch_contact or (near_floor and self._ground_contact())
        else:
            w, p = self._weight_pos, self._pos
            dx, dy, dz = ((w[i] - prev_weight[i]) - (p[i] - pos[i]) for i in range(3))
            if dx * dx + dy * dy + dz * dz > self._max_step_sq:
                self.diverged = True
            pts = pb.getContactPoints(body, self._branch, physicsClientId=cid)
            self._tether_contact = any(c[3] >= 0 for c in pts) if pts else False
            self._drone_branch_contact = any(c[3] == -1 for c in pts) if pts else False
            self._drone_contact = self._drone_branch_contact or self._ground_contact()
        wc = self.wrap_counter
        if wc.started:
            wc.update(w, self._tether_contact, self.t)
        elif self._tether_contact:
            wc.update(w, True, self.t, self.weight_velocity())

    def step_kinematic(self, attach_from: Sequence[float], attach_to: Sequence[float]) -> WorldState:
        """Chain model: one step of ``dt`` with the tether's attach point moved exactly from
        ``attach_from`` to ``attach_to`` (the drone's path prescribed, as if infinitely heavy: the
        kinematic replay of a recorded flight) and the tether and weight simulated as in ``step``.
        The drone's Bullet body is not stepped; the state reports it level under the attach point.
        Contact, the wrap counter and the divergence flag are updated as in ``step``."""
        if not self.chain:
            raise RuntimeError("step_kinematic() needs [sim] tether_model = \"chain\"")
        p = self._chain_params
        a0 = np.asarray(attach_from, dtype=np.float64)
        a1 = np.asarray(attach_to, dtype=np.float64)
        prev = self._weight_pos
        box, zero33, eye3, attach_b = self._kinematic_arrays
        self._tension = chain_step(self._x, self._v, self._inv_m, self._rad, self._drag, self._stuck,
                                   self._seg_tension, p[0], p[1], int(p[2]), int(p[3]), p[4], p[5], a0, a1,
                                   1e12, zero33, attach_b,
                                   self._bar_c, self._bar_u, p[19], p[20], p[21], p[22], int(p[23]), self._chain_out,
                                   eye3, box, int(p[_I_BOX_SKIP]),
                                   p[21] * p[_I_KINETIC], p[_I_DAMPING],
                                   int(p[_I_SELF]), int(p[_I_SELF_SKIP]), p[_I_SELF_RADIUS])
        self.steps += 1
        self.t = self.steps * self.dt
        ab = self._attach_b
        self._pos = (a1[0] - ab[0], a1[1] - ab[1], a1[2] - ab[2])
        self._vel = tuple(float(x) for x in (a1 - a0) / self.dt)
        xw = self._x[-1]
        w = self._weight_pos = (float(xw[0]), float(xw[1]), float(xw[2]))
        if (w[0] - prev[0]) ** 2 + (w[1] - prev[1]) ** 2 + (w[2] - prev[2]) ** 2 > self._max_step_sq:
            self.diverged = True
        self._tether_contact = self._chain_out[4, 0] > 0.0
        wc = self.wrap_counter
        if wc.started:
            wc.update(w, self._tether_contact, self.t)
        elif self._tether_contact:
            wc.update(w, True, self.t, self.weight_velocity())
        return self.state()

    def _physics(self) -> None:
        """One physics step of ``dt``: Bullet, then (chain model) the tether and its pull on the drone."""
        cid = self._cid
        if not self.chain:
            pb.stepSimulation(physicsClientId=cid)
            self._refresh()
            return
        # the drone's pose (w-x-y-z), body rate and the weight's position are read from these by
        # the step's _after_physics (or bare_step's _sync_chain)
        body = self._body
        pb.stepSimulation(cid)
        p1, o1 = pb.getBasePositionAndOrientation(body, cid)
        v1, w1 = pb.getBaseVelocity(body, cid)
        p, o, v, w, self._tension = coupled_step(
            self._x, self._v, self._inv_m, self._rad, self._drag, self._stuck, self._seg_tension, self._chain_params,
            self._pos, self._quat_xyzw, p1, o1, v1, w1, self._chain_out)
        pb.resetBasePositionAndOrientation(body, p, o, cid)
        pb.resetBaseVelocity(body, v, w, cid)
        self._pos, self._quat_xyzw, self._vel, self._rate_w = p, o, v, w
        if self.gui:
            self._draw_chain()

    def _draw_chain(self) -> None:
        """GUI only: the chain tether is not a Bullet body, so draw it (debug lines, the weight's
        sphere moved along), every 4th step to keep the viewer responsive."""
        if self.steps % 4:
            return
        cid, pts = self._cid, self._x.tolist()
        ids = self._gui_lines
        for j in range(len(pts) - 1):
            ids[j] = pb.addUserDebugLine(pts[j], pts[j + 1], (0.9, 0.9, 0.1), 2.0,
                                         replaceItemUniqueId=ids[j], physicsClientId=cid)
        pb.resetBasePositionAndOrientation(self._gui_weight, pts[-1], (0, 0, 0, 1), physicsClientId=cid)

    def _refresh(self) -> None:
        cid, body = self._cid, self._body
        p, o = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
        v, w = pb.getBaseVelocity(body, physicsClientId=cid)
        self._pos, self._vel, self._rate_w = p, v, w
        self._quat_xyzw = o
        if self.chain:
            self._sync_chain()
        else:
            self._quat = q = quat_from_xyzw(o)
            self._rate_b = rotate(quat_conj(q), w)
            self._weight_pos = pb.getLinkState(body, self.weight_link, physicsClientId=cid)[0]

    def _sync_chain(self) -> None:
        """Chain model: the drone's w-x-y-z attitude, body rate and the weight's position from the
        state _physics leaves (what a step's _after_physics also gives)."""
        self._quat = q = quat_from_xyzw(self._quat_xyzw)
        self._rate_b = rotate(quat_conj(q), self._rate_w)
        xw = self._x[-1]
        self._weight_pos = (float(xw[0]), float(xw[1]), float(xw[2]))

    # ---- reading ------------------------------------------------------------------------------
    def state(self) -> WorldState:
        """The current snapshot."""
        # the frozen dataclass's __init__ sets each of the 12 fields through object.__setattr__
        # (~2 us, as much as a Bullet step's Python calls): the same instance, its dict filled at once
        s = _new_state(WorldState)
        s.__dict__.update(
            t=self.t, drone_pos=tuple(self._pos), drone_vel=tuple(self._vel), drone_quat=self._quat,
            drone_rate=self._rate_b, weight_pos=tuple(self._weight_pos), wraps=self.wrap_counter.wraps,
            tether_contact=self._tether_contact, drone_contact=self._drone_contact,
            armed=self.armed, thrust=self._ctrl_mem.item(_k.S_LAST_THRUST) if self.armed else 0.0,
            diverged=self.diverged)
        return s

    def tether_touches_drone(self) -> bool:
        """Chain model: a cord node or the weight touched the drone's box in the last step."""
        return self.chain and bool(self._chain_out[5, 2] > 0.0)

    def drone_in_contact(self) -> bool:
        """The drone's own body touches the branch or the ground (as of the last step)."""
        return self._drone_contact

    def _ground_contact(self) -> bool:
        pts = pb.getContactPoints(self._body, self._ground, physicsClientId=self._cid)
        return any(c[3] == -1 for c in pts)

    def weight_velocity(self) -> Vec3:
        if self.chain:
            vw = self._v[-1]
            return (float(vw[0]), float(vw[1]), float(vw[2]))
        ls = pb.getLinkState(self._body, self.weight_link, computeLinkVelocity=1, physicsClientId=self._cid)
        return tuple(ls[6])  # type: ignore[return-value]

    def tether_points(self) -> list[Vec3]:
        """Joint positions along the tether, drone attach point first, weight last (world frame)."""
        if self.chain:
            return [tuple(p) for p in self._x.tolist()]
        cid, body = self._cid, self._body
        states = pb.getLinkStates(body, list(range(self.n_links)), physicsClientId=cid)
        return [tuple(s[4]) for s in states]  # link frame origins are the joints

    def tether_positions(self) -> np.ndarray:
        """(n+1, 3) joint positions, attach point first, weight last: with the chain model the
        solver's own array, not a copy (read it, do not change it; it is cheap enough to look at
        every step, which the perch definition's fouling check does)."""
        if self.chain:
            return self._x
        return np.asarray(self.tether_points(), dtype=np.float64)

    def tether_nodes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Chain model: (positions, velocities, masses) of the tether's nodes, drone attach point
        first (its mass entry 0: the drone's is the Bullet body's), weight last. Copies."""
        if not self.chain:
            raise RuntimeError("tether_nodes() needs [sim] tether_model = \"chain\"")
        m = np.zeros(self._inv_m.shape)
        m[1:] = 1.0 / self._inv_m[1:]
        return self._x.copy(), self._v.copy(), m

    def tilt_tether(self, angle_rad: float, axis: Sequence[float] = (0.0, 1.0, 0.0)) -> None:
        """Swing the whole tether, at rest, by ``angle_rad`` about ``axis`` through the attach point
        (the pendulum test's initial condition)."""
        s = math.sin(angle_rad / 2.0)
        q = (math.cos(angle_rad / 2.0), axis[0] * s, axis[1] * s, axis[2] * s)  # world frame
        if self.chain:
            a = self._x[0].copy()
            for i in range(1, len(self._x)):
                self._x[i] = a + np.array(rotate(q, tuple(self._x[i] - a)))
            self._v[:] = 0.0
            self._refresh()
            return
        # the first joint's frame is the drone's: express the world-frame tilt in it
        qj = quat_mul(quat_conj(self._quat), quat_mul(q, self._quat))
        cur = pb.getJointStateMultiDof(self._body, 0, physicsClientId=self._cid)[0]
        qj = quat_mul(qj, quat_from_xyzw(cur))
        pb.resetJointStateMultiDof(self._body, 0, quat_to_xyzw(qj), physicsClientId=self._cid)
        self._refresh()

    def pose_tether(self, weight_pos: Sequence[float], weight_vel: Sequence[float] = (0.0, 0.0, 0.0),
                    attach_vel: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Chain model: the tether straight from the attach point towards ``weight_pos`` at its full
        length, turning as one rigid pendulum so that the weight moves with ``weight_vel`` across
        the line (its component along the line is dropped: the cord is inextensible), every node
        also moving with ``attach_vel``. A recorded weight's swing as the initial state (the
        kinematic replay's ``swing_start``); ``reset`` hangs it straight down at rest instead."""
        if not self.chain:
            raise RuntimeError("pose_tether() needs [sim] tether_model = \"chain\"")
        a = self._x[0].copy()
        d = np.asarray(weight_pos, dtype=np.float64) - a
        dist = float(np.linalg.norm(d))
        if dist <= 0.0:
            raise ValueError("the weight's position is the attach point")
        u = d / dist
        n = len(self._x) - 1
        s = self._seg_len * np.arange(n + 1)
        self._x[:] = a + s[:, None] * u
        rel = np.asarray(weight_vel, dtype=np.float64) - np.asarray(attach_vel, dtype=np.float64)
        rel_perp = rel - np.dot(rel, u) * u
        self._v[:] = np.asarray(attach_vel, dtype=np.float64) + (s / s[-1])[:, None] * rel_perp
        self._stuck[:] = 0
        self._sync_chain()

    def tether_tension(self) -> float:
        """Tension at the drone's attach point (N): the chain model's solve gives it every step
        (mean over the last step); the multibody's is the first joint's reaction force and needs
        ``measure_tension=True`` at construction (the sensor slows every step)."""
        if self.chain:
            return float(self._tension)
        if not self.measure_tension:
            raise RuntimeError("tether_tension() needs PerchingWorld(..., measure_tension=True)")
        f = pb.getJointState(self._body, 0, physicsClientId=self._cid)[2]
        return math.sqrt(f[0] ** 2 + f[1] ** 2 + f[2] ** 2)

    def set_bar_friction(self, mu: float | None) -> None:
        """The bar's friction coefficient from now on (None: the config's): a fault scenario's wet
        or polished bar (``sim_px4_bridge.faults``' ``branch_slip``), on which the wraps slide."""
        m = self.config.branch.friction if mu is None else float(mu)
        if self.chain:
            self._chain_params[PARAMS.index("bar_friction")] = m
        else:
            pb.changeDynamics(self._branch, -1, lateralFriction=m, physicsClientId=self._cid)

    @property
    def body_id(self) -> int:
        return self._body

    @property
    def client_id(self) -> int:
        return self._cid

    @property
    def branch_id(self) -> int:
        return self._branch

    def bare_step(self) -> None:
        """The physics of one step with nothing else: Bullet's stepSimulation and, with the chain
        model, the tether solve and the drone's state read from and written back to Bullet (the
        benchmark's baseline)."""
        self._physics()
        if self.chain:
            self._sync_chain()

    # ---- building -----------------------------------------------------------------------------
    def _build_ground(self) -> int:
        cid = self._cid
        shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid)
        ground = pb.createMultiBody(0.0, shape, -1, (0.0, 0.0, 0.0), physicsClientId=cid)
        pb.setCollisionFilterGroupMask(ground, -1, 4, 1, physicsClientId=cid)
        return ground

    def _build_branch(self) -> int:
        cid, b = self._cid, self.config.branch
        shape = pb.createCollisionShape(pb.GEOM_CAPSULE, radius=b.radius_m, height=b.length_m, physicsClientId=cid)
        vis = pb.createVisualShape(pb.GEOM_CYLINDER, radius=b.radius_m, length=b.length_m,
                                   rgbaColor=(0.45, 0.3, 0.15, 1.0), physicsClientId=cid) if self.gui else -1
        # cylinder along z rotated onto the branch axis
        q = _quat_z_to(b.axis)
        body = pb.createMultiBody(0.0, shape, vis, b.position_m, quat_to_xyzw(q), physicsClientId=cid)
        pb.changeDynamics(body, -1, lateralFriction=b.friction, physicsClientId=cid)
        pb.setCollisionFilterGroupMask(body, -1, 8, 1 | 2, physicsClientId=cid)
        return body

    def _build_drone(self, pos: Vec3, q: Quat) -> int:
        """Chain model: the drone alone, a box with the vehicle's mass and inertia."""
        cid, v = self._cid, self.config.vehicle
        box = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=v.body_half_extents_m, physicsClientId=cid)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=v.body_half_extents_m, rgbaColor=(0.2, 0.2, 0.8, 1),
                                   physicsClientId=cid) if self.gui else -1
        body = pb.createMultiBody(v.mass_kg, box, vis, pos, quat_to_xyzw(q), physicsClientId=cid)
        pb.changeDynamics(body, -1, localInertiaDiagonal=v.inertia_kg_m2, linearDamping=0.0, angularDamping=0.0,
                          physicsClientId=cid)
        pb.setCollisionFilterGroupMask(body, -1, 1, 4 | 8, physicsClientId=cid)
        return body

    def _build_chain(self, pos: Vec3, q: Quat) -> None:
        """Chain model: the tether's nodes hanging straight down from the attach point, at rest."""
        cfg = self.config
        tt, w = cfg.tether, cfg.weight
        n = cfg.tether_segments
        self._seg_len = tt.length_m / n
        self._attach_b = tuple(float(c) for c in cfg.vehicle.tether_attach_m)
        r = rotate(q, self._attach_b)
        a = np.array([pos[0] + r[0], pos[1] + r[1], pos[2] + r[2]])
        self._x = np.array([a - (0.0, 0.0, i * self._seg_len) for i in range(n + 1)])
        self._v = np.zeros((n + 1, 3))
        # each node carries one segment's mass; the weight carries its own and the last segment's
        self._inv_m = np.full(n + 1, n / tt.mass_kg)
        self._inv_m[0] = 0.0
        self._inv_m[n] = 1.0 / (w.mass_kg + tt.mass_kg / n)
        self._rad = np.full(n + 1, tt.radius_m)
        self._rad[n] = w.radius_m
        self._drag = chain_drag(tt, w, n)
        # a tether longer than the start height lies on the floor instead of starting in it (a
        # node pushed out of the floor in the first substep moved faster than the divergence flag)
        np.maximum(self._x[1:, 2], self._rad[1:], out=self._x[1:, 2])
        self._stuck = np.zeros(n + 1, dtype=np.int64)
        self._seg_tension = np.zeros(n)
        b = cfg.branch
        self._bar_c = np.array(b.position_m, dtype=np.float64)
        u = np.array(b.axis, dtype=np.float64)
        self._bar_u = u / np.linalg.norm(u)
        self._chain_out = np.zeros((6, 3))
        if self.gui:
            self._gui_lines = [-1] * n
            vis = pb.createVisualShape(pb.GEOM_SPHERE, radius=w.radius_m, rgbaColor=(0.8, 0.1, 0.1, 1),
                                       physicsClientId=self._cid)
            self._gui_weight = pb.createMultiBody(0.0, -1, vis, tuple(self._x[-1]), physicsClientId=self._cid)
        ii = cfg.vehicle.inertia_kg_m2
        hb = [float(h) for h in cfg.vehicle.body_half_extents_m] if cfg.sim.tether_drone_contact else [0.0, 0.0, 0.0]
        values = {
            "seg_len": self._seg_len, "compliance": self._seg_len / tt.axial_stiffness_n,
            "substeps": cfg.sim.tether_substeps, "iterations": cfg.sim.tether_iterations, "dt": self.dt,
            "gravity": cfg.sim.gravity_mps2, "drone_mass": cfg.vehicle.mass_kg,
            "inv_ixx": 1.0 / ii[0], "inv_iyy": 1.0 / ii[1], "inv_izz": 1.0 / ii[2],
            "attach_x": self._attach_b[0], "attach_y": self._attach_b[1], "attach_z": self._attach_b[2],
            "bar_x": b.position_m[0], "bar_y": b.position_m[1], "bar_z": b.position_m[2],
            "axis_x": self._bar_u[0], "axis_y": self._bar_u[1], "axis_z": self._bar_u[2],
            "bar_radius": b.radius_m, "bar_half_length": b.length_m / 2.0, "bar_friction": b.friction,
            "ground_friction": GROUND_FRICTION, "static_friction": float(cfg.sim.tether_static_friction),
            # the cord and weight against the drone's collision box; the nodes within the first
            # DRONE_CONTACT_SKIP_M of cord leave the attach point and are not tested
            "box_x": hb[0], "box_y": hb[1], "box_z": hb[2],
            "box_skip": int(math.ceil(DRONE_CONTACT_SKIP_M / self._seg_len)),
            "kinetic_ratio": b.kinetic_friction_ratio, "axial_damping": tt.axial_damping_s,
            # the cord and weight against the cord; segments nearer along the chain than the
            # contact distance plus one segment are not compared (they touch only folded back)
            "self_contact": float(cfg.sim.tether_self_contact),
            "self_skip": max(2, math.ceil(max(2.0 * tt.radius_m, tt.radius_m + w.radius_m) / self._seg_len + 1.0 - 1e-9)),
            "self_radius": tt.self_contact_radius_m}
        self._chain_params = np.array([float(values[k]) for k in PARAMS])
        # step_kinematic's constant arguments, built once (the box's half extents and the attach
        # offset do not change after the build; the bar's friction may, and is read every step)
        self._kinematic_arrays = (np.array([self._chain_params[i] for i in _I_BOX]), np.zeros((3, 3)), np.eye(3),
                                  np.asarray(self._attach_b, dtype=np.float64))
        self._tension = (tt.mass_kg + w.mass_kg) * cfg.sim.gravity_mps2

    def _build_vehicle(self, pos: Vec3, q: Quat) -> int:
        cfg, cid = self.config, self._cid
        v, tt, w = cfg.vehicle, cfg.tether, cfg.weight
        n = cfg.tether_segments
        seg = tt.length_m / n
        box = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=v.body_half_extents_m, physicsClientId=cid)
        # Shapes of createMultiBody links sit at the link frame (the joint), not at the centre of
        # mass: the capsule is moved half a segment down so it spans joint to joint.
        cap = pb.createCollisionShape(pb.GEOM_CAPSULE, radius=tt.radius_m, height=max(seg - 2 * tt.radius_m, 1e-4),
                                      collisionFramePosition=(0.0, 0.0, -seg / 2.0), physicsClientId=cid)
        sph = pb.createCollisionShape(pb.GEOM_SPHERE, radius=w.radius_m, physicsClientId=cid)
        vis_box = vis_cap = vis_sph = -1
        if self.gui:
            vis_box = pb.createVisualShape(pb.GEOM_BOX, halfExtents=v.body_half_extents_m, rgbaColor=(0.2, 0.2, 0.8, 1),
                                           physicsClientId=cid)
            vis_cap = pb.createVisualShape(pb.GEOM_CAPSULE, radius=tt.radius_m, length=seg, rgbaColor=(0.9, 0.9, 0.1, 1),
                                           visualFramePosition=(0.0, 0.0, -seg / 2.0), physicsClientId=cid)
            vis_sph = pb.createVisualShape(pb.GEOM_SPHERE, radius=w.radius_m, rgbaColor=(0.8, 0.1, 0.1, 1),
                                           physicsClientId=cid)
        # Link frames sit at the joints, each segment's centre of mass half a segment below its joint.
        ident = (0.0, 0.0, 0.0, 1.0)
        link_pos = [list(v.tether_attach_m)] + [[0.0, 0.0, -seg]] * (n - 1) + [[0.0, 0.0, -seg]]
        body = pb.createMultiBody(
            baseMass=v.mass_kg, baseCollisionShapeIndex=box, baseVisualShapeIndex=vis_box,
            basePosition=pos, baseOrientation=ident,
            linkMasses=[tt.mass_kg / n] * n + [w.mass_kg],
            linkCollisionShapeIndices=[cap] * n + [sph],
            linkVisualShapeIndices=[vis_cap] * n + [vis_sph],
            linkPositions=link_pos,
            linkOrientations=[ident] * (n + 1),
            linkInertialFramePositions=[[0.0, 0.0, -seg / 2.0]] * n + [[0.0, 0.0, 0.0]],
            linkInertialFrameOrientations=[ident] * (n + 1),
            linkParentIndices=list(range(n + 1)),
            linkJointTypes=[pb.JOINT_SPHERICAL] * n + [pb.JOINT_FIXED],
            linkJointAxis=[[0.0, 0.0, 1.0]] * (n + 1),
            physicsClientId=cid,
        )
        # the base is built level and yawed afterwards with the chain kept hanging in the world frame
        pb.changeDynamics(body, -1, localInertiaDiagonal=v.inertia_kg_m2, linearDamping=0.0, angularDamping=0.0,
                          physicsClientId=cid)
        # No joint damping: Bullet's jointDamping on spherical joints of this light chain made it
        # explode (measured), and the real tether's internal damping is negligible at these speeds.
        # Bullet clamps multibody joint rates at 100 rad/s by default; a whipping tether's joints
        # exceed that, and the clamp silently destroys momentum, so the config sets it (off by
        # default; a low clamp is a numerical stabiliser, not physics: docs/world.md).
        for j in range(n + 1):
            pb.changeDynamics(body, j, linearDamping=0.0, angularDamping=0.0,
                              maxJointVelocity=cfg.sim.tether_max_joint_rate_radps, physicsClientId=cid)
        for j in range(n):
            # spherical joints get a motor by default: switch it off so the tether swings freely
            pb.setJointMotorControlMultiDof(body, j, pb.POSITION_CONTROL, targetPosition=(0, 0, 0, 1),
                                            targetVelocity=(0, 0, 0), positionGain=0.0, velocityGain=0.0,
                                            force=(0.0, 0.0, 0.0), physicsClientId=cid)
        if self.measure_tension:
            pb.enableJointForceTorqueSensor(body, 0, 1, physicsClientId=cid)
        # Collision groups: 1 drone and weight, 2 tether segments, 4 ground, 8 branch. The ground
        # meets only the drone and the weight: pairs of the infinite plane with every segment cost
        # a third of a step, and a tether lying on the floor changes nothing in a perch. Links of
        # one multibody do not collide with each other (self-collision made the wound tether wedge
        # and diverge twice as often, measured), so the weight passes through its own tether.
        pb.setCollisionFilterGroupMask(body, -1, 1, 4 | 8, physicsClientId=cid)
        for j in range(n):
            pb.setCollisionFilterGroupMask(body, j, 2, 8, physicsClientId=cid)
        pb.setCollisionFilterGroupMask(body, n, 1, 4 | 8, physicsClientId=cid)
        if q != (1.0, 0.0, 0.0, 0.0):
            pb.resetBasePositionAndOrientation(body, pos, quat_to_xyzw(q), physicsClientId=cid)
            # keep the tether hanging: the first joint undoes the base's yaw
            pb.resetJointStateMultiDof(body, 0, quat_to_xyzw(quat_conj(q)), physicsClientId=cid)
        return body


AIR_DENSITY_KGPM3 = 1.225  # ISA, sea level
_WORLD_FRAME = pb.WORLD_FRAME
_fly_wrench = _k.fly_wrench
_new_state = object.__new__


@njit(cache=True, fastmath=False)
def _after_physics(x, out, pos, quat_xyzw, rate_w, prev_weight, prev_pos, k):
    """The end of a chain step in one compiled call, from the state ``_physics`` left: the weight's
    position (the last node), the drone's w-x-y-z attitude and body rate
    (``rotate(quat_conj(q), rate_w)``), whether the weight's step relative to the drone's exceeds
    the divergence limit ``k[0]`` (squared), whether the chain touches the bar (the solver's
    ``out[4, 0]``), whether the drone's centre is within ``k[7]`` of the branch axis (point
    ``k[1:4]``, unit direction ``k[4:7]``, as ``BranchAxis.distance_to``) and below ``k[8]``. The
    operations are the Python step's, in its order (the same bits)."""
    n = x.shape[0] - 1
    w0, w1, w2 = x[n, 0], x[n, 1], x[n, 2]
    qw, qx, qy, qz = quat_xyzw[3], quat_xyzw[0], quat_xyzw[1], quat_xyzw[2]
    p0, p1, p2 = pos[0], pos[1], pos[2]
    dx = (w0 - prev_weight[0]) - (p0 - prev_pos[0])
    dy = (w1 - prev_weight[1]) - (p1 - prev_pos[1])
    dz = (w2 - prev_weight[2]) - (p2 - prev_pos[2])
    diverged = dx * dx + dy * dy + dz * dz > k[0]
    r0, r1, r2 = p0 - k[1], p1 - k[2], p2 - k[3]
    along = r0 * k[4] + r1 * k[5] + r2 * k[6]
    d2 = (r0 * r0 + r1 * r1 + r2 * r2) - along * along
    near_bar = math.sqrt(d2 if d2 > 0.0 else 0.0) < k[7]  # Python's max(0.0, d2)
    # frames.rotate(quat_conj(q), rate_w)
    vx, vy, vz = rate_w[0], rate_w[1], rate_w[2]
    cx, cy, cz = -qx, -qy, -qz
    tx = 2.0 * (cy * vz - cz * vy)
    ty = 2.0 * (cz * vx - cx * vz)
    tz = 2.0 * (cx * vy - cy * vx)
    rate_b = (vx + qw * tx + (cy * tz - cz * ty),
              vy + qw * ty + (cz * tx - cx * tz),
              vz + qw * tz + (cx * ty - cy * tx))
    return ((w0, w1, w2), (qw, qx, qy, qz), rate_b, diverged, out[4, 0] > 0.0, near_bar, p2 < k[8])


def warm_up_step() -> None:
    """Load (or compile) _after_physics with the types a step passes, at construction."""
    t3, t4 = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)
    _after_physics(np.zeros((2, 3)), np.zeros((6, 3)), t3, t4, t3, t3, t3, np.zeros(9))


#: the cord's first this many metres leave the attach point (just under the box) and are not
#: tested against the drone's box (a cord bending up at the attach point would otherwise be
#: pushed out of the box it hangs from); 4 cm: two 2 cm segments
DRONE_CONTACT_SKIP_M = 0.04


def chain_drag(tether: Any, weight: Any, segments: int) -> np.ndarray:
    """Each chain node's quadratic drag factor 0.5 rho Cd A (N s^2/m^2; node 0, the attach point, 0).

    Why: without it nothing slows a cord and weight swinging round the bar (a replayed flight
    that barely touched the bar in the lab wound four turns the other way here, docs/world.md).
    Each node carries one segment of cord, as it carries one segment's mass; the last also the
    weight's sphere. Drag acts on the whole velocity (a cord's axial drag is smaller: an upper
    bound), in still air."""
    d = np.zeros(segments + 1)
    d[1:] = 0.5 * AIR_DENSITY_KGPM3 * tether.drag_coefficient * tether.drag_diameter_m * tether.length_m / segments
    d[segments] += 0.5 * AIR_DENSITY_KGPM3 * weight.drag_coefficient * math.pi * weight.radius_m ** 2
    return d


def tether_of_length(base: MissionConfig, length_m: float, branch_radius_m: float | None = None) -> dict[str, float | int]:
    """The ``[tether]`` changes for a tether of ``length_m`` in the world of ``base``, on a bar of
    ``branch_radius_m`` (default: the base's): one rule for the training env's randomisation, the
    sweep's cells and the replays.

    Chain tether: with the segments derived (``[tether] segments = 0``, the default) nothing but
    the length: the world builds the fewest segments the bar allows (``MissionConfig.tether_segments``).
    With a count, the nominal segment length is kept, and never longer than the bar allows
    (``config.min_chain_segments``, which the config enforces). Multibody tether: the config needs
    segments at least as long as the tether's diameter (8 mm), so a tether shorter than
    ``segments * 8 mm`` gets fewer segments; every other length keeps the nominal discretisation.
    """
    seg = base.tether.segments
    out: dict[str, float | int] = {"length_m": float(length_m)}
    if base.sim.tether_model == "chain":
        if seg:
            radius = base.branch.radius_m if branch_radius_m is None else float(branch_radius_m)
            out["segments"] = max(2, int(math.ceil(length_m / (base.tether.length_m / seg) - 1e-9)),
                                  min_chain_segments(length_m, radius, base.tether.radius_m))
    else:
        fit = max(2, int(math.floor(length_m / (2.0 * base.tether.radius_m) + 1e-9)))
        if fit < seg:
            out["segments"] = fit
    return out


def _quat_z_to(axis: Sequence[float]) -> Quat:
    """The rotation taking +z onto ``axis`` (unit)."""
    ax, ay, az = axis
    c = az
    if c < -0.999999:
        return (0.0, 1.0, 0.0, 0.0)
    w = 1.0 + c
    x, y = -ay, ax  # z x axis
    n = math.sqrt(w * w + x * x + y * y)
    return (w / n, x / n, y / n, 0.0)
