#!/usr/bin/env bash
# Recipe of models/segmenter-wasserstein-learned: the CE pre-training of pipelines/segmenter_ce.sh fine-tuned with the
# Wasserstein loss under a ground matrix D learned as in the paper's §3.2, from 1 - I: 3 rounds,
# each (B) D from the l1 distances of the class centres of the normalised last-layer activations,
# blended with the current D (kappa 10, 5, 0), then (A) 2,000 steps of an A2C driver on the
# segmenter's bottleneck (training the shared encoder at 0.1 of its learning rate) and one
# segmenter epoch under D. Same 12,000-frame train subset and 3 segmenter epochs at 3e-4 as
# models/segmenter-wasserstein, so the two differ only in D. pipelines/ground_matrix.toml is only
# drawn beside the learned D (ground_matrix.png).
set -euo pipefail
cd "$(dirname "$0")/.."

[ -f runs/segmenter-ce-pretrain/perception.safetensors ] || pipelines/segmenter_ce.sh
racing train-perception --config pipelines/segmenter_wasserstein_learned.toml \
    --ground-matrix pipelines/ground_matrix.toml --init runs/segmenter-ce-pretrain/perception.safetensors \
    --data data/perception --out runs/segmenter-wasserstein-learned
mkdir -p models/segmenter-wasserstein-learned
cp runs/segmenter-wasserstein-learned/{perception.safetensors,metrics.json,history.json,loss_curves.png,ground_rounds.json,ground_matrix.png} \
    models/segmenter-wasserstein-learned/
racing evaluate-perception --perception models/segmenter-wasserstein-learned/perception.safetensors \
    --data data/perception --split test --json models/segmenter-wasserstein-learned/eval_test.json \
    --plot models/segmenter-wasserstein-learned/confusion.png --sample models/segmenter-wasserstein-learned/sample.png --seed 0
# driving on it: the shipped pixel pipeline's agent on the Oracle's rays from this map, dev and val
racing evaluate --driver pixels --perception models/segmenter-wasserstein-learned/perception.safetensors \
    --tracks split:dev,split:val --episodes 1 --max-laps 1 --seed 0 --json models/segmenter-wasserstein-learned/drive_val.json
