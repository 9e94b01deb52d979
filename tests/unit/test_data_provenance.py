"""The data shipped with the package is the data its provenance names: every file in a data
folder is listed in that folder's SHA256SUMS with the digest of its bytes."""

from __future__ import annotations

import pytest
from repo_data import DATA_DIR, matches_provenance

FOLDERS = sorted(p.parent for p in DATA_DIR.rglob("SHA256SUMS"))
BOOKKEEPING = {"SHA256SUMS", "PROVENANCE.md"}


def test_every_data_folder_has_its_sums_and_provenance() -> None:
    folders = sorted({p.parent for p in DATA_DIR.rglob("*") if p.is_file() and p.name not in BOOKKEEPING})
    assert folders and folders == FOLDERS
    assert all((f / "PROVENANCE.md").is_file() for f in folders)


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_each_file_matches_its_recorded_sha256(folder) -> None:
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.name not in BOOKKEEPING)
    listed = sorted(ln.split("  ", 1)[1] for ln in (folder / "SHA256SUMS").read_text().splitlines() if ln.strip())
    assert [p.name for p in files] == listed
    bad = [p.name for p in files if not matches_provenance(p)]
    assert not bad, f"{folder.name}: bytes differ from SHA256SUMS: {bad}"
