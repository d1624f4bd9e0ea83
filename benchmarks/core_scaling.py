"""How much two busy processes get from a machine's cores (issue 47): the ceiling of any
two-process training loop.

    python benchmarks/core_scaling.py [--rounds R] [--work-s S]

Runs the same CPU-bound work (a Python loop and small numpy matrix products, the mix of an env
step and a policy's forward pass) in one process alone, then in two processes at once, each
pinned to its own core, alternated R times; prints each round's seconds and the median
slowdown of a process when the other core is busy too. A slowdown of 1.0 means two cores give
2x one; on a virtual machine whose two cores share a physical one, or its caches and memory
bandwidth, they give less, and so does every loop split across them.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import time

import numpy as np


def _work(iterations: int, core: int | None, out) -> None:
    if core is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})
    matrix = np.random.default_rng(0).random((64, 64))
    start = time.perf_counter()
    total = 0
    for i in range(iterations):
        total += i * i
        if i % 10_000 == 0:
            for _ in range(20):
                matrix = np.tanh(matrix @ matrix)
    out.put(time.perf_counter() - start)


def _run(iterations: int, cores: list[int]) -> list[float]:
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    processes = [ctx.Process(target=_work, args=(iterations, core, out)) for core in cores]
    for process in processes:
        process.start()
    seconds = [out.get() for _ in processes]
    for process in processes:
        process.join()
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--work-s", type=float, default=1.0, help="about how long one process's work takes alone")
    args = parser.parse_args()
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0, 1]
    if len(cores) < 2:
        parser.exit(2, "core_scaling.py: needs 2 cores, this process may use 1\n")
    probe = 200_000
    iterations = max(probe, int(probe * args.work_s / _run(probe, cores[:1])[0]))
    slowdowns = []
    print(f"cores {cores[0]} and {cores[1]}, {iterations:,} iterations a process")
    for round_ in range(1, args.rounds + 1):
        alone = _run(iterations, cores[:1])[0]
        together = _run(iterations, cores[:2])
        slowdowns.append(statistics.mean(together) / alone)
        print(f"round {round_}: alone {alone:.2f} s, two at once {together[0]:.2f} s and {together[1]:.2f} s, "
              f"slowdown {slowdowns[-1]:.2f}")
    median = statistics.median(slowdowns)
    print(f"median slowdown {median:.2f}: two busy processes do {2 / median:.2f}x the work of one")


if __name__ == "__main__":
    main()
