"""The sweep's grid: which (tether length, weight mass) cells are flown, and each episode's seed.

Why this grid (the paper's): percentages of the nominal value in steps of 5 % from -100 % to
+100 %, then +20 % steps beyond (``--tether-beyond-pct``, ``--mass-beyond-pct``). Each axis is
swept on its own with the other at nominal (the paper's figure reads one range per axis; a full
product would cost 45 x 51 cells per agent). A tether cannot be 0 m: the config's minimum is
0.05 m (-95 %), so the tether axis starts at -95 %; a weight of 0 kg is clamped to the config's
minimum (1e-5 kg, -99.9 %). The tether axis stops at +200 % by default: beyond about +215 % the
weight would start below the floor (the drone starts 3.15 m up with the tether hanging straight
down). ``full=True`` sweeps the product instead (the tests' 2 x 2).

Episodes are seeded from (agent, cell, episode index) only (``episode_seed``), so a result does
not depend on the worker, the machine or the order.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any, Iterable

from sim_px4_bridge.world.perching_world import tether_of_length

__all__ = ["TETHER_MIN_M", "MASS_MIN_KG", "paper_percents", "Cell", "build_cells", "episode_seed", "cell_config"]

TETHER_MIN_M = 0.05  # TetherConfig.length_m's range minimum
MASS_MIN_KG = 1e-5  # WeightConfig.mass_kg's range minimum


def paper_percents(beyond_max_pct: float, lo_pct: float = -100.0) -> list[float]:
    """-100..+100 % in 5 % steps, then +20 % steps up to ``beyond_max_pct``."""
    vals = [float(p) for p in range(-100, 101, 5) if p >= lo_pct - 1e-9]
    p = 120.0
    while p <= beyond_max_pct + 1e-9:
        vals.append(p)
        p += 20.0
    return vals


@dataclass(frozen=True)
class Cell:
    """One (tether length, weight mass) pair of the grid, as percentages and values."""

    axis: str  # "tether", "mass", "nominal" or "grid" (full product)
    tether_pct: float
    mass_pct: float
    tether_m: float
    mass_kg: float


def _cell(axis: str, tp: float, mp: float, L0: float, m0: float) -> Cell:
    L = max(TETHER_MIN_M, round(L0 * (1.0 + tp / 100.0), 6))
    m = max(MASS_MIN_KG, round(m0 * (1.0 + mp / 100.0), 9))
    return Cell(axis, float(tp), float(mp), L, m)


def build_cells(L0: float, m0: float, tether_pct: Iterable[float], mass_pct: Iterable[float],
                full: bool = False) -> list[Cell]:
    """The sweep's cells: each axis at the other's nominal (one shared nominal cell), or the product."""
    tp, mp = list(tether_pct), list(mass_pct)
    cells: list[Cell] = []
    if full:
        cells = [_cell("grid", a, b, L0, m0) for a in tp for b in mp]
    else:
        cells.append(_cell("nominal", 0.0, 0.0, L0, m0))
        cells += [_cell("tether", a, 0.0, L0, m0) for a in tp if a != 0.0]
        cells += [_cell("mass", 0.0, b, L0, m0) for b in mp if b != 0.0]
    seen, out = set(), []
    for c in cells:  # clamping can map two percentages to one value: keep the first
        k = (c.tether_m, c.mass_kg)
        if k not in seen:
            seen.add(k)
            out.append(c)
    return out


def episode_seed(agent: str, tether_m: float, mass_kg: float, k: int) -> int:
    """A 31-bit seed from (agent, cell, episode index) alone."""
    h = hashlib.sha256(f"{agent}|{tether_m:.6f}|{mass_kg:.9f}|{k}".encode()).digest()
    return int.from_bytes(h[:4], "little") & 0x7FFFFFFF


def cell_config(base: Any, tether_m: float, mass_kg: float) -> Any:
    """The mission config of a cell (the tether's discretisation: ``world.tether_of_length``)."""
    return base.replace(tether=tether_of_length(base, tether_m), weight={"mass_kg": mass_kg})
