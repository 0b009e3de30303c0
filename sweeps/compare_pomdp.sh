#!/usr/bin/env bash
# MuJoCo-POMDP comparison (the paper's Fig. pomdp_bars): TD3-GPT with EmbedConcat (td3_gpt_pomdp.py)
# against TD3-MLP, TD3-LSTM, TD3-GRU, TD3-GTrXL and a SAC transformer (sac_gpt.py, EmbedConcat) on the
# -P and -V ids; seeds 1-4, 1M steps. Missing scripts stop their part with a clear message.
#   sweeps/compare_pomdp.sh [benchmark.sh options: --dry-run, --workers N, --slurm ...]
#   python -m results report runs/sweeps/compare_pomdp
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
SWEEP=(./benchmark.sh --sweep-dir runs/sweeps/compare_pomdp --seeds 1 2 3 4
    --env-ids HalfCheetah-P-v4 Hopper-P-v4 Walker2d-P-v4 Ant-P-v4 HalfCheetah-V-v4 Hopper-V-v4 Walker2d-V-v4 Ant-V-v4)
rc=0
for agent in td3_gpt_pomdp.py baselines/td3_mlp.py baselines/td3_lstm.py baselines/td3_gru.py baselines/td3_gtrxl.py; do
    "${SWEEP[@]}" "$@" -- "$PY" "$agent" --total-timesteps 1000000 || rc=1
done
"${SWEEP[@]}" "$@" -- "$PY" sac_gpt.py --conditioning embed_concat --total-timesteps 1000000 || rc=1
exit "$rc"
