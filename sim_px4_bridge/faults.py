"""Fault scenarios for ``sim-px4-bridge --faults FILE``: what goes wrong, and when.

Why a file: the flight stack's abort paths (stale mocap, lost link, refused modes, a branch that
is not where the config says) must be exercised the same way every run, so a scenario is data,
timed in *simulated* seconds since the bridge started, and reproducible with the seed.

Format (TOML), any number of ``[[fault]]`` tables::

    [[fault]]
    kind = "mocap_dropout"   # see KINDS below
    start_s = 12.0           # simulated seconds (default 0)
    duration_s = 0.5         # default: until the end of the run
    body = "drone"           # mocap faults: drone | weight | branch | all (default all)

    [[fault]]
    kind = "mavlink_drop"
    percent = 20             # each MAVLink packet in and out is lost with this probability

    [[fault]]
    kind = "mocap_dropout"
    from_release = true      # start_s counts from the release from the launch stand (take-off)
    start_s = 1.6

    [[fault]]
    kind = "branch_moved"
    offset_m = [0.15, 0.0, 0.0]   # the real branch is here relative to the config (whole run)

Kinds:

* ``mocap_dropout``: no samples for the body in the window (sequence numbers still advance,
  so the consumer sees the gap).
* ``mocap_stop``: as dropout, from ``start_s`` on (``duration_s`` is ignored).
* ``mocap_half_rate``: every other sample is dropped.
* ``mocap_latency``: ``latency_s`` extra seconds between capture and publication.
* ``mocap_nan``: samples carry NaN positions (still flagged valid: a broken sensor).
* ``mocap_freeze``: the body's samples repeat the pose of the window's first sample, bit for
  bit and without noise, with fresh capture times and sequence numbers: a tracker that lost the
  body and keeps sending its last pose, which no timeout sees.
* ``mavlink_drop``: ``percent`` of MAVLink packets lost both ways.
* ``offboard_denied``: MAV_CMD_DO_SET_MODE to OFFBOARD is DENIED in the window.
* ``arming_denied``: arming is DENIED in the window (a failing preflight check).
* ``branch_slip``: the bar's friction is ``friction`` (default 0) in the window: a wet or
  polished bar, on which the wraps slide under the vehicle's pull and the weight is hoisted (the
  descent's slipped turn).
* ``branch_moved``: the world's branch (what mocap reports and the tether hits) is offset by
  ``offset_m`` from ``[branch] position_m`` for the whole run (``start_s`` must be 0).

Stack-side kinds, carried out by ``sim-mission`` (the bridge accepts and ignores
them, so one file describes the whole scenario). ``phase`` (preflight, takeoff, approach,
wrapping, descent) with ``delay_s`` simulated seconds after the flight stack enters it, or
``start_s`` when no phase is given:

* ``bridge_kill``: the bridge process is killed (SIGKILL): vehicle, mocap and clock vanish.
* ``sigterm``: SIGTERM to the flight stack.
* ``policy_out_of_volume``: the policy's waypoints from ``start_s``-th on (an index, default 10)
  are moved by ``offset_m`` (default 5 m up): the output leaves the flight volume. A box policy's
  only: ``sim-mission`` refuses it with a path (offset) policy, whose waypoints the step rule keeps
  inside its box.

This module is the one reader of a scenario file: the bridge and ``sim-mission`` both parse it
with ``load_faults`` (``sim-mission`` takes ``FaultSchedule.stack_side()``).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: fault kinds the software-in-the-loop harness carries out on the stack's side (``sim-mission``);
#: the bridge accepts and ignores them
STACK_KINDS = ("bridge_kill", "sigterm", "policy_out_of_volume")

__all__ = ["Fault", "FaultSchedule", "load_faults", "parse_faults", "KINDS", "STACK_KINDS", "FaultError"]

KINDS = ("mocap_dropout", "mocap_stop", "mocap_half_rate", "mocap_latency", "mocap_nan", "mocap_freeze", "mavlink_drop",
         "offboard_denied", "arming_denied", "branch_moved", "branch_slip")
PHASES = ("preflight", "takeoff", "approach", "wrapping", "descent")
BODIES = ("drone", "weight", "branch", "all")
_KEYS = {"kind", "start_s", "duration_s", "body", "latency_s", "percent", "offset_m", "phase", "delay_s",
         "from_release", "friction"}
#: the format's defaults that depend on the kind (the rest are ``Fault``'s): the policy's
#: waypoints move from the 10th on, 5 m up
_KIND_DEFAULTS: dict[str, dict[str, Any]] = {"policy_out_of_volume": {"start_s": 10.0, "offset_m": [0.0, 0.0, 5.0]}}


class FaultError(ValueError):
    """A scenario file that cannot be used, with the file and the fault's index."""


