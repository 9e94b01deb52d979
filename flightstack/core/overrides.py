"""Command-line config overrides: ``--set SECTION.KEY=VALUE`` and the config a run flies with.

Why in the shared config code: perch-train, perch-eval, perch-sweep, the demonstration replay and
the experiments all take the same ``--set`` option, and a model is measured in the world its run
recorded (``"sets"`` in its run card). One parser and one way of applying the changes keep those
worlds identical; living here, no tool has to import another tool's command line to get them.

Values are TOML (``sim.substeps=8``, ``training.action_min_m=[-2.0, -0.5, 1.5]``,
``sim.tether_model="chain"``); a value that is not valid TOML is kept as the bare string. Unknown
sections, unknown keys and out-of-range values are refused by ``MissionConfig.replace`` with the
``[section] key`` and the allowed range (``ConfigError``).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from flightstack.core.config import CONFIG_DIR, MissionConfig, load_config

__all__ = ["Sets", "NOMINAL_CONFIG", "parse_sets", "mission_config"]

#: ``{"sim": {"substeps": 8}, ...}``: config changes by section
Sets = dict[str, dict[str, Any]]

#: the mission every tool flies unless told otherwise
NOMINAL_CONFIG = CONFIG_DIR / "nominal.toml"


def parse_sets(items: list[str] | None) -> Sets:
    """``["sim.substeps=8", ...]`` -> ``{"sim": {"substeps": 8}}`` (values in TOML syntax).

    A malformed item is a typo on a command line: it raises ``SystemExit`` with the message, as
    argparse does for its own options, before anything is loaded or run."""
    out: Sets = {}
    for item in items or []:
        key, sep, val = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not section or not name:
            raise SystemExit(f"--set {item!r}: expected SECTION.KEY=VALUE")
        try:
            v = tomllib.loads(f"v = {val.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            v = val.strip()
        out.setdefault(section, {})[name] = v
    return out


def mission_config(config: str | Path | None, sets: Sets | None = None,
                   training: dict[str, Any] | None = None) -> MissionConfig:
    """A run's ``MissionConfig``: the file (default nominal), then ``sets``, then ``training`` overrides."""
    cfg = load_config(config if config is not None else NOMINAL_CONFIG)
    changes = {k: dict(v) for k, v in (sets or {}).items()}
    if training:
        changes.setdefault("training", {}).update(training)
    return cfg.replace(**changes) if changes else cfg
