#!/usr/bin/env bash
# Recipe of models/sonar-agent, in two stages:
#   1. train from scratch with rays packed at the front and a mirror-equivariant actor, on a pool
#      of four procedural styles (technical, circuit, tightening, hairpin); keep the best on the
#      training-time eval tracks;
#   2. fine-tune it, with another seed, with braking-zone starts before turns under 25 m, near the
#      fastest speed that can still be saved, one env of eight driving Sweepfield and the 9
#      training circuits (tracks/training-circuits/), keeping every evaluated policy; choose the
#      one from 1.25M steps on that drives furthest on 130 held-out tracks (the 9 val circuits, the
#      dev track and fresh procedural seeds of six styles, none trained on, none a test track);
# then evaluate it on every track.
set -euo pipefail
cd "$(dirname "$0")/.."

selection="meadow$(printf ',procedural:circuit:%d' {1000020..1000035})$(printf ',procedural:technical:%d' {1000040..1000047})"
selection+="$(printf ',procedural:tightening:%d' {1000100..1000123})"
selection+="$(printf ',procedural:varying:%d' {1000200..1000215})"
selection+="$(printf ',procedural:hairpin:%d' {1000220..1000235})"
selection+="$(printf ',procedural:blind-hairpin:%d' {1000500..1000539}),split:val"

racing train-agent --config pipelines/sonar_agent.toml --out runs/sonar-agent
racing train-agent --config pipelines/sonar_agent_stage2.toml --out runs/sonar-agent-stage2 \
    --resume runs/sonar-agent/best.zip
mkdir -p models/sonar-agent
racing select-agent $(printf 'runs/sonar-agent-stage2/evaluated/step-%09d.zip ' $(seq 1250000 125000 2500000)) \
    --tracks "$selection" --episodes 1 --max-laps 1 \
    --seed 0 --json models/sonar-agent/selection.json --out models/sonar-agent/agent.zip
racing evaluate --agent models/sonar-agent/agent.zip --tracks all --episodes 5 --seed 0 \
    --json models/sonar-agent/eval.json --plot models/sonar-agent/eval.png
