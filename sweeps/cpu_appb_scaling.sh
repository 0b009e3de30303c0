#!/usr/bin/env bash
# REPRODUCTION.md study 11a, App. B scaling at CPU scale (the paper's fig:exp_2): baselines/td3_mlp.py at the --model-size
# presets 51k, 320k and 1m, and td3_gpt.py at 51k, on HalfCheetah-v4 and Hopper-v4, seeds 1 2 3, each at 50k steps;
# study 1's td3_gpt runs are the 320k preset (td3_gpt.py's default) and its td3_mlp runs the MLP's default (2 x 256, no
# preset), and bench/paper.py --study appb_scaling reads them up to 50k (a longer run's first 50k steps are a 50k run:
# tests/test_td3_e2e.py). 50k, not study 1's 100k: the 1m MLP's update is 1.56x td3_gpt.py's
# (bench/results/study_update_time.md), about 4.1 h for a 100k run on the AMD EPYC machine (1.8 h at 50k), past the
# 2.5 h of a core a run may take, so every arm of the comparison gets the budget that fits. The 5m presets do not fit
# here (the 5m MLP's update is about 7x td3_gpt.py's) and are not run.
# Learning starts at 10000 steps; 10 eval episodes every 5000 steps. Runs checkpoint (with the replay buffer) every 10000
# steps: a rerun continues killed runs. 4 arms x 2 envs x 3 seeds = 24 runs. ARMS picks some of the arms (default: all
# four, in this order: td3_mlp_51k td3_mlp_320k td3_mlp_1m td3_gpt_51k).
#   [STEPS=N] [ARMS="td3_mlp_51k td3_gpt_51k"] sweeps/cpu_appb_scaling.sh [benchmark.sh options: --dry-run, --workers N, ...]
#   python -m results report runs/sweeps/cpu_appb_scaling
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
STEPS="${STEPS:-50000}"  # env steps per run
SWEEP=(./benchmark.sh --sweep-dir runs/sweeps/cpu_appb_scaling --seeds 1 2 3 --env-ids HalfCheetah-v4 Hopper-v4)
FLAGS=(--total-timesteps "$STEPS" --learning-starts 10000 --eval-freq 5000 --eval-episodes 10 --save-model --save-buffer
    --checkpoint-freq 10000)
ARMS="${ARMS:-td3_mlp_51k td3_mlp_320k td3_mlp_1m td3_gpt_51k}"
rc=0
for arm in $ARMS; do
    case "$arm" in
        td3_mlp_51k | td3_mlp_320k | td3_mlp_1m | td3_gpt_51k) ;;
        *) echo "cpu_appb_scaling.sh: unknown arm $arm (ARMS: td3_mlp_51k td3_mlp_320k td3_mlp_1m td3_gpt_51k)" >&2; exit 2 ;;
    esac
    script=baselines/td3_mlp.py
    [[ "$arm" == td3_gpt_* ]] && script=td3_gpt.py
    "${SWEEP[@]}" --grid "model_size=${arm##*_}" "$@" -- "$PY" "$script" "${FLAGS[@]}" || rc=1
done
exit "$rc"
