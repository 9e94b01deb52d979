"""Recorded mocap as one time-ordered stream of body frames: the real Vicon recordings (csv or
csv.gz) and the flight stack's own MCAP logs, for the replayer (``mocap_replay``) and the offline
wrap count (``flightstack.mission.replay_check``).

The Vicon recordings (``sim_px4_bridge/training/data/recordings/``, see its ``PROVENANCE.md``):
one row per update of any body, ``Timestamp`` (ns), ``drone_*``, ``payload_*`` (the weight),
``round_bar_*`` (the branch) in mm in the lab frame (z up), ``Normalized Timestamp`` (s). What a
row stream is, measured on all six files (and why the frames are read as they are):

* rows come in delivery bursts every ~10 ms (100 per second, rows of a burst microseconds
  apart), each burst holding about three rows per body: the bag's 100 Hz mocap, upsampled three
  times by linear interpolation (in 79 to 88 % of the weight's bursts the three values are
  exactly the 1/3, 2/3 and 3/3 points from the previous burst's last value). A body's **frame**
  is therefore its last changed row of a burst, stamped with that row's time: 100 Hz per body,
  the stream the mocap delivered, and the interpolated rows (which would carry capture times
  microseconds apart, and draw lines into the occlusions below) are left out;
* an untracked body is recorded at exactly (0, 0, 0) (the Vicon SDK's convention): a frame
  "not tracked" (``position`` None), once, then no frame until the body is tracked again (the
  zeros repeat unchanged). The weight is untracked up to 0.16 s at a time while it wraps (five
  of the six flights);
* the upsampling also drew straight lines from a tracked position into those zeros and out of
  them: a frame next to an untracked one can be such a point, on the line from the origin to
  its tracked neighbour (``p = a q``, ``0 < a < 0.95``, within ``ARTIFACT_TOL_M``). Measured on
  the six files: three weight frames (one in 17_03_00, two in 18_10_51), each right after an
  untracked frame, at a = 0.250 of the next frame and 1.3 to 1.4 m from it; no other pair of
  frames is that collinear. They are read as not tracked too (the first in 18_10_51, accepted
  by the estimator after a 0.12 s occlusion, made the live count lose a whole turn);
* the bar is tracked in four recordings; in 17_00_56 and 17_03_00 its columns are zero, and its
  position is the mean of the tracked recordings' median bars beside the file (they agree within
  2 mm), or the caller's ``branch``.

MCAP flight logs (``flightstack.adapters.flightlog``): every ``/mocap/<body>`` record (the raw
samples the stack received, accepted or not), at its ``t_capture``.
"""

from __future__ import annotations

import gzip
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from flightstack.adapters.flightlog import read_log

__all__ = ["Frame", "MocapRecording", "load_recording", "load_csv_recording", "load_flight_log",
           "tracked_bar", "BURST_GAP_S", "BODIES"]

BODIES = ("drone", "weight", "branch")
_COLUMNS = {"drone": ("drone_x", "drone_y", "drone_z"), "weight": ("payload_x", "payload_y", "payload_z"),
            "branch": ("round_bar_x", "round_bar_y", "round_bar_z")}
#: rows further apart than this start a new delivery burst (rows of a burst are < 0.3 ms apart,
#: bursts ~10 ms)
BURST_GAP_S = 0.002
_IDENTITY = (1.0, 0.0, 0.0, 0.0)
#: a frame beside an untracked one this close to the origin-neighbour line is an upsampling point
ARTIFACT_TOL_M = 0.002


def _ramp_point(p: np.ndarray, q: np.ndarray) -> bool:
    """Whether ``p`` lies on the segment from the origin towards ``q`` (short of it): ``p = a q``."""
    qq = float(q @ q)
    if qq == 0.0:
        return False
    a = float(p @ q) / qq
    return 0.0 < a < 0.95 and float(np.linalg.norm(p - a * q)) < ARTIFACT_TOL_M


def _untrack_ramps(xyz: np.ndarray) -> np.ndarray:
    """A copy of a body's frame positions with the upsampling's ramp points into and out of its
    untracked (zero) frames set to zero too (see the module docstring)."""
    out = xyz.copy()
    zero = ~np.any(xyz != 0.0, axis=1)
    n = len(xyz)
    for k in np.flatnonzero(zero):
        for step in (1, -1):  # out of the occlusion (later frames), into it (earlier frames)
            j = k + step
            while 0 <= j < n and 0 <= j + step < n and not zero[j] and not zero[j + step] \
                    and _ramp_point(xyz[j], xyz[j + step]):
                out[j] = 0.0
                j += step
    return out


@dataclass(frozen=True)
class Frame:
    """One body's pose at one instant of a recording (project frames: ENU, (w, x, y, z))."""

    t: float  # s from the recording's start
    body: str
    position: tuple[float, float, float] | None  # None: not tracked
    quat: tuple[float, float, float, float] = _IDENTITY


@dataclass
class MocapRecording:
    name: str
    frames: list[Frame]  # in time order; at equal times drone, weight, branch
    source: str
    branch_from: str = "tracked"  # "tracked", "other recordings" or "given"
    notes: list[str] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return self.frames[-1].t - self.frames[0].t if self.frames else 0.0

    def window(self, t_from: float | None = None, t_to: float | None = None) -> "MocapRecording":
        """The frames with ``t_from <= t <= t_to`` (times unchanged)."""
        lo = -math.inf if t_from is None else t_from
        hi = math.inf if t_to is None else t_to
        return MocapRecording(self.name, [f for f in self.frames if lo <= f.t <= hi], self.source,
                              self.branch_from, list(self.notes))

    def of(self, body: str) -> list[Frame]:
        return [f for f in self.frames if f.body == body]


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:  # type: ignore[operator]
        header = f.readline().strip().split(",")
        data = np.loadtxt(f, delimiter=",", dtype=np.float64, ndmin=2)
    return header, data