@dataclass(frozen=True)
class Fault:
    kind: str
    start_s: float = 0.0
    duration_s: float = math.inf
    body: str = "all"
    latency_s: float = 0.0
    percent: float = 0.0
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    phase: str | None = None
    delay_s: float = 0.0
    from_release: bool = False  # start_s counts from the release from the launch stand, not t = 0
    friction: float = 0.0  # branch_slip: the bar's friction coefficient in the window

    def active(self, t: float) -> bool:
        end = math.inf if self.kind == "mocap_stop" else self.start_s + self.duration_s
        return self.start_s <= t < end

    def hits(self, body: str) -> bool:
        return self.body == "all" or self.body == body


@dataclass
class FaultSchedule:
    faults: list[Fault] = field(default_factory=list)
    source: str = "<none>"
    #: simulated time the vehicle left the launch stand (the bridge sets it); ``from_release``
    #: faults count from here, so "mid-approach" does not depend on how long a preflight took
    release_t: float | None = None

    def _t(self, f: Fault, t: float) -> float | None:
        if not f.from_release:
            return t
        return None if self.release_t is None else t - self.release_t

    def _active(self, kind: str, t: float, body: str | None = None) -> list[Fault]:
        out = []
        for f in self.faults:
            tt = self._t(f, t) if f.kind == kind else None
            if tt is not None and f.active(tt) and (body is None or f.hits(body)):
                out.append(f)
        return out

    def mocap_suppressed(self, body: str, t: float, sample_index: int) -> bool:
        """No sample for ``body`` captured at ``t`` (dropout, stop, or the odd half of half rate)."""
        if self._active("mocap_dropout", t, body) or self._active("mocap_stop", t, body):
            return True
        return bool(self._active("mocap_half_rate", t, body)) and sample_index % 2 == 1

    def mocap_extra_latency(self, body: str, t: float) -> float:
        return sum(f.latency_s for f in self._active("mocap_latency", t, body))

    def mocap_nan(self, body: str, t: float) -> bool:
        return bool(self._active("mocap_nan", t, body))

    def mocap_frozen(self, body: str, t: float) -> bool:
        return bool(self._active("mocap_freeze", t, body))

    def bar_friction(self, t: float) -> float | None:
        """The bar's friction at ``t`` under a ``branch_slip`` fault (the lowest if several), or
        None: the config's."""
        active = self._active("branch_slip", t)
        return min(f.friction for f in active) if active else None

    def mavlink_drop_rate(self, t: float) -> float:
        p = 1.0
        for f in self._active("mavlink_drop", t):
            p *= 1.0 - f.percent / 100.0
        return 1.0 - p

    def offboard_denied(self, t: float) -> str | None:
        return "denied by fault scenario" if self._active("offboard_denied", t) else None

    def arming_denied(self, t: float) -> str | None:
        return "preflight check failed (fault scenario)" if self._active("arming_denied", t) else None

    def branch_offset(self) -> tuple[float, float, float]:
        off = [0.0, 0.0, 0.0]
        for f in self.faults:
            if f.kind == "branch_moved":
                off = [a + b for a, b in zip(off, f.offset_m)]
        return (off[0], off[1], off[2])

    def stack_side(self) -> list[Fault]:
        """The faults ``sim-mission`` carries out on the flight stack's side, in file order."""
        return [f for f in self.faults if f.kind in STACK_KINDS]

    def describe(self) -> str:
        if not self.faults:
            return "no faults"
        return "; ".join(f"{f.kind}@{f.start_s:g}s" + ("" if math.isinf(f.duration_s) else f"+{f.duration_s:g}s")
                         for f in self.faults)


