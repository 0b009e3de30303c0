"""Update time of the arms of REPRODUCTION.md's planned studies (7, 8, 9 and 11), and what a run would cost.

Each arm runs a short real run on HalfCheetah-v4 (its study's main env; an MLP's or a GTrXL's update barely depends on
the env's shapes) on one torch thread, as the campaign's runs do, and this reads the charts/update_time it logs
(seconds of update per env step; the first log window, which holds one-off warm-up, is left out). td3_gpt.py at its
paper size runs in the same call as the anchor: the machine is shared and noisy, so each arm is given as a ratio to
it, and a run's hours are estimated from that ratio and what a td3_gpt run of study 1's took on the machine
(--anchor-hours: 100k steps, 90k of them updated, both cores busy; 1.3 h on the first machine, 2.6 h on the AMD EPYC
one): ratio x anchor hours x updated steps / 90000, where a TD3 run updates from its learning start (10000) to its
budget. A PPO run's hours are mostly env steps and evaluations, which this does not time. With --ref REV the same arms
from git revision REV (a temporary worktree) are timed in the same call, each beside this checkout's: the speed-up of a
change, like with like on a noisy machine.

    python bench/study_update_time.py          # writes bench/results/study_update_time.md
    python bench/study_update_time.py --only "td3_gpt --conditioning" --ref HEAD~1 --anchor-hours 2.6 \
        --out bench/results/study_update_time_conditioning.md
"""

import argparse
import datetime
import os
import shlex
import subprocess
import sys
import tempfile

import numpy as np
from benchlib import REPO, provenance

LEARNING_STARTS = 10000  # the campaign's
TD3_GPT_UPDATED = 90000  # study 1's td3_gpt runs: the steps a 100k run updates (--anchor-hours: what it took)
MAX_HOURS = 2.5  # every campaign run must finish within about this much of one core
TD3_SHORT = ["--learning-starts", "200", "--buffer-size", "20000"]  # and 4 log windows of the timed updates
PPO_SHORT = ["--total-timesteps", "6144"]  # 3 rollouts of 2048: 3 log windows
# (study, arm, script, flags, the study's budget, updates timed): arm names as the studies' sweeps name them
ARMS = [
    ("anchor", "td3_gpt (paper size, study 1)", "td3_gpt.py", [], 100000, 400),
    ("7", "td3_gpt --conditioning interleaved", "td3_gpt.py", ["--conditioning", "interleaved"], 50000, 400),
    ("7", "td3_gpt --conditioning cross_attn (actions query)", "td3_gpt.py", ["--conditioning", "cross_attn"], 50000, 400),
    (
        "7",
        "td3_gpt --conditioning cross_attn --cross-attn-order obs_query",
        "td3_gpt.py",
        ["--conditioning", "cross_attn", "--cross-attn-order", "obs_query"],
        50000,
        400,
    ),
    ("9", "td3_gpt --conditioning embed_concat", "td3_gpt.py", ["--conditioning", "embed_concat"], 60000, 400),
    ("8", "td3_gtrxl", "baselines/td3_gtrxl.py", [], 75000, 400),
    ("8", "ppo_gpt", "ppo_gpt.py", [], 75000, None),
    ("8", "ppo_mlp", "baselines/ppo_mlp.py", [], 75000, None),
    ("8", "ppo_gtrxl", "baselines/ppo_gtrxl.py", [], 75000, None),
    ("11a", "td3_gpt --model-size 51k", "td3_gpt.py", ["--model-size", "51k"], 100000, 400),
    ("11a", "td3_mlp (default: 2 x 256, study 1)", "baselines/td3_mlp.py", [], 100000, 400),
    ("11a", "td3_mlp --model-size 51k", "baselines/td3_mlp.py", ["--model-size", "51k"], 100000, 400),
    ("11a", "td3_mlp --model-size 320k", "baselines/td3_mlp.py", ["--model-size", "320k"], 100000, 400),
    ("11a", "td3_mlp --model-size 1m", "baselines/td3_mlp.py", ["--model-size", "1m"], 100000, 300),
    ("11a", "td3_mlp --model-size 5m", "baselines/td3_mlp.py", ["--model-size", "5m"], 100000, 200),
    ("11b", "td3_mlp --encoder shared", "baselines/td3_mlp.py", ["--encoder", "shared"], 100000, 400),
    ("11b", "td3_mlp --encoder separate", "baselines/td3_mlp.py", ["--encoder", "separate"], 100000, 400),
    ("11b", "td3_mlp --encoder frozen", "baselines/td3_mlp.py", ["--encoder", "frozen"], 100000, 400),
]


