#!/usr/bin/env bash
# Recipe of models/sonar-agent, in two stages:
#   1. train from scratch with rays packed at the front; keep the best on the selection tracks;
#   2. fine-tune that checkpoint with braking-zone starts, keeping every evaluated policy, and
#      ship the one that drives furthest on 25 held-out tracks (the dev track and fresh
#      procedural seeds, none trained on, none a test track);
# then evaluate it on every track.
set -euo pipefail
cd "$(dirname "$0")/.."

racing train-agent --config pipelines/sonar_agent.toml --out runs/sonar-agent
racing train-agent --config pipelines/sonar_agent_finetune.toml --out runs/sonar-agent-finetune \
    --resume runs/sonar-agent/best.zip
selection="meadow$(printf ',procedural:circuit:%d' {1000020..1000035})$(printf ',procedural:technical:%d' {1000040..1000047})"
mkdir -p models/sonar-agent
racing select-agent runs/sonar-agent-finetune/evaluated/*.zip --tracks "$selection" --episodes 1 --max-laps 1 \
    --seed 0 --json models/sonar-agent/selection.json --out models/sonar-agent/agent.zip
racing evaluate --agent models/sonar-agent/agent.zip --tracks all --episodes 5 --seed 0 \
    --json models/sonar-agent/eval.json --plot models/sonar-agent/eval.png
