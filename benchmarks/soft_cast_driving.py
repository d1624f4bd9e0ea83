"""The shipped pixel pipeline driven on the soft cast at a given temperature: Meadow and the val
circuits, one episode, one lap, seed 0, as the pixel card's choice (docs/experiments/soft-oracle.md).

    python benchmarks/soft_cast_driving.py --temperature 0.02
"""

import argparse
from functools import partial

import torch

from racing.coupling.oracle_driver import OracleDriver
from racing.evaluation.rollout import EpisodeCap, evaluate
from racing.perception.oracle.ipm import RayCastConfig
from racing.perception.oracle.rays import OracleConfig
from racing.shipped import PIXEL_PIPELINE_AGENT, SEGMENTER
from racing.tracks.catalog import parse_tracks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--temperature", type=float, default=RayCastConfig.soft_temperature)
    parser.add_argument("--tracks", default="meadow,split:val")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = OracleConfig(ray_cast="soft", rays=RayCastConfig(soft_temperature=args.temperature))
    make = partial(OracleDriver.load, PIXEL_PIPELINE_AGENT, SEGMENTER, config)
    for result in evaluate(make, parse_tracks(args.tracks), 1, 0, EpisodeCap(max_laps=1), workers=1, progress=False):
        print(f"{result.track:14s} {result.distance_m:7.0f} m  laps {result.laps}  {result.end}")


if __name__ == "__main__":
    main()
