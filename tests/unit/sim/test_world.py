"""The simulated world: hover, tether, control, wrapping, determinism: the fidelity tests."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.core.frames import euler_to_quat, quat_to_euler
from sim_px4_bridge.px4.control import AttitudeTarget, PositionTarget
from sim_px4_bridge.world.scripted import fly_pass, fly_past
from sim_px4_bridge.world.perching_world import AIR_DENSITY_KGPM3, PerchingWorld, chain_drag
from sim_px4_bridge.world.tether_chain import chain_step

NOMINAL = load_config(CONFIG_DIR / "nominal.toml")
G = NOMINAL.sim.gravity_mps2


@pytest.fixture()
def world():
    w = PerchingWorld(NOMINAL, seed=0)
    yield w
    w.close()


def _tether_span(cfg) -> float:
    """Attach point to the weight's centre when hanging straight."""
    return cfg.tether.length_m - cfg.vehicle.tether_attach_m[2]


def test_hover_holds_position_and_thrust_matches_total_weight(world):
    start = (1.0, 0.0, 3.0)
    world.reset(drone_pos=start, yaw=0.3)
    world.step(int(4.0 / world.dt))  # settle
    worst = 0.0
    thrusts = []
    for _ in range(int(2.0 / world.dt)):
        s = world.step()
        worst = max(worst, math.dist(s.drone_pos, start))
        thrusts.append(s.thrust)
    assert worst < 0.02
    thrust_n = sum(thrusts) / len(thrusts) * NOMINAL.vehicle.max_thrust_n
    assert thrust_n == pytest.approx(NOMINAL.total_mass_kg * G, rel=0.02)


def test_weight_hangs_at_tether_length(world):
    world.reset(drone_pos=(0.5, 0.0, 3.0))
    s = world.step(int(1.0 / world.dt))
    attach = (s.drone_pos[0], s.drone_pos[1], s.drone_pos[2] + NOMINAL.vehicle.tether_attach_m[2])
    assert math.dist(attach, s.weight_pos) == pytest.approx(NOMINAL.tether.length_m, rel=0.01)
    assert abs(s.weight_pos[0] - s.drone_pos[0]) < 0.01  # straight below


def test_small_swing_has_the_compound_pendulum_period(world):
    cfg = NOMINAL
    world.reset(drone_pos=(0.5, 0.0, 3.0))
    # tilt the tether 4 degrees about y at its attach point: it swings as one pendulum
    world.tilt_tether(math.radians(4.0), (0.0, 1.0, 0.0))
    xs, ts = [], []
    for _ in range(int(6.0 / world.dt)):
        s = world.step()
        xs.append(s.weight_pos[0] - s.drone_pos[0])
        ts.append(s.t)
    crossings = [ts[i] for i in range(1, len(xs)) if xs[i - 1] < 0.0 <= xs[i]]
    period = (crossings[-1] - crossings[0]) / (len(crossings) - 1)
    m_w, m_t, L = cfg.weight.mass_kg, cfg.tether.mass_kg, cfg.tether.length_m
    inertia = m_w * L ** 2 + m_t * L ** 2 / 3.0
    expected = 2 * math.pi * math.sqrt(inertia / ((m_w * L + m_t * L / 2.0) * G))
    assert period == pytest.approx(expected, rel=0.05)


def test_tether_never_stretches_in_an_aggressive_manoeuvre(world):
    """The fastest the real flights went (3 m/s) with a 10 m/s^2 stop, away from the branch."""
    from sim_px4_bridge.world.scripted import StraightPass

    cfg = NOMINAL
    path = StraightPass((2.0, 0.0, 3.5), (-2.0, 0.0, 3.5), 3.0, 10.0)
    world.reset(drone_pos=path.start, yaw=math.pi)
    max_len, max_speed, max_acc, prev_v = 0.0, 0.0, 0.0, None
    for k in range(1, int((path.duration_s + 1.0) / world.dt)):
        p, v = path.sample(k * world.dt)
        world.set_target(PositionTarget(position=p, velocity=v, yaw=math.pi))
        s = world.step()
        attach = (s.drone_pos[0], s.drone_pos[1], s.drone_pos[2] + cfg.vehicle.tether_attach_m[2])
        max_len = max(max_len, math.dist(attach, s.weight_pos))
        max_speed = max(max_speed, math.hypot(*s.drone_vel))
        if prev_v is not None:
            max_acc = max(max_acc, math.dist(prev_v, s.drone_vel) / world.dt)
        prev_v = s.drone_vel
    assert max_speed > 2.8 and max_acc > 7.5  # the stop commanded at 10 m/s^2, flown by PX4's loop
    # the chain's integration stretches it under the stop's jerk: 1.35 % with the nominal tune's
    # stiffer position loop (0.64 % with PX4's default MPC_XY_P and MPC_XY_VEL_P_ACC)
    assert max_len <= cfg.tether.length_m * 1.015


