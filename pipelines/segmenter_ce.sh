#!/usr/bin/env bash
# Recipe of models/segmenter-ce: SegNet (racing/perception/segmentation/model.py) trained with per-pixel
# cross-entropy on the masks of pipelines/perception.sh's dataset (30k/3k/3k frames). For the
# 2 shared CPU cores it was made on, it learns from a seeded random 12,000 of the 30,000 train
# frames, in batches of 16: 3 epochs at a peak learning rate of 1e-3 (runs/segmenter-ce-pretrain,
# the start of all three segmenters), then 3 more CE epochs at 3e-4, the budget the Wasserstein
# segmenters spend on their own loss. Each stage keeps its best-on-dev epoch; reported on the
# whole test split.
set -euo pipefail
cd "$(dirname "$0")/.."

# the dataset of pipelines/perception.sh (resumed, so a no-op once it is complete)
racing collect --config pipelines/collect.toml --agent models/sonar-agent-uniform/agent.zip --out data/perception
racing train-perception --config pipelines/segmenter_ce_pretrain.toml --data data/perception \
    --out runs/segmenter-ce-pretrain
racing train-perception --config pipelines/segmenter_ce.toml --init runs/segmenter-ce-pretrain/perception.safetensors \
    --data data/perception --out runs/segmenter-ce
mkdir -p models/segmenter-ce
cp runs/segmenter-ce/{perception.safetensors,metrics.json,history.json,loss_curves.png} models/segmenter-ce/
cp runs/segmenter-ce-pretrain/history.json models/segmenter-ce/history_pretrain.json
racing evaluate-perception --perception models/segmenter-ce/perception.safetensors --data data/perception \
    --split test --json models/segmenter-ce/eval_test.json --plot models/segmenter-ce/confusion.png \
    --sample models/segmenter-ce/sample.png --seed 0
# driving on it: the shipped pixel pipeline's agent on the Oracle's rays from this map, dev and val
racing evaluate --driver pixels --perception models/segmenter-ce/perception.safetensors \
    --tracks split:dev,split:val --episodes 1 --max-laps 1 --seed 0 --json models/segmenter-ce/drive_val.json
