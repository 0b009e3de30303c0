#!/usr/bin/env bash
# REPRODUCTION.md studies 6 and 8, their GTrXL rows at CPU scale (the paper's fig:pomdp_bars: GTrXL the strongest
# baseline on a POMDP; its TD3 MuJoCo figure: GTrXL with TD3 and with PPO performs poorly), seeds 1 2 3, each agent
# with its own paper-size defaults. 50k steps, not studies 6's and 8's 75k: td3_gtrxl's update (2.05x td3_gpt's, about
# 3.4 h for a 75k run on the AMD EPYC machine) would take a run past 2.5 h of a core, so every arm of the GTrXL
# comparisons gets the budget that fits. bench/paper.py --study gtrxl reads the TD3 arms it is compared with (study 6's
# td3_gpt_pomdp, td3_mlp, td3_lstm; study 1's td3_gpt) up to 50k (a longer run's first 50k steps are a 50k run:
# tests/test_td3_e2e.py); the PPO arms anneal their learning rate over --total-timesteps, so ppo_gru runs here again at
# 50k (24 rollouts of 2048 end at 49152). The arms:
#   td3_gtrxl_p  baselines/td3_gtrxl.py on HalfCheetah-P-v4 with the POMDP agent's inputs (o_n, a_{n-1}, r_n), as study 6
#   ppo_gru      baselines/ppo_gru.py on HalfCheetah-P-v4, as study 6
#   td3_gtrxl    baselines/td3_gtrxl.py on HalfCheetah-v4 and Hopper-v4, as study 8
#   ppo_gtrxl    baselines/ppo_gtrxl.py on HalfCheetah-v4 and Hopper-v4, as study 8
# Learning starts at 10000 steps (td3_gtrxl); 10 eval episodes every 5000 steps. Runs checkpoint every 10000 steps (the
# TD3 agent with the replay buffer): a rerun continues killed runs. 3 + 3 + 6 + 6 = 18 runs. ARMS picks some of the arms
# (default: all four, in this order).
#   [STEPS=N] [ARMS="td3_gtrxl_p ppo_gru"] sweeps/cpu_compare_gtrxl.sh [benchmark.sh options: --dry-run, --workers N, ...]
#   python -m results report runs/sweeps/cpu_compare_gtrxl
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
STEPS="${STEPS:-50000}"  # env steps per run
ARMS="${ARMS:-td3_gtrxl_p ppo_gru td3_gtrxl ppo_gtrxl}"
SWEEP=(./benchmark.sh --sweep-dir runs/sweeps/cpu_compare_gtrxl --seeds 1 2 3)
EVAL=(--total-timesteps "$STEPS" --eval-freq 5000 --eval-episodes 10 --save-model)
TD3=("${EVAL[@]}" --learning-starts 10000 --save-buffer --checkpoint-freq 10000)
rc=0
for arm in $ARMS; do
    case "$arm" in
        td3_gtrxl_p) envs=(HalfCheetah-P-v4) cmd=(baselines/td3_gtrxl.py "${TD3[@]}" --conditioning embed_concat) ;;
        ppo_gru) envs=(HalfCheetah-P-v4) cmd=(baselines/ppo_gru.py "${EVAL[@]}" --checkpoint-freq 10240) ;;
        td3_gtrxl) envs=(HalfCheetah-v4 Hopper-v4) cmd=(baselines/td3_gtrxl.py "${TD3[@]}") ;;
        ppo_gtrxl) envs=(HalfCheetah-v4 Hopper-v4) cmd=(baselines/ppo_gtrxl.py "${EVAL[@]}" --checkpoint-freq 10240) ;;
        *) echo "cpu_compare_gtrxl.sh: unknown arm $arm (ARMS: td3_gtrxl_p ppo_gru td3_gtrxl ppo_gtrxl)" >&2; exit 2 ;;
    esac
    "${SWEEP[@]}" --env-ids "${envs[@]}" "$@" -- "$PY" "${cmd[@]}" || rc=1
done
exit "$rc"
