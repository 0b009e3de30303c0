#!/usr/bin/env bash
# REPRODUCTION.md study 10, RQ3 masking at CPU scale (the paper's App. C: cross-episode slicing without masking, against
# zero and first-observation masking): td3_gpt.py on Hopper-v4 at study 3's setting, cross-episode slicing with
# --masking none, seeds 1 2 3. Study 3's within_episode, first_obs and zeros runs (sweeps/cpu_rq3_slicing.sh) are its
# other arms. Learning starts at 10000 steps; 10 eval episodes every 5000 steps, with the first 14 steps' rewards. Runs
# checkpoint (with the replay buffer) every 10000 steps: a rerun continues killed runs. 3 runs of 50k steps.
#   [STEPS=N] sweeps/cpu_rq3_masking.sh [benchmark.sh options: --dry-run, --workers N, --slurm ...]
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
STEPS="${STEPS:-50000}"  # env steps per run
SWEEP=(./benchmark.sh --sweep-dir runs/sweeps/cpu_rq3_masking --env-ids Hopper-v4)
AGENT=("$PY" td3_gpt.py --total-timesteps "$STEPS" --context-len 10 --early-steps 14 --learning-starts 10000
    --eval-freq 5000 --eval-episodes 10 --save-model --save-buffer --checkpoint-freq 10000)
"${SWEEP[@]}" --seeds 1 2 3 --grid slicing=cross_episode --grid masking=none "$@" -- "${AGENT[@]}"
