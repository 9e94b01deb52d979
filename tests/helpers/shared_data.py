"""Where the team's shared data lies: ``../shared`` beside the repository (as CI lays it), else
``/work/shared`` (a developer machine)."""

from __future__ import annotations

from pathlib import Path

_REPO = Path(__file__).resolve().parents[2]
_CANDIDATES = (_REPO.parent / "shared", Path("/work/shared"))


def shared_path(*parts: str) -> Path:
    """The path under the first shared folder that has it (or under ``../shared`` if none does,
    so a test's ``skipif(not path.exists())`` names where it looked)."""
    for root in _CANDIDATES:
        p = root.joinpath(*parts)
        if p.exists():
            return p
    return _CANDIDATES[0].joinpath(*parts)
