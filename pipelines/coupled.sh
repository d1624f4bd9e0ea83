#!/usr/bin/env bash
# Recipe of models/coupled: start from the first sonar agent (models/sonar-agent-v1) and the
# shipped (gradient-weighted) CNN, retrain both from pixels with the hand-off of dL/dŷ
# (10 iterations), ship the pair that scored best on the training-side tracks, and evaluate it
# beside plug and play (the same agent with the shipped CNN) on every track.
set -euo pipefail
cd "$(dirname "$0")/.."

racing train-coupled --agent models/sonar-agent-v1/agent.zip --out runs/coupled --iterations 10 --seed 0 --agent-lr 3e-5 --perception-lr 1e-5
mkdir -p models/coupled
cp runs/coupled/{agent.zip,perception.safetensors,history.json,rollout_distance.png} models/coupled/
racing evaluate --driver sonar,pixels,coupled --agent models/sonar-agent-v1/agent.zip --tracks all --episodes 5 --seed 0 \
    --json models/coupled/eval.json --plot models/coupled/eval.png
