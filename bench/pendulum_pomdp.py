"""Benchmark (not a test): td3_gpt_pomdp.py on Pendulum-P-v1 (velocity hidden).

Runs each config x seed one at a time as a subprocess (cwd = --work), skipping runs whose
event file already reaches the final step, then writes a markdown report, a plot and the raw
curves into --out.

    bench/pendulum_pomdp.sh                      # full sweep: 2 configs x 3 seeds x 15k steps
    bench/pendulum_pomdp.sh --report-only        # rebuild the report from existing logs
"""

import argparse
import datetime
import glob
import json
import math
import os
import platform
import shlex
import subprocess
import sys

BENCH = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(BENCH)
SCRIPT = os.path.join(REPO, "td3_gpt_pomdp.py")
ENV_ID = "Pendulum-P-v1"
TARGET = -250.0  # embed_concat_ctx10 must reach >= this on every seed
OBS_ONLY_CEIL = -600.0  # obs_only_ctx1 should stay <= this (it cannot infer the velocity)

CONFIGS = {
    "embed_concat_ctx10": ["--conditioning", "embed_concat", "--context-len", "10"],
    "obs_only_ctx1": ["--conditioning", "obs_only", "--context-len", "1"],
}
COMMON = ["--d-model", "64", "--d-ff", "128", "--eval-freq", "1000", "--eval-episodes", "10"]


def parse():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    p.add_argument("--steps", type=int, default=15000, help="--total-timesteps of each run")
    p.add_argument("--learning-starts", type=int, default=None, help="default: min(1000, steps // 3)")
    p.add_argument("--threads", type=int, default=1, help="OMP_NUM_THREADS of each run")
    p.add_argument("--report-only", action="store_true", help="skip running, rebuild the report from existing logs")
    p.add_argument("--work", default=os.path.join(BENCH, "work"), help="cwd of the runs (runs/ and logs/ go here)")
    p.add_argument("--out", default=os.path.join(BENCH, "results"), help="where the report, plot and json go")
    args = p.parse_args()
    if args.learning_starts is None:
        args.learning_starts = min(1000, args.steps // 3)
    return args


def load_scalars(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(run_dir, size_guidance={"scalars": 0})
    acc.Reload()
    tags = acc.Tags()["scalars"]
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in tags}


def find_run(work, config, seed, steps):
    """The newest run dir of (config, seed) whose eval curve ends exactly at `steps`, else None."""
    dirs = glob.glob(os.path.join(work, "runs", f"{ENV_ID}__{config}__{seed}__*"))
    for d in sorted(dirs, key=lambda d: int(d.rsplit("__", 1)[1]), reverse=True):
        evals = load_scalars(d).get("eval/episodic_return", [])
        if evals and evals[-1][0] == steps:
            return d
    return None


def run_one(args, config, seed):
    cmd = [sys.executable, SCRIPT, "--env-id", ENV_ID, "--seed", str(seed), "--exp-name", config,
           "--total-timesteps", str(args.steps), "--learning-starts", str(args.learning_starts)]
    cmd += COMMON + CONFIGS[config]
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
    log = os.path.join(args.work, "logs", f"{config}__{seed}__{args.steps}.log")
    print(f"[run] {config} seed {seed}: {shlex.join(cmd)}\n      log: {log}", flush=True)
    with open(log, "w") as f:
        rc = subprocess.call(cmd, cwd=args.work, env=env, stdout=f, stderr=subprocess.STDOUT)
    if rc != 0:
        print(f"[run] {config} seed {seed} FAILED (exit {rc}), see {log}", flush=True)


def mean_se(xs):
    n = len(xs)
    m = sum(xs) / n
    se = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1) / n) if n > 1 else float("nan")
    return m, se