def _name(path: Path) -> str:
    return path.name.split(".")[0].replace("_filtered_normalized", "").replace("rosbag2_", "")


def tracked_bar(path: str | Path) -> np.ndarray | None:
    """The median bar position (m) of a recording whose bar is tracked in most rows, else None."""
    header, d = _read_csv(Path(path))
    col = {h: i for i, h in enumerate(header)}
    bar = d[:, [col[c] for c in _COLUMNS["branch"]]] / 1000.0
    nz = np.any(bar != 0.0, axis=1)
    return np.median(bar[nz], axis=0) if nz.mean() > 0.5 else None


def _sibling_bar(path: Path) -> np.ndarray | None:
    bars = [b for p in sorted(path.parent.glob("*.csv*")) if p != path and (b := tracked_bar(p)) is not None]
    return np.mean(bars, axis=0) if bars else None


def _burst_frames(t: np.ndarray, burst: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """Row indices of a body's frames: its last changed row in each burst."""
    changed = np.flatnonzero(np.r_[True, np.any(np.diff(xyz, axis=0) != 0.0, axis=1)])
    last = np.r_[burst[changed[1:]] != burst[changed[:-1]], True]
    return changed[last]


def load_csv_recording(path: str | Path, branch: Sequence[float] | None = None) -> MocapRecording:
    """A Vicon recording's frames (see the module docstring); ``branch`` (m) overrides the bar."""
    path = Path(path)
    header, d = _read_csv(path)
    col = {h: i for i, h in enumerate(header)}
    missing = [c for cols in _COLUMNS.values() for c in cols if c not in col] + \
              [c for c in ("Normalized Timestamp",) if c not in col]
    if missing:
        raise ValueError(f"{path}: not a perching recording: no column(s) {', '.join(missing)}")
    t = d[:, col["Normalized Timestamp"]]
    burst = np.cumsum(np.r_[True, np.diff(t) > BURST_GAP_S])
    xyz = {b: d[:, [col[c] for c in cols]] / 1000.0 for b, cols in _COLUMNS.items()}
    frames: list[tuple[float, int, Frame]] = []
    order = {b: i for i, b in enumerate(BODIES)}
    for body in ("drone", "weight"):
        rows = _burst_frames(t, burst, xyz[body])
        for i, p in zip(rows, _untrack_ramps(xyz[body][rows])):
            frames.append((t[i], order[body], Frame(float(t[i]), body, tuple(map(float, p)) if np.any(p) else None)))
    notes = []
    bar_tracked = np.mean(np.any(xyz["branch"] != 0.0, axis=1)) > 0.5
    if branch is not None:
        fixed, branch_from = np.asarray(branch, float), "given"
    elif bar_tracked:
        fixed, branch_from = None, "tracked"
    else:
        fixed, branch_from = _sibling_bar(path), "other recordings"
        if fixed is None:
            raise ValueError(f"{path}: the bar is not tracked in this recording and no recording beside it tracks "
                             "it: give the branch position")
        notes.append(f"bar not tracked: the mean of the other recordings' bars, {np.round(fixed, 4).tolist()} m")
    if fixed is None:
        rows = _burst_frames(t, burst, xyz["branch"])
        for i, p in zip(rows, _untrack_ramps(xyz["branch"][rows])):
            frames.append((t[i], order["branch"], Frame(float(t[i]), "branch", tuple(map(float, p)) if np.any(p) else None)))
    else:
        pos = tuple(map(float, fixed))
        ends = np.flatnonzero(np.r_[burst[1:] != burst[:-1], True])  # one branch frame per burst
        frames.extend((t[i], order["branch"], Frame(float(t[i]), "branch", pos)) for i in ends)
    frames.sort(key=lambda x: (x[0], x[1]))
    return MocapRecording(_name(path), [f for _, _, f in frames], str(path), branch_from, notes)


def load_flight_log(path: str | Path) -> MocapRecording:
    """The raw mocap samples of a flight log (``/mocap/<body>``), at their capture times."""
    path = Path(path)
    rows: list[tuple[float, int, str, tuple | None, tuple]] = []
    for topic, rec in read_log(path):
        if not topic.startswith("/mocap/"):
            continue
        body = topic[len("/mocap/"):]
        if body not in BODIES or rec.get("t_capture") is None:
            continue
        pos = rec.get("position")
        ok = pos is not None and all(v is not None for v in pos)
        q = rec.get("quat")
        quat = tuple(map(float, q)) if q is not None and all(v is not None for v in q) else _IDENTITY
        rows.append((float(rec["t_capture"]), BODIES.index(body), body, tuple(map(float, pos)) if ok else None, quat))
    if not rows:
        raise ValueError(f"{path}: no /mocap/<body> samples in this flight log")
    rows.sort(key=lambda r: (r[0], r[1]))
    t0 = rows[0][0]
    return MocapRecording(path.stem, [Frame(r[0] - t0, r[2], r[3], r[4]) for r in rows], str(path), "tracked")


def load_recording(path: str | Path, branch: Sequence[float] | None = None) -> MocapRecording:
    """A recording by its suffix: ``.mcap`` a flight log, ``.csv``/``.csv.gz`` a Vicon recording."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such recording")
    if p.suffix == ".mcap":
        return load_flight_log(p)
    if p.name.endswith((".csv", ".csv.gz")):
        return load_csv_recording(p, branch)
    raise ValueError(f"{p}: a recording is a .csv, .csv.gz (Vicon) or .mcap (flight log) file")
