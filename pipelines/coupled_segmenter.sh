#!/usr/bin/env bash
# Recipe of models/coupled-segmenter: the shipped pixel pipeline's agent and segmenter
# (models/pixel-pipeline/agent.zip, models/segmenter-ce) retrained together from pixels, the
# agent's dL/dŷ reaching the segmenter through the soft Oracle (pipelines/coupled_segmenter.toml:
# 4 iterations of 8 envs x 512 steps). The pair shipped is the last iteration (a rule fixed before
# any evaluation: the recipe's own best-on-training-tracks pick was iteration 0, the unchanged
# start, as those tracks are all lapped). It is scored on dev and val (the choice against plug and
# play) and on five held-out tracks where plug and play leaves the road, 3-lap cap, --drive-on.
set -euo pipefail
cd "$(dirname "$0")/.."
out=models/coupled-segmenter
racing train-coupled --config pipelines/coupled_segmenter.toml --perception models/segmenter-ce --out runs/coupled-segmenter
mkdir -p "$out"
cp runs/coupled-segmenter/last/{agent.zip,perception.safetensors} runs/coupled-segmenter/{history.json,rollout_distance.png} "$out/"
pair="--agent $out/agent.zip --perception $out/perception.safetensors"
common="--episodes 1 --seed 0 --drive-on --workers 1"
racing evaluate --driver pixels --tracks split:dev,split:val $common --json "$out/choice_plug_devval.json"
racing evaluate --driver pixels $pair --tracks split:dev,split:val $common --json "$out/choice_coupled_devval.json"
held_out="meadow,g-track-1,e-track-4,silverstone,norisring"
racing evaluate --driver pixels --tracks $held_out $common --json "$out/eval_plug.json"
racing evaluate --driver pixels --ray-cast soft --tracks $held_out $common --json "$out/eval_plug_soft.json"
racing evaluate --driver pixels $pair --tracks $held_out $common --json "$out/eval_coupled_hard.json"
racing evaluate --driver pixels $pair --ray-cast soft --tracks $held_out $common --json "$out/eval_coupled_soft.json"
