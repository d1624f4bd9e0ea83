"""What one segmenter call over a group of envs saves against one call per env (issue 43's "batch across envs").

    python benchmarks/drivability_batch.py [--rounds N] [--frames N]

Times the driver's fused graph (the shipped segmenter with the Oracle's reduce and smoothing,
frames to drivability maps, one thread pinned to one core) on the same frames at batch 1, 4
(one process's envs in ``pipelines/pixel_agent_loop.toml``) and 8 (all of them in one process),
the batch sizes alternated in each round; prints each batch size's median over the rounds, in
ms a frame. ``--sonar-source pixels`` runs the graph once a step over each process's envs
(``racing.coupling.oracle_vec``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from racing.coupling.oracle_vec import segmenter_drivability
from racing.shipped import SEGMENTER
from racing.timing import pinned_to_one_core

BATCHES = (1, 4, 8)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--frames", type=int, default=160, help="Frames a batch size maps each round.")
    args = parser.parse_args()
    frames = np.random.default_rng(0).integers(0, 256, (max(BATCHES), 3, 64, 64), dtype=np.uint8)
    with pinned_to_one_core():
        graph = segmenter_drivability(SEGMENTER)
        graph(frames)  # the session's first run allocates
        times = {batch: [] for batch in BATCHES}
        for _ in range(args.rounds):
            for batch in BATCHES:
                calls = args.frames // batch
                start = time.perf_counter()
                for _ in range(calls):
                    graph(frames[:batch])
                times[batch].append((time.perf_counter() - start) / (calls * batch) * 1000.0)
    for batch in BATCHES:
        print(f"batch {batch}: {statistics.median(times[batch]):.2f} ms a frame "
              f"(rounds: {', '.join(f'{t:.2f}' for t in times[batch])})")


if __name__ == "__main__":
    main()
