"""The optimiser's cubic spline (numpy alone) against scipy's CubicSpline: the same bits."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.interpolate import CubicSpline as ScipySpline

from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.planning.cubic_spline import CubicSpline
from flightstack.planning.optimiser import Limits, optimise
from flightstack.planning.planner import make_plan, scripted_policy

CFG = load_config(CONFIG_DIR / "nominal.toml")


def _chord(P: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("seed", range(4))
def test_same_bits_as_scipy_on_random_paths(seed):
    rng = np.random.default_rng(seed)
    for trial in range(300):
        n = int(rng.integers(2, 40))
        P = rng.normal(size=(n, 3)) * rng.choice([0.01, 1.0, 10.0])
        if trial % 2:
            P = np.cumsum(P, axis=0)  # a path, not a cloud
        x = _chord(P)
        bc = "natural" if n <= 3 or trial % 5 == 0 else "not-a-knot"
        ours, theirs = CubicSpline(x, P, bc_type=bc), ScipySpline(x, P, bc_type=bc)
        u = np.unique(np.concatenate([np.linspace(0.0, x[-1], max(160, 4 * n)), x, [-0.1, 1.01 * x[-1]]]))
        for nu in (0, 1, 2):
            assert _same(ours(u, nu), theirs(u, nu)), (seed, trial, n, bc, nu)


def test_the_optimiser_and_the_plan_are_those_of_scipy(monkeypatch):
    """The optimiser's trajectory (every array) and the scripted plan, with this spline and with
    scipy's in its place: identical."""
    import flightstack.planning.optimiser as opt

    lim = Limits.from_config(CFG)
    vol = (CFG.flight_volume.min_m, CFG.flight_volume.max_m)
    n = 20
    path = np.stack([np.linspace(2.0, -0.3, n), np.zeros(n), 3.15 - 0.25 * np.sin(np.linspace(0.0, np.pi, n))], axis=1)
    ours = optimise(path, lim, vol, CFG.branch.position_m, CFG.branch.axis)
    plan_ours = make_plan(scripted_policy(CFG), CFG)
    monkeypatch.setattr(opt, "CubicSpline", ScipySpline)
    theirs = optimise(path, lim, vol, CFG.branch.position_m, CFG.branch.axis)
    plan_theirs = make_plan(scripted_policy(CFG), CFG)
    for a, b in ((ours, theirs), (plan_ours.trajectory, plan_theirs.trajectory)):
        for f in ("waypoints", "velocities", "times", "grid_t", "grid_pos", "grid_vel", "grid_acc"):
            assert _same(getattr(a, f), getattr(b, f)), f
        assert (a.length, a.crossing_point, a.crossing_speed, a.crossing_time) == \
               (b.length, b.crossing_point, b.crossing_speed, b.crossing_time)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="strictly increasing"):
        CubicSpline([0.0, 1.0, 1.0, 2.0, 3.0], np.zeros((5, 3)))
    with pytest.raises(ValueError, match="bc_type"):
        CubicSpline([0.0, 1.0], np.zeros((2, 3)), bc_type="clamped")


def test_the_flight_stack_loads_without_scipy():
    """``flightstack run``'s modules import no scipy (its import was most of the stack's start-up)."""
    code = ("import sys; import flightstack.app.cli, flightstack.app.commands; "
            "print(sorted(m for m in sys.modules if m == 'scipy' or m.startswith('scipy.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
