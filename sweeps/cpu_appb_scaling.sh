#!/usr/bin/env bash
# REPRODUCTION.md study 11a, App. B scaling at CPU scale (the paper's fig:exp_2): baselines/td3_mlp.py at the --model-size
# presets 51k, 320k and 1m, and td3_gpt.py at 51k, on HalfCheetah-v4 and Hopper-v4, seeds 1 2 3, 100k steps as study 1;
# study 1's td3_gpt runs are the 320k preset (td3_gpt.py's default) and its td3_mlp runs the MLP's default (2 x 256, no
# preset). The 1m MLP's update is about 1.45x td3_gpt.py's (bench/results/study_update_time.md: about 1.9 h a run, both
# cores busy). The 5m presets do not fit here (the 5m MLP's update is about 7x td3_gpt.py's) and are not run.
# Learning starts at 10000 steps; 10 eval episodes every 5000 steps. Runs checkpoint (with the replay buffer) every 10000
# steps: a rerun continues killed runs. 4 arms x 2 envs x 3 seeds = 24 runs.
#   [STEPS=N] sweeps/cpu_appb_scaling.sh [benchmark.sh options: --dry-run, --workers N, ...]
#   python -m results report runs/sweeps/cpu_appb_scaling
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
STEPS="${STEPS:-100000}"  # env steps per run
SWEEP=(./benchmark.sh --sweep-dir runs/sweeps/cpu_appb_scaling --seeds 1 2 3 --env-ids HalfCheetah-v4 Hopper-v4)
FLAGS=(--total-timesteps "$STEPS" --learning-starts 10000 --eval-freq 5000 --eval-episodes 10 --save-model --save-buffer
    --checkpoint-freq 10000)
rc=0
"${SWEEP[@]}" --grid model_size=51k,320k,1m "$@" -- "$PY" baselines/td3_mlp.py "${FLAGS[@]}" || rc=1
"${SWEEP[@]}" --grid model_size=51k "$@" -- "$PY" td3_gpt.py "${FLAGS[@]}" || rc=1
exit "$rc"
