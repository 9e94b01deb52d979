"""What a committed model's actions mean, from its record (``provenance.trained_action_mode``)."""

from pathlib import Path

from sim_px4_bridge.training.provenance import trained_action_mode

REPO = Path(__file__).resolve().parents[3]


def test_a_path_model_an_old_box_model_an_onnx_file_and_a_reference_agent():
    assert trained_action_mode(REPO / "models" / "sacfd_AA-_path_s1.zip") == "offset"
    assert trained_action_mode(REPO / "models" / "sacfd_AA-_chain_nominal_s0.zip") == "box"  # recorded before the modes
    assert trained_action_mode(REPO / "policies" / "sacfd_AA-_path_s1.onnx") == "offset"
    assert trained_action_mode(REPO / "policies" / "sacfd_AA-_chain_nominal_s0.onnx") == "box"
    assert trained_action_mode("random") is None


def test_what_a_model_sees_from_its_record():
    from sim_px4_bridge.training.provenance import trained_observation_mode, trained_task

    for p in ("models/sacfd_AA-_path_s1.zip", "models/sacfd_AA-_chain_nominal_s0.zip",
              "policies/sacfd_AA-_path_s1.onnx", "policies/sacfd_AA-_chain_nominal_s0.onnx"):
        assert trained_observation_mode(REPO / p) == "paper", p  # recorded before the modes: the paper's
    assert trained_task(REPO / "models" / "sacfd_AA-_chain_nominal_s0.zip") == {"action_mode": "box",
                                                                                "observation_mode": "paper"}
    assert trained_observation_mode("random") is None and trained_task("random") == {}


def test_a_run_record_of_the_path_observation_says_so(tmp_path):
    import json

    from sim_px4_bridge.training.provenance import trained_observation_mode, trained_task

    model = tmp_path / "best_model.zip"
    model.write_bytes(b"PK\x05\x06" + b"\x00" * 18)  # only its record is read
    (tmp_path / "run.json").write_text(json.dumps({"command": "perch-train", "seed": 0, "config": {
        "training": {"action_mode": "offset", "observation_mode": "path"}}}))
    assert trained_observation_mode(model) == "path"
    assert trained_task(model) == {"action_mode": "offset", "observation_mode": "path"}
    # a path policy trained at another step bound is flown at it (perch-eval, the sweep)
    (tmp_path / "run.json").write_text(json.dumps({"command": "perch-train", "seed": 0, "config": {
        "training": {"action_mode": "offset", "observation_mode": "path", "waypoint_step_max_m": 0.2,
                     "waypoint_accel_max_mps2": 9.8}}}))
    assert trained_task(model) == {"action_mode": "offset", "observation_mode": "path", "waypoint_step_max_m": 0.2,
                                   "waypoint_accel_max_mps2": 9.8}


def test_the_px4_tune_a_policy_was_trained_with_is_recorded_and_told():
    """The path policy trained with the stiffer position loop records that tune (its contract and
    its card); perch-eval evaluating it in nominal says so, and a step bound given with --set is
    the one flown (the trained bound is taken only where the user gave none)."""
    import contextlib
    import io

    from sim_px4_bridge.training.evaluate import _main as perch_eval
    from sim_px4_bridge.training.provenance import trained_px4

    for p in ("policies/sacfd_AA-_path_stiff_s0.onnx", "models/sacfd_AA-_path_stiff_s0.zip"):
        px4, where = trained_px4(REPO / p)
        assert px4 == {"MPC_XY_VEL_I_ACC": 0.2, "MPC_XY_P": 1.8, "MPC_XY_VEL_P_ACC": 4.0}, p
        assert where == "mission_configs/stiff_position_loop.toml", p
    assert trained_px4("random") == (None, None)

    def told(*extra: str) -> str:
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            assert perch_eval(["--policy", str(REPO / "policies/sacfd_AA-_path_stiff_s0.onnx"), "--episodes", "1",
                               "--nominal-start", *extra]) == 0
        return err.getvalue()

    nominal = told("--set", "training.waypoint_accel_max_mps2=15")
    assert "was trained with the PX4 parameters" in nominal and "--config mission_configs/stiff_position_loop.toml" in nominal
    assert "waypoint_accel_max_mps2" not in nominal  # the user's 15 is flown, not the trained 9.8
    own = told("--config", str(REPO / "mission_configs/stiff_position_loop.toml"))
    assert "PX4 parameters" not in own and "waypoint_accel_max_mps2 9.8: evaluated with it" in own
