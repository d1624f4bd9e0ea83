#!/usr/bin/env bash
# Recipe of models/segmenter-wasserstein: the CE pre-training of pipelines/segmenter_ce.sh fine-tuned with the closed-form
# Wasserstein loss under the hand-set asymmetric ground matrix pipelines/ground_matrix.toml (the
# paper pre-trains with CE, then trains with the Wasserstein loss). Same 12,000-frame train
# subset (same seed) and batches of 16 as the CE model, 3 epochs at a peak learning rate of 3e-4; choose on dev,
# report on the whole test split.
set -euo pipefail
cd "$(dirname "$0")/.."

[ -f runs/segmenter-ce-pretrain/perception.safetensors ] || pipelines/segmenter_ce.sh
racing train-perception --config pipelines/segmenter_wasserstein.toml --ground-matrix pipelines/ground_matrix.toml \
    --init runs/segmenter-ce-pretrain/perception.safetensors --data data/perception --out runs/segmenter-wasserstein
mkdir -p models/segmenter-wasserstein
cp runs/segmenter-wasserstein/{perception.safetensors,metrics.json,history.json,loss_curves.png} \
    models/segmenter-wasserstein/
cp pipelines/ground_matrix.toml models/segmenter-wasserstein/  # D ships with the model (also in the checkpoint header)
racing evaluate-perception --perception models/segmenter-wasserstein/perception.safetensors --data data/perception \
    --split test --json models/segmenter-wasserstein/eval_test.json --plot models/segmenter-wasserstein/confusion.png \
    --sample models/segmenter-wasserstein/sample.png --seed 0
# driving on it: the shipped pixel pipeline's agent on the Oracle's rays from this map, dev and val
racing evaluate --driver pixels --perception models/segmenter-wasserstein/perception.safetensors \
    --tracks split:dev,split:val --episodes 1 --max-laps 1 --seed 0 --json models/segmenter-wasserstein/drive_val.json
