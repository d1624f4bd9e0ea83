#!/usr/bin/env bash
# Recipe of models/pixel-pipeline, the shipped pixel pipeline (`racing evaluate --driver pixels`):
# the shipped sonar agent (models/sonar-agent) driving on rays that the Oracle measures on the
# drivability map of the shipped CE segmenter (models/segmenter-ce). It has no weights of its own;
# this recipe makes its two parts if they are missing, chooses it, and evaluates it.
set -euo pipefail
cd "$(dirname "$0")/.."
out=models/pixel-pipeline
mkdir -p "$out"
[ -f models/sonar-agent/agent.zip ] || pipelines/sonar_agent.sh
[ -f models/segmenter-ce/perception.safetensors ] || pipelines/segmenter_ce.sh

# The choice, on the dev track and the 9 val circuits (never a test track): the ray-CNN pipeline
# (the uniform-ray agent on models/perception-gradient) against this one, and the true sonar.
racing evaluate --driver pixels --weighting gradient --tracks meadow,split:val --episodes 1 --max-laps 1 --seed 0 \
    --json "$out/choice_ray_cnn.json"
racing evaluate --driver sonar,pixels --tracks meadow,split:val --episodes 1 --max-laps 1 --seed 0 \
    --json "$out/choice.json"
# The report: dev and test, beside the shipped sonar agent on the same seeds.
racing evaluate --driver sonar,pixels --tracks split:dev,split:test --episodes 2 --max-laps 1 --seed 0 \
    --json "$out/eval.json" --plot "$out/eval.png"
racing telemetry --driver sonar,pixels --tracks meadow --seed 1 --out "$out/telemetry"
# its speed, module by module: pipelines/oracle.sh (racing bench-pixels --json models/oracle/bench.json)
