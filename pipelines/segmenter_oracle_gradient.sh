#!/usr/bin/env bash
# Recipe of models/segmenter-oracle-gradient: models/segmenter-ce fine-tuned on data/pixel-agent with
# its cross-entropy plus 10 × the gradient-weighted L2 of the soft Oracle's rays
# (pipelines/segmenter_oracle_rays.toml; docs/experiments/oracle-weightings.md), scored on test
# through the hard Oracle and driven by the pixel-pipeline agent on dev and val.
set -euo pipefail
cd "$(dirname "$0")/.."

racing collect --config pipelines/collect.toml --agent models/pixel-pipeline/agent.zip --out data/pixel-agent
racing train-perception --config pipelines/segmenter_oracle_rays.toml --weighting gradient --init models/segmenter-ce \
    --data data/pixel-agent --out runs/oracle-rays-gradient --no-progress
mkdir -p models/segmenter-oracle-gradient
cp runs/oracle-rays-gradient/{perception.safetensors,metrics.json,history.json,loss_curves.png,confusion.png,sample.png} \
    models/segmenter-oracle-gradient/
racing evaluate-oracle --segmenter models/segmenter-oracle-gradient --data data/pixel-agent --split test \
    --online-tracks '' --threads 1 --json models/segmenter-oracle-gradient/oracle_test.json
racing evaluate --driver pixels --perception models/segmenter-oracle-gradient --tracks split:dev,split:val \
    --episodes 1 --seed 0 --drive-on --workers 1 --json models/segmenter-oracle-gradient/drive_val.json