def test_position_step_settles_like_px4(world):
    """1 m step with the nominal vehicle's PX4 parameters: overshoot <= 10 %, and it settles: one
    swing back after the peak, smaller than the overshoot, then within 2 % (the stiffer position
    loop, MPC_XY_P 1.8 and MPC_XY_VEL_P_ACC 4.0, swings back 2.5 % after a 5.4 % peak)."""
    world.reset(drone_pos=(1.0, 0.0, 3.0), yaw=0.0)
    world.step(int(2.0 / world.dt))
    world.set_target(PositionTarget(position=(2.0, 0.0, 3.0), yaw=0.0))
    xs = [world.step().drone_pos[0] for _ in range(int(8.0 / world.dt))]
    overshoot = max(xs) - 2.0
    assert overshoot <= 0.10
    # damped: after the peak, the error swings back by less than half the overshoot
    peak = xs.index(max(xs))
    assert 2.0 - min(xs[peak:]) < overshoot / 2
    assert abs(xs[-1] - 2.0) < 0.02


def test_attitude_setpoint_gives_commanded_tilt(world):
    # 2 m from the branch: the tether hangs free (draped over the bar 0.3 m below, its pull on
    # the attach point tilted the vehicle by a degree or two, which is not the attitude loop)
    world.reset(drone_pos=(2.0, 0.0, 3.0), yaw=0.0)
    world.step(int(0.5 / world.dt))
    q_sp = euler_to_quat(math.radians(15.0), 0.0, 0.0)
    world.set_target(AttitudeTarget(attitude=q_sp, thrust=NOMINAL.hover_thrust_fraction))
    s = world.step(int(1.0 / world.dt))
    roll, pitch, _ = quat_to_euler(s.drone_quat)
    assert math.degrees(roll) == pytest.approx(15.0, abs=1.0)
    assert abs(math.degrees(pitch)) < 1.0


def test_scripted_fly_past_wraps_and_shifted_path_does_not():
    """The fly-past wraps; shifted 0.5 m up, away from the branch, it does not.

    At 0.5 m the 1.025 m hanging tether still brushes the branch (its weight hangs 2.5 cm below
    the branch's height), so it may turn the weight part of a turn but never wrap it; 0.6 m up
    it misses the branch entirely.
    """
    with PerchingWorld(NOMINAL) as world:
        hit = fly_pass(world, fly_past(NOMINAL))
        brush = fly_pass(world, fly_past(NOMINAL, offset_m=0.5))
        miss = fly_pass(world, fly_past(NOMINAL, offset_m=0.6))
        miss_started = world.wrap_counter.started
    assert not hit.final.diverged
    assert hit.wraps_final >= 1.0
    assert brush.wraps_peak < 1.0 and brush.wraps_final < 1.0
    assert miss.wraps_final == 0.0 and not miss_started


def test_same_seed_same_flight_and_worlds_do_not_interact():
    path = fly_past(NOMINAL)
    with PerchingWorld(NOMINAL, seed=3) as a, PerchingWorld(NOMINAL, seed=3) as b:
        ra = fly_pass(a, path, hold_s=0.5)
        # a second world stepped in between must not change the first's result
        b.reset()
        for _ in range(100):
            b.step()
        rb = fly_pass(a, path, hold_s=0.5)
        rc = fly_pass(b, path, hold_s=0.5)
    assert ra.final == rb.final == rc.final  # bit for bit: floats compared exactly


def test_reset_clears_controller_state(world):
    world.reset(drone_pos=(0.0, 0.0, 3.0))
    world.set_target(PositionTarget(position=(1.0, 0.0, 3.5)))
    world.step(200)
    assert any(abs(v) > 0 for v in world.controller.vel_int)
    s0 = world.reset(drone_pos=(0.0, 0.0, 3.0))
    assert world.controller.vel_int == [0.0, 0.0, 0.0] and world.controller.rate_int == [0.0, 0.0, 0.0]
    assert s0.wraps == 0.0 and not world.wrap_counter.started and not s0.diverged


