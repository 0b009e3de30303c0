#!/usr/bin/env bash
# Pendulum-P-v1 benchmark of td3_gpt_pomdp.py; options: see `bench/pendulum_pomdp.sh --help`.
exec "$(dirname "$0")/../.venv/bin/python" "$(dirname "$0")/pendulum_pomdp.py" "$@"