def _num(raw: dict[str, Any], key: str, where: str, default: float, lo: float, hi: float) -> float:
    v = raw.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo <= v <= hi):
        raise FaultError(f"{where} {key} = {v!r}: expected a number in [{lo}, {hi}]")
    return float(v)


def parse_faults(data: dict[str, Any], source: str = "<dict>") -> FaultSchedule:
    items = data.get("fault", [])
    unknown = set(data) - {"fault"}
    if unknown:
        raise FaultError(f"{source}: unknown top-level keys {sorted(unknown)} (expected [[fault]] tables)")
    if not isinstance(items, list):
        raise FaultError(f"{source}: 'fault' must be an array of tables ([[fault]])")
    out = []
    for i, raw in enumerate(items):
        where = f"{source}: fault[{i}]"
        if not isinstance(raw, dict):
            raise FaultError(f"{where}: must be a table")
        bad = set(raw) - _KEYS
        if bad:
            raise FaultError(f"{where}: unknown keys {sorted(bad)} (known: {sorted(_KEYS)})")
        kind = raw.get("kind")
        if kind not in KINDS + STACK_KINDS:
            raise FaultError(f"{where} kind = {kind!r}: expected one of {', '.join(KINDS + STACK_KINDS)}")
        phase = raw.get("phase")
        if phase is not None and (kind not in STACK_KINDS or phase not in PHASES):
            raise FaultError(f"{where} phase = {phase!r}: only for {', '.join(STACK_KINDS)}, one of {', '.join(PHASES)}")
        body = raw.get("body", "all")
        if body not in BODIES:
            raise FaultError(f"{where} body = {body!r}: expected one of {', '.join(BODIES)}")
        defaults = _KIND_DEFAULTS.get(kind, {})
        off = raw.get("offset_m", defaults.get("offset_m", [0.0, 0.0, 0.0]))
        if not (isinstance(off, list) and len(off) == 3 and all(isinstance(v, (int, float)) and abs(v) <= 10 for v in off)):
            raise FaultError(f"{where} offset_m = {off!r}: expected 3 numbers within +-10 m")
        f = Fault(kind=kind, start_s=_num(raw, "start_s", where, defaults.get("start_s", 0.0), 0.0, 1e6),
                  duration_s=_num(raw, "duration_s", where, math.inf, 0.0, math.inf), body=body,
                  latency_s=_num(raw, "latency_s", where, 0.0, 0.0, 10.0),
                  percent=_num(raw, "percent", where, 0.0, 0.0, 100.0),
                  offset_m=(float(off[0]), float(off[1]), float(off[2])), phase=phase,
                  delay_s=_num(raw, "delay_s", where, 0.0, 0.0, 1e6),
                  from_release=bool(raw.get("from_release", False)),
                  friction=_num(raw, "friction", where, 0.0, 0.0, 2.0))
        if kind == "branch_moved" and f.start_s != 0.0:
            raise FaultError(f"{where}: branch_moved applies to the whole run (start_s must be 0)")
        out.append(f)
    return FaultSchedule(out, source)


def load_faults(path: str | Path | None) -> FaultSchedule:
    """A scenario from a TOML file (None: no faults)."""
    if path is None:
        return FaultSchedule()
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise FaultError(f"{p}: cannot read fault scenario: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise FaultError(f"{p}: not valid TOML: {exc}") from None
    return parse_faults(data, str(p))