def _window_passes():
    """20 fly-pasts spread over the perching window: height, speed and stop point."""
    from sim_px4_bridge.world.scripted import StraightPass

    out = []
    for h in (0.35, 0.5, 0.65, 0.8):
        for v, x_stop in ((2.2, -0.2), (2.8, -0.4), (3.2, -0.2), (2.5, -0.6), (3.0, -0.8)):
            out.append(StraightPass((2.0, 0.0, 2.7 + h), (x_stop, 0.0, 2.7 + h), v, 8.0))
    return out


@pytest.mark.slow
def test_wrap_outcome_converges_with_half_the_time_step():
    """The chosen physics step and half of it agree on wrapped-or-not in at least 90 % of passes.

    With the chain tether the physics steps are the tether solver's substep (dt /
    tether_substeps) and Bullet's (dt / substeps, the drone alone): both are halved.
    """
    sim = NOMINAL.sim
    fine_cfg = NOMINAL.replace(sim={"substeps": sim.substeps * 2, "tether_substeps": sim.tether_substeps * 2})
    agree, outcomes = 0, []
    with PerchingWorld(NOMINAL) as coarse, PerchingWorld(fine_cfg) as fine:
        for path in _window_passes():
            a = fly_pass(coarse, path, hold_s=2.0)
            b = fly_pass(fine, path, hold_s=2.0)
            assert not a.final.diverged and not b.final.diverged
            wa = a.wraps_final >= 1.0
            wb = b.wraps_final >= 1.0
            outcomes.append((round(a.wraps_final, 2), round(b.wraps_final, 2)))
            agree += wa == wb
    print("wraps (chosen step, half step):", outcomes)
    assert agree >= 18, outcomes


def test_chain_drag_factors_by_hand():
    """0.5 rho Cd A per node: one 2 cm segment of the 2 mm cord each, the last node also the weight's
    sphere (1 cm radius); on by default (textbook Cd 1.2 and 0.47), off at Cd 0."""
    from sim_px4_bridge.world.perching_world import AIR_DENSITY_KGPM3, chain_drag

    assert (NOMINAL.tether.drag_coefficient, NOMINAL.weight.drag_coefficient) == (1.2, 0.47)
    off = NOMINAL.replace(tether={"drag_coefficient": 0.0}, weight={"drag_coefficient": 0.0})
    assert not chain_drag(off.tether, off.weight, 50).any()
    cfg = NOMINAL.replace(tether={"drag_coefficient": 1.2}, weight={"drag_coefficient": 0.47})
    d = chain_drag(cfg.tether, cfg.weight, 50)
    cord = 0.5 * 1.225 * 1.2 * 0.002 * 0.02
    assert AIR_DENSITY_KGPM3 == 1.225 and d[0] == 0.0
    assert d[1:50] == pytest.approx([cord] * 49, rel=1e-12)
    assert d[50] == pytest.approx(cord + 0.5 * 1.225 * 0.47 * math.pi * 0.01 ** 2, rel=1e-12)


def test_air_drag_damps_a_swing_and_the_cord_dominates():
    """A 30 degree swing under a hovering drone, 6 s: the last second's amplitude without drag
    (the drone's control alone takes some energy: 0.39 m of 0.5), and smaller with drag; the
    cord's 20 cm^2 at Cd 1.2 damps more than the weight's 3 cm^2 at 0.47."""
    def last_amplitude(cord_cd: float, weight_cd: float) -> float:
        cfg = NOMINAL.replace(tether={"drag_coefficient": cord_cd}, weight={"drag_coefficient": weight_cd})
        w = PerchingWorld(cfg, seed=0)
        try:
            w.reset(drone_pos=(0.5, 0.0, 3.0))
            w.tilt_tether(math.radians(30.0), (0.0, 1.0, 0.0))
            xs = [abs(s.weight_pos[0] - s.drone_pos[0]) for s in (w.step() for _ in range(int(6.0 / w.dt)))]
        finally:
            w.close()
        return max(xs[-int(1.0 / w.dt):])

    none, both = last_amplitude(0.0, 0.0), last_amplitude(1.2, 0.47)
    cord, weight = last_amplitude(1.2, 0.0), last_amplitude(0.0, 0.47)
    assert 0.35 < none < 0.45
    assert both < none - 0.025
    assert cord < weight < none


