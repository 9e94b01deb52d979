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
