"""``perch-replay``: the world against the six real flights, kinematic and flown.

    perch-replay --kinematic [--flown [--flown-window 0.1] [--flown-iterations N]] [--flown-waypoints]
                 [--ensemble] [--attitude] [--raw-track] [--hang-attach] [--swing-start] [--no-diagnose]
                 [--measure] [--series 0.05] [--flight 17_20_43] [--after 3.0] [--set SECTION.KEY=VALUE ...]

Why two replays: the **kinematic** one moves the tether's attach point exactly along the recorded
drone track (linearly interpolated from the ~300 Hz Vicon samples; the drone taken level, the
recordings holding positions only, unless ``--attitude`` tilts it with the thrust axis from the
track, ``attach_track``) with the tether and weight simulated
(``PerchingWorld.step_kinematic``) and the bar where the recording has it, so it tests the
tether, weight and contact model alone; the **flown** one (``flown_replay``) has the PX4-like
controller fly the recorded path as PX4 flies an offboard trajectory (the cleaned track's
position, with its velocity and acceleration from one Savitzky-Golay filter as feed-forward, at
every control step, in ``PerchingWorld`` directly), so it adds the vehicle's and the
controller's tracking. ``--flown-waypoints`` is the former flown replay (``sim_vs_real.compare_flight``:
the path reduced to the env's 20 Hz waypoint actions), kept for comparison.

The tracks are cleaned first (``cleaned_recording``: retimed from their bursty arrival
timestamps, the drone's tracking outliers dropped) unless ``--raw-track``. ``--ensemble`` also
replays each flight with the bar shifted by up to 2 mm (``ENSEMBLE_SHIFTS_M``), since a single
pass's outcome turns on a millimetre, and prints each flight's range and outcome rate and an
``ensemble_outcome_rate=... ensemble_wrap_mae=... ensemble_weight_rmse_m=...`` line.

The tether's length per flight: each recording's own hang before the pass (``hang_length_m``,
the drone marker to the weight, less the config's attach offset: 0.95 to 1.00 m of cord where
the config has 1 m), unless ``--config-length``, in both replays (``--flown-waypoints`` keeps the
config's).

The window: the tether hangs at rest from the attach point ``PREROLL_S`` before the window and
is simulated from there; the window runs from ``--before`` (1 s, the demonstrations' window)
before the drone crosses over the bar to ``--after`` after it. Per flight:

* ``rec_wraps``: the recording's net wraps at the window's end (the weight's angle about the bar
  axis, counted from the first mocap contact, ``demos.measure_flight``'s contact rule), signed
  about +y (right-handed; every recorded flight winds positive);
* ``sim_wraps``: the simulated weight's net wraps at the window's end, the same counter and sense;
* ``outcome``: ``ok`` when both or neither reach one wrap either way round (``|w| >= 1``: a
  weight wound the other way has wrapped too), else ``MISS``; the wrap error is signed-aware
  (``|sim - rec|``), so a wrong-way wind counts in full;
* ``weight_rmse_m``: the simulated weight against the clean recorded payload samples within
  20 ms of each step (``demos``' ghost-marker filter), over the window;
* flown only: ``drone_rmse_m``, the paper's pooled "total" RMSE (``sim_vs_real.error_metrics``)
  of the simulated drone against the cleaned recorded track at every control step of the window
  (``weight_rmse_m`` is the 3-D distance RMSE, as the kinematic one's; ``--flown-waypoints``
  prints the old replay's pooled weight RMSE at its 20 Hz steps).

Why a flight is off its target (the kinematic: outcome wrong or wrap error over 0.3 turns; the
flown: outcome wrong or drone RMSE over 0.167 m), unless ``--no-diagnose``: its row ends
``missing=<label>`` and a ``why ...`` line before the last gives the measurements behind it
(``diagnose``: the kinematic replay run again under ``VARIANTS``, the attach point where the
hover's hang puts it and the tether swinging as recorded at the start; ``hold_off_bar``,
``attach_point_and_swing``, ``unexplained``, ``unchecked``; a flown miss ``as_kinematic:<label>`` or
``drone_path``). ``--measure`` prints what each recording says of the geometry the replays
assume (``measure_recording``), without simulating. ``--hang-attach`` and ``--swing-start`` make
those variants the replay's own.

Last line: ``kinematic_wrap_mae=<turns> kinematic_outcomes=<k>/<n> kinematic_weight_rmse_m=<median>``
and, with ``--flown``, ``flown_wrap_mae=... flown_outcomes=k/n flown_drone_rmse_m=<median>``
(``--flown-waypoints``: the same fields prefixed ``flown_waypoints_``).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from typing import Any, Sequence

import numpy as np
from scipy.ndimage import median_filter
from scipy.signal import savgol_filter

from flightstack.core.cli_errors import run_cli
from flightstack.core.config import MissionConfig
from flightstack.core.overrides import mission_config, parse_sets
from flightstack.core.wraps import BranchAxis, WrapCounter, tether_line_contact
from sim_px4_bridge.px4.control import PositionTarget
from sim_px4_bridge.training import demos, sim_vs_real
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.world.perching_world import PerchingWorld, tether_of_length

__all__ = ["PREROLL_S", "BEFORE_S", "AFTER_S", "recorded_wraps", "kinematic_replay", "flown_replay",
           "reference_track", "flown_waypoints_replay",
           "summary_line", "kinematic_ensemble", "ensemble_line", "attach_track", "cleaned_recording", "main"]

PREROLL_S = 1.0  # the tether settles from hanging at rest for this long before the window
BEFORE_S = 1.0  # window start before the crossing (demos.demo_waypoints' default)
AFTER_S = 3.0  # window end after the crossing
PAYLOAD_MATCH_S = sim_vs_real.PAYLOAD_MATCH_S  # a recorded payload sample this close to a step's time is compared
HOVER_SPEED_MPS = 0.2  # ``hover_attach_offset``: a drone slower than this is hovering
SWING_FIT_S = 0.05  # ``recorded_swing``: the payload samples this close to the start give its swing
#: the tracks' time base: the recordings' timestamps are arrival times, the samples come in
#: bursts of about three within 0.1 ms every ~10 ms (300 Hz on average); a moving linear fit of
#: the time against the sample index over this many samples (0.2 s) gives each sample its time
#: (residual 3.5 ms rms, the bursts' own spread; hover tilt from it 0 to 2 degrees, 95th
#: percentile), fitted apart on each side of an arrival gap longer than ``RETIME_GAP_S`` (a real
#: dropout: the samples after a 53 ms gap in 17_26_15 step 28.7 mm where those before step 5.5)
RETIME_SAMPLES = 61
RETIME_GAP_S = 0.02
#: a drone sample this far from the median of its ``SPIKE_SAMPLES`` neighbours is a tracking
#: outlier and is dropped (18_10_51: the marker leaps 22 cm and back within 6 samples, 20 ms,
#: at 2.3 m/s; a 12 m/s^2 turn departs from the 0.1 s median by 1.5 cm)
SPIKE_M = 0.03
SPIKE_SAMPLES = 31
TRACK_HZ = 300.0  # the uniform grid the drone track is resampled onto for its derivatives
#: Savitzky-Golay window (s) and order of the drone track's second derivative (the thrust axis):
#: 0.1 s, about the attitude loop's bandwidth of a 3-inch quad (10 Hz)
ATTITUDE_WINDOW_S = 0.1
ATTITUDE_ORDER = 3
#: the tilt the thrust axis is clipped to (deg): beyond it the derivative reads tracking jumps
#: (18_10_51), not the airframe; the recorded passes' tilts are 9 to 15 deg median, 37 to 75 deg
#: at the 95th percentile in the 2 s round the crossing
TILT_MAX_DEG = 60.0
G_LAB = 9.81  # m/s^2, for the thrust axis


def _wrapped(w: float) -> bool:
    return math.isfinite(w) and abs(w) >= 1.0


def _interp(t: np.ndarray | float, ts: np.ndarray, xs: np.ndarray) -> np.ndarray:
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    return np.stack([np.interp(t, ts, xs[:, k]) for k in range(3)], 1)


def retimed(t: np.ndarray) -> np.ndarray:
    """Sample times of a recorded track from its arrival timestamps (``RETIME_SAMPLES``' moving
    linear fit against the index between gaps over ``RETIME_GAP_S``, kept non-decreasing)."""
    t = np.asarray(t, dtype=np.float64)
    out = t.copy()
    cuts = np.r_[0, np.flatnonzero(np.diff(t) > RETIME_GAP_S) + 1, len(t)]
    for a, b in zip(cuts[:-1], cuts[1:]):
        if b - a >= RETIME_SAMPLES:
            out[a:b] = savgol_filter(t[a:b], RETIME_SAMPLES, 1)
        elif b - a >= 3:
            i = np.arange(b - a)
            out[a:b] = np.polyval(np.polyfit(i, t[a:b], 1), i)
    return np.maximum.accumulate(out)


def despiked(t: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The samples of a track that lie within ``SPIKE_M`` of their neighbours' running median."""
    med = median_filter(p, size=(SPIKE_SAMPLES, 1), mode="nearest")
    good = np.linalg.norm(p - med, axis=1) <= SPIKE_M
    return t[good], p[good]


