"""What heights do to the Oracle's flat-ground inverse perspective mapping: its rays on the true
segmentation against the true sonar, driven on the seed paper's TORCS tracks and on flattened
copies of them (the same plan, no heights or banking; Wheel 2 crosses itself, so it has none).

    python benchmarks/oracle_heights.py [--steps 1500] [--json out.json]

A centre-line driver at 15 m/s drives each track from its start; every ``--every`` steps the
camera's true mask is cast by the Oracle's ray caster (the pixel pipeline's camera and the
shipped Oracle config) and compared, ray by ray, with the sonar's reading, over the rays the
camera resolves (an edge in view). Prints the median and 90th-percentile error in metres, and
the share of those rays off by more than 5 m.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from racing.agents.policy import SonarAgent
from racing.coupling.pixel_driver import RAY_CNN_AGENT
from racing.envs.scripted import centre_line_action
from racing.envs.track_env import TrackEnv, TrackEnvConfig
from racing.perception.oracle.ipm import RayCaster
from racing.perception.oracle.rays import OracleConfig, truth_maps
from racing.sim.sensors import ray_angles
from racing.tracks.catalog import TRACKS_DIR, resolve_track
from racing.tracks.io import write_track_spec

TRACKS = ("g-track-1", "e-track-4", "g-track-2", "wheel-2")


def ray_errors(source: str, steps: int, every: int, camera, angles) -> np.ndarray:
    config = OracleConfig()
    caster = RayCaster(camera, angles, 200.0, config.rays)
    env = TrackEnv(track=source, observation="both", config=replace(TrackEnvConfig(), camera=camera),
                   ray_angles=tuple(angles))
    _, info = env.reset(seed=0)
    errors = []
    for k in range(steps):
        observation, _, terminated, truncated, info = env.step(centre_line_action(info, 15.0))
        if k % every == 0:
            cast = caster.cast(truth_maps(info["segmentation"][None], config))
            edge = ~cast.clear[0] & ~cast.open[0]
            true_m = observation["sonar"][: len(angles)] * 200.0
            errors.extend(np.abs(cast.range_m[0] - true_m)[edge])
        if terminated or truncated:
            break
    env.close()
    return np.asarray(errors)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--every", type=int, default=5)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    env_config = SonarAgent.load(RAY_CNN_AGENT).env_config
    camera, angles = env_config.camera, ray_angles(env_config.ray_angles)
    report = {}
    with tempfile.TemporaryDirectory() as scratch:
        for name in TRACKS:
            track = resolve_track(TRACKS_DIR / "torcs" / f"{name}.json")
            sources = {"elevated": str(TRACKS_DIR / "torcs" / f"{name}.json")}
            if name != "wheel-2":
                flat = Path(scratch) / f"{name}-flat.json"
                write_track_spec(replace(track.spec, z_m=None, bank_deg=None), flat)
                sources["flattened"] = str(flat)
            for kind, source in sources.items():
                e = ray_errors(source, args.steps, args.every, camera, angles)
                row = {"rays": int(len(e)), "median_m": float(np.median(e)), "p90_m": float(np.percentile(e, 90)),
                       "over_5m": float(np.mean(e > 5.0))}
                report[f"{track.name} ({kind})"] = row
                print(f"{track.name:22s} {kind:9s} rays {row['rays']:6d}  median {row['median_m']:5.2f} m  "
                      f"p90 {row['p90_m']:6.2f} m  >5 m {row['over_5m']:.1%}", flush=True)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
