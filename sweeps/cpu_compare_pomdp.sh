#!/usr/bin/env bash
# REPRODUCTION.md study 6, the POMDP comparison at CPU scale (the paper's Fig. 15 on one env): td3_gpt_pomdp.py with
# its defaults (EmbedConcat, separate backbones) against baselines/td3_mlp.py, td3_lstm.py and ppo_gru.py on
# HalfCheetah-P-v4 (velocities hidden), each with its own paper-size defaults, seeds 1 2 3. As in
# sweeps/compare_pomdp.sh, the memory baseline td3_lstm gets the POMDP agent's inputs (o_n, a_{n-1}, r_n). 75k steps,
# not study 1's 100k, so that the TD3 runs finish within about 2.5 h of a core on the AMD EPYC machine. The GTrXL
# rows (td3_gtrxl's update, 2.05x td3_gpt's, would take even a 75k run past 2.5 h) are sweeps/cpu_compare_gtrxl.sh's
# at 50k, where bench/paper.py --study gtrxl reads this sweep's TD3 runs up to 50k. Learning starts at 10000 steps
# (the TD3 agents); 10 eval episodes every 5000 steps. Runs checkpoint every 10000 steps (the TD3 agents with the
# replay buffer): a rerun continues killed runs. 4 agents x 3 seeds = 12 runs. ARMS picks some of the agents
# (default: all four, in this order).
#   [STEPS=N] [ARMS="td3_mlp ppo_gru"] sweeps/cpu_compare_pomdp.sh [benchmark.sh options: --dry-run, --workers N, ...]
#   python -m results report runs/sweeps/cpu_compare_pomdp
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
STEPS="${STEPS:-75000}"  # env steps per run
ARMS="${ARMS:-td3_gpt_pomdp td3_mlp td3_lstm ppo_gru}"
SWEEP=(./benchmark.sh --sweep-dir runs/sweeps/cpu_compare_pomdp --seeds 1 2 3 --env-ids HalfCheetah-P-v4)
EVAL=(--total-timesteps "$STEPS" --eval-freq 5000 --eval-episodes 10 --save-model)
TD3=("${EVAL[@]}" --learning-starts 10000 --save-buffer --checkpoint-freq 10000)
rc=0
for arm in $ARMS; do
    case "$arm" in
        td3_gpt_pomdp) cmd=(td3_gpt_pomdp.py "${TD3[@]}") ;;
        td3_mlp) cmd=(baselines/td3_mlp.py "${TD3[@]}") ;;
        td3_lstm) cmd=(baselines/td3_lstm.py "${TD3[@]}" --conditioning embed_concat) ;;
        ppo_gru) cmd=(baselines/ppo_gru.py "${EVAL[@]}" --checkpoint-freq 10240) ;;
        *) echo "cpu_compare_pomdp.sh: unknown arm $arm (ARMS: td3_gpt_pomdp td3_mlp td3_lstm ppo_gru)" >&2; exit 2 ;;
    esac
    "${SWEEP[@]}" "$@" -- "$PY" "${cmd[@]}" || rc=1
done
exit "$rc"
