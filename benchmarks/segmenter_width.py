"""How much of the pixel pipeline's step a narrower segmenter would save (issues 30 and 33).

    python benchmarks/segmenter_width.py [--repeats N]

Times SegNet's forward pass at batch 1 on one thread pinned to one core, for the shipped width
and narrower ones (random weights: the time does not depend on them), in this one run: eager
torch with batch norm folded into the convolutions (``fused_for_inference``; medians of
``bench_segmenter``, the forward pass and the argmax mask, as ``racing bench-pixels`` times it)
and the fused ONNX Runtime graph the driver runs (frames to probabilities, medians too).
Set the result beside ``racing bench-pixels``'s per-step split to see what the whole step would
cost with each width.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from racing.timing import pinned_to_one_core
from racing.perception.evaluate import bench_segmenter
from racing.perception.common.encoder import fused_for_inference
from racing.perception.segmentation.model import SegNet, SegNetConfig
from racing.perception.segmentation.runtime import GraphRuntime, segnet_graph

WIDTHS = (  # (encoder channels, bottleneck channels): the shipped width first
    ((16, 32, 64, 128), 256),
    ((8, 16, 32, 64), 128),
    ((4, 8, 16, 32), 64),
    ((2, 4, 8, 16), 32),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=300)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    print(f"{'encoder channels':>18} {'bottleneck':>10} {'parameters':>10} {'eager ms':>9} {'vs shipped':>10} "
          f"{'graph ms':>9} {'vs shipped':>10}")
    shipped = None
    frame = np.random.default_rng(0).integers(0, 256, (1, 3, 64, 64), dtype=np.uint8)
    with pinned_to_one_core():
        for encoder, bottleneck in WIDTHS:
            model = SegNet(SegNetConfig(encoder_channels=encoder, bottleneck_channels=bottleneck)).eval()
            parameters = sum(p.numel() for p in model.parameters())
            eager_ms = bench_segmenter(fused_for_inference(model), 1, args.repeats).ms_per_frame
            runtime = GraphRuntime(segnet_graph(model))
            for _ in range(10):
                runtime(frame)
            times = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                runtime(frame)
                times.append(time.perf_counter() - start)
            graph_ms = statistics.median(times) * 1e3
            shipped = shipped or (eager_ms, graph_ms)
            print(f"{str(encoder):>18} {bottleneck:>10} {parameters:>10,} {eager_ms:>9.2f} {eager_ms / shipped[0]:>9.2f}x "
                  f"{graph_ms:>9.2f} {graph_ms / shipped[1]:>9.2f}x")


if __name__ == "__main__":
    main()
