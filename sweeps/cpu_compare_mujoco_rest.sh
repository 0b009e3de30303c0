#!/usr/bin/env bash
# REPRODUCTION.md study 8, the MuJoCo comparison's PPO rows at CPU scale (the paper's TD3 MuJoCo figure: PPO fails to
# train GPT and MLP) on study 1's envs: ppo_gpt.py and baselines/ppo_mlp.py on HalfCheetah-v4 and Hopper-v4, each with
# its own paper-size defaults, seeds 1 2 3. 75k steps, not study 1's 100k (the budget planned for td3_gtrxl, whose
# rows are now sweeps/cpu_compare_gtrxl.sh's at 50k: its update would take even a 75k run past 2.5 h of a core);
# bench/paper.py reads study 1's td3_gpt and td3_mlp runs up to 75k (a longer run's first 75k steps are a 75k run:
# tests/test_td3_e2e.py). PPO's 36 rollouts of 2048 end at 73728. 10 eval episodes every 5000 steps. 2 agents x 2 envs
# x 3 seeds = 12 runs. ARMS picks some of the agents (default: both, in this order).
#   [STEPS=N] [ARMS="ppo_mlp"] sweeps/cpu_compare_mujoco_rest.sh [benchmark.sh options: --dry-run, --workers N, ...]
#   python -m results report runs/sweeps/cpu_compare_mujoco_rest
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
STEPS="${STEPS:-75000}"  # env steps per run
ARMS="${ARMS:-ppo_gpt ppo_mlp}"
SWEEP=(./benchmark.sh --sweep-dir runs/sweeps/cpu_compare_mujoco_rest --seeds 1 2 3 --env-ids HalfCheetah-v4 Hopper-v4)
EVAL=(--total-timesteps "$STEPS" --eval-freq 5000 --eval-episodes 10 --save-model)
rc=0
for arm in $ARMS; do
    case "$arm" in
        ppo_gpt) cmd=(ppo_gpt.py "${EVAL[@]}" --checkpoint-freq 10240) ;;
        ppo_mlp) cmd=(baselines/ppo_mlp.py "${EVAL[@]}" --checkpoint-freq 10240) ;;
        *) echo "cpu_compare_mujoco_rest.sh: unknown arm $arm (ARMS: ppo_gpt ppo_mlp)" >&2; exit 2 ;;
    esac
    "${SWEEP[@]}" "$@" -- "$PY" "${cmd[@]}" || rc=1
done
exit "$rc"
