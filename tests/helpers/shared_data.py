"""Deprecated: the tests' data now ships inside the repository (``repo_data.data_path``).

Kept only until the three tests that still import it switch to ``repo_data``; it looks for a
folder named ``shared`` beside the checkout and is then deleted."""

from __future__ import annotations

from pathlib import Path

_ROOT = Path(__file__).resolve().parents[3] / "shared"


def shared_path(*parts: str) -> Path:
    """The path under the ``shared`` folder beside the checkout (a test's
    ``skipif(not path.exists())`` names where it looked)."""
    return _ROOT.joinpath(*parts)
