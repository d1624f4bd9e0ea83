#!/usr/bin/env bash
# Recipe of models/perception-{uniform,heuristic,gradient}: collect the paper's 30k/3k/3k frames
# with models/sonar-agent-uniform as teacher (its uniform rays, the pixel pipeline's agent; train
# frames also from 150 procedural tracks, 50 of each style), train one CNN per loss weighting,
# ship each with its figures, and evaluate the pixel pipeline (that agent on the CNN's rays) side by side with the true sonar on every track.
set -euo pipefail
cd "$(dirname "$0")/.."

racing collect --config pipelines/collect.toml --agent models/sonar-agent-uniform/agent.zip --out data/perception
racing plot-weightings --data data/perception --out models/perception-gradient/weightings.png
for weighting in uniform heuristic gradient; do
    racing train-perception --config "pipelines/perception_$weighting.toml" --data data/perception \
        --out "runs/perception-$weighting"
    mkdir -p "models/perception-$weighting"
    cp runs/perception-"$weighting"/{perception.safetensors,metrics.json,history.json,loss_curves.png,sample.png,ray_error.png} \
        "models/perception-$weighting/"
done
racing evaluate --driver sonar,ray-cnn --weighting all --agent models/sonar-agent-uniform/agent.zip --tracks all --episodes 5 --seed 0 \
    --json models/perception-gradient/eval.json --plot models/perception-gradient/eval.png
