#!/usr/bin/env bash
# Recipe of models/coupled: start from models/sonar-agent-uniform (the pixel pipeline's agent) and
# the shipped gradient-weighted CNN, retrain both from pixels with the hand-off of dL/dŷ (10
# iterations of 8 envs x 1,024 steps), ship the pair that scored best on training-side tracks (Sweepfield and held-out
# procedural tracks on which plug and play falls short of the true sonar), and evaluate it on
# every track with the seeds of the plug-and-play evaluation in models/perception-gradient/eval.json.
set -euo pipefail
cd "$(dirname "$0")/.."

racing train-coupled --config pipelines/coupled.toml --agent models/sonar-agent-uniform/agent.zip --out runs/coupled
mkdir -p models/coupled
cp runs/coupled/{agent.zip,perception.safetensors,history.json,rollout_distance.png} models/coupled/
racing evaluate --driver coupled --tracks all --episodes 5 --seed 0 --json models/coupled/eval.json \
    --plot models/coupled/eval.png
