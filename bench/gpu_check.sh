#!/usr/bin/env bash
# The one GPU check (about 7 minutes on one H100; every run has its own time limit): env steps per second of
#   1. the calibration rows, so the numbers compare with LeanRL's (its H100: CleanRL's TD3 272, LeanRL's compiled 936):
#      bench/cleanrl_td3.py eager, baselines/td3_mlp.py eager and --compile, on HalfCheetah-v4;
#   2. td3_gpt.py and sac_gpt.py at the paper's sizes (their defaults), eager and --compile, on HalfCheetah-v4;
#   3. smoke runs that must not crash, three at once: ppo_gpt.py --compile, and sac_gpt.py and sac_gpt_rgb.py on
#      ManiSkill3's PushCube-v1 with --sim-backend physx_cuda (skipped, and said so, where mani_skill is not installed).
# The rate is the wall-clock one over the second half of each run's updating steps (after learning starts and after
# compiling), from its tensorboard events' wall times: it includes every CUDA sync, where charts/update_time (also
# shown) is host time around the update calls and reads low on a GPU, which runs them asynchronously.
# Writes $OUT/gpu_check.md (the device machine's output folder) or bench/results/gpu_check.md, and says "not a GPU
# result" where torch sees no CUDA device.
#   bash bench/gpu_check.sh                       # 6000 env steps per timed run, updates from step 2000
#   STEPS=260 STARTS=200 TINY=1 bash bench/gpu_check.sh   # every row with tiny models, in minutes on a CPU (a test)
# Python: $PYTHON, else the repo's .venv, else python3 where it has the packages, else a new .venv (make, which
# needs the package index).
set -euo pipefail
cd "$(dirname "$0")/.."
REPO="$PWD"
if [[ -n "${PYTHON:-}" ]]; then
    PY="$PYTHON"
elif [[ -x .venv/bin/python ]]; then
    PY="$REPO/.venv/bin/python"
elif python3 -c 'import torch, gymnasium, mujoco, tyro, tensorboard' 2>/dev/null; then
    PY="$(command -v python3)"
else
    echo "gpu_check: no Python with the packages: making .venv from requirements.txt"
    make .venv/.installed
    PY="$REPO/.venv/bin/python"
fi
STEPS="${STEPS:-6000}"
STARTS="${STARTS:-2000}"
ROW_LIMIT="${ROW_LIMIT:-150}"  # seconds per run: a hang costs one row, not the check
OUTFILE="${OUT:-bench/results}/gpu_check.md"
mkdir -p "$(dirname "$OUTFILE")"
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
export PYTHONUNBUFFERED=1 WANDB_MODE=offline MUJOCO_GL=egl
"$PY" -c 'import torch; print("device:", torch.cuda.get_device_name(0) if torch.cuda.is_available() else "CPU only: not a GPU result")'

# tiny models for the CPU test of this script; the timed flags for a real check
if [[ "${TINY:-0}" == 1 ]]; then
    GPT="--d-model 16 --n-head 2 --d-ff 16 --head-hidden 16 --batch-size 16 --buffer-size 1000"
    MLP="--batch-size 16 --buffer-size 1000"
    PPO="--d-model 16 --n-head 2 --d-ff 16 --total-timesteps 128 --num-steps 64 --num-minibatches 2 --update-epochs 1"
    MS="--d-model 16 --n-head 2 --d-ff 16 --head-hidden 16 --batch-size 16 --buffer-size 1000 --num-envs 2"
    MLP_LOG=10
else
    GPT="" MLP="" MS="--num-envs 32 --utd 0.5 --buffer-size 100000"
    MLP_LOG=100
    PPO="--total-timesteps 8192 --num-steps 2048 --num-minibatches 32 --update-epochs 2"
fi
TIMED="--env-id HalfCheetah-v4 --total-timesteps $STEPS --learning-starts $STARTS --eval-freq 0 --eval-episodes 1"
SMOKE_MS="--env-id PushCube-v1 --sim-backend physx_cuda --total-timesteps 1024 --learning-starts 512 --eval-freq 0"
SMOKE_MS="$SMOKE_MS --num-eval-envs 2 --eval-episodes 2"

