#!/usr/bin/env bash
# ManiSkill3 comparisons (the paper's vector and image tables) and App. C's masking study on PickCube:
# SAC-GPT (ObsOnly, cross-episode, first_obs) against SAC-MLP and SAC-LSTM on state tasks, the RGB
# agent against a SAC-CNN on image tasks; seeds 1-6 (App. A), 1M steps. Needs ManiSkill3 and a GPU;
# scripts that do not exist yet stop their part with a clear message.
#   sweeps/compare_maniskill.sh [benchmark.sh options: --dry-run, --slurm --gpus 1 ...]
#   python -m results report runs/sweeps/compare_maniskill   # success: eval/success_once
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-$([[ -x .venv/bin/python ]] && echo .venv/bin/python || echo python)}"
SEEDS=(--seeds 1 2 3 4 5 6)
STATE=(--env-ids PushT-v1 PickCube-v1 TriFingerRotateCubeLevel0-v1)
RGB=(--env-ids PushCube-v1 PickCube-v1 PokeCube-v1)
rc=0
for agent in sac_gpt.py baselines/sac_mlp.py baselines/sac_lstm.py; do
    ./benchmark.sh --sweep-dir runs/sweeps/compare_maniskill "${SEEDS[@]}" "${STATE[@]}" "$@" \
        -- "$PY" "$agent" --total-timesteps 1000000 || rc=1
done
for agent in sac_gpt_rgb.py baselines/sac_cnn.py; do
    ./benchmark.sh --sweep-dir runs/sweeps/compare_maniskill "${SEEDS[@]}" "${RGB[@]}" "$@" \
        -- "$PY" "$agent" --total-timesteps 1000000 || rc=1
done
# App. C: slicing x masking on PickCube (success rate and the first 14 steps' reward)
MASKING=(./benchmark.sh --sweep-dir runs/sweeps/appc_masking_maniskill "${SEEDS[@]}" --env-ids PickCube-v1)
SAC=("$PY" sac_gpt.py --total-timesteps 1000000 --context-len 10 --early-steps 14 --eval-episodes 100)
"${MASKING[@]}" --grid slicing=within_episode "$@" -- "${SAC[@]}" || rc=1
"${MASKING[@]}" --grid slicing=cross_episode --grid masking=none,zeros,first_obs "$@" -- "${SAC[@]}" || rc=1
exit "$rc"