def main():
    args = parse()
    command = shlex.join([sys.executable, os.path.abspath(sys.argv[0])] + sys.argv[1:])
    os.makedirs(os.path.join(args.work, "logs"), exist_ok=True)
    os.makedirs(args.out, exist_ok=True)

    if not args.report_only:
        for config in args.configs:
            for seed in args.seeds:
                done = find_run(args.work, config, seed, args.steps)
                if done:
                    print(f"[skip] {config} seed {seed}: {done} already reaches step {args.steps}", flush=True)
                else:
                    run_one(args, config, seed)

    # collect
    raw = {}
    for config in args.configs:
        raw[config] = {}
        for seed in args.seeds:
            d = find_run(args.work, config, seed, args.steps)
            if d is None:
                print(f"[report] {config} seed {seed}: no run reaching step {args.steps}, left out")
                continue
            s = load_scalars(d)
            raw[config][seed] = {
                "run_dir": d,
                "eval": s.get("eval/episodic_return", []),
                "update_time": s.get("charts/update_time", []),
                "sps": s.get("charts/SPS", []),
            }

    import torch

    now = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    lines = [f"# td3_gpt_pomdp.py on {ENV_ID}, {args.steps} steps", "",
             f"Common flags: `{' '.join(COMMON)} --total-timesteps {args.steps} --learning-starts {args.learning_starts}`", ""]
    passes = {}
    for config in args.configs:
        runs = raw[config]
        lines += [f"## {config} (`{' '.join(CONFIGS[config])}`)", "",
                  "| seed | final eval return | best eval return | update_time (s/step) | SPS |",
                  "|---|---|---|---|---|"]
        finals = []
        for seed, r in runs.items():
            final = r["eval"][-1][1]
            best = max(v for _, v in r["eval"])
            ut = sum(v for _, v in r["update_time"]) / len(r["update_time"]) if r["update_time"] else float("nan")
            sps = sum(v for _, v in r["sps"]) / len(r["sps"]) if r["sps"] else float("nan")
            finals.append(final)
            r.update(final=final, best=best, mean_update_time=ut, mean_sps=sps)
            lines.append(f"| {seed} | {final:.1f} | {best:.1f} | {ut:.4f} | {sps:.1f} |")
        if finals:
            m, se = mean_se(finals)
            lines += ["", f"Final eval return over {len(finals)} seed(s): **{m:.1f} +- {se:.1f}** (mean +- s.e.)"]
        complete = len(finals) == len(args.seeds)
        if config == "embed_concat_ctx10":
            ok = complete and all(f >= TARGET for f in finals)
            passes[config] = f"embed_concat ctx10 >= {TARGET:g} on every seed at {args.steps}: {'PASS' if ok else 'FAIL'}"
        else:
            ok = complete and all(f <= OBS_ONLY_CEIL for f in finals)
            passes[config] = f"obs_only ctx1 <= {OBS_ONLY_CEIL:g} on every seed at {args.steps}: {'PASS' if ok else 'FAIL'}"
        if not complete:
            passes[config] += f" (only {len(finals)}/{len(args.seeds)} seeds)"
        lines.append("")
    lines += ["## Target", ""] + [f"- {v}" for v in passes.values()]
    lines += ["", "## Provenance", "", f"- command: `{command}`",
              f"- machine: {platform.platform()}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
              f"OMP_NUM_THREADS={args.threads}", f"- date: {now}", ""]
    md = os.path.join(args.out, "pendulum_pomdp.md")
    with open(md, "w") as f:
        f.write("\n".join(lines))

    with open(os.path.join(args.out, "pendulum_pomdp.json"), "w") as f:
        json.dump({"env_id": ENV_ID, "steps": args.steps, "command": command, "date": now,
                   "configs": {c: {str(s): r for s, r in runs.items()} for c, runs in raw.items()}}, f, indent=1)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for config, runs in raw.items():
        if not runs:
            continue
        steps = sorted(set.intersection(*[{s for s, _ in r["eval"]} for r in runs.values()]))
        curves = [dict(r["eval"]) for r in runs.values()]
        stats = [mean_se([c[s] for c in curves]) for s in steps]
        mean = [m for m, _ in stats]
        se = [0.0 if math.isnan(e) else e for _, e in stats]
        ax.plot(steps, mean, label=f"{config} ({len(runs)} seeds)")
        ax.fill_between(steps, [m - e for m, e in zip(mean, se)], [m + e for m, e in zip(mean, se)], alpha=0.25)
    ax.axhline(TARGET, ls="--", color="k", lw=1, label=f"target {TARGET:g}")
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval/episodic_return")
    ax.set_title(f"{ENV_ID}: mean +- s.e. over seeds")
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "pendulum_pomdp.png"), dpi=120)

    print(open(md).read())
    print(f"wrote {args.out}/pendulum_pomdp.{{md,png,json}}")
    print(f"made by: {command}")


if __name__ == "__main__":
    main()
