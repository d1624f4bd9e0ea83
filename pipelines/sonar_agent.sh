#!/usr/bin/env bash
# Recipe of models/sonar-agent, in three stages:
#   1. train from scratch with rays packed at the front; keep the best on the selection tracks;
#   2. fine-tune it with braking-zone starts before turns under 25 m, keeping every evaluated
#      policy, and choose the one that drives furthest on 25 held-out tracks (the dev track and
#      fresh procedural seeds, none trained on, none a test track);
#   3. fine-tune that one with more starts before the tightest turns (under 12 m) at a low
#      learning rate, and choose again on the same tracks;
# then evaluate it on every track.
set -euo pipefail
cd "$(dirname "$0")/.."

selection="meadow$(printf ',procedural:circuit:%d' {1000020..1000035})$(printf ',procedural:technical:%d' {1000040..1000047})"
choose() {  # choose STAGE_DIR OUT.zip SCORES.json
    racing select-agent "$1"/evaluated/*.zip --tracks "$selection" --episodes 1 --max-laps 1 --seed 0 \
        --json "$3" --out "$2"
}

racing train-agent --config pipelines/sonar_agent.toml --out runs/sonar-agent
racing train-agent --config pipelines/sonar_agent_stage2.toml --out runs/sonar-agent-stage2 \
    --resume runs/sonar-agent/best.zip
choose runs/sonar-agent-stage2 runs/sonar-agent-stage2/selected.zip runs/sonar-agent-stage2/selection.json
racing train-agent --config pipelines/sonar_agent_stage3.toml --out runs/sonar-agent-stage3 \
    --resume runs/sonar-agent-stage2/selected.zip
mkdir -p models/sonar-agent
cp runs/sonar-agent-stage2/selection.json models/sonar-agent/selection-stage2.json
choose runs/sonar-agent-stage3 models/sonar-agent/agent.zip models/sonar-agent/selection.json
racing evaluate --agent models/sonar-agent/agent.zip --tracks all --episodes 5 --seed 0 \
    --json models/sonar-agent/eval.json --plot models/sonar-agent/eval.png
