#!/usr/bin/env bash
# REPRODUCTION.md study 11b, App. B sharing with an MLP encoder at CPU scale (the paper's fig:exp_4):
# baselines/td3_mlp.py with one observation-encoder layer shared by actor and critic (both losses), separate, or shared
# and frozen for the critic, on HalfCheetah-v4, Pusher-v5 and Reacher-v5, seeds 1 2 3, 100k steps; without an encoder
# (--encoder none, the default) on Pusher-v5 and Reacher-v5 (HalfCheetah-v4's are study 1's td3_mlp runs). Learning
# starts at 10000 steps; 10 eval episodes every 5000 steps. Runs checkpoint (with the replay buffer) every 10000 steps:
# a rerun continues killed runs. 3 x 3 encoders x 3 seeds + 2 x 3 = 33 runs (about 0.4 h each here). ARMS picks
# some of the encoders (default: all four, in this order).
#   [STEPS=N] [ARMS="shared none"] sweeps/cpu_appb_mlp_sharing.sh [benchmark.sh options: --dry-run, --workers N, ...]
#   python -m results report runs/sweeps/cpu_appb_mlp_sharing --group-by encoder
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
STEPS="${STEPS:-100000}"  # env steps per run
SWEEP=(./benchmark.sh --sweep-dir runs/sweeps/cpu_appb_mlp_sharing --seeds 1 2 3)
AGENT=("$PY" baselines/td3_mlp.py --total-timesteps "$STEPS" --learning-starts 10000 --eval-freq 5000 --eval-episodes 10
    --save-model --save-buffer --checkpoint-freq 10000)
ARMS="${ARMS:-shared separate frozen none}"
rc=0
for arm in $ARMS; do
    case "$arm" in
        shared | separate | frozen) "${SWEEP[@]}" --env-ids HalfCheetah-v4 Pusher-v5 Reacher-v5 --grid encoder="$arm" "$@" \
            -- "${AGENT[@]}" || rc=1 ;;
        none) "${SWEEP[@]}" --env-ids Pusher-v5 Reacher-v5 "$@" -- "${AGENT[@]}" || rc=1 ;;  # the default encoder
        *) echo "cpu_appb_mlp_sharing.sh: unknown arm $arm (ARMS: shared separate frozen none)" >&2; exit 2 ;;
    esac
done
exit "$rc"
