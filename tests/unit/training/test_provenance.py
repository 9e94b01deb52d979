"""A run's provenance (provenance.py): git state, code hashes, and where every tool finds a run card."""

import json
import shutil
import subprocess

import pytest

from sim_px4_bridge.training import provenance
from sim_px4_bridge.training.provenance import (RunRecordError, changed_code, code_hash, find_run_record, git_state,
                                                read_run_record, recorded_sets, run_record_candidates,
                                                write_run_record)


def test_recorded_sets_lookup(tmp_path):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    for f in ("best_model.zip", "card_model.zip", "checkpoints/model_10_steps.zip", "bare.zip"):
        (run / f).write_bytes(b"not loaded")
    sets = {"sim": {"tether_max_joint_rate_radps": 60}, "training": {"waypoint_velocity_ff_max_mps": 2.5}}
    (run / "run.json").write_text(json.dumps({"command": "perch-train ...", "sets": sets}))
    (run / "card_model.json").write_text(json.dumps({"command": "perch-train ..."}))  # a card without sets
    want = {"sim": {"tether_max_joint_rate_radps": 60}}  # [sim] only: not the training run's [training]
    assert recorded_sets(run / "best_model.zip") == (want, str(run / "run.json"))
    assert recorded_sets(run / "checkpoints" / "model_10_steps.zip") == (want, str(run / "run.json"))
    assert recorded_sets(run / "card_model.zip") == ({}, str(run / "card_model.json"))  # the card is the record
    assert recorded_sets(run / "best_model.zip", ("sim", "training")) == (sets, str(run / "run.json"))
    other = tmp_path / "other"
    other.mkdir()
    (other / "bare.zip").write_bytes(b"")
    assert recorded_sets(other / "bare.zip") == ({}, None) and recorded_sets("baseline") == ({}, None)


def test_one_candidate_list_for_every_reader(tmp_path):
    """The card first, then the run folder's records, then (a checkpoint) the run's folder."""
    ck = tmp_path / "run" / "checkpoints" / "model_10_steps.zip"
    names = ["model_10_steps.json", "run.json", "run_info.json", "metadata.json", "provenance.json"]
    assert [str(p.relative_to(tmp_path)) for p in run_record_candidates(ck)] == (
        [f"run/checkpoints/{n}" for n in names] + [f"run/{n}" for n in names[1:]])
    top = tmp_path / "run" / "best_model.zip"
    assert run_record_candidates(top) == [tmp_path / "run" / n for n in ["best_model.json", *names[1:]]]
    ck.parent.mkdir(parents=True)
    assert find_run_record(ck) is None
    (tmp_path / "run" / "metadata.json").write_text("{}")
    assert find_run_record(ck) == tmp_path / "run" / "metadata.json"
    (ck.parent / "run.json").write_text("{}")  # nearer wins
    assert find_run_record(ck) == ck.parent / "run.json"


def test_a_record_that_is_not_json_is_named(tmp_path):
    (tmp_path / "run.json").write_text("{not json")
    with pytest.raises(RunRecordError, match=r"run.json: run record is not valid JSON"):
        read_run_record(tmp_path / "run.json")
    (tmp_path / "m.zip").write_bytes(b"")
    with pytest.raises(RunRecordError, match="not valid JSON"):
        recorded_sets(tmp_path / "m.zip")


def test_written_record_reads_back(tmp_path):
    run = {"command": provenance.command_line("perch-train", ["--agent", "sacfd_AA-", "--out", "a b"]),
           "path": tmp_path}  # a value JSON cannot hold is written as its str
    p = write_run_record(tmp_path, run)
    assert p == tmp_path / "run.json"
    back = read_run_record(p)
    assert back["command"] == "perch-train --agent sacfd_AA- --out 'a b'" and back["path"] == str(tmp_path)
    assert p.read_text() == json.dumps(run, indent=2, default=str)


def test_code_hashes_and_what_changed_since():
    rel = "sim_px4_bridge/training/env.py"
    h = code_hash(rel)
    assert h is not None and len(h) == 16 and code_hash(rel, 8) == h[:8]
    assert code_hash("no/such/file.py") is None
    assert changed_code({}) is None  # a run that recorded no hashes claims nothing
    assert changed_code({"sha256:" + rel: h, "torch": "2"}) == []
    assert changed_code({"sha256:" + rel: "0" * 16}) == [rel]
    assert set(provenance.TRAINED_CODE) <= {k[len("sha256:"):] for k in provenance.versions() if k.startswith("sha256:")}


def test_git_state_sees_changes_in_the_packages_from_the_checkout_root(tmp_path, monkeypatch):
    """run.json's ``git_dirty``: an edited or untracked file under a package makes it true, one
    elsewhere does not, and outside a checkout nothing is claimed (run from another folder, git
    would read the packages' pathspec relative to it and always answer false)."""
    if shutil.which("git") is None:
        pytest.skip("no git")
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path.parent))  # a TMPDIR inside a checkout is not one
    assert git_state(tmp_path) == {}
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false"]
    subprocess.run(git + ["init", "-q"], cwd=tmp_path, check=True)
    (tmp_path / "sim_px4_bridge").mkdir()
    (tmp_path / "sim_px4_bridge" / "world.py").write_text("x = 1\n")
    subprocess.run(git + ["add", "."], cwd=tmp_path, check=True)
    subprocess.run(git + ["commit", "-qm", "c"], cwd=tmp_path, check=True)
    clean = git_state(tmp_path)
    assert clean["git_dirty"] is False and len(clean["git_commit"]) == 40
    (tmp_path / "notes.txt").write_text("outside the packages\n")
    assert git_state(tmp_path)["git_dirty"] is False
    (tmp_path / "sim_px4_bridge" / "anchor.py").write_text("new\n")  # untracked
    assert git_state(tmp_path)["git_dirty"] is True
    (tmp_path / "sim_px4_bridge" / "anchor.py").unlink()
    (tmp_path / "sim_px4_bridge" / "world.py").write_text("x = 2\n")  # edited
    assert git_state(tmp_path)["git_dirty"] is True
