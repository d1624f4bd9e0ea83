#!/usr/bin/env bash
# Issue 44's weighting table (docs/experiments/oracle-weightings.md): models/segmenter-ce fine-tuned
# on data/pixel-agent (the pixel-pipeline agent's own dataset: its ray angles and its action
# gradients) with a ray loss through the soft Oracle, one run per loss weighting, beside a CE-only
# control on the same frames (pipelines/segmenter_oracle_rays*.toml); each scored on the test
# split through the hard Oracle (evaluate-oracle: ray error per angle; evaluate-perception: mIoU,
# severe-error rate) and driven by the pixel-pipeline agent on dev and val (3-lap cap, --drive-on).
# One process at a time, one thread each.
set -euo pipefail
cd "$(dirname "$0")/.."

racing collect --config pipelines/collect.toml --agent models/pixel-pipeline/agent.zip --out data/pixel-agent
racing train-perception --config pipelines/segmenter_oracle_rays_control.toml --init models/segmenter-ce \
    --data data/pixel-agent --out runs/oracle-rays-control --no-progress
for weighting in uniform heuristic gradient; do
    racing train-perception --config pipelines/segmenter_oracle_rays.toml --weighting "$weighting" \
        --init models/segmenter-ce --data data/pixel-agent --out "runs/oracle-rays-$weighting" --no-progress
done
racing evaluate-perception --perception models/segmenter-ce --data data/pixel-agent --split test --threads 1 \
    --json runs/oracle-rays-baseline/eval_test.json
racing evaluate-oracle --segmenter models/segmenter-ce --data data/pixel-agent --split test --online-tracks '' \
    --threads 1 --json runs/oracle-rays-baseline/oracle_test.json
racing evaluate --driver pixels --perception models/segmenter-ce --tracks split:dev,split:val --episodes 1 --seed 0 \
    --drive-on --workers 1 --json runs/oracle-rays-baseline/drive.json
for weighting in control uniform heuristic gradient; do
    racing evaluate-oracle --segmenter "runs/oracle-rays-$weighting" --data data/pixel-agent --split test \
        --online-tracks '' --threads 1 --json "runs/oracle-rays-$weighting/oracle_test.json"
    racing evaluate --driver pixels --perception "runs/oracle-rays-$weighting" --tracks split:dev,split:val \
        --episodes 1 --seed 0 --drive-on --workers 1 --json "runs/oracle-rays-$weighting/drive.json"
done
