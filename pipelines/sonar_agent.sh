#!/usr/bin/env bash
# Recipe of models/sonar-agent: train on the train track and the procedural pool with rays packed
# at the front, ship the checkpoint chosen on the selection tracks (the dev track and held-out
# procedural tracks), evaluate it on every track.
set -euo pipefail
cd "$(dirname "$0")/.."

racing train-agent --config pipelines/sonar_agent.toml --out runs/sonar-agent
mkdir -p models/sonar-agent
cp runs/sonar-agent/best.zip models/sonar-agent/agent.zip
racing evaluate --agent models/sonar-agent/agent.zip --tracks all --episodes 5 --seed 0 \
    --json models/sonar-agent/eval.json --plot models/sonar-agent/eval.png
