#!/usr/bin/env bash
# MuJoCo MDP comparison (the paper's Fig. "Performance on selected MuJoCo tasks"): TD3-GPT and PPO-GPT
# against TD3-MLP, TD3-LSTM, PPO-MLP and GTrXL with TD3 and PPO; seeds 1-4 (App. A), 1M steps.
# ODT is left out: it is not an online agent. baselines/*.py that do not exist yet stop their part
# with a clear message (`--dry-run` still prints every command).
#   sweeps/compare_mujoco.sh [benchmark.sh options: --dry-run, --workers N, --slurm ...]
#   python -m results report runs/sweeps/compare_mujoco
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
SWEEP=(./benchmark.sh --sweep-dir runs/sweeps/compare_mujoco --seeds 1 2 3 4
    --env-ids HalfCheetah-v4 Ant-v4 Hopper-v4 Humanoid-v4 Walker2d-v4 Pusher-v5 Reacher-v4)
rc=0
for agent in td3_gpt.py ppo_gpt.py baselines/td3_mlp.py baselines/td3_lstm.py baselines/td3_gtrxl.py \
    baselines/ppo_mlp.py baselines/ppo_gtrxl.py; do
    "${SWEEP[@]}" "$@" -- "$PY" "$agent" --total-timesteps 1000000 || rc=1
done
exit "$rc"
