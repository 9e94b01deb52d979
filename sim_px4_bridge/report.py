"""The bridge's structured reports on stdout: one JSON object a line, marked by the key
``"bridge"`` (``{"bridge": "ready" | "exit", ...}``; ``sim_px4_bridge/cli.py`` says what each
holds). In a module of its own so that a reader (the harness, ``BridgeProcess``, a test) parses
them without importing the bridge, its world and their compiled kernels."""

from __future__ import annotations

import json
from typing import Any

__all__ = ["REPORT_KEY", "report_line", "parse_report"]

#: the marker key of the bridge's structured reports: ``{"bridge": "ready" | "exit", ...}``
REPORT_KEY = "bridge"


def report_line(kind: str, fields: dict[str, Any]) -> str:
    """One report as its stdout line: a JSON object whose first key is ``REPORT_KEY``."""
    return json.dumps({REPORT_KEY: kind, **fields})


def parse_report(line: str) -> dict[str, Any] | None:
    """The report a line of the bridge's stdout carries, or None (a line for people).

    Why a marker key and not a pattern on the text: a reader (the harness, ``BridgeProcess``)
    must not break when a human-readable line is reworded."""
    line = line.strip()
    if not line.startswith("{"):
        return None
    try:
        obj = json.loads(line)
    except ValueError:
        return None
    return obj if isinstance(obj, dict) and isinstance(obj.get(REPORT_KEY), str) else None