def cleaned_recording(rec: demos.Recording) -> demos.Recording:
    """``rec`` with both tracks on their ``retimed`` time bases and the drone's outliers dropped
    (``despiked``; the payload's are ``demos``' ghost-marker filter's)."""
    td, pd = despiked(retimed(rec.t_drone), rec.drone)
    return dataclasses.replace(rec, t_drone=td, drone=pd, t_payload=retimed(rec.t_payload))


def attach_track(rec: demos.Recording, attach_b: Sequence[float], yaw: float,
                 attitude: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The tether's attach point along the recorded drone track (lab frame): ``(times, attach,
    thrust_axis)``.

    With ``attitude``, the drone's thrust axis follows from its acceleration by differential
    flatness (a quadrotor's thrust is along ``a + g z``): the track (best ``cleaned_recording``'s), resampled at ``TRACK_HZ``, differentiated twice by a Savitzky-Golay filter
    (``ATTITUDE_WINDOW_S``, cubic), tilted at most ``TILT_MAX_DEG``; the body frame is that axis
    with the heading ``yaw`` (the recordings hold no heading; the config's start yaw, the flight's
    direction in the lab frame). The attach point is the drone's centre plus that frame times the
    config's body-frame offset (on the thrust axis for the nominal vehicle, where yaw does not
    matter). Without, the drone is level and ``attach`` is the drone's centre (the caller adds the
    offset after interpolating, as the level replay always did)."""
    ab = np.asarray(attach_b, dtype=np.float64)
    t = np.asarray(rec.t_drone, dtype=np.float64)
    if not attitude:
        return t, rec.drone, np.tile([0.0, 0.0, 1.0], (len(t), 1))
    tu, _, _, acc = reference_track(rec, ATTITUDE_WINDOW_S, ATTITUDE_ORDER)
    p = _interp(tu, t, rec.drone)  # the attach point rides on the track itself, not its smoothed copy
    f = acc + np.array([0.0, 0.0, G_LAB])
    z = f / np.linalg.norm(f, axis=1, keepdims=True)
    # clip the tilt: keep the horizontal direction, at most TILT_MAX_DEG from vertical
    cmax = math.cos(math.radians(TILT_MAX_DEG))
    low = z[:, 2] < cmax
    if low.any():
        hz = z[low, :2] / np.maximum(np.linalg.norm(z[low, :2], axis=1, keepdims=True), 1e-12)
        z[low, :2] = hz * math.sin(math.radians(TILT_MAX_DEG))
        z[low, 2] = cmax
    xc = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    y = np.cross(z, xc)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x = np.cross(y, z)
    attach = p + x * ab[0] + y * ab[1] + z * ab[2]
    return tu, attach, z


def recorded_wraps(rec: demos.Recording, t_end: float, bar_radius_m: float, tether_m: float = demos.TETHER_LENGTH_M,
                   bar_offset_m: Sequence[float] = (0.0, 0.0, 0.0)) -> float:
    """The recording's signed net wraps (sense +1 about +y) up to ``t_end``, by mocap's contact
    rule (``demos.measure_flight``'s: the straight line on the bar, or drone-bar-payload no longer
    than the tether)."""
    return _recorded_count(rec, t_end, bar_radius_m, tether_m, bar_offset_m)[0]


def recorded_count_start(rec: demos.Recording, t_end: float, bar_radius_m: float,
                         bar_offset_m: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[float, float]:
    """When (s, the recording's clock) ``recorded_wraps``' count starts (mocap's first contact)
    and the weight's angle about the bar axis then (rad, ``BranchAxis.angle_of``); NaN, NaN if
    it never does."""
    _, t, ang = _recorded_count(rec, t_end, bar_radius_m, demos.TETHER_LENGTH_M, bar_offset_m)
    return t, ang


def _recorded_count(rec: demos.Recording, t_end: float, bar_radius_m: float, tether_m: float,
                    bar_offset_m: Sequence[float]) -> tuple[float, float, float]:
    assert rec.bar is not None
    axis = BranchAxis.from_point_axis(rec.bar + np.asarray(bar_offset_m, dtype=np.float64), (0.0, 1.0, 0.0))
    wc = WrapCounter(axis)
    tp, pp = demos._clean_payload(rec)
    keep = tp <= t_end
    tp, pp = tp[keep], pp[keep]
    dr = _interp(tp, rec.t_drone, rec.drone)
    t0 = a0 = math.nan
    for i in range(len(tp)):
        via = axis.distance_to(dr[i]) + axis.distance_to(pp[i])
        c = tether_line_contact(axis, dr[i], pp[i], bar_radius_m, demos.CONTACT_MARGIN_M) or via <= tether_m
        if c and not wc.started:
            t0, a0 = float(tp[i]), axis.angle_of(pp[i])
        wc.update(pp[i], c)
    return float(wc.wraps), t0, a0


def _weight_rmse(rec: demos.Recording, ts: np.ndarray, sim_w: np.ndarray, shift: np.ndarray) -> tuple[float, int]:
    """RMSE (m, 3-D distance) of the simulated weight against recorded payload samples near each time."""
    tp, pp = demos._clean_payload(rec)
    if len(tp) < 2 or len(ts) == 0:
        return math.nan, 0
    near, ok = sim_vs_real.payload_matches(tp, ts)
    if not ok.any():
        return math.nan, 0
    e = sim_w[ok] - (pp[near[ok]] + shift)
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1)))), int(ok.sum())


def hang_length_m(rec: demos.Recording, before_s: float = BEFORE_S + 0.5) -> float:
    """The recording's own drone-marker-to-weight distance (m) while it flew before the pass (the
    median over the clean payload samples up to ``before_s`` before the crossing): the cord as
    tied in that flight, 0.97 to 1.02 m over the six, against the config's attach offset + 1 m."""
    tp, pp = demos._clean_payload(rec)
    keep = tp < demos.crossing_time(rec) - before_s
    dr = _interp(tp[keep], rec.t_drone, rec.drone)
    return float(np.median(np.linalg.norm(pp[keep] - dr, axis=1)))


def hover_attach_offset(rec: demos.Recording, before_s: float = BEFORE_S + 0.2,
                        attach_z_m: float = 0.0) -> np.ndarray:
    """Where the tether's attach point lies from the drone's tracked point (lab frame, m), by the
    recording's own hang: a pendulum's mean position over its swings is below its pivot, so the
    mean horizontal offset of the weight from the drone over the hover before the pass (the
    payload samples up to ``before_s`` before the crossing with the drone slower than
    ``HOVER_SPEED_MPS``) is the attach point's; its height (not separable from the cord's length
    by a hang) is ``attach_z_m``. Over the six flights it reads 0.0 to 3.9 cm towards lab -x of
    the tracked point (ahead of it: the flights go -x) and 0.8 to 5.5 cm to its +y side."""
    tp, pp = demos._clean_payload(rec)
    keep = tp < demos.crossing_time(rec) - before_s
    tp, pp = tp[keep], pp[keep]
    dr = _interp(tp, rec.t_drone, rec.drone)
    slow = np.linalg.norm(np.gradient(dr, tp, axis=0), axis=1) < HOVER_SPEED_MPS
    if slow.sum() < 100:
        raise ValueError(f"{rec.name}: fewer than 100 hover samples before the pass")
    off = (pp[slow] - dr[slow]).mean(axis=0)
    return np.array([off[0], off[1], attach_z_m])


def hover_attach_spread(rec: demos.Recording, before_s: float = BEFORE_S + 0.2) -> float:
    """How well the hover pins ``hover_attach_offset`` down (m): the larger horizontal difference,
    x or y, between the offsets of the hover's first and second halves."""
    tp, pp = demos._clean_payload(rec)
    keep = tp < demos.crossing_time(rec) - before_s
    tp, pp = tp[keep], pp[keep]
    dr = _interp(tp, rec.t_drone, rec.drone)
    slow = np.linalg.norm(np.gradient(dr, tp, axis=0), axis=1) < HOVER_SPEED_MPS
    rel = (pp - dr)[slow]
    h = len(rel) // 2
    return float(np.abs(rel[:h, :2].mean(axis=0) - rel[h:, :2].mean(axis=0)).max())


def flight_config(rec: demos.Recording, cfg: MissionConfig, measured_length: bool = True) -> MissionConfig:
    """``cfg`` with the tether as long as this recording's hang shows (``hang_length_m`` less the
    attach offset below the drone's centre), when ``measured_length``."""
    if not measured_length:
        return cfg
    length = hang_length_m(rec) - abs(cfg.vehicle.tether_attach_m[2])
    return cfg.replace(tether=tether_of_length(cfg, length))


def recorded_swing(rec: demos.Recording, t: float, half_window_s: float = SWING_FIT_S) -> tuple[np.ndarray, np.ndarray]:
    """The recorded weight's position and velocity at ``t`` (lab frame): a straight-line fit of
    the clean payload samples within ``half_window_s`` of it."""
    tp, pp = demos._clean_payload(rec)
    m = np.abs(tp - t) <= half_window_s
    if m.sum() < 3:
        raise ValueError(f"{rec.name}: fewer than 3 payload samples within {half_window_s} s of {t:.3f} s")
    c = np.polyfit(tp[m] - t, pp[m], 1)
    return c[1], c[0]


def _replay_window(rec: demos.Recording, cfg: MissionConfig, bar_offset_m: Sequence[float], before_s: float,
                   after_s: float, clean: bool) -> tuple[demos.Recording, np.ndarray, float, float, float, float]:
    """What both replays start from: the recording (cleaned or as it is), the lab-to-world shift
    (the recording's bar axis onto the config's branch), the crossing time, the pre-roll's start,
    the window's start and its end."""
    if clean:
        rec = cleaned_recording(rec)
    assert rec.bar is not None
    branch = np.asarray(cfg.branch.position_m, dtype=np.float64)
    shift = branch - (rec.bar + np.asarray(bar_offset_m, dtype=np.float64))
    t_cross = demos.crossing_time(rec)
    t0 = max(float(rec.t_drone[0]), t_cross - before_s - PREROLL_S)
    t_end = min(float(rec.t_drone[-1]), t_cross + after_s)
    return rec, shift, t_cross, t0, t_cross - before_s, t_end


def kinematic_replay(rec: demos.Recording, cfg: MissionConfig, *, before_s: float = BEFORE_S,
                     after_s: float = AFTER_S, world: PerchingWorld | None = None,
                     bar_offset_m: Sequence[float] = (0.0, 0.0, 0.0), attitude: bool = False,
                     clean: bool = True, swing_start: bool = False, trace: bool = False,
                     attach_offset_m: Sequence[float] | None = None) -> dict[str, Any]:
    """One recording's kinematic replay in ``cfg``'s world (see the module docstring).

    ``attach_offset_m`` (level replay only): the attach point's offset from the drone's tracked
    point in the lab frame (``hover_attach_offset``: where the recording's own hang puts it)
    instead of the config's body-frame offset (on the thrust axis below the centre).

    ``swing_start``: the tether starts along the recorded drone-to-weight line, swinging with the
    recorded weight (``recorded_swing``, ``PerchingWorld.pose_tether``), instead of hanging
    straight down at rest. ``trace``: the result also holds ``t`` (s from the crossing),
    ``sim_weight``, ``rec_weight`` (the recorded payload interpolated at those times) and
    ``attach`` (n, 3 each, world frame) and ``sim_wraps_t``, for ``diagnose``.

    ``bar_offset_m``: where the bar's axis lies from the recording's bar markers (lab frame; the
    markers' centroid need not be on the axis), a calibration parameter. ``attitude``: the attach
    point moves with the drone's tilt from the track (``attach_track``); else the drone is level.
    ``clean``: the tracks retimed and the drone's outliers dropped (``cleaned_recording``); else
    the recording as it is (arrival timestamps, every sample)."""
    rec, shift, t_cross, t0, t_win, t_end = _replay_window(rec, cfg, bar_offset_m, before_s, after_s, clean)
    t_att, att, _ = attach_track(rec, cfg.vehicle.tether_attach_m, math.radians(cfg.start.yaw_deg), attitude)
    own = world is None
    w = PerchingWorld(cfg, seed=0) if own else world
    assert w is not None
    w.config = cfg
    try:
        ab = np.zeros(3) if attitude else np.asarray(cfg.vehicle.tether_attach_m, dtype=np.float64)
        start = _interp(t0, t_att, att)[0] + shift
        if attitude:
            start -= np.asarray(cfg.vehicle.tether_attach_m, dtype=np.float64)
        elif attach_offset_m is not None:
            # the attach point where the recording's hang puts it; the drone's body placed so that
            # the world's own attach point (the config's, below the centre) starts there
            ab = np.asarray(attach_offset_m, dtype=np.float64)
            start = start + ab - np.asarray(cfg.vehicle.tether_attach_m, dtype=np.float64)
        w.reset(drone_pos=tuple(start), yaw=math.radians(cfg.start.yaw_deg), armed=False, hold=False)
        n = int(round((t_end - t0) / w.dt))
        times = t0 + w.dt * np.arange(n + 1)
        attach = _interp(times, t_att, att) + shift + ab
        if swing_start:
            wp, wv = recorded_swing(rec, t0)
            w.pose_tether(wp + shift, wv, (attach[1] - attach[0]) / w.dt)
        counter = WrapCounter(w.branch_axis)
        ts, ws, wr, every = [], [], [], []
        sim_start = (math.nan, math.nan)
        diverged = False
        for k in range(n):
            s = w.step_kinematic(attach[k], attach[k + 1])
            if s.diverged:
                diverged = True
                break
            if trace and not counter.started and s.tether_contact:
                sim_start = (times[k + 1] - t_cross, counter.branch.angle_of(s.weight_pos))
            counter.update(s.weight_pos, s.tether_contact)
            if trace:
                every.append(s.weight_pos)
                wr.append(counter.wraps)
            if times[k + 1] >= t_win:
                ts.append(times[k + 1])
                ws.append(s.weight_pos)
        rmse, m = _weight_rmse(rec, np.asarray(ts), np.asarray(ws).reshape(-1, 3), shift)
        rec_w = recorded_wraps(rec, t_end, cfg.branch.radius_m, bar_offset_m=bar_offset_m)
        sim_w = float(counter.wraps)
        out = {"flight": rec.name, "rec_wraps": rec_w, "sim_wraps": sim_w, "wrap_error": abs(sim_w - rec_w),
               "outcome_ok": _wrapped(sim_w) == _wrapped(rec_w) and not diverged, "weight_rmse_m": rmse,
               "weight_samples": m, "diverged": diverged, "window_s": [round(t_win, 3), round(t_end, 3)]}
        if trace:
            tt = times[1:len(every) + 1]
            tp, pp = demos._clean_payload(rec)
            rt, ra = recorded_count_start(rec, t_end, cfg.branch.radius_m, bar_offset_m)
            out.update(t=tt - t_cross, t_window=t_win - t_cross, sim_weight=np.asarray(every).reshape(-1, 3),
                       rec_weight=_interp(tt, tp, pp) + shift, attach=attach[1:len(every) + 1],
                       sim_wraps_t=np.asarray(wr), sim_count_start=sim_start, rec_count_start=(rt - t_cross, ra))
        return out
    finally:
        if own:
            w.close()


#: the ensemble's bar shifts (m, lab x and z) from the markers' axis: the bar is not known to a
#: few millimetres (the markers' centroid need not be on the axis), and a single pass's outcome
#: turns on them (over these shifts 17_26_15 ends at 0.13 to 1.94 turns, 18_10_51 at -1.11 to +2.03)
ENSEMBLE_SHIFTS_M = tuple((0.0, 0.0, dz) for dz in (-0.002, -0.001, 0.0, 0.001, 0.002)) + tuple(
    (dx, 0.0, 0.0) for dx in (-0.002, -0.001, 0.001, 0.002))


def kinematic_ensemble(rec: demos.Recording, cfg: MissionConfig, *, world: PerchingWorld | None = None,
                       shifts: Sequence[Sequence[float]] = ENSEMBLE_SHIFTS_M,
                       bar_offset_m: Sequence[float] = (0.0, 0.0, 0.0), base_row: dict[str, Any] | None = None,
                       **kw: Any) -> dict[str, Any]:
    """``kinematic_replay`` with the bar at each of ``shifts`` (lab frame, m) from ``bar_offset_m``: per flight the median end wraps and their range, ``outcome_ok`` as the fraction of
    the shifted replays whose outcome matches the recording's, the median wrap error and the
    median weight RMSE. ``base_row``: the replay with no shift, already run with the same
    arguments (it is used for the zero shift instead of running it again)."""
    base = np.asarray(bar_offset_m, dtype=np.float64)
    rows = [base_row if base_row is not None and not np.any(sh) else
            kinematic_replay(rec, cfg, world=world, bar_offset_m=tuple(base + np.asarray(sh)), **kw) for sh in shifts]
    sims = np.array([r["sim_wraps"] for r in rows])
    return {"flight": rec.name, "rec_wraps": rows[0]["rec_wraps"], "sim_wraps": float(np.median(sims)),
            "sim_wraps_min": float(sims.min()), "sim_wraps_max": float(sims.max()),
            "wrap_error": float(np.median([r["wrap_error"] for r in rows])),
            "outcome_ok": float(np.mean([bool(r["outcome_ok"]) for r in rows])),
            "weight_rmse_m": float(np.nanmedian([r["weight_rmse_m"] for r in rows])),
            "diverged": any(r["diverged"] for r in rows), "runs": len(rows)}


def ensemble_line(rows: Sequence[dict[str, Any]]) -> str:
    """``ensemble_outcome_rate=<mean> ensemble_wrap_mae=<mean of medians> ensemble_weight_rmse_m=<median>``."""
    return (f"ensemble_outcome_rate={np.mean([r['outcome_ok'] for r in rows]):.3f} "
            f"ensemble_wrap_mae={np.mean([r['wrap_error'] for r in rows]):.3f} "
            f"ensemble_weight_rmse_m={np.nanmedian([r['weight_rmse_m'] for r in rows]):.3f}")


#: the flown replay's reference: the cleaned drone track resampled at ``TRACK_HZ`` and smoothed
#: by a Savitzky-Golay filter of this window (s) and order, which also gives its velocity and
#: acceleration (the attitude's filter: 0.1 s, about a 3-inch quad's attitude bandwidth)
FLOWN_WINDOW_S = ATTITUDE_WINDOW_S
FLOWN_ORDER = ATTITUDE_ORDER
#: ``flown_replay(iterations=...)``: the fraction of a pass's error taken off the next pass's
#: setpoint (0.5: 4 passes take the six flights' drone RMSE from 0.087-0.151 m to 0.018-0.062 m,
#: 16 to 0.014-0.053 m, none diverging)
ILC_GAIN = 0.5


def reference_track(rec: demos.Recording, window_s: float = FLOWN_WINDOW_S,
                    order: int = FLOWN_ORDER) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The recorded drone track (best ``cleaned_recording``'s) as a trajectory setpoint: ``(times,
    position, velocity, acceleration)`` on a ``TRACK_HZ`` grid, the track linearly interpolated
    onto it and smoothed and differentiated by one Savitzky-Golay filter (``window_s``, ``order``)."""
    t = np.asarray(rec.t_drone, dtype=np.float64)
    tu = np.arange(t[0], t[-1], 1.0 / TRACK_HZ)
    p = _interp(tu, t, rec.drone)
    win = int(round(window_s * TRACK_HZ)) | 1
    h = 1.0 / TRACK_HZ
    ps, vs, acc = (savgol_filter(p, win, order, deriv=d, delta=h, axis=0) for d in (0, 1, 2))
    return tu, ps, vs, acc


def flown_replay(rec: demos.Recording, cfg: MissionConfig, *, before_s: float = BEFORE_S,
                 after_s: float = AFTER_S, world: PerchingWorld | None = None,
                 bar_offset_m: Sequence[float] = (0.0, 0.0, 0.0), clean: bool = True,
                 window_s: float = FLOWN_WINDOW_S, iterations: int = 0) -> dict[str, Any]:
    """One recording flown by the PX4-like controller in ``cfg``'s world, as PX4 flies an offboard
    trajectory: at every control step the controller is given the recorded drone track's position
    with its velocity and acceleration as feed-forward (``PositionTarget``; ``reference_track``,
    on the ``cleaned_recording`` unless not ``clean``) and the config's start heading, in
    ``PerchingWorld`` directly (not through the env's action).

    The same window, start and frame as ``kinematic_replay``: the drone reset at rest at the
    reference's position ``PREROLL_S`` before the window with the tether hanging straight down
    and the motors at hover, the bar where the recording has it (the recording shifted onto the
    config's branch). Compared over the window at the end of every control step: the drone
    against the cleaned recorded track at that instant, the weight against the clean recorded
    payload samples within ``PAYLOAD_MATCH_S``. ``drone`` and ``weight`` are
    ``sim_vs_real.error_metrics``' tables (``drone_rmse_m`` is the drone's pooled "total" RMSE, the
    paper's figure); ``weight_rmse_m`` is the 3-D distance RMSE, as ``kinematic_replay``'s.

    ``iterations`` > 0: not PX4's setpoint but the one that makes this world's vehicle fly the
    recorded path (iterative learning control): the flight is flown ``iterations`` more times,
    each time with the setpoint's position moved by ``-ILC_GAIN`` times the previous pass's error
    against the reference at the end of each step, the correction's velocity and acceleration
    (the same filter, on the control-step grid) added to the feed-forward; the last pass is
    reported (``passes`` says how many were flown). It separates the controller's tracking from
    the rest: what the tether does when the world's drone is where the real one was."""
    rec, shift, t_cross, t0, t_win, t_end = _replay_window(rec, cfg, bar_offset_m, before_s, after_s, clean)
    tr, pr, vr, ar = reference_track(rec, window_s)
    own = world is None
    w = PerchingWorld(cfg, seed=0) if own else world
    assert w is not None
    w.config = cfg
    try:
        yaw = math.radians(cfg.start.yaw_deg)
        n = int(round((t_end - t0) / w.dt))
        times = t0 + w.dt * np.arange(n + 1)
        ref_p = _interp(times, tr, pr) + shift
        ref_v, ref_a = _interp(times, tr, vr), _interp(times, tr, ar)
        corr = np.zeros_like(ref_p)
        win = int(round(window_s / w.dt)) | 1  # the correction's derivatives, by the reference's filter
        passes = 0
        while True:
            sp_p, sp_v, sp_a = ref_p, ref_v, ref_a
            if passes:
                sp_p = ref_p + corr
                sp_v = ref_v + savgol_filter(corr, win, FLOWN_ORDER, deriv=1, delta=w.dt, axis=0)
                sp_a = ref_a + savgol_filter(corr, win, FLOWN_ORDER, deriv=2, delta=w.dt, axis=0)
            w.reset(drone_pos=tuple(ref_p[0]), yaw=yaw, armed=True, hold=True)
            counter = WrapCounter(w.branch_axis)
            ts, ds, ws, every = [], [], [], []
            diverged = collided = False
            for k in range(n):
                # the setpoint of the step from times[k] to times[k + 1]: the reference at its start
                w.set_target(PositionTarget(position=tuple(sp_p[k]), velocity=tuple(sp_v[k]),
                                            acceleration=tuple(sp_a[k]), yaw=yaw))
                s = w.step()
                if s.diverged:
                    diverged = True
                    break
                every.append(s.drone_pos)
                collided = collided or s.drone_contact
                counter.update(s.weight_pos, s.tether_contact)
                if times[k + 1] >= t_win:
                    ts.append(times[k + 1])
                    ds.append(s.drone_pos)
                    ws.append(s.weight_pos)
            passes += 1
            if passes > iterations or diverged:
                break
            # the error at the end of step k is the setpoint of step k's doing
            corr[:n] -= ILC_GAIN * (np.asarray(every) - ref_p[1:])
            corr[n] = corr[n - 1]
        ta = np.asarray(ts)
        sim_d, sim_w = np.asarray(ds).reshape(-1, 3), np.asarray(ws).reshape(-1, 3)
        real_d = _interp(ta, rec.t_drone, rec.drone) + shift if len(ta) else np.zeros((0, 3))
        rmse, m = _weight_rmse(rec, ta, sim_w, shift)
        tp, pp = demos._clean_payload(rec)
        weight_m = None
        if len(ta) and len(tp) >= 2:
            near, ok = sim_vs_real.payload_matches(tp, ta)
            if ok.any():
                weight_m = sim_vs_real.error_metrics(sim_w[ok], pp[near[ok]] + shift)
        drone_m = sim_vs_real.error_metrics(sim_d, real_d) if len(ta) else None
        rec_w = recorded_wraps(rec, t_end, cfg.branch.radius_m, bar_offset_m=bar_offset_m)
        sim_w_end = float(counter.wraps)
        return {"flight": rec.name, "rec_wraps": rec_w, "sim_wraps": sim_w_end, "wrap_error": abs(sim_w_end - rec_w),
                "outcome_ok": _wrapped(sim_w_end) == _wrapped(rec_w) and not diverged, "weight_rmse_m": rmse,
                "weight_samples": m, "drone_rmse_m": drone_m["total"]["RMSE"] if drone_m else math.nan,
                "samples": int(len(ta)), "diverged": diverged, "drone_contact": collided, "passes": passes,
                "window_s": [round(t_win, 3), round(t_end, 3)], "drone": drone_m, "weight": weight_m}
    finally:
        if own:
            w.close()


#: ``diagnose``: the simulated weight has left the recorded one when they are this far apart (m)
PART_M = 0.05
#: a weight whose position spans less than ``HELD_RANGE_M`` over ``HELD_WINDOW_S`` while the
#: attach point moves more than ``HELD_DRONE_M`` is held (by the bar, or by something else)
HELD_RANGE_M = 0.01
HELD_WINDOW_S = 0.3
HELD_DRONE_M = 0.03
#: a held weight further than this from the bar's surface (beyond the weight's own radius) is
#: held off the bar: by something the world lacks, or the bar is not where the replay has it
HELD_OFF_M = 0.02
#: ``measure_recording``'s search for a bar that would hold a weight held off the bar against it:
#: positions up to ``HELD_BAR_REACH_M`` from the replay's bar in lab x and z, every
#: ``HELD_BAR_STEP_M``, where the held weight lies within ``HELD_BAR_M`` of contact and the
#: weight never comes closer than ``HELD_BAR_CLOSEST_M`` (the tracked flights' closest, 1.2 cm)
HELD_BAR_REACH_M = 0.08
HELD_BAR_STEP_M = 0.005
HELD_BAR_M = 0.01
HELD_BAR_CLOSEST_M = 0.012
#: a flight is off the kinematic target when its outcome differs or its wrap error exceeds this
WRAP_TARGET_TURNS = 0.3
#: the flown target: the paper's sim-to-real drone RMSE (m)
DRONE_TARGET_M = 0.167
#: ``diagnose``'s measurement variants: (attach point, start) beside the replay's own (the
#: config's attach point below the tracked point, the tether hanging at rest): the attach point
#: where the hover's hang puts it (``hover_attach_offset``) and the weight swinging as recorded
#: (``recorded_swing``), each within what the recordings measure
VARIANTS = (("config", True), ("hang", False), ("hang", True))


def _axis_dist(p: np.ndarray, axis: BranchAxis) -> np.ndarray:
    r = np.asarray(p, dtype=np.float64) - np.asarray(axis.point)
    u = np.asarray(axis.axis)
    return np.linalg.norm(r - np.outer(r @ u, u), axis=1)


def held_distance(t: np.ndarray, weight: np.ndarray, attach: np.ndarray, axis: BranchAxis,
                  after_s: float = HELD_WINDOW_S) -> float:
    """The median distance (m) from the bar axis of a weight held still (``HELD_RANGE_M`` over
    ``HELD_WINDOW_S`` windows, every 0.1 s from ``after_s`` after the crossing) while the attach
    point moves (more than ``HELD_DRONE_M``); NaN if it never is."""
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    n = max(2, int(round(HELD_WINDOW_S / dt)))
    hop = max(1, int(round(0.1 / dt)))
    d = _axis_dist(weight, axis)
    held = []
    for k in range(int(np.searchsorted(t, after_s)), len(t) - n, hop):
        wr = np.ptp(weight[k:k + n], axis=0).max()
        ar = np.ptp(attach[k:k + n], axis=0).max()
        if wr < HELD_RANGE_M and ar > HELD_DRONE_M:
            held.append(float(np.median(d[k:k + n])))
    return float(np.median(held)) if held else math.nan


def diagnose(row: dict[str, Any], cfg: MissionConfig, variant_wraps: Sequence[float] = ()) -> dict[str, Any]:
    """What a kinematic replay row (``kinematic_replay(..., trace=True)``) measures about its
    flight, and, off the target, which measurement or physics its miss points to.

    Measured, recorded and simulated alike: ``pre_rmse_m`` (the weight's RMSE from the window's
    start to the crossing: the swing before any contact), ``part_s`` (when, after the crossing,
    the simulated weight first lies more than ``PART_M`` from the recorded one), ``closest_m`` (the weight's
    closest approach to the bar axis after the crossing; the world's weight cannot come closer
    than the bar's radius plus its own), ``held_m`` (``held_distance``), ``count_start_turns``
    (the weight's angle at the simulated count's start, its first contact, less the angle at the
    recorded count's, mocap's first contact, in turns: the simulated count ends that much lower
    for starting later). ``missing``, for a flight
    off the target (outcome wrong or wrap error over ``WRAP_TARGET_TURNS``), in this order:

    * ``hold_off_bar``: the recorded weight is held still more than ``HELD_OFF_M`` beyond the
      bar's surface while the drone moves: the world holds a weight only on the bar, so either
      the bar is not where the replay has it or something holds the real weight that the world
      lacks (the cord caught on itself);
    * ``attach_point_and_swing``: the simulated end wraps over ``variant_wraps`` (the replay under
      ``VARIANTS``: the attach point and the start within what the recordings measure) come
      within ``WRAP_TARGET_TURNS`` of the recorded or span it: the single replay's outcome is
      not decided by what was measured;
    * ``unexplained``: neither (the variants all miss it the same way);
    * ``unchecked``: no variants were run (``variant_wraps`` empty: the ``--attitude`` replay,
      whose attach point is the tilted drone's)."""
    t, sim, rec, att = row["t"], row["sim_weight"], row["rec_weight"], row["attach"]
    axis = BranchAxis.from_point_axis(cfg.branch.position_m, cfg.branch.axis)
    err = np.linalg.norm(sim - rec, axis=1)
    before = (t >= row["t_window"]) & (t <= 0.0)
    after = t > 0.0
    far = np.flatnonzero(after & (err > PART_M))
    out: dict[str, Any] = {
        "pre_rmse_m": float(np.sqrt(np.mean(err[before] ** 2))) if before.any() else math.nan,
        "part_s": float(t[far[0]]) if len(far) else math.nan,
        "rec_closest_m": float(_axis_dist(rec[after], axis).min()) if after.any() else math.nan,
        "sim_closest_m": float(_axis_dist(sim[after], axis).min()) if after.any() else math.nan,
        "contact_m": cfg.branch.radius_m + cfg.weight.radius_m,
        "rec_held_m": held_distance(t, rec, att, axis), "sim_held_m": held_distance(t, sim, att, axis),
        "variant_wraps": [float(v) for v in variant_wraps], "missing": ""}
    # the two counts start at their own first contacts: the turns between the weight's angles then
    # (positive: the simulated count starts further round, so it ends lower by as much)
    sa, ra = row.get("sim_count_start", (math.nan, math.nan))[1], row.get("rec_count_start", (math.nan, math.nan))[1]
    out["count_start_turns"] = (((sa - ra + math.pi) % (2.0 * math.pi)) - math.pi) / (2.0 * math.pi)
    off = not row["outcome_ok"] or row["wrap_error"] > WRAP_TARGET_TURNS
    if not off:
        return out
    rw = row["rec_wraps"]
    vs = [row["sim_wraps"], *out["variant_wraps"]]
    if math.isfinite(out["rec_held_m"]) and out["rec_held_m"] > out["contact_m"] + HELD_OFF_M:
        out["missing"] = "hold_off_bar"
    elif len(vs) == 1:
        out["missing"] = "unchecked"
    elif min(abs(v - rw) for v in vs) <= WRAP_TARGET_TURNS or min(vs) <= rw <= max(vs):
        out["missing"] = "attach_point_and_swing"
    else:
        out["missing"] = "unexplained"
    return out


def measure_recording(rec: demos.Recording, cfg: MissionConfig, *, before_s: float = BEFORE_S,
                      after_s: float = AFTER_S, clean: bool = True) -> dict[str, Any]:
    """What one recording says about the geometry the replays assume, with no simulation
    (``perch-replay --measure``): ``hang_m`` (the drone-to-weight hang before the pass,
    ``hang_length_m``: the cord in use), ``attach_offset_m`` (``hover_attach_offset``: where the
    hang puts the attach point, lab x and y) and ``attach_spread_m`` (``hover_attach_spread``:
    its two halves' disagreement), ``start_swing_deg`` and ``start_swing_mps`` (the
    weight's angle from below the drone and its speed relative to it at the pre-roll's start,
    where the replay hangs it at rest), ``rec_closest_m`` (the weight's closest approach to the
    bar axis in the window after the crossing), ``rec_held_m`` (``held_distance``), ``rec_wraps``
    and ``rec_wraps_1cm`` (the recorded wraps' range with the bar moved up to 1 cm in x and z);
    for a weight held off the bar, ``held_bars`` and ``rec_wraps_held_bar``: how many bar positions
    within ``HELD_BAR_REACH_M`` would hold it against the bar instead, and the recorded wraps' range
    over them (does the recorded outcome depend on where an untracked bar was?)."""
    hang = hang_length_m(rec)
    if clean:
        rec = cleaned_recording(rec)
    assert rec.bar is not None
    t_cross = demos.crossing_time(rec)
    t0 = max(float(rec.t_drone[0]), t_cross - before_s - PREROLL_S)
    t_end = min(float(rec.t_drone[-1]), t_cross + after_s)
    wp, wv = recorded_swing(rec, t0)
    dp = _interp(t0, rec.t_drone, rec.drone)[0]
    ends = _interp(np.array([t0 - SWING_FIT_S, t0 + SWING_FIT_S]), rec.t_drone, rec.drone)
    dv = (ends[1] - ends[0]) / (2.0 * SWING_FIT_S)
    rel = wp - dp
    tp, pp = demos._clean_payload(rec)
    grid = np.arange(t_cross, t_end, 1.0 / 240.0)
    axis = BranchAxis.from_point_axis(rec.bar, (0.0, 1.0, 0.0))
    weight, drone = _interp(grid, tp, pp), _interp(grid, rec.t_drone, rec.drone)
    shifts = [(dx, 0.0, dz) for dx in (-0.01, 0.0, 0.01) for dz in (-0.01, 0.0, 0.01)]
    ws = [recorded_wraps(rec, t_end, cfg.branch.radius_m, bar_offset_m=sh) for sh in shifts]
    off = hover_attach_offset(rec)
    held = held_distance(grid - t_cross, weight, drone, axis)
    contact = cfg.branch.radius_m + cfg.weight.radius_m
    wb: list[float] = []
    held_at: list[tuple[float, float]] = []
    if math.isfinite(held) and held > contact + HELD_OFF_M:
        # held off the bar: every bar position (lab x, z) that would hold the weight against it
        # instead (held within HELD_BAR_M of contact, the weight never closer than the recordings'
        # closest approach on a tracked bar), and the recorded wraps about each
        ax_pts = BranchAxis.from_point_axis
        after = grid - t_cross
        for dx in np.arange(-HELD_BAR_REACH_M, HELD_BAR_REACH_M + 1e-9, HELD_BAR_STEP_M):
            for dz in np.arange(-HELD_BAR_REACH_M, HELD_BAR_REACH_M + 1e-9, HELD_BAR_STEP_M):
                ax2 = ax_pts(rec.bar + (dx, 0.0, dz), (0.0, 1.0, 0.0))
                if _axis_dist(weight, ax2).min() < HELD_BAR_CLOSEST_M:
                    continue
                h2 = held_distance(after, weight, drone, ax2)
                if math.isfinite(h2) and abs(h2 - contact) <= HELD_BAR_M:
                    wb.append(recorded_wraps(rec, t_end, cfg.branch.radius_m, bar_offset_m=(dx, 0.0, dz)))
                    held_at.append((float(dx), float(dz)))
    return {"flight": rec.name, "hang_m": hang, "attach_offset_m": [float(off[0]), float(off[1])],
            "attach_spread_m": hover_attach_spread(rec),
            "start_swing_deg": math.degrees(math.atan2(math.hypot(rel[0], rel[1]), -rel[2])),
            "start_swing_mps": float(np.linalg.norm(wv - dv)),
            "rec_closest_m": float(_axis_dist(weight, axis).min()) if len(grid) else math.nan,
            "rec_held_m": held, "rec_wraps": ws[4], "rec_wraps_1cm": [float(min(ws)), float(max(ws))],
            "held_bars": len(wb), "rec_wraps_held_bar": [float(min(wb)), float(max(wb))] if wb else None,
            "held_bar_offsets_m": held_at}


def _measure_row(m: dict[str, Any]) -> str:
    return (f"measure flight={m['flight']} hang_m={m['hang_m']:.3f} attach_offset_m=({m['attach_offset_m'][0]:+.3f},"
            f"{m['attach_offset_m'][1]:+.3f}) attach_spread_m={m['attach_spread_m']:.3f} "
            f"start_swing_deg={m['start_swing_deg']:.1f} "
            f"start_swing_mps={m['start_swing_mps']:.2f} rec_closest_m={m['rec_closest_m']:.3f} "
            f"rec_held_m={m['rec_held_m']:.3f} rec_wraps={m['rec_wraps']:+.2f} "
            f"rec_wraps_1cm={m['rec_wraps_1cm'][0]:+.2f}..{m['rec_wraps_1cm'][1]:+.2f}"
            + (f" held_bars={m['held_bars']} rec_wraps_held_bar={m['rec_wraps_held_bar'][0]:+.2f}.."
               f"{m['rec_wraps_held_bar'][1]:+.2f} held_bar_dx_m={min(o[0] for o in m['held_bar_offsets_m']):+.3f}.."
               f"{max(o[0] for o in m['held_bar_offsets_m']):+.3f} held_bar_dz_m="
               f"{min(o[1] for o in m['held_bar_offsets_m']):+.3f}..{max(o[1] for o in m['held_bar_offsets_m']):+.3f}"
               if m["rec_wraps_held_bar"] else ""))


def _variant_wraps(rec: demos.Recording, cfg: MissionConfig, world: PerchingWorld, **kw: Any) -> list[float]:
    """``diagnose``'s variants' simulated end wraps for one flight (``cfg``: its own, with the
    flight's cord)."""
    off = hover_attach_offset(cleaned_recording(rec) if kw.get("clean", True) else rec,
                              attach_z_m=cfg.vehicle.tether_attach_m[2])
    out = []
    for attach, swing in VARIANTS:
        r = kinematic_replay(rec, cfg, world=world, swing_start=swing,
                             attach_offset_m=off if attach == "hang" else None, **kw)
        out.append(float(r["sim_wraps"]))
    return out


def _flown_missing(r: dict[str, Any], diags: dict[str, dict[str, Any]]) -> str:
    """A flown row's ``missing`` label, off its targets (outcome, or drone RMSE over
    ``DRONE_TARGET_M``): ``as_kinematic:<label>`` where the kinematic replay of the flight misses
    too (the tether, not the drone), ``drone_path`` where it does not (the flown drone's path
    differs from the recorded one), ``drone_path_unchecked`` without the kinematic replay."""
    off = not r["outcome_ok"] or not (r["drone_rmse_m"] <= DRONE_TARGET_M)
    if not off:
        return ""
    d = diags.get(r["flight"])
    if d is None:
        return "drone_path_unchecked"
    return f"as_kinematic:{d['missing']}" if d["missing"] else "drone_path"


def _flown_why(r: dict[str, Any], m: str, diags: dict[str, dict[str, Any]]) -> str:
    mbe = r["drone"]["x"]["MBE"] if r.get("drone") else math.nan
    head = (f"why flown flight={r['flight']} missing={m} rec_wraps={r['rec_wraps']:+.2f} "
            f"sim_wraps={r['sim_wraps']:+.2f} "
            f"drone_rmse_m={r['drone_rmse_m']:.3f} drone_mbe_x_m={mbe:+.3f}")
    if m == "drone_path":
        return (head + ": the kinematic replay of this flight meets the target, the flown one does not: the world's "
                "drone runs behind the recorded path (PX4's trajectory tracking lag); the real flight's setpoints "
                "(its flight log) would let the replay fly what PX4 was given")
    if m.startswith("as_kinematic"):
        return head + ": the kinematic replay of this flight misses too (its why line): the tether, not the drone"
    return head + ": run with --kinematic to tell the tether from the drone"


def series_lines(row: dict[str, Any], cfg: MissionConfig, every_s: float) -> list[str]:
    """A traced kinematic row (``kinematic_replay(..., trace=True)``) every ``every_s`` from the
    window's start: the recorded and simulated weight's distance from the bar axis and angle about
    it (degrees, 0 straight above, positive towards +x), their distance apart and the simulated
    count (``perch-replay --series``)."""
    axis = BranchAxis.from_point_axis(cfg.branch.position_m, cfg.branch.axis)
    t = row["t"]
    out, nxt = [], row["t_window"]
    for k in range(len(t)):
        if t[k] + 1e-9 < nxt:
            continue
        nxt += every_s
        rec, sim = row["rec_weight"][k], row["sim_weight"][k]
        out.append(f"series flight={row['flight']} t={t[k]:+.3f} rec_r_m={axis.distance_to(rec):.3f} "
                   f"rec_deg={math.degrees(axis.angle_of(rec)):+.0f} sim_r_m={axis.distance_to(sim):.3f} "
                   f"sim_deg={math.degrees(axis.angle_of(sim)):+.0f} apart_m={np.linalg.norm(sim - rec):.3f} "
                   f"sim_wraps={row['sim_wraps_t'][k]:+.2f}")
    return out


def _why(kind: str, r: dict[str, Any], d: dict[str, Any]) -> str:
    """One line of evidence behind a flight's ``missing`` label (the numbers ``diagnose`` measured)."""
    vs = ",".join(f"{v:+.2f}" for v in d["variant_wraps"])
    geo = (f"count_start_turns={d['count_start_turns']:+.3f} pre_rmse_m={d['pre_rmse_m']:.3f} part_s={d['part_s']:+.2f} rec_closest_m={d['rec_closest_m']:.3f} "
           f"sim_closest_m={d['sim_closest_m']:.3f} "
           f"contact_m={d['contact_m']:.3f} rec_held_m={d['rec_held_m']:.3f} sim_held_m={d['sim_held_m']:.3f}")
    what = {
        "hold_off_bar": "the recorded weight is held still off the bar, the simulated one only on it: the bar's "
                        "position (untracked in the first two flights) or a hold by the cord on itself the world lacks",
        "attach_point_and_swing": "the attach point (where the hover's hang puts it, known to 1 to 5 cm: --measure) "
                                  "and the weight's swing at the start, within what the recordings measure, move the "
                                  "simulated end wraps across the recorded: one replay's outcome is not decided by the "
                                  "measurements; it would take the attach point measured on the airframe and the "
                                  "weight's state at the start, to millimetres, or comparing outcome rates "
                                  "(--ensemble) instead of single passes",
        "unexplained": "no measured variant reaches the recorded wraps",
        "unchecked": "the measured variants were not run (--attitude)",
    }[d["missing"]]
    return (f"why {kind} flight={r['flight']} missing={d['missing']} rec_wraps={r['rec_wraps']:+.2f} "
            f"sim_wraps={r['sim_wraps']:+.2f} variant_wraps={vs or '-'} {geo}: {what}")


def flown_waypoints_replay(rec: demos.Recording, env: PerchingEnv) -> dict[str, Any]:
    """The former flown replay, ``sim_vs_real.compare_flight``'s (the recorded path reduced with
    RDP and flown as the env's waypoint actions), in the same table's terms."""
    r = sim_vs_real.compare_flight(rec, env)
    t_cross = demos.crossing_time(rec)
    t_end = t_cross - sim_vs_real.WINDOW_BEFORE_S + r["duration_s"]
    rec_w = recorded_wraps(rec, t_end, env.config.branch.radius_m)
    # the world's counter takes its sense from the weight's first swing: back to +y's
    sim_w = float(r["sim_final_wraps"]) * float(env.world.wrap_counter.sense)
    return {"flight": rec.name, "rec_wraps": rec_w, "sim_wraps": sim_w, "wrap_error": abs(sim_w - rec_w),
            "outcome_ok": _wrapped(sim_w) == _wrapped(rec_w) and not r["diverged"],
            "weight_rmse_m": r["weight"]["total"]["RMSE"] if r["weight"] else math.nan,
            "drone_rmse_m": r["drone"]["total"]["RMSE"] if r["drone"] else math.nan, "diverged": r["diverged"]}


def summary_line(prefix: str, rows: Sequence[dict[str, Any]], rmse_key: str) -> str:
    """``<prefix>_wrap_mae=... <prefix>_outcomes=k/n <prefix>_<rmse_key>=<median>``."""
    mae = float(np.mean([r["wrap_error"] for r in rows]))
    ok = sum(bool(r["outcome_ok"]) for r in rows)
    med = float(np.nanmedian([r[rmse_key] for r in rows]))
    name = "weight_rmse_m" if rmse_key == "weight_rmse_m" else "drone_rmse_m"
    return f"{prefix}_wrap_mae={mae:.3f} {prefix}_outcomes={ok}/{len(rows)} {prefix}_{name}={med:.3f}"


def _row(kind: str, r: dict[str, Any]) -> str:
    extra = f" drone_rmse_m={r['drone_rmse_m']:.3f}" if "drone_rmse_m" in r else ""
    return (f"{kind} flight={r['flight']} rec_wraps={r['rec_wraps']:+.2f} sim_wraps={r['sim_wraps']:+.2f} "
            f"outcome={'ok' if r['outcome_ok'] else 'MISS'} weight_rmse_m={r['weight_rmse_m']:.3f}{extra}"
            f"{' diverged' if r['diverged'] else ''}")


def _hang_attach(rec: demos.Recording, cfg: MissionConfig, a: argparse.Namespace) -> np.ndarray | None:
    """``--hang-attach``'s attach point for ``rec`` (None without it: the config's)."""
    if not a.hang_attach:
        return None
    track = rec if a.raw_track else cleaned_recording(rec)
    return hover_attach_offset(track, attach_z_m=cfg.vehicle.tether_attach_m[2])


def main(argv: list[str] | None = None) -> int:
    """``perch-replay``: bad input (a config, a ``--set``) is one line and exit 2."""
    return run_cli("perch-replay", _main, argv)


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="perch-replay", description=__doc__.splitlines()[0])
    ap.add_argument("--kinematic", action="store_true", help="the attach point moved along the recorded track")
    ap.add_argument("--flown", action="store_true",
                    help="the PX4-like controller flies the recorded path as a trajectory setpoint "
                         "(position, velocity and acceleration feed-forward at every control step)")
    ap.add_argument("--flown-window", type=float, default=FLOWN_WINDOW_S, metavar="S",
                    help="flown: the Savitzky-Golay window (s) of the reference's smoothing and derivatives "
                         f"(default {FLOWN_WINDOW_S}, the attitude's)")
    ap.add_argument("--flown-iterations", type=int, default=0, metavar="N",
                    help="flown: N more passes, each setpoint corrected by the last pass's error (iterative "
                         "learning control: the setpoint that makes the world's vehicle fly the recorded path; "
                         "default 0, PX4's trajectory setpoint as recorded)")
    ap.add_argument("--flown-waypoints", action="store_true",
                    help="the former flown replay: the path reduced to the env's 20 Hz waypoint actions "
                         "(sim_vs_real.compare_flight)")
    ap.add_argument("--flight", action="append", default=None, help="name fragment (default: all six)")
    ap.add_argument("--before", type=float, default=BEFORE_S)
    ap.add_argument("--after", type=float, default=AFTER_S)
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    ap.add_argument("--config-length", action="store_true",
                    help="the config's tether length for every flight (default: each recording's measured hang)")
    ap.add_argument("--attitude", action="store_true",
                    help="kinematic: the attach point tilted with the thrust axis from the track (default: level)")
    ap.add_argument("--ensemble", action="store_true",
                    help="kinematic: also each flight with the bar shifted by up to 2 mm (ENSEMBLE_SHIFTS_M), "
                         "the outcome's rate over the shifts")
    ap.add_argument("--swing-start", action="store_true",
                    help="kinematic: the tether starts swinging as the recorded weight does at the pre-roll's start "
                         "(default: hanging straight down at rest)")
    ap.add_argument("--measure", action="store_true",
                    help="print what each recording measures of the geometry the replays assume (no simulation)")
    ap.add_argument("--bar-offset", type=float, nargs=3, default=None, metavar=("DX", "DY", "DZ"),
                    help="kinematic and flown: the bar's axis this far (m, lab frame) from the recording's bar "
                         "(the recorded wraps recounted about it; default: the markers' centroid)")
    ap.add_argument("--hang-attach", action="store_true",
                    help="kinematic: the attach point where the hover's hang puts it (hover_attach_offset; "
                         "default: the config's, below the tracked point)")
    ap.add_argument("--series", type=float, default=None, metavar="S",
                    help="kinematic: also print each flight's recorded and simulated weight about the bar every S "
                         "seconds (distance from the axis, angle, distance apart, simulated wraps)")
    ap.add_argument("--no-diagnose", action="store_true",
                    help="skip the diagnosis of the flights off the targets (the missing= fields and why lines: "
                         "three more kinematic replays of each such flight)")
    ap.add_argument("--raw-track", action="store_true",
                    help="kinematic: the recorded tracks as they are (default: retimed, the drone's outliers dropped)")
    a = ap.parse_args(argv)
    if not (a.kinematic or a.flown or a.flown_waypoints or a.measure):
        a.kinematic = True
    cfg = mission_config(a.config, parse_sets(a.set))
    recs = demos.load_all()
    if a.flight:
        recs = [r for r in recs if any(f in r.name for f in a.flight)]
        if not recs:
            ap.error(f"no recording matches {a.flight}")
    bar = tuple(a.bar_offset) if a.bar_offset else (0.0, 0.0, 0.0)
    parts: list[str] = []
    whys: list[str] = []
    diags: dict[str, dict[str, Any]] = {}
    if a.measure:
        for r in recs:
            print(_measure_row(measure_recording(r, cfg, before_s=a.before, after_s=a.after, clean=not a.raw_track)),
                  flush=True)
    if a.kinematic:
        world = PerchingWorld(cfg, seed=0)
        try:
            rows = [kinematic_replay(r, flight_config(r, cfg, not a.config_length), before_s=a.before,
                                     after_s=a.after, world=world, attitude=a.attitude,
                                     clean=not a.raw_track, swing_start=a.swing_start,
                                     trace=not a.no_diagnose or a.series is not None,
                                     attach_offset_m=_hang_attach(r, cfg, a),
                                     bar_offset_m=bar)
                    for r in recs]
            erows = [kinematic_ensemble(r, flight_config(r, cfg, not a.config_length), before_s=a.before,
                                        after_s=a.after, world=world, attitude=a.attitude, clean=not a.raw_track,
                                        swing_start=a.swing_start, attach_offset_m=_hang_attach(r, cfg, a),
                                        bar_offset_m=bar, base_row=row)
                     for r, row in zip(recs, rows)] if a.ensemble else []
        finally:
            world.close()
        diags = {}
        if not a.no_diagnose:
            world = PerchingWorld(cfg, seed=0)
            try:
                for rec, r in zip(recs, rows):
                    fc = flight_config(rec, cfg, not a.config_length)
                    off = not r["outcome_ok"] or r["wrap_error"] > WRAP_TARGET_TURNS
                    vw = _variant_wraps(rec, fc, world, before_s=a.before, after_s=a.after,
                                        clean=not a.raw_track, bar_offset_m=bar) if off and not a.attitude else []
                    diags[r["flight"]] = diagnose(r, fc, vw)
            finally:
                world.close()
        for r in rows:
            d = diags.get(r["flight"])
            print(_row("kinematic", r) + (f" missing={d['missing']}" if d and d["missing"] else ""), flush=True)
        if a.series is not None:
            for rec, r in zip(recs, rows):
                for line in series_lines(r, flight_config(rec, cfg, not a.config_length), a.series):
                    print(line, flush=True)
        for r in erows:
            print(f"ensemble flight={r['flight']} rec_wraps={r['rec_wraps']:+.2f} sim_wraps_median={r['sim_wraps']:+.2f} "
                  f"sim_wraps_range={r['sim_wraps_min']:+.2f}..{r['sim_wraps_max']:+.2f} "
                  f"outcome_rate={round(r['outcome_ok'] * r['runs'])}/{r['runs']} "
                  f"weight_rmse_m_median={r['weight_rmse_m']:.3f}", flush=True)
        if erows:
            print(ensemble_line(erows), flush=True)
        whys += [_why("kinematic", r, diags[r["flight"]]) for r in rows
                 if r["flight"] in diags and diags[r["flight"]]["missing"]]
        parts.append(summary_line("kinematic", rows, "weight_rmse_m"))
    if a.flown:
        world = PerchingWorld(cfg, seed=0)
        try:
            frows = [flown_replay(r, flight_config(r, cfg, not a.config_length), before_s=a.before,
                                  after_s=a.after, world=world, window_s=a.flown_window,
                                  iterations=a.flown_iterations, clean=not a.raw_track, bar_offset_m=bar)
                     for r in recs]
        finally:
            world.close()
        for r in frows:
            m = _flown_missing(r, diags) if not a.no_diagnose else ""
            print(_row("flown", r) + (f" missing={m}" if m else ""), flush=True)
            if m:
                whys.append(_flown_why(r, m, diags))
        parts.append(summary_line("flown", frows, "drone_rmse_m"))
    if a.flown_waypoints:
        env = PerchingEnv(cfg, training_overrides=sim_vs_real.LEGACY_WAYPOINT_REPLAY)
        try:
            wrows = [flown_waypoints_replay(r, env) for r in recs]
        finally:
            env.close()
        for r in wrows:
            print(_row("flown_waypoints", r), flush=True)
        parts.append(summary_line("flown_waypoints", wrows, "drone_rmse_m"))
    for line in whys:
        print(line, flush=True)
    if parts:
        print(" ".join(parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