def update_time(script, flags, updates, root=REPO):
    """The median over a short run's log windows (the first left out) of charts/update_time, and the windows read, of
    the script of the checkout at root."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    short = (
        PPO_SHORT
        if updates is None
        else TD3_SHORT + ["--total-timesteps", str(200 + updates), "--log-freq", str(updates // 4)]
    )
    with tempfile.TemporaryDirectory() as work:
        cmd = [sys.executable, os.path.join(root, script), "--env-id", "HalfCheetah-v4", "--eval-freq", "0"]
        cmd += ["--eval-episodes", "1", "--no-cuda", *short, *flags]
        subprocess.run(cmd, cwd=work, env=dict(os.environ, OMP_NUM_THREADS="1"), check=True, capture_output=True)
        run = os.path.join(work, "runs", os.listdir(os.path.join(work, "runs"))[0])
        acc = EventAccumulator(run)
        acc.Reload()
        values = [e.value for e in acc.Scalars("charts/update_time")][1:]
    return float(np.median(values)), len(values)


def hours(ratio, budget, ppo, anchor_hours):
    updated_steps = budget if ppo else budget - LEARNING_STARTS
    return ratio * anchor_hours * updated_steps / TD3_GPT_UPDATED


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=os.path.join(REPO, "bench", "results", "study_update_time.md"))
    parser.add_argument("--only", nargs="+", help="only the arms whose name starts with one of these")
    parser.add_argument("--ref", help="also time the arms of this git revision, each beside this checkout's")
    parser.add_argument(
        "--anchor-hours",
        type=float,
        default=1.3,
        help="what a 100k-step td3_gpt run of study 1 took on this machine, both cores busy (1.3 on the first machine)",
    )
    opts = parser.parse_args()
    arms = [a for a in ARMS if a[0] == "anchor" or not opts.only or any(a[1].startswith(o) for o in opts.only)]
    ref_root = None
    if opts.ref:
        ref_root = tempfile.mkdtemp(prefix="study_update_time_ref_")
        subprocess.run(["git", "-C", REPO, "worktree", "add", "--detach", ref_root, opts.ref], check=True, capture_output=True)
    rows, anchor, ref_anchor = [], None, None
    try:
        for study, arm, script, flags, budget, updates in arms:
            seconds, windows = update_time(script, flags, updates)
            ref = update_time(script, flags, updates, ref_root)[0] if ref_root else None
            anchor = seconds if study == "anchor" else anchor
            ref_anchor = ref if study == "anchor" else ref_anchor
            h = hours(seconds / anchor, budget, updates is None, opts.anchor_hours)
            rows.append((study, arm, seconds, windows, seconds / anchor, budget, h, ref, ref and ref / ref_anchor))
            print(
                f"{arm}: {seconds * 1000:.1f} ms per env step ({windows} windows), a {budget}-step run about {h:.2f} h"
                + (f"; {opts.ref}: {ref * 1000:.1f} ms" if ref else ""),
                flush=True,
            )
    finally:
        if ref_root:
            subprocess.run(["git", "-C", REPO, "worktree", "remove", "--force", ref_root], capture_output=True)
    ref_head = f" | {opts.ref} update (ms) | {opts.ref} / td3_gpt | speed-up vs {opts.ref}" if opts.ref else ""
    lines = [
        "# Update time of the planned studies' arms",
        "",
        "charts/update_time (ms of update per env step) of a short HalfCheetah-v4 run on one thread, the median over its "
        "log windows but the first; ratio: to td3_gpt.py's in this call. Hours: a run of the study's budget, the ratio x "
        f"{opts.anchor_hours} h (what study 1's td3_gpt runs of 100k took on this machine, both cores busy) x updated "
        f"steps / {TD3_GPT_UPDATED}; runs over {MAX_HOURS} h of a core do not fit a session here."
        + (
            f" {opts.ref}: the same arms from git revision {opts.ref}, each timed beside this checkout's; speed-up: its "
            "update time over this checkout's."
            if opts.ref
            else ""
        ),
        "",
        "| study | arm | update (ms per env step) | windows | / td3_gpt | budget | hours a run (estimate) | fits"
        + ref_head
        + " |",
        "|---|---|---|---|---|---|---|---|" + "---|" * (3 if opts.ref else 0),
    ]
    for (study, arm, seconds, windows, ratio, budget, h, ref, ref_ratio), (*_, updates) in zip(rows, arms):
        fits = "yes" if h <= MAX_HOURS else "no"
        if updates is None:  # PPO: env steps and evaluations, not updates, take most of a run
            h = f"{h:.2f} of updates (study 6's ppo_gru runs of 73728 steps took 11-16 min)"
        else:
            h = f"{h:.2f}"
        cells = f" {ref * 1000:.1f} | {ref_ratio:.2f} | {ref / seconds:.2f} |" if ref else ""
        lines.append(f"| {study} | {arm} | {seconds * 1000:.1f} | {windows} | {ratio:.2f} | {budget} | {h} | {fits} |" + cells)
    command = shlex.join(["python", "bench/study_update_time.py"] + sys.argv[1:])
    lines += [""] + provenance(command, 1)
    with open(opts.out, "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"\ncommand: {command}\nwrote {os.path.relpath(opts.out, REPO)} ({datetime.date.today()})")


if __name__ == "__main__":
    main()
