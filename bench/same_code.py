"""Does this checkout's code compute what revision REV computed? Short runs of the campaign's agents, bit for bit.

A campaign (bench/campaign.sh) runs at one commit; when it moves to a new machine it may continue at another, and
its finished runs come from the first. This runs each campaign setting below twice, with the same flags and seed on
one torch thread: once with REV's script (a temporary git worktree) and once with this checkout's, and compares
every scalar both logs hold (losses, Q-values, gradient norms, training and evaluation returns, early rewards) at
every step, exactly. Timing tags (charts/SPS, charts/update_time) are left out: they measure the machine.
--every-agent adds the agents no campaign sweep runs (SAC, PPO, TD3-GTrXL) on Pendulum-v1, for a change that touches
every agent (the rollout agents with their own short flags: one update phase of 256 steps in 4 minibatches, twice).

    python bench/same_code.py --ref c4986ca   # writes bench/results/same_code.md
"""

import argparse
import os
import shlex
import subprocess
import sys
import tempfile

from benchlib import BENCH, REPO, curve, load_scalars, provenance, write_report

TIMING = ("charts/SPS", "charts/update_time")
# (script, flags): every agent and switch of the campaign's sweeps (sweeps/cpu_*.sh), at their own defaults
SETTINGS = [
    ("td3_gpt.py", ["--env-id", "HalfCheetah-v4"]),
    ("td3_gpt.py", ["--env-id", "HalfCheetah-v4", "--sharing", "shared"]),
    ("td3_gpt.py", ["--env-id", "HalfCheetah-v4", "--sharing", "frozen"]),
    ("baselines/td3_mlp.py", ["--env-id", "HalfCheetah-v4"]),
    ("baselines/td3_mlp.py", ["--env-id", "Hopper-v4"]),
    ("baselines/td3_lstm.py", ["--env-id", "HalfCheetah-v4", "--lstm-hidden", "128"]),  # study 1's sweep names the width
    ("td3_gpt_pomdp.py", ["--env-id", "Hopper-P-v4", "--conditioning", "obs_only"]),
    ("td3_gpt_pomdp.py", ["--env-id", "Hopper-P-v4", "--conditioning", "embed_concat"]),
]

PPO_STEPS = ["--num-steps", "256", "--num-minibatches", "4", "--update-epochs", "2"]
OTHER_AGENTS = [  # (script, flags): --every-agent's settings, each at its own defaults but for the env and step counts
    ("sac_gpt.py", ["--env-id", "Pendulum-v1"]),
    ("baselines/sac_mlp.py", ["--env-id", "Pendulum-v1"]),
    ("baselines/sac_lstm.py", ["--env-id", "Pendulum-v1"]),
    ("baselines/td3_gtrxl.py", ["--env-id", "Pendulum-v1"]),
    ("ppo_gpt.py", ["--env-id", "Pendulum-v1", *PPO_STEPS]),
    ("baselines/ppo_mlp.py", ["--env-id", "Pendulum-v1", *PPO_STEPS]),
    ("baselines/ppo_gru.py", ["--env-id", "Pendulum-v1", *PPO_STEPS]),
    ("baselines/ppo_gtrxl.py", ["--env-id", "Pendulum-v1", *PPO_STEPS]),
]


def run(root, script, flags, work):
    """One short run of root's script in work; returns its scalars {tag: [(step, value)]}."""
    cmd = [sys.executable, os.path.join(root, script), *flags]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1", WANDB_MODE="offline")
    proc = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{shlex.join(cmd)} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    (folder,) = os.listdir(os.path.join(work, "runs"))
    scalars = load_scalars(os.path.join(work, "runs", folder))
    return {tag: curve(scalars, tag) for tag in scalars}