row() {  # row NAME SCRIPT FLAGS...: one run in its own folder, its exit status in NAME.status
    local name="$1" script="$2"
    shift 2
    mkdir -p "$WORK/$name"
    echo "== $name: $script $*"
    local status=0
    (cd "$WORK/$name" && timeout "$ROW_LIMIT" "$PY" "$REPO/$script" "$@") > "$WORK/$name.log" 2>&1 || status=$?
    echo "$status" > "$WORK/$name.status"
    [[ $status == 0 ]] || { echo "   exit $status:"; tail -5 "$WORK/$name.log"; }
}
# shellcheck disable=SC2086  # the flag strings split into words on purpose
{
    row cleanrl_td3_eager bench/cleanrl_td3.py $TIMED $MLP --log-freq $MLP_LOG
    row td3_mlp_eager baselines/td3_mlp.py $TIMED $MLP --log-freq $MLP_LOG
    row td3_mlp_compile baselines/td3_mlp.py $TIMED $MLP --log-freq $MLP_LOG --compile
    row td3_gpt_eager td3_gpt.py $TIMED $GPT --log-freq 10
    row td3_gpt_compile td3_gpt.py $TIMED $GPT --log-freq 10 --compile
    row sac_gpt_eager sac_gpt.py $TIMED $GPT --log-freq 10
    row sac_gpt_compile sac_gpt.py $TIMED $GPT --log-freq 10 --compile
    row ppo_gpt_compile ppo_gpt.py --env-id HalfCheetah-v4 --eval-freq 0 --eval-episodes 1 $PPO --compile &
    if ! "$PY" -c 'import torch; assert torch.cuda.is_available()' 2>/dev/null; then
        skipped="skipped: physx_cuda needs a CUDA device"
    elif ! "$PY" -c 'import mani_skill' 2>/dev/null; then
        skipped="skipped: mani_skill is not installed (make maniskill)"
    else
        skipped=""
        row sac_gpt_physx_cuda sac_gpt.py $SMOKE_MS $MS --log-freq 10 &
        row sac_gpt_rgb_physx_cuda sac_gpt_rgb.py $SMOKE_MS $MS --log-freq 10 &
    fi
    if [[ -n "$skipped" ]]; then
        echo "$skipped" | tee "$WORK/sac_gpt_physx_cuda.status" > "$WORK/sac_gpt_rgb_physx_cuda.status"
    fi
    wait
}

"$PY" - "$WORK" "$OUTFILE" "$STEPS" "$STARTS" "${TINY:-0}" <<'PYEOF'
import glob, os, sys
sys.path.insert(0, "bench")
import torch
from benchlib import load_scalars

work, outfile, steps, starts, tiny = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5] == "1"
device = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "CPU (no CUDA): not a GPU result"
TIMED = [
    ("calibration", "bench/cleanrl_td3.py", "eager", "cleanrl_td3_eager"),
    ("calibration", "baselines/td3_mlp.py", "eager", "td3_mlp_eager"),
    ("calibration", "baselines/td3_mlp.py", "compile", "td3_mlp_compile"),
    ("paper size", "td3_gpt.py", "eager", "td3_gpt_eager"),
    ("paper size", "td3_gpt.py", "compile", "td3_gpt_compile"),
    ("paper size", "sac_gpt.py", "eager", "sac_gpt_eager"),
    ("paper size", "sac_gpt.py", "compile", "sac_gpt_compile"),
]
SMOKE = [
    ("ppo_gpt.py", "--compile", "ppo_gpt_compile"),
    ("sac_gpt.py", "PushCube-v1, physx_cuda", "sac_gpt_physx_cuda"),
    ("sac_gpt_rgb.py", "PushCube-v1, physx_cuda", "sac_gpt_rgb_physx_cuda"),
]


def status(name):
    text = open(os.path.join(work, f"{name}.status")).read().strip()
    return "ok" if text == "0" else ("timed out" if text in ("124", "137") else (text if not text.isdigit() else f"exit {text}"))


def rates(name):
    """(env steps/s and ms per env step over the second half of the updating steps, mean charts/update_time in ms)"""
    runs = glob.glob(os.path.join(work, name, "runs", "*"))
    if not runs:
        return None
    events = load_scalars(runs[0]).get("charts/update_time", [])
    if len(events) < 2:
        return None
    half = [e for e in events if e[1] >= (starts + steps) / 2] or events[-2:]
    (w0, s0, _), (w1, s1, _) = (half[0] if len(half) > 1 else events[-2]), events[-1]
    rate = (s1 - s0) / (w1 - w0) if w1 > w0 else float("nan")
    host = 1e3 * sum(v for _, _, v in half) / len(half)
    return rate, 1e3 / rate, host


rows = [
    "| part | script | mode | env steps/s (wall, 2nd half) | ms per env step (wall) | charts/update_time (ms, host) | run |",
    "|---|---|---|---|---|---|---|",
]
for part, script, mode, name in TIMED:
    r = rates(name) if status(name) == "ok" else None
    cells = [f"{r[0]:.0f}", f"{r[1]:.2f}", f"{r[2]:.2f}"] if r else ["-", "-", "-"]
    rows.append(f"| {part} | {script} | {mode} | " + " | ".join(cells) + f" | {status(name)} |")
smoke = ["| smoke run | setting | run |", "|---|---|---|"]
smoke += [f"| {script} | {setting} | {status(name)} |" for script, setting, name in SMOKE]
command = f"STEPS={steps} STARTS={starts}{' TINY=1' if tiny else ''} bash bench/gpu_check.sh"
text = "\n".join(
    [
        f"# GPU check: {device}",
        "",
        f"HalfCheetah-v4, {steps} env steps per timed run, updates from step {starts}, "
        + ("tiny models (the script's CPU test)" if tiny else "paper sizes (each agent's defaults)")
        + ". LeanRL's H100 reference (not measured here): CleanRL's TD3 272 env steps/s, LeanRL's compiled TD3 936.",
        "",
        *rows,
        "",
        *smoke,
        "",
        f"Command: `{command}`",
        "",
    ]
)
open(outfile, "w").write(text)
print(text)
PYEOF
