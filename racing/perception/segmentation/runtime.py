"""SegNet for driving: one fused ONNX Runtime graph instead of eager torch.

Eager torch runs a SegNet forward as some forty separate kernels, each with Python dispatch
around it; on one core at batch 1 that overhead is a large share of the frame. Here the
batch-norm-folded network (:func:`~racing.perception.sonarnet.model.fused_for_inference`) is
written out node by node as an ONNX graph (convolutions, leaky ReLUs, max pools with their
indices and ``MaxUnpool``, the classifier and a softmax over the classes), and ONNX Runtime
runs it single-threaded, fusing each convolution with its activation. The graph is built in
memory from the weights at load time, so there is no exported file to go stale; a caller may
append nodes to it (:func:`segnet_graph` returns it open) before making a session.

Only what driving needs is exported: the class probabilities. Training, the ray head and the
bottleneck stay in torch.
"""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime
from onnx import TensorProto, helper, numpy_helper
from torch import nn

from racing.perception.segmentation.model import SegNet
from racing.perception.common.encoder import fused_for_inference

OPSET = 17
FRAMES, PROBABILITIES = "frames", "probabilities"


class _Graph:
    """Nodes and weights of a graph being written; each op returns its output's name."""

    def __init__(self) -> None:
        self.nodes: list[onnx.NodeProto] = []
        self.weights: list[onnx.TensorProto] = []
        self._count = 0

    def name(self, stem: str) -> str:
        self._count += 1
        return f"{stem}_{self._count}"

    def op(self, kind: str, inputs: list[str], outputs: int = 1, **attributes) -> list[str]:
        names = [self.name(kind.lower()) for _ in range(outputs)]
        self.nodes.append(helper.make_node(kind, inputs, names, **attributes))
        return names

    def constant(self, value: np.ndarray, stem: str = "w") -> str:
        name = self.name(stem)
        self.weights.append(numpy_helper.from_array(np.ascontiguousarray(value), name))
        return name

    def conv(self, x: str, conv: nn.Conv2d) -> str:
        inputs = [x, self.constant(conv.weight.detach().numpy())]
        if conv.bias is not None:
            inputs.append(self.constant(conv.bias.detach().numpy(), "b"))
        pad = conv.padding[0]
        return self.op("Conv", inputs, kernel_shape=list(conv.kernel_size), pads=[pad] * 4)[0]

    def sequential(self, x: str, block: nn.Sequential) -> str:
        for layer in block:
            if isinstance(layer, nn.Conv2d):
                x = self.conv(x, layer)
            elif isinstance(layer, nn.LeakyReLU):
                x = self.op("LeakyRelu", [x], alpha=float(layer.negative_slope))[0]
            elif not isinstance(layer, nn.Identity):
                raise ValueError(f"cannot export a {type(layer).__name__} (fold batch norms first)")
        return x


def segnet_graph(model: SegNet) -> onnx.GraphProto:
    """The graph of ``model``'s class probabilities: input ``frames`` (N, n_frames, H, W) uint8,
    output ``probabilities`` (N, classes, H, W) float32, as ``softmax(model(frames).logits, 1)``.
    Batch norms are folded first; the model itself is not changed."""
    fused = fused_for_inference(model)
    c = fused.config
    g = _Graph()
    x = g.op("Cast", [FRAMES], to=TensorProto.FLOAT)[0]
    x = g.op("Mul", [x, g.constant(np.array(1.0 / 255.0, np.float32), "scale")])[0]
    indices = []
    for block in fused.encoder:
        x, index = g.op("MaxPool", [g.sequential(x, block)], outputs=2, kernel_shape=[2, 2], strides=[2, 2])
        indices.append(index)
    x = g.sequential(x, fused.bottleneck)
    for block, index in zip(fused.decoder, reversed(indices)):
        x = g.sequential(g.op("MaxUnpool", [x, index], kernel_shape=[2, 2], strides=[2, 2])[0], block)
    logits = g.conv(x, fused.classifier)
    g.nodes.append(helper.make_node("Softmax", [logits], [PROBABILITIES], axis=1))
    side = c.image_px
    return helper.make_graph(
        g.nodes, "segnet", [helper.make_tensor_value_info(FRAMES, TensorProto.UINT8, ["n", c.n_frames, side, side])],
        [helper.make_tensor_value_info(PROBABILITIES, TensorProto.FLOAT, ["n", c.n_classes, side, side])],
        g.weights)


def session(graph: onnx.GraphProto) -> onnxruntime.InferenceSession:
    """An ONNX Runtime session of ``graph`` on one CPU thread, every graph optimisation on (the
    driver's goal is one core; a second thread would only contend with the simulator's)."""
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    onnx.checker.check_model(model)
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = onnxruntime.GraphOptimizationLevel.ORT_ENABLE_ALL
    return onnxruntime.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])


class GraphRuntime:
    """A graph from :func:`segnet_graph` (perhaps extended) on one core: ``runtime(frames)`` for
    uint8 frames (N, n_frames, H, W) as numpy gives the graph's first output as numpy."""

    def __init__(self, graph: onnx.GraphProto) -> None:
        self.output = graph.output[0].name
        self.session = session(graph)

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        return self.session.run([self.output], {FRAMES: np.ascontiguousarray(frames, dtype=np.uint8)})[0]
