#!/usr/bin/env bash
# REPRODUCTION.md study 1, the MuJoCo comparison at CPU scale (the paper's TD3 MuJoCo figure on two envs):
# td3_gpt.py, baselines/td3_mlp.py and baselines/td3_lstm.py on HalfCheetah-v4; td3_gpt.py and baselines/td3_mlp.py
# on Hopper-v4; each agent's own (paper-size) defaults, seeds 1 2 3, 100k steps. Learning starts at 10000 steps;
# 10 eval episodes every 5000 steps. Runs checkpoint (with the replay buffer) every 10000 steps: a rerun continues
# killed runs, and td3_gpt.py's final model is study 5's t-SNE input. Study 2 (cpu_rq2_sharing.sh) reuses the
# HalfCheetah td3_gpt.py runs as its `separate` setting.
#   [STEPS=N] sweeps/cpu_compare_mujoco.sh [benchmark.sh options: --dry-run, --workers N, --slurm ...]
#   python -m results report runs/sweeps/cpu_compare_mujoco
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
STEPS="${STEPS:-100000}"  # env steps per run
SWEEP=(./benchmark.sh --sweep-dir runs/sweeps/cpu_compare_mujoco --seeds 1 2 3)
FLAGS=(--total-timesteps "$STEPS" --learning-starts 10000 --eval-freq 5000 --eval-episodes 10 --save-model --save-buffer
    --checkpoint-freq 10000)
rc=0
"${SWEEP[@]}" --env-ids HalfCheetah-v4 Hopper-v4 "$@" -- "$PY" td3_gpt.py "${FLAGS[@]}" || rc=1
"${SWEEP[@]}" --env-ids HalfCheetah-v4 Hopper-v4 "$@" -- "$PY" baselines/td3_mlp.py "${FLAGS[@]}" || rc=1
# td3_lstm at TD3-GPT's d_model (its default; named here so that the record says it): --lstm-hidden 256 costs 2.3x
# td3_gpt.py's update (bench/results/td3_lstm_width.md), about 3.2 h of a core per run here, and is not run here
"${SWEEP[@]}" --env-ids HalfCheetah-v4 "$@" -- "$PY" baselines/td3_lstm.py "${FLAGS[@]}" --lstm-hidden 128 || rc=1
exit "$rc"
