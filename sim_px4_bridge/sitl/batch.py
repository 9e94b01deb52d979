"""Many simulated missions: one ``sim-mission`` a subprocess, its JSON line kept and classified.

What ``benchmarks/latency_missions.py`` and ``sim-mission-family`` share: the config copy a
mission flies (a base config with changes, written into the mission's log folder, which the
bridge and the flight stack both read), the subprocess, and the classes an end falls into.
Why a subprocess a mission: the bridge and the stack are the real processes a user starts; a
mission that hangs or crashes takes nothing else down, and each is deterministic by its seed.

Classes (``classify``):

* ``perched``: the stack disarmed it and the ground truth says it hangs;
* ``safe``: no kill that fell, the stack's word on the end agrees with the ground truth, and the
  vehicle ended on the launch stand (never flew), disarmed after a tethered abort's letdown, or
  held by PX4 (an abort without the tether round the branch);
* ``FALSE PERCH``: the stack disarmed it and it does not hang (the worst outcome);
* ``unsafe``: anything else (armed on the floor, disarmed off the branch, armed with the tether
  round the branch, a disagreement with the truth, no ground truth).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

from flightstack.core.overrides import Sets

__all__ = ["BUNDLED_POLICY", "CLASSES", "TETHERED_WRAPS", "classify", "command_line", "config_with_sets", "fly",
           "toml_of"]

REPO = Path(__file__).resolve().parents[2]
#: the bundled policy the main job flies (``./run mission``'s default), relative to the repository
#: as a user types it: the benchmarks and the tests fly it by this name
BUNDLED_POLICY = "policies/sacfd_AA-_path_finite-horizon_s1.onnx"
CLASSES = ("perched", "safe", "FALSE PERCH", "unsafe")
#: the tethered abort's threshold ([approach] tethered_wraps): armed at the end with the world's
#: wrap count at or above it is tied to the branch
TETHERED_WRAPS = 0.5


def toml_of(doc: dict) -> str:
    """A config dict back to TOML: scalars first, then one table a section (the configs hold only
    numbers, strings, booleans and flat lists, which JSON writes as TOML does)."""
    top = [f"{k} = {json.dumps(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    tables = [f"\n[{k}]\n" + "\n".join(f"{kk} = {json.dumps(vv)}" for kk, vv in v.items())
              for k, v in doc.items() if isinstance(v, dict)]
    return "\n".join(top) + "\n" + "\n".join(tables) + "\n"


def config_with_sets(base: Path, sets: Sets, where: Path, name: str | None = None) -> Path:
    """``base`` with ``sets`` applied, as a file in ``where`` (``base`` itself when there are none)."""
    if not sets:
        return base
    doc = tomllib.loads(Path(base).read_text())
    for section, kv in sets.items():
        doc.setdefault(section, {}).update(kv)
    where.mkdir(parents=True, exist_ok=True)
    out = where / (name or f"{Path(base).stem}+sets.toml")
    out.write_text(toml_of(doc))
    return out


def classify(j: dict) -> str:
    """The class of a mission's end from its JSON line (module doc)."""
    if j.get("false_perch"):
        return "FALSE PERCH"
    state = (j.get("truth") or {}).get("state")
    if j.get("outcome") == "perched" and j.get("verdict_agrees") is not False:
        return "perched"
    if "fell" in (j.get("stack_end") or ""):
        return "unsafe"  # the stack's own word: it fell after a disarm in a tethered end (the hold gave way)
    if j.get("verdict_agrees") is False or state in (None, "armed on the floor", "disarmed elsewhere", "hanging armed"):
        # None: no ground truth (a killed bridge); armed on the floor, disarmed off the branch or
        # armed on the tether: not an end
        return "unsafe"
    if (j.get("bridge_final") or {}).get("armed") and (j.get("wraps_truth_final") or 0.0) >= TETHERED_WRAPS:
        return "unsafe"  # armed in the air with the tether round the branch: what the tethered end replaces
    return "safe"


def fly(config: Path, seed: int, log_dir: Path, extra: list[str], timeout_s: float = 600.0) -> tuple[dict[str, Any], int]:
    """One ``sim-mission`` (``--speed 0``, logs into ``log_dir``); its last JSON line and exit code.
    Its whole output is kept as ``log_dir/sim_mission.out``."""
    log_dir.mkdir(parents=True, exist_ok=True)
    r = subprocess.run([sys.executable, "-m", "sim_px4_bridge.sitl.mission", "--config", str(config), "--seed", str(seed),
                        "--speed", "0", "--log-dir", str(log_dir), *extra], cwd=REPO, capture_output=True, text=True,
                       timeout=timeout_s)
    (log_dir / "sim_mission.out").write_text(r.stdout + (("\n" + r.stderr) if r.stderr else ""))
    js = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    return (json.loads(js[-1]) if js else {"outcome": f"no JSON line (exit {r.returncode})"}), r.returncode


def command_line(prog: str, argv: list[str]) -> str:
    """The command a result was made by, as ``prog`` and its arguments, without ``--log-dir``:
    where the logs went is the machine's business, not the result's."""
    args = list(argv)
    for i, x in enumerate(args):
        if x == "--log-dir" and i + 1 < len(args):
            del args[i:i + 2]
            break
    return (prog + " " + " ".join(x for x in args if not x.startswith("--log-dir="))).strip()
