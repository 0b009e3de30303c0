#!/usr/bin/env bash
# REPRODUCTION.md study 7, RQ1 with every conditioning on a MuJoCo-POMDP at CPU scale (the paper's fig:exp_conditioning
# on one env): td3_gpt_pomdp.py on Hopper-P-v4 (velocities hidden) at study 4b's setting (context 10, paper-size model,
# 50k steps) with the conditionings study 4b (sweeps/cpu_rq1_hopper_p.sh: obs_only, embed_concat) does not run:
# Interleaved, and CrossAttn in both orders (actions query observations; observations query actions). Learning starts
# at 10000 steps; 10 eval episodes every 5000 steps. Runs checkpoint (with the replay buffer) every 10000 steps: a rerun
# continues killed runs. 3 conditionings x 3 seeds = 9 runs. ARMS picks some of them (default: all three, in this order).
#   [STEPS=N] [ARMS="interleaved cross_attn_obs_query"] sweeps/cpu_rq1_hopper_p_all.sh [benchmark.sh options: --dry-run, ...]
#   python -m results report runs/sweeps/cpu_rq1_hopper_p_all runs/sweeps/cpu_rq1_hopper_p
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
STEPS="${STEPS:-50000}"  # env steps per run: study 4b's
ARMS="${ARMS:-interleaved cross_attn_actions_query cross_attn_obs_query}"
SWEEP=(./benchmark.sh --sweep-dir runs/sweeps/cpu_rq1_hopper_p_all --seeds 1 2 3 --env-ids Hopper-P-v4)
AGENT=("$PY" td3_gpt_pomdp.py --total-timesteps "$STEPS" --learning-starts 10000 --eval-freq 5000 --eval-episodes 10
    --save-model --save-buffer --checkpoint-freq 10000)
rc=0
for arm in $ARMS; do
    case "$arm" in
        interleaved) grid=(--grid conditioning=interleaved) ;;
        cross_attn_actions_query | cross_attn_obs_query)
            grid=(--grid conditioning=cross_attn --grid cross_attn_order="${arm#cross_attn_}") ;;
        *) echo "cpu_rq1_hopper_p_all.sh: unknown arm $arm (ARMS: interleaved cross_attn_actions_query cross_attn_obs_query)" >&2; exit 2 ;;
    esac
    "${SWEEP[@]}" "${grid[@]}" "$@" -- "${AGENT[@]}" || rc=1
done
exit "$rc"
