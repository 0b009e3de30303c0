#!/usr/bin/env bash
# Pendulum-P-v1 benchmark of the memory-comparison agents (td3_gpt_pomdp, td3_mlp, td3_lstm, td3_gtrxl, ppo_gru); options: see `bench/pendulum_pomdp.sh --help`.
exec "$(dirname "$0")/../.venv/bin/python" "$(dirname "$0")/pendulum_pomdp.py" "$@"
