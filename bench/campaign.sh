#!/usr/bin/env bash
# The CPU-scale campaign of REPRODUCTION.md: its study sweeps (sweeps/cpu_*.sh) in two lanes, one run at a time each,
# on one torch thread, so both cores work until a lane runs out (a sweep's pool of 2 workers would leave a core idle
# for the last run of every sweep call with an odd number of runs). The lanes hold about equal work; no sweep is in
# both, so no run is started twice. They run from a git worktree at a fixed commit (bench/work/campaign), so that no
# edit of the checkout changes the code under runs that last hours. Rerun it to continue: finished runs are skipped
# and killed ones continue from their checkpoints. Its log (lines prefixed with the lane): bench/work/campaign.log.
# A new worktree (a new machine) first gets the records of the runs that finished elsewhere, from their committed copies
# in bench/results/paper/runs/ (bench/paper.py --restore), so that only the others run; FRESH=1 runs every run anew.
#   nohup bench/campaign.sh [COMMIT] > bench/work/campaign.log 2>&1 &   # COMMIT: default HEAD for a new worktree
#   python bench/paper.py                                              # the reports (bench/results/paper/)
#   DRY_RUN=1 bench/campaign.sh                                        # each lane's runs, from this checkout
set -euo pipefail
cd "$(dirname "$0")/.."
REPO="$PWD"
WORKTREE="$REPO/bench/work/campaign"
export PYTHON="${PYTHON:-$REPO/.venv/bin/python}" OMP_NUM_THREADS=1
dry=()
if [[ "${DRY_RUN:-0}" == 1 ]]; then
    dry=(--dry-run)  # print the runs each lane would start, from this checkout's sweeps; nothing runs
elif [[ ! -d "$WORKTREE" ]]; then
    git worktree add --detach "$WORKTREE" "${1:-HEAD}"
    [[ "${FRESH:-0}" == 1 ]] || "$PYTHON" bench/paper.py --restore --campaign "$WORKTREE" --python "$PYTHON"
elif [[ $# -gt 0 && "$(git -C "$WORKTREE" rev-parse HEAD)" != "$(git rev-parse "$1")" ]]; then
    echo "bench/campaign.sh: error: $WORKTREE is at $(git -C "$WORKTREE" rev-parse --short HEAD), not $1:" \
        "its runs would continue under other code; remove the worktree to start a new campaign" >&2
    exit 2
fi
[[ ${#dry[@]} -gt 0 ]] || cd "$WORKTREE"
lane() {  # lane NAME STUDY[:SEED,SEED...]...: the studies' sweeps (or those seeds of them) in turn, one run at a time
    local name="$1" study seeds
    shift
    for study in "$@"; do
        seeds=()
        if [[ "$study" == *:* ]]; then IFS=, read -r -a seeds <<< "${study#*:}"; seeds=(--seeds "${seeds[@]}"); fi
        echo "=== $study $(date -Is) (worktree at $(git rev-parse --short HEAD))"
        sweeps/${study%%:*}.sh --workers 1 "${seeds[@]}" "${dry[@]}" || echo "=== $study: some runs failed (see above)"
    done 2>&1 | sed -u "s/^/[$name] /"
}
# the lanes' work, from the finished runs' wall times with both cores busy: studies 4a (15 short runs, 4 h), 3 (10
# runs of 50k, 7 h) and 2 (9 runs of 100k, about 1.3 h each with denormals flushed; its 3 shared_detach_q runs are an
# ablation) in lane 1; study 1's 6 td3_gpt runs (about 1.3 h each) and 6 td3_mlp runs (about 15 min) in lane 2. Study
# 1's 3 td3_lstm runs (128 wide: about 1.3 h each), study 2's ablation, study 4b's 6 runs of 50k and study 10's 3 runs of
# 50k (about 40 min each) are split between the lanes by seed, so that the lanes hold about equal work and never share a
# run. Study 6 (4 agents, 75k steps: about 3 h a seed, td3_gpt_pomdp's 1.7 h the longest) gives lane 2 two of its
# seeds; study 9 (4 conditionings at 60k: about 4.6 h a seed, CrossAttn's 2.1 h the longest) gives lane 1 two, and
# study 7 (3 conditionings at 50k: about 4.3 h a seed) lane 2 two; study 8's PPO rows (2 agents on 2 envs at 75k,
# about 40 min a seed) give lane 1 two seeds, since lane 2 holds two of study 6's; the GTrXL rows of studies 6 and 8
# (cpu_compare_gtrxl at 50k: about 6.6 h a seed, td3_gtrxl's 2.1 h runs the longest) lane 1 seed 1 and lane 2 seeds
# 2 and 3; study 11a (8 runs of 50k a seed, the 1m MLP's the longest) lane 1 two seeds, study 11b (11 short runs a
# seed) lane 2 two.
lane 1 cpu_rq1_pendulum_p cpu_rq3_slicing cpu_rq3_masking:1 cpu_rq2_sharing:1,2 cpu_rq1_hopper_p:3 cpu_compare_mujoco:3 \
    cpu_compare_pomdp:3 cpu_rq1_mdp:1,2 cpu_rq1_hopper_p_all:3 cpu_compare_mujoco_rest:1,2 cpu_compare_gtrxl:1 \
    cpu_appb_scaling:1,2 cpu_appb_mlp_sharing:3 &
lane 2 cpu_rq3_masking:2,3 cpu_rq1_hopper_p:1,2 cpu_compare_mujoco:1,2 cpu_rq2_sharing:3 cpu_compare_pomdp:1,2 \
    cpu_rq1_mdp:3 cpu_rq1_hopper_p_all:1,2 cpu_compare_mujoco_rest:3 cpu_compare_gtrxl:2,3 \
    cpu_appb_scaling:3 cpu_appb_mlp_sharing:1,2 &
wait
echo "=== campaign done $(date -Is)"
