#!/usr/bin/env bash
# Recipe of models/oracle (the Oracle of issue 33: segmentation -> drivability map -> rays measured on
# it; no weights of its own). Needs pipelines/perception.sh's dataset and SonarNet, and the
# segmentation issue's segmenter (SEGMENTER, models/segmenter-ce by default). Without a segmenter
# everything below still runs on the true segmentation except the `pixels` driver and the
# segmenter rows: drop `--segmenter "$SEGMENTER"`, `--perception "$SEGMENTER"`, `,pixels` and bench-pixels.
set -euo pipefail
cd "$(dirname "$0")/.."
SEGMENTER=${SEGMENTER:-models/segmenter-ce/perception.safetensors}
mkdir -p models/oracle

# The choice of OracleConfig's defaults, re-measured on the dev split (Meadow's frames; never test):
# reduce mode x smoothing at the 0.5 cut, and the cut either side of it
mkdir -p models/oracle/choice_dev
for spec in "threshold 1.0 0.5" "weighted 1.0 0.5" "threshold 0 0.5" "weighted 0 0.5" "threshold 1.0 0.4" "threshold 1.0 0.6"; do
    set -- $spec
    racing evaluate-oracle --data data/perception --split dev --segmenter "$SEGMENTER" --online-tracks '' \
        --mode "$1" --smoothing "$2" --cut "$3" --json "models/oracle/choice_dev/$1_s$2_cut$3.json"
done

# IoU, threshold sweep and the per-angle ray error beside SonarNet on the test frames; the
# out-of-view sources driven 300 steps on each test track
racing evaluate-oracle --data data/perception --split test --segmenter "$SEGMENTER" --online-tracks split:test \
    --online-steps 300 --json models/oracle/eval_test.json --plot models/oracle/eval_test.png
racing plot-oracle --data data/perception --split test --seed 0 --out models/oracle/frame_truth.png
racing plot-oracle --data data/perception --split test --seed 0 --segmenter "$SEGMENTER" \
    --out models/oracle/frame_segmenter.png
# Perception paths compared on one agent and the same seeds: the uniform-ray agent (the one the
# stored dataset's rays and SonarNet are for) on the true sonar, on SonarNet's rays (ray-cnn:
# models/perception-gradient), on the Oracle's rays from the true segmentation (oracle-truth) and
# from the segmenter (pixels with this agent). The shipped pixel pipeline (its own agent on the
# Oracle) is evaluated in models/pixel-pipeline. (drive.json names these rows by the names of its
# day: pixels for the ray CNN, oracle for the segmenter.)
racing evaluate --agent models/sonar-agent-uniform/agent.zip --driver sonar,ray-cnn,oracle-truth,pixels \
    --perception "$SEGMENTER" --tracks split:dev,split:test \
    --episodes 1 --max-laps 1 --seed 0 --json models/oracle/drive.json
# `--driver pixels` as shipped (the pixel-pipeline agent on segmenter-ce) on the dev track
racing evaluate --driver pixels --tracks split:dev --episodes 1 --max-laps 1 --seed 0 \
    --json models/oracle/drive_default_dev.json
# ms per frame of every module at batch 1 and 64, peak memory, and the pipelines' env steps/s, on one core
# (bench.json names them by the names of its day: pixels for ray-cnn, oracle for pixels, oracle_truth)
racing bench-pixels --perception "$SEGMENTER" --json models/oracle/bench.json
