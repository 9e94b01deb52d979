"""The cord and the weight against the drone's collision box (chain model): a weight dropped on
the drone stops on it, a cord falling across it is kept out, and with the contact off both pass
through (so the tests can fail). The contact is off by default ([sim] tether_drone_contact)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.core.config import CONFIG_DIR, load_config
from sim_px4_bridge.world.perching_world import DRONE_CONTACT_SKIP_M, PerchingWorld

CFG = load_config(CONFIG_DIR / "nominal.toml")
HALF = np.asarray(CFG.vehicle.body_half_extents_m)
CENTRE = np.array([0.0, 1.0, 3.0])  # beside the bar (y = 1), well above the floor


def _world(contact: bool) -> tuple[PerchingWorld, np.ndarray]:
    cfg = CFG.replace(sim={"tether_drone_contact": contact})
    w = PerchingWorld(cfg, seed=0)
    w.reset(drone_pos=tuple(CENTRE), armed=False, hold=False)
    return w, np.asarray(w.tether_points()[0])


def _inside(p: np.ndarray, r: float, slack: float = 1e-3) -> bool:
    d = np.abs(p - CENTRE)
    return bool(np.all(d < HALF + r - slack))


@pytest.mark.parametrize("contact", [True, False])
def test_a_weight_dropped_on_the_drone_stops_on_it(contact):
    w, attach = _world(contact)
    try:
        w.tilt_tether(math.pi - 0.02)  # the cord straight up, the weight 1 m above the drone, 2 cm aside
        z = []
        for _ in range(int(0.8 / w.dt)):  # the fall takes 0.45 s
            s = w.step_kinematic(attach, attach)  # the drone held still
            z.append(s.weight_pos[2] - CENTRE[2])
        top = HALF[2] + CFG.weight.radius_m
        wp = np.asarray(s.weight_pos)
        if contact:
            assert min(z) > top - 2e-3  # never into the box
            assert abs(z[-1] - top) < 5e-3  # resting on its top face
            assert np.all(np.abs(wp[:2] - CENTRE[:2]) < HALF[:2])  # on it, not beside it
            assert w.tether_touches_drone()
        else:
            assert z[-1] < -0.3  # fell through the drone
        assert not s.diverged
    finally:
        w.close()


@pytest.mark.parametrize("contact", [True, False])
def test_a_cord_falling_across_the_drone_is_kept_out(contact):
    w, attach = _world(contact)
    try:
        w.tilt_tether(math.pi - 0.3)  # the cord leaning up and over the drone's top
        skip = int(math.ceil(DRONE_CONTACT_SKIP_M / (CFG.tether.length_m / CFG.tether.segments)))
        r = CFG.tether.radius_m
        ever_inside = False
        for _ in range(int(1.0 / w.dt)):
            w.step_kinematic(attach, attach)
            pts = np.asarray(w.tether_points())
            ever_inside |= any(_inside(p, r) for p in pts[skip + 1:-1])
        assert ever_inside is (not contact)
    finally:
        w.close()
