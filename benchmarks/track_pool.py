"""Benchmarks of a pool of generated tracks (issue 36): generating it, reading it back, switching.

    python benchmarks/track_pool.py generate [--styles S,..] [--seeds N] [--against REV]
        per-track time to draw a track (no cache; and by git revision REV's generator, checking
        the two agree), and to get it again from the disk cache, as a new process would
        (``generate_track`` keeps nothing in memory), in a temporary ``RACING_CACHE_DIR``; medians.

    python benchmarks/track_pool.py identity --out FILE [--generator REV] [--part K/N]
        hash the spec of every track of the shipped agent's training pool (seeds 0-299, styles
        technical, circuit, tightening, hairpin) and of the evaluation range (seeds
        1000000-1000539, every style), drawn afresh by the working tree's generator or by that of
        git revision REV; with the time each took. --part K/N does every N-th case from the K-th.

    python benchmarks/track_pool.py compare FILE... --against FILE...
        whether the hashes agree, and the median time per track and style of each side.

    python benchmarks/track_pool.py switch [--tracks N] [--resets R]
        a sonar-only env on a pool of N generated tracks (the training styles in turn, from the
        disk cache): the time of a reset that switches track, of one on a one-track env, and of a
        switch that rebuilds the world as every switch did before (removed, resetSimulation, built
        anew; with today's TrackWorld: the cost of a first visit), all in this one run; then a
        sonar read with all N worlds in the client against one alone.

    python benchmarks/track_pool.py memory [--tracks N,..] [--kept K,..]
        the resident memory of one sonar env after 2N resets on a pool of N generated tracks
        (the training styles in turn, from the disk cache, which a first pass fills: 2N random
        draws meet 86% of the pool), holding at most K worlds (TrackEnvConfig.kept_worlds), each
        case in a fresh process; with the median and mean time of those resets.

Timings on a shared machine are noisy: compare medians and ratios taken in one run.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TRAINING_POOL = [(style, seed) for style in ("technical", "circuit", "tightening", "hairpin") for seed in range(300)]
EVALUATION_RANGE = [(style, seed) for style in ("circuit", "technical", "tightening", "varying", "hairpin",
                                                "blind-hairpin", "flowing") for seed in range(1_000_000, 1_000_540)]


def _ms(seconds: list[float]) -> str:
    return f"{1e3 * statistics.median(seconds):8.2f} ms"


def generate(styles: list[str], seeds: int, revision: str | None) -> None:
    from racing.tracks.generator import generate_track

    before = _generator(revision).generate_track_spec if revision else None
    for style in styles:
        then, cold, first, again = [], [], [], []
        for seed in range(seeds):
            if before is not None:
                start = time.perf_counter()
                reference = before(seed, style=style)
                then.append(time.perf_counter() - start)
            start = time.perf_counter()
            track = generate_track(seed, style=style, cache=False)
            cold.append(time.perf_counter() - start)
            assert before is None or spec_hash(reference) == spec_hash(track.spec), (style, seed)
            start = time.perf_counter()
            generate_track(seed, style=style)
            first.append(time.perf_counter() - start)
            start = time.perf_counter()
            generate_track(seed, style=style)
            again.append(time.perf_counter() - start)
        line = f"{style:14s}"
        if before is not None:
            speedup = statistics.median(then) / statistics.median(cold)
            line += f" at {revision} {_ms(then)}  now {_ms(cold)} ({speedup:.1f}x)"
        else:
            line += f" drawn {_ms(cold)}"
        print(f"{line}   first (draw + write) {_ms(first)}   again, from disk {_ms(again)}", flush=True)


def spec_hash(spec) -> str:
    """SHA-256 of a spec's every field, arrays by dtype, shape and bytes."""
    import numpy as np

    digest = hashlib.sha256(repr((spec.name, spec.split, spec.provenance, spec.smoothing_m)).encode())
    for array in (spec.centerline_m, spec.width_left_m, spec.width_right_m):
        array = np.asarray(array)
        digest.update(repr((array.dtype.str, array.shape)).encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def _generator(revision: str | None):
    """``racing.tracks.generator``, or the generator module of a git revision (against today's geometry)."""
    if revision is None:
        from racing.tracks import generator

        return generator
    source = subprocess.run(["git", "show", f"{revision}:racing/tracks/generator.py"], check=True,
                            capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "generator_at_revision.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("generator_at_revision", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def identity(out: Path, revision: str | None, part: str) -> None:
    k, n = (int(v) for v in part.split("/"))
    generate_track_spec = _generator(revision).generate_track_spec
    results = {}
    for style, seed in (TRAINING_POOL + EVALUATION_RANGE)[k::n]:
        start = time.perf_counter()
        spec = generate_track_spec(seed, style=style)
        results[f"{style}:{seed}"] = [spec_hash(spec), time.perf_counter() - start]
    out.write_text(json.dumps(results))


def compare(files: list[Path], against: list[Path]) -> None:
    sides = [{k: v for f in group for k, v in json.loads(f.read_text()).items()} for group in (files, against)]
    common = sorted(set(sides[0]) & set(sides[1]))
    differ = [key for key in common if sides[0][key][0] != sides[1][key][0]]
    print(f"{len(common)} tracks in both, {len(differ)} differ{': ' + ', '.join(differ[:20]) if differ else ''}")
    for style in sorted({key.rsplit(":", 1)[0] for key in common}):
        keys = [key for key in common if key.rsplit(":", 1)[0] == style]
        times = [statistics.median(side[key][1] for key in keys) for side in sides]
        print(f"{style:14s} {len(keys):4d} tracks   median {1e3 * times[0]:7.1f} ms against {1e3 * times[1]:7.1f} ms"
              f"   ({times[1] / times[0]:.1f}x)")


def switch(n_tracks: int, resets: int) -> None:
    import math

    from racing.envs.track_env import TrackEnv
    from racing.sim.client import direct_client
    from racing.sim.sensors import Sonar
    from racing.sim.world import TrackWorld
    from racing.tracks.catalog import procedural_source

    styles = ("technical", "circuit", "tightening", "hairpin")
    sources = [procedural_source(styles[k % len(styles)], k) for k in range(n_tracks)]
    pool, single = TrackEnv(track=sources), TrackEnv(track=sources[0])
    seeds = iter(range(10**6, 2 * 10**6))

    def visit_all() -> None:  # every track generated (into the disk cache) and its world built
        seen = set()
        while len(seen) < n_tracks:
            pool.reset(seed=next(seeds))
            seen.add(pool._world_key)

    visit_all()

    def timed_resets() -> tuple[list[float], list[float]]:
        switched, stayed = [], []
        for k in range(resets):
            key = pool._world_key
            start = time.perf_counter()
            pool.reset(seed=k)
            if pool._world_key != key:
                switched.append(time.perf_counter() - start)
            start = time.perf_counter()
            single.reset(seed=k)
            stayed.append(time.perf_counter() - start)
        return switched, stayed

    switched, stayed = timed_resets()
    worlds = pool._worlds
    kept = worlds.activate

    def rebuild(key, track, keep=True):
        """A switch as it was before: the old world removed, the simulation reset, the new world built."""
        worlds.active.remove()
        worlds.client.resetSimulation()
        worlds.active = TrackWorld(track, worlds.client, worlds.config, visuals=False)
        return worlds.active

    worlds.activate = rebuild
    rebuilt, _ = timed_resets()
    worlds.activate = kept
    print(f"{n_tracks} tracks, sonar only: a reset that switches track {_ms(switched)} ({len(switched)} resets),"
          f" that stays on it {_ms(stayed)}; a switch that rebuilds the world {_ms(rebuilt)}")

    pool.close()  # a new client, its worlds all built by the kept path
    visit_all()
    track = pool.track
    fresh = TrackWorld(track, direct_client(), pool.config.world, visuals=False)
    sonars = [Sonar(pool._world, pool.ray_angles_deg, pool.config.max_range_m),
              Sonar(fresh, pool.ray_angles_deg, pool.config.max_range_m)]
    times, readings = [[], []], [[], []]
    for i in range(track.n_points):
        x, y = track.xy_m[i] + 2.0 * track.normal[i]
        yaw = math.atan2(track.tangent[i][1], track.tangent[i][0])
        for k in (0, 1) if i % 2 else (1, 0):  # each first in turn: the second read of a pose finds warm caches
            start = time.perf_counter()
            readings[k].append(sonars[k].read(float(x), float(y), yaw))
            times[k].append(time.perf_counter() - start)
    print(f"sonar read with {len(pool._worlds._kept)} worlds in the client {1e6 * statistics.median(times[0]):.1f} us,"
          f" alone {1e6 * statistics.median(times[1]):.1f} us; readings identical: {readings[0] == readings[1]}")


def memory_case(n_tracks: int, kept: int) -> None:
    from racing.envs.track_env import TrackEnv, TrackEnvConfig
    from racing.tracks.catalog import procedural_source

    styles = ("technical", "circuit", "tightening", "hairpin")
    sources = [procedural_source(styles[k % len(styles)], k) for k in range(n_tracks)]
    env = TrackEnv(track=sources, config=TrackEnvConfig(kept_worlds=kept))
    env.reset(seed=0)
    before = _rss_mb()
    seen, times = set(), []
    for seed in range(1, 2 * n_tracks + 1):
        start = time.perf_counter()
        env.reset(seed=seed)
        times.append(time.perf_counter() - start)
        seen.add(env._world_key)
    print(json.dumps({"tracks": n_tracks, "kept_worlds": kept, "rss_before_mb": round(before),
                      "rss_after_mb": round(_rss_mb()), "resets": len(times), "met": len(seen),
                      "reset_median_ms": round(1e3 * statistics.median(times), 2),
                      "reset_mean_ms": round(1e3 * statistics.mean(times), 2)}))


def _rss_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def memory(pools: list[int], kept: list[int]) -> None:
    def case(n: int, k: int) -> dict:
        command = [sys.executable, __file__, "memory-case", str(n), str(k)]
        return json.loads(subprocess.run(command, check=True, capture_output=True, text=True).stdout.splitlines()[-1])

    for n in pools:
        case(n, max(kept))  # fills the disk cache: every pool's tracks generated once
    print(f"{'tracks':>7} {'kept':>5} {'RSS before':>11} {'after':>7} {'resets':>7} {'met':>5} {'reset median':>13} "
          f"{'mean':>9}")
    for n in pools:
        for k in kept:
            r = case(n, k)
            print(f"{n:>7} {k:>5} {r['rss_before_mb']:>8} MB {r['rss_after_mb']:>4} MB {r['resets']:>7} {r['met']:>5} "
                  f"{r['reset_median_ms']:>10.2f} ms {r['reset_mean_ms']:>6.2f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    gen = commands.add_parser("generate")
    gen.add_argument("--styles", default="technical,circuit,tightening,hairpin")
    gen.add_argument("--seeds", type=int, default=8)
    gen.add_argument("--against", default=None, help="a git revision: time its generator too, on the same seeds")
    ident = commands.add_parser("identity")
    ident.add_argument("--out", type=Path, required=True)
    ident.add_argument("--generator", default=None, help="a git revision; the working tree's by default")
    ident.add_argument("--part", default="0/1")
    comp = commands.add_parser("compare")
    comp.add_argument("files", type=Path, nargs="+")
    comp.add_argument("--against", type=Path, nargs="+", required=True)
    sw = commands.add_parser("switch")
    sw.add_argument("--tracks", type=int, default=8)
    sw.add_argument("--resets", type=int, default=200)
    mem = commands.add_parser("memory")
    mem.add_argument("--tracks", default="300,3000")
    mem.add_argument("--kept", default="64,512")
    case = commands.add_parser("memory-case")
    case.add_argument("n_tracks", type=int)
    case.add_argument("kept", type=int)
    args = parser.parse_args()
    if args.command == "memory":
        memory([int(n) for n in args.tracks.split(",")], [int(k) for k in args.kept.split(",")])
    elif args.command == "memory-case":
        memory_case(args.n_tracks, args.kept)
    elif args.command == "generate":
        with tempfile.TemporaryDirectory() as cache:
            os.environ["RACING_CACHE_DIR"] = cache
            generate(args.styles.split(","), args.seeds, args.against)
    elif args.command == "identity":
        identity(args.out, args.generator, args.part)
    elif args.command == "compare":
        compare(args.files, args.against)
    else:
        switch(args.tracks, args.resets)


if __name__ == "__main__":
    main()
