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
    rule = {"offset_action": "step", "path_accel_feedforward": True}  # a record without them: the rule before them
    assert trained_task(model) == {"action_mode": "offset", "observation_mode": "path", **rule}
    # a path policy trained at another step bound is flown at it (perch-eval, the sweep)
    (tmp_path / "run.json").write_text(json.dumps({"command": "perch-train", "seed": 0, "config": {
        "training": {"action_mode": "offset", "observation_mode": "path", "waypoint_step_max_m": 0.2,
                     "waypoint_accel_max_mps2": 9.8, "path_accel_feedforward": False}}}))
    assert trained_task(model) == {"action_mode": "offset", "observation_mode": "path", "waypoint_step_max_m": 0.2,
                                   "waypoint_accel_max_mps2": 9.8, "offset_action": "step",
                                   "path_accel_feedforward": False}


def test_the_px4_tune_a_policy_was_trained_with_is_recorded_and_told():
    """A policy records the PX4 tune of its world (the contract and the card): the path policy
    nominal's stiffer position loop, the box policy the tune nominal had before (PX4's default
    position gains). perch-eval evaluating the box policy in nominal says so, and that its mission
    file holds another tune now; the path policy in nominal says nothing of PX4, and a step bound
    given with --set is the one flown (the trained bound is taken only where the user gave none)."""
    import contextlib
    import io

    from sim_px4_bridge.training.evaluate import _main as perch_eval
    from sim_px4_bridge.training.provenance import trained_px4

    for p in ("policies/sacfd_AA-_path_nominal_s0.onnx", "models/sacfd_AA-_path_nominal_s0.zip"):
        px4, where = trained_px4(REPO / p)
        assert px4 == {"MPC_XY_VEL_I_ACC": 0.2, "MPC_XY_P": 1.8, "MPC_XY_VEL_P_ACC": 4.0}, p
    assert trained_px4(REPO / "models/sacfd_AA-_chain_nominal_s0.zip") == ({"MPC_XY_VEL_I_ACC": 0.2},
                                                                          "mission_configs/nominal.toml")
    assert trained_px4("random") == (None, None)

    def told(policy: str, *extra: str) -> str:
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            assert perch_eval(["--policy", str(REPO / policy), "--episodes", "1", "--nominal-start", *extra]) == 0
        return err.getvalue()

    box = told("models/sacfd_AA-_chain_nominal_s0.zip")
    assert "was trained with the PX4 parameters {'MPC_XY_VEL_I_ACC': 0.2}" in box and "MPC_XY_P" in box
    assert "mission_configs/nominal.toml has another tune now" in box and "--config" not in box
    own = told("policies/sacfd_AA-_path_nominal_s0.onnx", "--set", "training.waypoint_accel_max_mps2=15")
    assert "PX4 parameters" not in own
    assert "waypoint_accel_max_mps2" not in own  # the user's 15 is flown, not the trained 9.8
    faithful = told("models/sacfd_AA-_path_faithful_s6.zip")  # trained without the acceleration feed-forward
    assert "path_accel_feedforward False: evaluated with it" in faithful
    asked = told("models/sacfd_AA-_path_faithful_s6.zip", "--set", "training.path_accel_feedforward=true")
    assert "path_accel_feedforward" not in asked  # the user's rule is flown, as a step bound is
    trained = told("policies/sacfd_AA-_path_nominal_s0.onnx")
    assert "waypoint_accel_max_mps2 9.8: evaluated with it" in trained
