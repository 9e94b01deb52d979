"""The data the tests read, inside the repository: ``sim_px4_bridge/training/data/``.

Why one helper: the recorded flights, the authors' demonstration transitions and the baseline
trajectory ship with the package (each folder has a ``PROVENANCE.md`` saying where it came from
and a ``SHA256SUMS`` of its files), so a clone on its own runs every test that reads them.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

DATA_DIR = Path(__file__).resolve().parents[2] / "sim_px4_bridge" / "training" / "data"


def data_path(*parts: str) -> Path:
    """A path under the package's data folder, e.g. ``data_path("baseline", "simple_baseline_traj.csv")``."""
    return DATA_DIR.joinpath(*parts)


def recorded_sha256(path: Path) -> str:
    """The sha256 that ``SHA256SUMS`` beside ``path`` records for it (``sha256sum`` format).

    A test compares a file with this to check that the copy is the one its provenance names."""
    sums = path.parent / "SHA256SUMS"
    for line in sums.read_text().splitlines():
        digest, _, name = line.partition("  ")
        if name == path.name:
            return digest
    raise KeyError(f"{sums}: no sha256 recorded for {path.name}")


def matches_provenance(path: Path) -> bool:
    """Whether ``path``'s bytes have the sha256 its folder's ``SHA256SUMS`` records."""
    return hashlib.sha256(path.read_bytes()).hexdigest() == recorded_sha256(path)
