"""``perch-campaign``: the seed-band curves, resuming, and one real (tiny) training run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim_px4_bridge.training import campaign


def _fake_run(root, agent, seed, success, reward, finished=True):
    d = root / f"{agent}_s{seed}"
    d.mkdir(parents=True)
    t = np.array([0, 2500, 5000])
    np.savez(d / "evaluations.npz", timesteps=t, results=np.array(reward, float)[:, None].repeat(10, 1),
             successes=np.array(success, float)[:, None].repeat(10, 1), ep_lengths=np.full((3, 10), 60))
    (d / "run.json").write_text(json.dumps({"finished_utc": "x"} if finished else {}))


def test_curves_are_the_mean_and_the_seed_band_and_finished_runs_are_not_retrained(tmp_path):
    _fake_run(tmp_path, "sac", 0, [0.0, 0.2, 0.4], [-50, 0, 10])
    _fake_run(tmp_path, "sac", 1, [0.0, 0.4, 0.8], [-30, 20, 50])
    _fake_run(tmp_path, "sacfd_A", 0, [0.1, 0.1, 0.1], [1, 2, 3], finished=False)
    c = campaign.collect(tmp_path, ["sac", "sacfd_A", "sacfd_AA-"], [0, 1])
    assert set(c) == {"sac", "sacfd_A"}  # an agent with no run has no curve
    assert c["sac"]["success_mean"] == pytest.approx([0.0, 0.3, 0.6])
    assert c["sac"]["success_min"] == pytest.approx([0.0, 0.2, 0.4]) and c["sac"]["success_max"] == pytest.approx([0.0, 0.4, 0.8])
    assert c["sac"]["reward_mean"] == pytest.approx([-40, 10, 30])
    assert c["sac"]["runs"]["1"] == {"best_success": 0.8, "final_success": 0.8, "best_reward": 50.0, "final_reward": 50.0}
    assert campaign.finished(tmp_path / "sac_s0") and not campaign.finished(tmp_path / "sacfd_A_s0")
    pytest.importorskip("matplotlib")
    assert campaign.plot(c, tmp_path / "f.png").stat().st_size > 10_000


@pytest.mark.slow
def test_a_tiny_campaign_trains_reports_and_resumes(tmp_path, capsys):
    out = tmp_path / "c"
    argv = ["--agents", "sac", "--seeds", "0", "--timesteps", "300", "--workers", "1", "--out", str(out),
            "--", "--eval-freq", "150", "--eval-episodes", "1", "--learning-starts", "100", "--pretrain-steps", "0",
            "--set", "training.max_steps=10"]
    assert campaign.main(argv) == 0
    text = capsys.readouterr().out
    assert "1 of 1 runs to train" in text and "[1/1] sac seed 0: ok" in text
    summary = json.loads((out / "campaign.json").read_text())
    assert summary["curves"]["sac"]["timesteps"][-1] == 300 and summary["failed"] == []
    assert (out / "training_curves.png").is_file() and campaign.finished(out / "sac_s0")
    assert campaign.main(argv) == 0  # again: nothing left to train
    assert "runs to train" not in capsys.readouterr().out
