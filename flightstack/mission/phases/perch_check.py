"""The perch check: may the motors be cut? Pure; the descent decider asks it every step.

Why more than one signal: the descent law's own end criteria (branch clearance, low thrust, hanging
still) each read one number, and one number can be fooled. Flown closed loop with 15 ms of mocap
latency, the descent began half a metre above the bar, the vehicle sank onto it at the law's
0.70 T_hover and the clearance criterion fired 0.2 m above the bar while it fell at 1.4 m/s: a kill
there drops the vehicle to the floor. A tether that holds shows on several independent signals at
once, and the check disarms only when **all** of them agree, continuously, for ``agree_s``:

* **taut**: the vertical pull the tether gives, by Newton from the measured vertical acceleration
  and the thrust: ``F_z = m (g + a_z) - T cos(tilt)``, at least ``taut_min_n``. A falling vehicle
  (whatever its thrust) has ``a_z = T cos(tilt) / m - g`` and so ``F_z = 0``; the old estimate
  ``m g - T cos(tilt)`` assumed ``a_z = 0`` and read 0.6 N in that fall.
* **not falling**: the vertical speed above ``-fall_vz_mps`` (and below ``rise_vz_mps``): a vehicle
  swinging on a taut tether moves up and down along its circle (+-0.5 m/s in the measured hangs), one
  that falls sinks faster and faster (-1.1 to -1.5 m/s at the kills that fell).
* **below or level with the branch**: the vehicle no higher than ``level_margin_m`` above the
  branch axis (a vehicle above the bar is not hanging from it) and no farther from the axis than
  the tether reaches (``reach_m``).
* **wraps steady**: at least the descent's wrap need, and within ``wrap_drift_turns`` (highest
  less lowest) over the last ``wrap_window_s``: the live count swings with the vehicle (+-0.2 turn
  in the measured hangs); a slipping or still winding wrap moves by a turn (in a load test a
  count that only rose, a turn more round the bar, is settling, not a failure: ``winding_on``
  below). And not unwound: at
  most ``unwound_max_turns`` below the highest count since the descent began. A wrap that slides
  slowly under the swinging vehicle looks steady over any short window, yet one that has given
  back a turn is unwinding, and the kill's last share of the load finishes it (measured: the one
  kill that fell had lost 1.95 turns from its peak; the hangs at most 0.93).
* **enough turns to hold by friction**: at least the capstan count, ``ln(M / m) / (2 pi mu)``
  turns for the vehicle and tether's mass ``M`` held against the weight's ``m`` on a bar of static
  friction ``mu`` (``[branch] friction``): with fewer, friction alone cannot carry the vehicle
  (the capstan equation: the cord holds a load ``e^(mu theta)`` times the pull on its free end), and
  what holds it is the weight jammed against the bar, which lets go once the motors stop
  (measured: a tethered letdown with 0.97 turns passed its load test, and after the kill the cord
  slid off; the nominal vehicle needs 1.67 turns). The count asked is for
  ``perch_capstan_load_factor`` (1.25) times that load, 1.79 turns for the nominal vehicle: a kill
  at 1.03 times the static count (1.69 turns, a 10.6 g weight) passed its load test and unwound
  2 s later.
* **not paying out**: the vehicle's distance from the branch axis grew by at most
  ``payout_max_m`` over the last ``wrap_window_s`` (now less the window's least). On a cord that
  holds, the vehicle swings on a circle about the bar (within 2 cm in the measured hangs); a cord
  that slides round the bar lets it out (5 cm in the last second of a kill that fell).
* **still**: the vehicle's swing speed (its velocity about the bar: less the part away from the
  axis, which the payout and fall signals read, and the part along it) at most
  ``still_speed_max_mps``. A cord that holds a swinging
  vehicle armed can lose it once the motors stop: the vehicle, hung below its centre of mass,
  turns over on the swing (measured: at 25 ms of mocap latency a kill at 0.8 m/s in a +-0.4 m
  swing, 1.9 turns, the load test passed, came off the bar 2 s later). The descent law damps the
  swing (``swing_damping_per_s``); this waits for it.
* **fresh**: the mocap latency measured (``health.LatencyMonitor``) and at most ``latency_max_s``:
  the estimate the check reads is predicted to the current time over the sample's age
  (``BodyEstimator.estimate(now, predict_to_now=True)``), which is only as good as that bound.

The thresholds, and the missions they were measured on, are in docs/missions.md ("The perch
check"). What happens when the signals disagree is the descent decider's business
(``flightstack.mission.phases.descent``): no kill.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from flightstack.adapters.estimator import Estimate
from flightstack.core.wraps import BranchAxis
from flightstack.mission.descent import swing_velocity

__all__ = ["PerchCheckSettings", "PerchSignals", "PerchCheck", "capstan_turns", "load_test_thrust", "load_test_verdict",
           "vertical_tether_pull"]


@dataclass(frozen=True)
class PerchCheckSettings:
    taut_min_n: float
    fall_vz_mps: float
    rise_vz_mps: float
    level_margin_m: float
    reach_m: float
    wrap_drift_turns: float
    wrap_window_s: float
    unwound_max_turns: float
    payout_max_m: float
    accel_window_s: float
    agree_s: float
    latency_max_s: float
    wraps_min: float = 0.0  # the capstan count (``capstan_turns``): fewer turns cannot hold by friction
    still_speed_max_mps: float = math.inf  # faster: swinging (no kill on a swing)

    @staticmethod
    def from_config(cfg) -> "PerchCheckSettings":
        """From the mission config's ``[descent]`` (the ``perch_*`` keys) and the tether's reach."""
        d = cfg.descent
        reach = cfg.tether.length_m + abs(cfg.vehicle.tether_attach_m[2]) + d.perch_reach_margin_m
        return PerchCheckSettings(d.perch_taut_min_n, d.perch_fall_vz_mps, d.perch_rise_vz_mps,
                                  d.perch_level_margin_m, reach, d.perch_wrap_drift_turns,
                                  d.perch_wrap_window_s, d.perch_unwound_max_turns, d.perch_payout_max_m,
                                  d.perch_accel_window_s,
                                  d.perch_agree_s,
                                  d.perch_latency_max_s,
                                  capstan_turns(d.perch_capstan_load_factor * (cfg.vehicle.mass_kg + cfg.tether.mass_kg),
                                                cfg.weight.mass_kg, cfg.branch.friction),
                                  d.perch_still_speed_max_mps)


def capstan_turns(load_kg: float, weight_kg: float, friction: float) -> float:
    """The turns round a bar at which friction alone holds ``load_kg`` on a cord whose other end
    carries ``weight_kg`` (the capstan equation ``T_load = T_hold e^(mu theta)``); 0 when the weight
    alone outweighs the load, infinite on a frictionless bar."""
    if load_kg <= weight_kg:
        return 0.0
    if friction <= 0.0 or weight_kg <= 0.0:
        return math.inf
    return math.log(load_kg / weight_kg) / (2.0 * math.pi * friction)


def load_test_thrust(start: float, end: float, ramp_s: float, elapsed_s: float) -> float:
    """The load test's thrust (normalised) ``elapsed_s`` into it: from ``start`` down to ``end``
    (never up) over ``ramp_s``, then held. The descent's test and the letdown's are the same ramp."""
    u = 1.0 if ramp_s <= 0 else min(1.0, elapsed_s / ramp_s)
    return start + (min(end, start) - start) * u


def load_test_verdict(now: float, t0: float, agree_since: float | None, agrees: bool, settling: bool,
                      ramp_s: float, hold_s: float, settle_s: float) -> tuple[str, float | None]:
    """One step of a load test begun at ``t0``, the descent's and the tethered letdown's alike:
    (verdict, the agreement's new start). ``"held"``: the check has agreed for ``hold_s`` past the
    ramp (the kill); ``"failed"``: it disagrees, and not only settling; ``"settled_out"``: it is
    still settling ``settle_s`` past ramp and hold; ``"on"``: the test goes on.

    Why settling is not a failure: taking the thrust away lets the turns tighten round the bar as
    the cord takes the whole vehicle (measured: 0.3 to 0.6 turns, 3 to 6 cm, in 0.5 to 1 s, then it
    holds) and can start a swing (``PerchSignals.only_settling``), so the hold starts again, for up
    to ``settle_s`` past the ramp and hold (0: no settling)."""
    elapsed = now - t0
    if not agrees:
        if not settling or settle_s <= 0.0:
            return "failed", None
        if elapsed >= ramp_s + hold_s + settle_s - 1e-9:
            return "settled_out", None
        return "on", None
    if agree_since is None:
        agree_since = now
    held = now - max(agree_since, t0 + ramp_s)
    if elapsed >= ramp_s - 1e-9 and held >= hold_s - 1e-9:
        return "held", agree_since
    return "on", agree_since


def vertical_tether_pull(mass_kg: float, g: float, accel_z: float, thrust_n: float, tilt: float) -> float:
    """The tether's vertical pull on the vehicle (N, up positive): ``m (g + a_z) - T cos(tilt)``."""
    return mass_kg * (g + accel_z) - thrust_n * math.cos(tilt)


@dataclass(frozen=True)
class PerchSignals:
    """One step's sub-signals (each True: it says the perch holds) and their combination."""

    tension_n: float | None  # vertical tether pull (None: no acceleration yet)
    vz_mps: float
    height_m: float  # above the branch axis
    distance_m: float  # from the branch axis
    wraps: float
    wrap_drift: float | None  # highest less lowest count over the wrap window (None: window not yet full)
    unwound: float  # the highest count since the descent began less the count now
    payout_m: float | None  # distance from the axis now less its least over the wrap window (None: not yet full)
    latency_s: float | None
    taut: bool
    not_falling: bool
    below_branch: bool
    holding_length: bool  # not paying out
    wraps_steady: bool
    fresh: bool
    agree_for_s: float  # how long all have agreed (0: not now)
    confirmed: bool  # all agreed for ``agree_s``
    payout_window_s: float = 1.0
    wraps_need: float = 0.0  # the turns the check asks for (the descent's need, at least the capstan count)
    speed_mps: float = 0.0  # the swing's (``descent.swing_velocity``)
    still: bool = True  # not swinging
    #: the count unsteady only because it rose: at least the need, at most half the drift limit
    #: below the window's highest, not unwound (``only_settling``)
    winding_on: bool = False

    @property
    def _holds(self) -> bool:
        """The signals that say the cord carries the vehicle: taut, not falling, below the branch,
        wraps steady, fresh (not the payout, not the swing)."""
        return self.taut and self.not_falling and self.below_branch and self.wraps_steady and self.fresh

    @property
    def agree(self) -> bool:
        return self._holds and self.holding_length and self.still

    @property
    def only_settling(self) -> bool:
        """The cord carries the vehicle, taut and not unwound, but it is letting out length (the
        load test's bedding in, or a slide), the vehicle still swings (the test's falling thrust
        started it), or the count is winding on: no kill yet, and no failure while it lasts no
        longer than the settle.

        Why winding on settles: a weight resting on the bar as the thrust comes down flips over
        it once the cord takes the vehicle, and the count rises by a turn at once (the nominal
        mission's seed 2: 3.0 to 3.9 turns at 0 T_hover, the vehicle then hanging on the tighter
        wrap). The rise keeps the count's window a turn wide for the window's length, which, read
        as unsteady, would refuse the kill of a cord holding tighter than before; a count that falls
        back from the window's highest (a slide, or a weight swinging round and back) is no rise
        and still fails."""
        held = self.taut and self.not_falling and self.below_branch and self.fresh
        return held and (self.wraps_steady or self.winding_on) and not self.agree

    def disagreement(self) -> str:
        """The signals that say no, with their values (empty if none)."""
        no = []
        if not self.taut:
            no.append("tether not taut (" + ("no acceleration yet" if self.tension_n is None
                                              else f"{self.tension_n:.2f} N") + ")")
        if not self.not_falling:
            no.append(f"vertical speed {self.vz_mps:+.2f} m/s")
        if not self.below_branch:
            no.append(f"{self.height_m:+.2f} m above the branch, {self.distance_m:.2f} m from it")
        if not self.holding_length:
            no.append(f"paying out: {self.payout_m:+.3f} m from the branch in {self.payout_window_s:g} s"
                      if self.payout_m is not None else "paying out: not yet measured")
        if not self.wraps_steady:
            no.append(f"wraps {self.wraps:.2f}" + (f" (at least {self.wraps_need:.2f})" if self.wraps < self.wraps_need else "")
                      + ("" if self.wrap_drift is None else f", {self.wrap_drift:.2f} turns apart")
                      + (f", {self.unwound:.2f} turns below their peak" if self.unwound > 0.0 else ""))
        if not self.still:
            no.append(f"swinging at {self.speed_mps:.2f} m/s")
        if not self.fresh:
            no.append("mocap latency " + ("unmeasured" if self.latency_s is None else f"{self.latency_s * 1e3:.1f} ms"))
        return "; ".join(no)

    def as_dict(self) -> dict:
        return {"tension_n": self.tension_n, "vz_mps": self.vz_mps, "height_m": self.height_m,
                "distance_m": self.distance_m, "wrap_drift": self.wrap_drift, "unwound": self.unwound, "payout_m": self.payout_m,
                "latency_s": self.latency_s,
                "taut": self.taut, "not_falling": self.not_falling, "below_branch": self.below_branch, "holding_length": self.holding_length,
                "wraps_steady": self.wraps_steady, "winding_on": self.winding_on, "fresh": self.fresh, "speed_mps": self.speed_mps, "still": self.still, "agree_for_s": self.agree_for_s,
                "confirmed": self.confirmed}


class PerchCheck:
    """Keeps the short histories the signals need (vertical speed, wraps) and the agreement timer."""

    @classmethod
    def for_mission(cls, cfg, branch: BranchAxis) -> "PerchCheck":
        """The check a mission's descent and letdown run: its config's thresholds, the vehicle and
        tether's mass (what hangs on the tether), its gravity."""
        return cls(PerchCheckSettings.from_config(cfg), branch, cfg.vehicle.mass_kg + cfg.tether.mass_kg,
                   cfg.sim.gravity_mps2)

    def __init__(self, settings: PerchCheckSettings, branch: BranchAxis, mass_kg: float, g: float) -> None:
        self.s = settings
        self.branch = branch
        self.mass_kg = float(mass_kg)
        self.g = float(g)
        self._vz: deque[tuple[float, float]] = deque()
        self._wraps: deque[tuple[float, float]] = deque()
        self._dist: deque[tuple[float, float]] = deque()
        self._agree_since: float | None = None
        self._peak = -math.inf  # the highest wrap count seen

    def update(self, now: float, drone: Estimate, wraps: float, wraps_need: float, thrust_n: float,
               tilt: float, latency_s: float | None) -> PerchSignals:
        """One step. ``drone``: the estimate predicted to ``now``; ``thrust_n``: the thrust
        commanded; ``tilt``: the thrust axis's measured angle from the vertical (rad)."""
        s = self.s
        vz = float(drone.velocity[2])
        az = self._slope(self._vz, now, vz, s.accel_window_s)
        h = self._window(self._wraps, now, wraps, s.wrap_window_s)
        top = None if h is None else max(v for _, v in h)
        drift = None if h is None else top - min(v for _, v in h)
        tension = None if az is None else vertical_tether_pull(self.mass_kg, self.g, az, thrust_n, tilt)
        height = float(self.branch.radial(drone.position)[2])  # above the axis (the radial's vertical part)
        dist = self.branch.distance_to(drone.position)
        taut = tension is not None and tension >= s.taut_min_n
        not_falling = -s.fall_vz_mps < vz < s.rise_vz_mps
        below = height <= s.level_margin_m and dist <= s.reach_m
        least = self._least(self._dist, now, dist, s.wrap_window_s)
        payout = None if least is None else dist - least
        holding = payout is not None and payout <= s.payout_max_m
        self._peak = max(self._peak, wraps)
        unwound = self._peak - wraps
        need = max(wraps_need, s.wraps_min)
        steady = (wraps >= need and drift is not None and abs(drift) <= s.wrap_drift_turns
                  and unwound <= s.unwound_max_turns)
        winding_on = (not steady and wraps >= need and top is not None
                      and top - wraps <= 0.5 * s.wrap_drift_turns and unwound <= s.unwound_max_turns)
        fresh = latency_s is not None and latency_s <= s.latency_max_s
        speed = math.sqrt(sum(c * c for c in swing_velocity(self.branch, drone.position, drone.velocity)))
        still = speed <= s.still_speed_max_mps
        agree = taut and not_falling and below and holding and steady and fresh and still
        if agree:
            self._agree_since = now if self._agree_since is None else self._agree_since
        else:
            self._agree_since = None
        held = 0.0 if self._agree_since is None else now - self._agree_since
        return PerchSignals(tension, vz, height, dist, wraps, drift, unwound, payout, latency_s, taut, not_falling,
                            below, holding, steady, fresh, held, agree and held >= s.agree_s - 1e-9,
                            payout_window_s=s.wrap_window_s, wraps_need=need, speed_mps=speed, still=still,
                            winding_on=winding_on)

    @staticmethod
    def _window(hist: deque, now: float, value: float, window: float) -> deque | None:
        """``hist`` with ``(now, value)`` added, trimmed to the last ``window`` s (the oldest kept
        at or before its start); None until the window is covered."""
        hist.append((now, value))
        while len(hist) > 2 and hist[1][0] <= now - window:
            hist.popleft()
        return None if now - hist[0][0] < window - 1e-9 else hist

    @classmethod
    def _slope(cls, hist: deque, now: float, value: float, window: float) -> float | None:
        """d value / dt over the last ``window`` s (None until the window is covered)."""
        h = cls._window(hist, now, value, window)
        if h is None:
            return None
        t0, v0 = h[0]
        return (value - v0) / (now - t0)

    @classmethod
    def _least(cls, hist: deque, now: float, value: float, window: float) -> float | None:
        """The lowest value over the last ``window`` s (None until the window is covered)."""
        h = cls._window(hist, now, value, window)
        return None if h is None else min(v for _, v in h)
