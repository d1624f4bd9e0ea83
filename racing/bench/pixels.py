"""``racing bench-pixels``: the pixel drivers of the registry timed on one core, under its names.

``ray-cnn`` (the ray CNN and its agent) and ``pixels`` (the shipped pixel pipeline: segmenter,
Oracle, agent) are timed per frame (batch 1 and 64) and driven; with a JSON path, every module of
both paths is also timed in a fresh process of its own (its peak memory alone), and so is the
``oracle-truth`` diagnostic (the Oracle on the true segmentation, no segmenter).
"""

from __future__ import annotations

import datetime
import json
import platform
from collections.abc import Callable
from pathlib import Path

import torch

from racing.atomic import atomic_write_text
from racing.coupling.bench import (MODULES, MODULES_ARE, PER_STEP_MS, bench_inference, bench_pipeline, module_bench,
                                   module_setup)
from racing.coupling.drivers import DRIVERS, DriverError, DriverOptions, loaded_paths, one_driver
from racing.coupling.oracle_driver import OracleDriver
from racing.perception.common.encoder import fused_for_inference
from racing.perception.evaluate import bench_segmenter
from racing.perception.segmentation.model import load_segmenter
from racing.timing import peak_rss_mb, pinned_to_one_core
from racing.tracks.catalog import resolve_source

TIMED = ("ray-cnn", "pixels")
"""Timed and driven by every run; ``oracle-truth`` is driven with the JSON."""


def _batch_lines(label: str, path: str, bench: Callable, log: Callable[[str], None]) -> None:
    log(f"{label} {path}")
    log(f"{'batch':>6} {'ms/batch':>9} {'ms/frame':>9} {'peak RSS MB':>12}")
    for batch in (1, 64):
        r = bench(batch)
        log(f"{r.batch:>6} {r.ms_per_batch:>9.2f} {r.ms_per_frame:>9.3f} {r.peak_rss_mb:>12.0f}")


def _pipeline_line(name: str, track: str, p, log: Callable[[str], None]) -> None:
    ms = p.per_step_ms
    log(f"{name} pipeline on {track}: {p.steps_per_s:.0f} env steps/s ({p.real_time_factor:.1f}x real time), "
        f"{p.steps} steps, {p.resets} resets; per step ms: camera {ms['camera']:.2f}, "
        f"perception {ms['perception']:.2f}"
        + (f" (segmenter {ms['segmenter']:.2f}, oracle {ms['oracle']:.2f})" if "oracle" in ms else "")
        + f", agent {ms['agent']:.2f}, rest {ms['rest']:.2f}")


def report_pixels(options: DriverOptions, track: str, steps: int, repeats: int, json_path: Path | None = None,
                  log: Callable[[str], None] = print) -> dict:
    """Time the drivers and log the report; with ``json_path`` also every module, written there."""
    before_mb = peak_rss_mb()
    resolve_source(track)
    factories = dict(one_driver(name, options) for name in TIMED + ("oracle-truth",))
    ray_cnn_label, pixels_label, truth_label = factories
    drivers = {label: factories[label]() for label in (ray_cnn_label, pixels_label)}
    pixels = drivers[pixels_label]
    if not (isinstance(pixels, OracleDriver) and pixels.drivability is not None):
        raise DriverError("--perception: bench-pixels times pixels' segmenter path; give a segmenter checkpoint")
    paths = {label: loaded_paths(factory) for label, factory in factories.items()}
    torch.set_num_threads(1)
    with pinned_to_one_core() as core:
        log(f"racing bench-pixels, {datetime.date.today()}, {platform.machine()}, python "
            f"{platform.python_version()}, torch {torch.__version__}, 1 thread pinned to core {core}")
        _batch_lines("ray CNN", paths[ray_cnn_label][-1],
                     lambda b: bench_inference(drivers[ray_cnn_label], b, repeats), log)
        log(f"(peak RSS before loading the models: {before_mb:.0f} MB)")
        segmenter = fused_for_inference(load_segmenter(paths[pixels_label][-1])[0])  # eager; pixels drives its graph
        _batch_lines("segmenter (eager torch)", paths[pixels_label][-1],
                     lambda b: bench_segmenter(segmenter, b, repeats), log)
        timed = {}
        for label, driver in drivers.items():
            timed[label] = bench_pipeline(driver, track, steps)
            _pipeline_line(label, track, timed[label], log)
        report = {}
        if json_path is not None:
            report = _module_report(paths, (ray_cnn_label, pixels_label, truth_label), factories[truth_label],
                                    track, steps, repeats, timed, core, log)
            atomic_write_text(json_path, json.dumps(report, indent=1) + "\n")
            log(f"wrote {json_path}")
    return report


def _module_report(paths: dict, labels: tuple[str, str, str], truth_factory, track: str, steps: int, repeats: int,
                   timed: dict, core, log: Callable[[str], None]) -> dict:
    """Every module alone, the oracle-truth pipeline, and the JSON of it all."""
    ray_cnn_label, pixels_label, truth_label = labels
    agent, segmenter, sonarnet = paths[truth_label][0], paths[pixels_label][-1], paths[ray_cnn_label][-1]
    setup = module_setup(agent, segmenter, sonarnet, track)
    modules = {}
    log(f"{'module':>15} {'ms/frame b1':>12} {'ms/frame b64':>13} {'peak RSS MB':>12} {'base MB':>8}")
    for name in MODULES:
        r = modules[name] = module_bench(name, setup, repeats)
        log(f"{name:>15} {r['ms_batch1']:>12.3f} {r['ms_batch64']:>13.3f} {r['peak_mb']:>12.0f} {r['base_mb']:>8.0f}")
    timed[truth_label] = bench_pipeline(truth_factory(), track, steps)
    _pipeline_line(truth_label, track, timed[truth_label], log)
    return {"date": str(datetime.date.today()), "machine": platform.machine(), "python": platform.python_version(),
            "torch": torch.__version__, "core": core, "torch_threads": 1, "track": track, "steps": steps,
            "agent": agent, "sonarnet": sonarnet, "segmenter": segmenter,
            "peak_mb_is": "the peak resident memory of a fresh process that ran only that module (base_mb: "
                          "that process, imports done, before building it)",
            "modules": modules, "modules_are": MODULES_ARE,
            "pipeline_steps_per_s": {label: p.steps_per_s for label, p in timed.items()},
            "pipelines_are": {label: DRIVERS[label.split(":")[0]].help for label in timed},
            "pipeline_per_step_ms_is": PER_STEP_MS,
            "pipeline_per_step_ms": {label: p.per_step_ms for label, p in timed.items()}}
