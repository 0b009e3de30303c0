#!/usr/bin/env bash
# REPRODUCTION.md study 9, RQ1 conditioning on an MDP at CPU scale (the paper's fig:rq1_mdp on one env): td3_gpt.py on
# HalfCheetah-v4 with its defaults (separate backbones, cross-episode slicing, paper-size model) and each conditioning:
# ObsOnly, EmbedConcat, Interleaved and CrossAttn (actions query observations), context 10, seeds 1 2 3. 60k steps,
# not study 1's 100k: CrossAttn's update (1.7x ObsOnly's, bench/results/study_update_time_conditioning.md) would take a
# 100k run to about 4.4 h of a core on the AMD EPYC machine (2.4 h at 60k), so every arm gets the budget that fits,
# ObsOnly included. Learning starts at 10000 steps; 10 eval episodes every 5000 steps. Runs checkpoint (with the
# replay buffer) every 10000 steps: a rerun continues killed runs; the final EmbedConcat and ObsOnly models are study
# 5's conditioning contrast. 4 conditionings x 3 seeds = 12 runs. CONDITIONINGS picks some of them (default: all four,
# in this order).
#   [STEPS=N] [CONDITIONINGS=embed_concat,obs_only] sweeps/cpu_rq1_mdp.sh [benchmark.sh options: --dry-run, --workers N, ...]
#   python -m results report runs/sweeps/cpu_rq1_mdp
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
STEPS="${STEPS:-60000}"  # env steps per run
CONDITIONINGS="${CONDITIONINGS:-obs_only,embed_concat,interleaved,cross_attn}"
./benchmark.sh --sweep-dir runs/sweeps/cpu_rq1_mdp --seeds 1 2 3 --env-ids HalfCheetah-v4 \
    --grid conditioning="$CONDITIONINGS" "$@" -- "$PY" td3_gpt.py --total-timesteps "$STEPS" --learning-starts 10000 \
    --eval-freq 5000 --eval-episodes 10 --save-model --save-buffer --checkpoint-freq 10000
