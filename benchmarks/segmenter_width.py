"""How much of the pixel pipeline's step a narrower segmenter would save (issues 30 and 33).

    python benchmarks/segmenter_width.py [--repeats N]

Times SegNet's forward pass at batch 1, batch norm folded into the convolutions as the drivers
run it (``fused_for_inference``), on one thread pinned to one core, for the shipped width and
narrower ones (random weights: the time does not depend on them), in this one run; medians of
``bench_segmenter`` (the forward pass and the argmax mask, as ``racing bench-pixels`` times it).
Set the result beside ``racing bench-pixels``'s per-step split to see what the whole step would
cost with each width.
"""

from __future__ import annotations

import argparse

import torch

from racing.timing import pinned_to_one_core
from racing.perception.evaluate import bench_segmenter
from racing.perception.common.encoder import fused_for_inference
from racing.perception.segmentation.model import SegNet, SegNetConfig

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
    print(f"{'encoder channels':>18} {'bottleneck':>10} {'parameters':>10} {'ms, batch 1':>11} {'vs shipped':>10}")
    shipped_ms = None
    with pinned_to_one_core():
        for encoder, bottleneck in WIDTHS:
            model = SegNet(SegNetConfig(encoder_channels=encoder, bottleneck_channels=bottleneck))
            parameters = sum(p.numel() for p in model.parameters())
            ms = bench_segmenter(fused_for_inference(model.eval()), 1, args.repeats).ms_per_frame
            shipped_ms = shipped_ms or ms
            print(f"{str(encoder):>18} {bottleneck:>10} {parameters:>10,} {ms:>11.2f} {ms / shipped_ms:>9.2f}x")


if __name__ == "__main__":
    main()
