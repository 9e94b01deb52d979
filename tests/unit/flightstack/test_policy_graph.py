"""The policy loader's graph check on small graphs built here (onnx helper), with the bundled
policy's metadata: a graph of the wrong shape is refused with its real dimensions."""

from __future__ import annotations

from pathlib import Path

import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper  # noqa: E402

from flightstack.core.errors import PolicyError  # noqa: E402
from flightstack.planning.policy import load_policy  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]
BUNDLED = sorted((ROOT / "policies").glob("*.onnx"))

pytestmark = pytest.mark.skipif(not BUNDLED, reason="no bundled policy in policies/ (its metadata is borrowed)")


def _graph(waypoint_dims, action_dims=("batch", 3)) -> onnx.ModelProto:
    """observation [batch, 5] -> waypoint_m and action of the declared dimensions. A symbolic
    output comes from a Reshape to the input's own dimensions swapped, so onnxruntime cannot
    infer a number for it and reports the graph's symbols."""
    x = helper.make_tensor_value_info("observation", TensorProto.FLOAT, ["batch", 5])
    outs = [helper.make_tensor_value_info("waypoint_m", TensorProto.FLOAT, list(waypoint_dims)),
            helper.make_tensor_value_info("action", TensorProto.FLOAT, list(action_dims))]
    idx = helper.make_tensor("idx", TensorProto.INT64, [2], [1, 0])
    w = helper.make_tensor("w", TensorProto.FLOAT, [5, 3], [0.0] * 15)
    nodes = [helper.make_node("Shape", ["observation"], ["shape"]),
             helper.make_node("Gather", ["shape", "idx"], ["swapped"]),
             helper.make_node("Reshape", ["observation", "swapped"], ["waypoint_m"]),
             helper.make_node("MatMul", ["observation", "w"], ["action"])]
    g = helper.make_graph(nodes, "g", [x], outs, [idx, w])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 18)])
    m.ir_version = 8
    for e in onnx.load(BUNDLED[0]).metadata_props:
        m.metadata_props.add(key=e.key, value=e.value)
    return m


def test_symbolic_output_dimensions_are_named_by_their_symbols(tmp_path):
    p = tmp_path / "nm.onnx"
    onnx.save(_graph(["N", "M"]), p)
    with pytest.raises(PolicyError) as ei:
        load_policy(p)
    msg = str(ei.value)
    assert "graph output 'waypoint_m' is tensor(float) ['N', 'M']: the flight stack reads float32 [batch, 3]" in msg
    assert "expected tensor(float) of 2 dimensions: the batch (any size) and 3" in msg
    assert "'batch'" not in msg


def test_an_unnamed_unknown_dimension_is_a_question_mark(tmp_path):
    p = tmp_path / "unknown.onnx"
    onnx.save(_graph(["N", None]), p)
    with pytest.raises(PolicyError, match=r"graph output 'waypoint_m' is tensor\(float\) \['N', '\?'\]"):
        load_policy(p)