def test_a_falling_weight_reaches_the_hand_computed_terminal_velocity():
    """The weight alone (no cord drag, the chain's drag law on its sphere): dropped with the cord
    slack, it falls at v_t = sqrt(m g / (0.5 rho Cd A)) = 32.9 m/s for the 10 g, 1 cm, Cd 0.47
    sphere (12 s: 3.5 time constants v_t / g); ten times the drag (Cd 4.7) gives v_t / sqrt(10). Measured on the chain solver directly, the
    weight's node far from any surface, the attach point falling with it at the same speed."""
    for cd in (0.47, 4.7):
        cfg = NOMINAL.replace(tether={"drag_coefficient": 0.0}, weight={"drag_coefficient": cd})
        m = cfg.weight.mass_kg
        k = 0.5 * AIR_DENSITY_KGPM3 * cd * math.pi * cfg.weight.radius_m ** 2
        vt = math.sqrt(m * 9.81 / k)
        d = chain_drag(cfg.tether, cfg.weight, 2)
        assert d[2] == pytest.approx(k)
        seg = cfg.tether.length_m / 2
        x = np.array([[0.0, 0.0, 1000.0], [0.1, 0.0, 1000.0], [0.2, 0.0, 1000.0]])  # slack: 0.1 m links of 0.5 m
        v = np.zeros_like(x)
        inv_m = np.array([0.0, 1.0 / 5e-7, 1.0 / m])
        dt, vz = 1.0 / 240.0, 0.0
        out = np.zeros((6, 3))
        for _ in range(int((12.0 if cd < 1 else 6.0) / dt)):
            # the attach point keeps pace with the weight: the cord stays slack, carrying ~nothing
            # (its one node of 0.5 mg against the 10 g weight)
            a0 = x[0].copy()
            a1 = a0 + np.array([0.0, 0.0, v[2, 2] * dt])
            chain_step(x, v, inv_m, np.array([0.004, 0.004, 0.01]), np.array([0.0, 0.0, k]), np.zeros(3, np.int64),
                       np.zeros(2), seg, 1e-9, 10, 2, dt, 9.81, a0, a1, 1e12, np.zeros((3, 3)), np.zeros(3),
                       np.array([50.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), 0.01, 1.0, 0.3, 0.5, 1, out,
                       np.eye(3), np.zeros(3), 0, 0.3, 0.0)
            vz = v[2, 2]
        assert -vz == pytest.approx(vt, rel=0.03)


def test_full_thrust_attitude_for_five_seconds_stays_physical():
    """Any command a client can send leaves the world physical: a level full-thrust attitude
    setpoint for 5 s (MAVSDK's offboard_attitude example sends 70 %, hover is 26.5 %) climbs to
    the hull's drag-limited terminal speed, the weight stays a tether length from the drone, and
    the divergence guard stays quiet."""
    v = NOMINAL.vehicle
    hx, hy, _ = v.body_half_extents_m
    k_hull = 0.5 * AIR_DENSITY_KGPM3 * v.body_drag_coefficient * (4.0 * hx * hy)  # level climb: the top face
    m = v.mass_kg + NOMINAL.tether.mass_kg + NOMINAL.weight.mass_kg
    v_terminal = math.sqrt((v.max_thrust_n - m * NOMINAL.sim.gravity_mps2) / k_hull)  # the hull's drag alone
    reach = NOMINAL.tether.length_m + abs(v.tether_attach_m[2]) + 0.01
    with PerchingWorld(NOMINAL, seed=0) as world:
        world.reset()
        world.set_target(AttitudeTarget((1.0, 0.0, 0.0, 0.0), 1.0))
        far = 0.0
        for _ in range(int(5.0 / world.dt)):
            s = world.step()
            far = max(far, float(np.linalg.norm(np.subtract(s.weight_pos, s.drone_pos))))
        assert not s.diverged
        assert far <= reach, far
        # the tether's and weight's drag add to the hull's: a little below the hull-only speed
        assert 0.8 * v_terminal <= s.drone_vel[2] <= 1.01 * v_terminal, (s.drone_vel[2], v_terminal)