def compare(old, new):
    """(tags compared, values compared, the differences: [(tag, why)])."""
    tags = sorted((set(old) | set(new)) - set(TIMING))
    diffs, n = [], 0
    for tag in tags:
        if tag not in old or tag not in new:
            diffs.append((tag, f"logged only by {'this checkout' if tag in new else 'REV'}"))
            continue
        a, b = old[tag], new[tag]
        if [s for s, _ in a] != [s for s, _ in b]:
            diffs.append((tag, f"steps differ: {[s for s, _ in a][:5]}... against {[s for s, _ in b][:5]}..."))
            continue
        n += len(a)
        for (step, x), (_, y) in zip(a, b):
            if x != y:
                diffs.append((tag, f"step {step}: {x!r} against {y!r}"))
                break
    return len(tags), n, diffs


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ref", required=True, help="the revision to compare with (a commit, a tag, a branch)")
    p.add_argument("--steps", type=int, default=1200, help="env steps per run (learning starts 200 before its end)")
    p.add_argument("--every-agent", action="store_true", help="also the agents no campaign sweep runs (OTHER_AGENTS)")
    p.add_argument("--out", default=os.path.join(BENCH, "results", "same_code.md"))
    opts = p.parse_args()
    command = shlex.join(["python", os.path.relpath(sys.argv[0], REPO)] + sys.argv[1:])
    git = lambda *a: subprocess.run(["git", "-C", REPO, *a], capture_output=True, text=True, check=True).stdout.strip()  # noqa: E731
    ref, head = git("rev-parse", "--short", opts.ref), git("rev-parse", "--short", "HEAD")
    dirty = [line.split(maxsplit=1)[1] for line in git("status", "--porcelain", "--untracked-files=no").splitlines()]
    common = ["--total-timesteps", str(opts.steps), "--learning-starts", str(opts.steps - 200), "--log-freq", "50"]
    common += ["--eval-freq", str(opts.steps), "--eval-episodes", "2", "--seed", "1", "--no-cuda"]
    # the rollout agents (no replay buffer, no --learning-starts or --log-freq): two update phases of 256 steps
    rollout = ["--total-timesteps", "512", "--eval-freq", "512", "--eval-episodes", "2", "--seed", "1", "--no-cuda"]
    settings = SETTINGS + (OTHER_AGENTS if opts.every_agent else [])
    rows, same = [], True
    with tempfile.TemporaryDirectory() as tmp:
        old_root = os.path.join(tmp, "ref")
        subprocess.run(["git", "-C", REPO, "worktree", "add", "--detach", old_root, opts.ref], check=True, capture_output=True)
        try:
            for script, flags in settings:
                logs = []
                for name, root in (("ref", old_root), ("head", REPO)):
                    work = os.path.join(tmp, f"{name}-{len(rows)}")
                    os.makedirs(work)
                    logs.append(run(root, script, [*flags, *(rollout if "ppo" in script else common)], work))
                tags, values, diffs = compare(*logs)
                same = same and not diffs
                rows.append((script, " ".join(flags), tags, values, diffs))
                print(f"{script} {' '.join(flags)}: {tags} tags, {values} values, {len(diffs)} differences", flush=True)
        finally:
            subprocess.run(["git", "-C", REPO, "worktree", "remove", "--force", old_root], capture_output=True)
    changes = f" (with uncommitted changes to {', '.join(dirty)})" if dirty else ""
    lines = [
        f"# Same code? {head} against {ref}, short runs bit for bit",
        "",
        f"Each setting ran with {ref}'s script and with {head}'s"
        f"{changes}: "
        f"`{' '.join(common)}`"
        + (f" (the PPO agents: `{' '.join(rollout)}`)" if opts.every_agent else "")
        + ", one torch thread. Every scalar both logs hold is compared at every step, exactly "
        f"(timing tags {', '.join(TIMING)} left out).",
        "",
        f"**{'Every value is the same' if same else 'Some values differ'}.**",
        "",
        "| script | flags | tags | values compared | differences |",
        "|---|---|---|---|---|",
    ]
    for script, flags, tags, values, diffs in rows:
        what = "none" if not diffs else "; ".join(f"{t}: {why}" for t, why in diffs[:3]) + (" ..." if len(diffs) > 3 else "")
        lines.append(f"| {script} | `{flags}` | {tags} | {values} | {what} |")
    lines += [""] + provenance(command, 1)
    write_report(opts.out, lines, command)


if __name__ == "__main__":
    main()
