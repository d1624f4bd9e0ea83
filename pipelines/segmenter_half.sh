#!/usr/bin/env bash
# Recipe of models/segmenter-half: models/segmenter-ce's recipe (pipelines/segmenter_ce.sh) at half
# its width (encoder 8, 16, 32, 64, bottleneck 128; 243,710 parameters against 972,406), for a
# segmenter the pixel pipeline runs in less than half the time. The same data and frame budget: a
# seeded random 12,000 of the 30,000 train frames, batches of 16, 3 epochs at a peak learning rate
# of 1e-3, then 3 more at 3e-4, each stage keeping its best-on-dev epoch; one torch thread.
# Reported on the whole test split, driven on dev and val (never chosen on test).
set -euo pipefail
cd "$(dirname "$0")/.."

# the dataset of pipelines/perception.sh (resumed, so a no-op once it is complete)
racing collect --config pipelines/collect.toml --agent models/sonar-agent-uniform/agent.zip --out data/perception
racing train-perception --config pipelines/segmenter_half_pretrain.toml --data data/perception \
    --out runs/segmenter-half-pretrain
racing train-perception --config pipelines/segmenter_half.toml --init runs/segmenter-half-pretrain/perception.safetensors \
    --data data/perception --out runs/segmenter-half
out=models/segmenter-half
mkdir -p "$out"
cp runs/segmenter-half/{perception.safetensors,metrics.json,history.json,loss_curves.png} "$out/"
cp runs/segmenter-half-pretrain/history.json "$out/history_pretrain.json"
racing evaluate-perception --perception "$out/perception.safetensors" --data data/perception \
    --split test --json "$out/eval_test.json" --plot "$out/confusion.png" --sample "$out/sample.png" --seed 0
racing evaluate-oracle --segmenter "$out" --data data/perception --split test --threads 1 --json "$out/oracle_test.json"
# driving on it: the shipped pixel pipeline's agent on the Oracle's rays from this map, dev and val,
# evaluate's 3-lap cap, beside models/segmenter-ce on the same seeds
racing evaluate --driver pixels --perception "$out" --tracks split:dev,split:val --episodes 1 --seed 0 \
    --json "$out/drive_val.json"
racing evaluate --driver pixels --perception models/segmenter-ce --tracks split:dev,split:val --episodes 1 --seed 0 \
    --json "$out/drive_val_segmenter_ce.json"
# speed: the pixel pipeline on it, one core
racing bench-pixels --perception "$out" --steps 3000 --repeats 200
