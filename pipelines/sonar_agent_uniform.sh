#!/usr/bin/env bash
# Recipe of models/sonar-agent-uniform: train on the train track and the procedural pool, ship the
# checkpoint chosen on the dev track (and held-out procedural tracks), evaluate it on every track.
set -euo pipefail
cd "$(dirname "$0")/.."

racing train-agent --config pipelines/sonar_agent_uniform.toml --out runs/sonar-agent-uniform
mkdir -p models/sonar-agent-uniform
cp runs/sonar-agent-uniform/best.zip models/sonar-agent-uniform/agent.zip
racing evaluate --agent models/sonar-agent-uniform/agent.zip --tracks all --episodes 5 --seed 0 \
    --json models/sonar-agent-uniform/eval.json --plot models/sonar-agent-uniform/eval.png
