#!/usr/bin/env bash
# REPRODUCTION.md study 2, RQ2 actor-critic sharing at CPU scale (the paper's fig:exp_3, fig:grad_norm on one env):
# td3_gpt.py on HalfCheetah-v4 with shared and frozen backbones, and the ablation shared_detach_q (not in the paper: a
# shared backbone whose actor loss reaches it through pi(h) only); the separate runs are study 1's
# (cpu_compare_mujoco.sh, the same flags). Every run logs grad_norm/{actor_backbone,critic_backbone,actor,critic}.
# Seeds 1 2 3, 100k steps; learning starts at 10000 steps; 10 eval episodes every 5000 steps; checkpoints every 10000
# steps.
#   [STEPS=N] sweeps/cpu_rq2_sharing.sh [benchmark.sh options: --dry-run, --workers N, --slurm ...]
#   python -m results report runs/sweeps/cpu_rq2_sharing runs/sweeps/cpu_compare_mujoco --env HalfCheetah-v4
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
STEPS="${STEPS:-100000}"  # env steps per run
./benchmark.sh --sweep-dir runs/sweeps/cpu_rq2_sharing --seeds 1 2 3 --env-ids HalfCheetah-v4 \
    --grid sharing=shared,frozen,shared_detach_q "$@" -- "$PY" td3_gpt.py --total-timesteps "$STEPS" --learning-starts 10000 \
    --eval-freq 5000 --eval-episodes 10 --save-model --save-buffer --checkpoint-freq 10000
