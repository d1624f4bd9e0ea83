#!/usr/bin/env bash
# Recipe of models/pixel-pipeline, the shipped pixel pipeline (`racing evaluate --driver pixels`):
# its agent (models/pixel-pipeline/agent.zip: models/sonar-agent fine-tuned 300k steps on the rays
# the Oracle measures on the camera's true segmentation) driving on the rays the Oracle measures
# on the map of the shipped segmenter (models/segmenter-half since 2026-12-22; the agent was chosen
# on models/segmenter-ce's, the shipped one then). It makes the parts it needs if they are
# missing, trains the agent, chooses it and then the segmenter on the dev track and the val
# circuits (never a test track), and evaluates the pipeline.
set -euo pipefail
cd "$(dirname "$0")/.."
out=models/pixel-pipeline
mkdir -p "$out"
[ -f models/sonar-agent/agent.zip ] || pipelines/sonar_agent.sh
[ -f models/segmenter-ce/perception.safetensors ] || pipelines/segmenter_ce.sh
[ -f models/segmenter-half/perception.safetensors ] || pipelines/segmenter_half.sh

# The agent: 300k steps more of models/sonar-agent on the Oracle's rays (22.7 min on 2 shared cores).
racing train-agent --config pipelines/sonar_agent_oracle.toml --sonar-source oracle --resume models/sonar-agent/agent.zip \
    --out runs/sonar-agent-oracle

# The choice, on Meadow and the 9 val circuits, one episode, one lap, seed 0: the ray-CNN pipeline,
# the shipped agent on the Oracle's rays (beside it on true sonar), and the fine-tune's checkpoints.
choose="--tracks meadow,split:val --episodes 1 --max-laps 1 --seed 0 --perception models/segmenter-ce"
racing evaluate --driver ray-cnn --weighting gradient $choose --json "$out/choice_ray_cnn.json"
racing evaluate --driver sonar,pixels --agent models/sonar-agent/agent.zip $choose --json "$out/choice_shipped_agent.json"
racing evaluate --driver pixels --agent runs/sonar-agent-oracle/evaluated/step-002000000.zip $choose \
    --json "$out/choice_oracle_step_2000000.json"
racing evaluate --driver pixels --agent runs/sonar-agent-oracle/last.zip $choose --json "$out/choice_oracle_last.json"
cp runs/sonar-agent-oracle/last.zip "$out/agent.zip"  # the choice: the only one to lap all 9
# A second seed of the fine-tune, trained after the choice, for the card's word on how much it varies.
racing train-agent --config pipelines/sonar_agent_oracle.toml --sonar-source oracle --seed 12 --resume models/sonar-agent/agent.zip \
    --out runs/sonar-agent-oracle-seed12
racing evaluate --driver pixels --agent runs/sonar-agent-oracle-seed12/last.zip $choose \
    --json "$out/check_oracle_seed12_last.json"

# The report of the agent's choice, on segmenter-ce: dev and test, beside the shipped sonar agent on the same seeds.
ce="--perception models/segmenter-ce"
racing evaluate --driver sonar,pixels --tracks split:dev,split:test --episodes 2 --max-laps 1 --seed 0 $ce \
    --json "$out/eval.json" --plot "$out/eval.png"
racing telemetry --max-laps 1 --driver sonar,pixels --tracks meadow --seed 1 $ce --out "$out/telemetry"
racing telemetry --max-laps 1 --driver sonar,pixels --tracks silverstone --seed 0 $ce --out "$out/telemetry"
# pace and infractions, driving on off the road (3-lap cap)
racing evaluate --driver sonar,pixels --tracks all --episodes 2 --seed 0 --drive-on $ce --json "$out/eval_drive_on.json"
# the same at the main job's 3-lap cap, pixels alone
racing evaluate --driver pixels --tracks split:dev,split:test --episodes 2 --seed 0 $ce --json "$out/eval_3lap.json"

# The segmenter: segmenter-ce against segmenter-half under this agent, on dev and val, 3 laps, on
# seeds no card had used (100-102); segmenter-half finished more races and is shipped.
segmenters="--driver pixels --tracks split:dev,split:val --episodes 3 --seed 100"
racing evaluate $segmenters --perception models/segmenter-ce --json "$out/choice_segmenter-ce.json"
racing evaluate $segmenters --perception models/segmenter-half --json "$out/choice_segmenter-half.json"
# The main job as the README runs it (3 laps, 5 episodes), on the shipped segmenter.
racing evaluate --driver sonar,pixels --tracks split:dev,split:test --json "$out/eval_main_job.json"
# its speed, module by module: pipelines/oracle.sh (racing bench-pixels --json models/oracle/bench.json)
