"""The Oracle's drivability map inside the segmenter's inference graph.

:func:`~racing.perception.oracle.rays.score_maps` (the reduce, then the smoothing) written as
ONNX nodes after a graph's class probabilities, so one ONNX Runtime call goes from frames to
the smoothed drivability map the rays are cast on, with no torch dispatch between the parts.
The torch functions stay the reference (and the differentiable path); a test holds the two
to float rounding.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from racing.perception.oracle.rays import OracleConfig

DRIVABILITY = "drivability"


def with_drivability(graph: onnx.GraphProto, config: OracleConfig, probabilities: str = "probabilities"
                     ) -> onnx.GraphProto:
    """``graph`` with its output ``probabilities`` (N, C, H, W) replaced by ``drivability``
    (N, H, W) float32, ``score_maps(probabilities, config)``."""
    nodes, weights = list(graph.node), list(graph.initializer)

    def constant(name: str, value) -> str:
        weights.append(numpy_helper.from_array(np.asarray(value), name))
        return name

    def node(kind: str, inputs: list[str], output: str, **attributes) -> str:
        nodes.append(helper.make_node(kind, inputs, [output], **attributes))
        return output

    scores = constant("oracle_scores", config.scores.vector().numpy())
    if config.mode == "weighted":
        vector = constant("oracle_score_column", config.scores.vector().numpy()[None, :, None, None])
        reduced = node("ReduceSum", [node("Mul", [probabilities, vector], "oracle_weighted"),
                                     constant("oracle_axis", np.array([1], np.int64))], "oracle_map", keepdims=1)
    else:  # threshold: the winner's score where its probability is at least t (ties to the lower class)
        confidence = node("ReduceMax", [probabilities], "oracle_confidence", axes=[1], keepdims=1)
        winner = node("ArgMax", [probabilities], "oracle_winner", axis=1, keepdims=1)
        sure = node("GreaterOrEqual", [confidence, constant("oracle_t", np.array(config.t, np.float32))], "oracle_sure")
        reduced = node("Where", [sure, node("Gather", [scores, winner], "oracle_winner_score", axis=0),
                                 constant("oracle_zero", np.array(0.0, np.float32))], "oracle_map")
    kernel = config.kernel()
    if kernel is not None:  # replicated borders, then the convolution (conv is a correlation: flip)
        half = kernel.shape[0] // 2
        pads = constant("oracle_pads", np.array([0, 0, half, half, 0, 0, half, half], np.int64))
        padded = node("Pad", [reduced, pads], "oracle_padded", mode="edge")
        weight = constant("oracle_kernel", np.ascontiguousarray(np.flip(kernel.numpy(), (0, 1)))[None, None])
        reduced = node("Conv", [padded, weight], "oracle_smoothed", kernel_shape=list(kernel.shape))
    node("Squeeze", [reduced, constant("oracle_channel", np.array([1], np.int64))], DRIVABILITY)
    source = next(o for o in graph.output if o.name == probabilities)
    n, _, h, w = (d.dim_param or d.dim_value for d in source.type.tensor_type.shape.dim)
    outputs = [o for o in graph.output if o.name != probabilities]
    outputs.append(helper.make_tensor_value_info(DRIVABILITY, TensorProto.FLOAT, [n, h, w]))
    return helper.make_graph(nodes, graph.name, list(graph.input), outputs, weights)
