"""What the evaluation's metrics and ``racing telemetry``'s recording add to an episode (issues 31, 35).

    python benchmarks/evaluation_overhead.py [--tracks T,..] [--repeats N] [--max-laps K]

Drives the shipped sonar agent through episode 0 of ``racing evaluate --seed 0`` on each track,
three ways, alternated within each repeat so that the machine's load falls on all three alike:

- ``bare``: the env made as evaluate makes it, then act and step until the episode ends, nothing
  else (the loop before lap times, the reference lap and the infraction counts);
- ``evaluate``: :func:`racing.evaluation.rollout.run_episode`, with its reference lap computed
  afresh (its per-track cache cleared), as every worker's first episode on a track does;
- ``telemetry``: :func:`racing.evaluation.telemetry.record` and ``save`` of the ``.npz`` (the
  figures are drawn by another step and not counted).

Prints per-track medians and the ratios of the totals. One process, one torch thread.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch

from racing.agents.policy import SonarAgent
from racing.evaluation import telemetry
from racing.evaluation.reference import reference_lap
from racing.evaluation.rollout import EpisodeCap, episode_seed, make_eval_env, run_episode
from racing.shipped import SONAR_AGENT
from racing.tracks.catalog import report_tracks


def bare(agent, track: str, cap: EpisodeCap) -> int:
    env = make_eval_env(agent, track, cap)
    agent.reset()
    observation, info = env.reset(seed=episode_seed(0, 0))
    steps = 0
    while True:
        observation, _, terminated, truncated, info = env.step(agent.act(observation, info))
        steps += 1
        if terminated or truncated:
            break
    env.close()
    return steps


def evaluated(agent, track: str, cap: EpisodeCap) -> int:
    reference_lap.cache_clear()
    env = make_eval_env(agent, track, cap)
    result = run_episode(agent, env, 0, episode_seed(0, 0))
    env.close()
    return result.steps


def recorded(agent, track: str, cap: EpisodeCap, directory: Path) -> int:
    reference_lap.cache_clear()
    recording, result = telemetry.record(agent, "sonar", track, 0, cap)
    telemetry.save(recording, directory / "sonar.npz")
    return result.steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tracks", default=",".join(t.name.lower() for t in report_tracks()))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--max-laps", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(1)
    agent = SonarAgent.load(SONAR_AGENT)
    cap = EpisodeCap(max_laps=args.max_laps)
    tracks = args.tracks.split(",")
    times = {(track, way): [] for track in tracks for way in ("bare", "evaluate", "telemetry")}
    steps = {}
    with tempfile.TemporaryDirectory() as directory:
        for _ in range(args.repeats):
            for track in tracks:
                for way, run in (("bare", lambda: bare(agent, track, cap)),
                                 ("evaluate", lambda: evaluated(agent, track, cap)),
                                 ("telemetry", lambda: recorded(agent, track, cap, Path(directory)))):
                    start = time.perf_counter()
                    steps[track, way] = run()
                    times[track, way].append(time.perf_counter() - start)
    print(f"shipped sonar agent, episode 0 of seed 0, {args.max_laps}-lap cap, median of {args.repeats} runs (s)")
    print(f"{'track':>12} {'steps':>6} {'bare':>7} {'evaluate':>9} {'telemetry':>10}")
    totals = {"bare": 0.0, "evaluate": 0.0, "telemetry": 0.0}
    for track in tracks:
        assert steps[track, "bare"] == steps[track, "evaluate"] == steps[track, "telemetry"], track
        medians = {way: statistics.median(times[track, way]) for way in totals}
        for way, value in medians.items():
            totals[way] += value
        print(f"{track:>12} {steps[track, 'bare']:>6} {medians['bare']:>7.2f} {medians['evaluate']:>9.2f} "
              f"{medians['telemetry']:>10.2f}")
    print(f"{'total':>12} {'':>6} {totals['bare']:>7.2f} {totals['evaluate']:>9.2f} {totals['telemetry']:>10.2f}")
    print(f"metrics: evaluate / bare = {totals['evaluate'] / totals['bare']:.3f}; "
          f"recording: telemetry / evaluate = {totals['telemetry'] / totals['evaluate']:.3f}")


if __name__ == "__main__":
    main()
