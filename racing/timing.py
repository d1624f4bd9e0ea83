"""Timing helpers the benches share: a method wrapper that adds up its wall time, a forward-pass
timer, the process's peak memory, and running on one core. Ground floor: every bench, from the
env's to the CNNs', imports them from here."""

from __future__ import annotations

import os
import resource
import statistics
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path


class Timed:
    """Wraps a bound method and adds its wall time to a counter."""

    def __init__(self, method, totals: dict, key: str) -> None:
        self.method, self.totals, self.key = method, totals, key

    def __call__(self, *args, **kwargs):
        start = time.perf_counter()
        try:
            return self.method(*args, **kwargs)
        finally:
            self.totals[self.key] += time.perf_counter() - start


@contextmanager
def pinned_to_one_core():
    """Run the block on one core (where the OS allows), then restore the affinity; yields the core."""
    if not hasattr(os, "sched_setaffinity"):
        yield None
        return
    before = os.sched_getaffinity(0)
    core = min(before)
    os.sched_setaffinity(0, {core})
    try:
        yield core
    finally:
        os.sched_setaffinity(0, before)


def peak_rss_mb() -> float:
    """The process's peak resident memory so far."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def process_peak_rss_mb(pid: int) -> float:
    """The peak resident memory of a running process (Linux's ``VmHWM``), such as a vector env's
    worker: a forkserver's child is not this process's, so ``RUSAGE_CHILDREN`` never counts it."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    raise ValueError(f"/proc/{pid}/status has no VmHWM line")


@dataclass(frozen=True)
class ForwardBench:
    batch: int
    ms_per_batch: float
    ms_per_frame: float
    peak_rss_mb: float  # the process's peak resident memory after this batch size ran


def bench_forward(forward: Callable, batch: int, repeats: int, seed: int = 0) -> ForwardBench:
    """Median time of ``repeats`` calls of ``forward`` on one batch of random 3×64×64 uint8 frame
    stacks, no gradients, after 10 to warm up the allocator and kernels."""
    import numpy as np
    import torch

    frames = torch.from_numpy(np.random.default_rng(seed).integers(0, 256, (batch, 3, 64, 64), dtype=np.uint8))
    times = []
    with torch.no_grad():
        for _ in range(10):
            forward(frames)
        for _ in range(repeats):
            start = time.perf_counter()
            forward(frames)
            times.append(time.perf_counter() - start)
    median = statistics.median(times)
    return ForwardBench(batch, median * 1e3, median * 1e3 / batch, peak_rss_mb())
