"""Is baselines/td3_mlp.py a full-strength TD3? Study 1's td3_mlp HalfCheetah-v4 runs beside an independent TD3
(bench/cleanrl_td3.py, CleanRL's way of writing it, sharing no code with td3_mlp.py) run at the same protocol, and
beside Fujimoto et al.'s published TD3 learning curves, with REPRODUCTION.md's verdict rule (bench/verdict.py).

The published curves are the `learning_curves/<Env>/TD3_<Env>-v1_<seed>.npy` files of the TD3 authors' repository
(sfujim/TD3): 10 seeds, each 201 evaluations (the mean return of 10 deterministic episodes, every 5000 steps from step
0, so index k is step 5000 k), on gym's v1 MuJoCo envs. They are not copied here: --curves names a local copy of that
folder, and without it the report omits those rows. Protocol differences from this repository's runs, as the code
version the curves came from (that repository's first upload) sets them: v1 envs (mujoco-py) against v4, Adam at
its default learning rate 1e-3 against 3e-4, networks 400-300 against 256-256, batch 100 against 256, an episode's
updates made at its end (as many as its steps) against one after each step, 10 seeds against 3; 10000 random start
steps in both.

    python bench/published_td3.py --cleanrl-runs bench/results/cleanrl_td3_halfcheetah --curves PATH/learning_curves
"""

import argparse
import glob
import os
import shlex
import sys

import numpy as np

BENCH = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, BENCH)
import verdict  # noqa: E402
from benchlib import REPO, load_scalars, mean_se, provenance, write_report  # noqa: E402

RETURN_TAG = "eval/episodic_return"


def returns_at(run_dirs, step):
    """Each run's eval return at `step` (None where it has none there), and its highest after learning starts."""
    at, best = [], []
    for run in run_dirs:
        records = {s: v for _, s, v in load_scalars(run).get(RETURN_TAG, [])}  # a step logged twice: the last value
        at.append(records.get(step))
        after = [v for s, v in records.items() if 10000 < s <= step]
        best.append(max(after) if after else None)
    return at, best


def published(curves, env, step):
    """The published seeds' evaluations at `step` (index step / 5000), or [] where --curves lacks the env."""
    files = sorted(glob.glob(os.path.join(curves, env, f"TD3_{env}-v1_*.npy"))) if curves else []
    return [float(np.load(f)[step // 5000]) for f in files]


def runs_of(folder, prefix):
    return sorted(d for d in glob.glob(os.path.join(folder, f"{prefix}__*")) if os.path.isdir(d))


def fmt_values(values):
    values = [v for v in values if v is not None]
    if not values:
        return "-"
    m, se = mean_se(values)
    return f"{m:.1f} ± {se:.1f} (n={len(values)})" if len(values) > 1 else f"{m:.1f} (n=1)"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cleanrl-runs", default=os.path.join(BENCH, "results", "cleanrl_td3_halfcheetah"))
    p.add_argument("--study-runs", default=os.path.join(BENCH, "results", "paper", "runs", "mujoco"))
    p.add_argument("--curves", default=None, help="a local copy of sfujim/TD3's learning_curves folder")
    p.add_argument("--out", default=os.path.join(BENCH, "results", "cleanrl_td3_halfcheetah", "README.md"))
    opts = p.parse_args()
    command = shlex.join(["python", os.path.relpath(sys.argv[0], REPO)] + sys.argv[1:])
    arms = {
        "baselines/td3_mlp.py (study 1)": runs_of(opts.study_runs, "HalfCheetah-v4__td3_mlp"),
        "bench/cleanrl_td3.py": runs_of(opts.cleanrl_runs, "HalfCheetah-v4__cleanrl_td3"),
        "td3_gpt.py (study 1)": runs_of(opts.study_runs, "HalfCheetah-v4__td3_gpt"),
    }
    lines = [
        "# td3_mlp.py against an independent TD3 and the published TD3, HalfCheetah-v4",
        "",
        __doc__.split("\n\n")[0].replace("\n", " "),
        "",
        "Every run here: 100k env steps, learning starts at 10000, 10 deterministic evaluation episodes every 5000 steps "
        "(cleanrl_td3.py: `--eval-freq 5000 --eval-episodes 10`, its eval env seeded seed + 100000 as td3_mlp.py's), "
        "seeds 1 2 3, one torch thread. Final: the evaluation at the step named; best: the highest after learning "
        "starts up to it. Mean ± standard error over seeds.",
        "",
        "| arm | final at 50k | final at 100k | best up to 100k |",
        "|---|---|---|---|",
    ]
    values = {}
    for name, runs in arms.items():
        at50, _ = returns_at(runs, 50000)
        at100, best = returns_at(runs, 100000)
        values[name] = {"final": at100, "best": best, "50k": at50}
        lines.append(f"| {name} | {fmt_values(at50)} | {fmt_values(at100)} | {fmt_values(best)} |")
    fujimoto = {"50k": published(opts.curves, "HalfCheetah", 50000), "final": published(opts.curves, "HalfCheetah", 100000)}
    if fujimoto["final"]:
        values["Fujimoto et al. 2018, TD3 (published curves)"] = fujimoto
        lines.append(
            f"| Fujimoto et al. 2018, TD3 (published curves) | {fmt_values(fujimoto['50k'])} | "
            f"{fmt_values(fujimoto['final'])} | - |"
        )
    lines += [
        "",
        "## Verdicts",
        "",
        "The claim tested: td3_mlp.py performs as a full-strength TD3 does (parity), by REPRODUCTION.md's rule "
        "(bench/verdict.py): no difference detected unless |d| > 2 s.e. (Welch) with d's sign in most seed pairs. "
        "d = td3_mlp.py's mean minus the other's: positive where td3_mlp.py is higher.",
        "",
        "| td3_mlp.py against | measure | d ± s.e. | verdict |",
        "|---|---|---|---|",
    ]
    mlp = values["baselines/td3_mlp.py (study 1)"]
    for other in ("bench/cleanrl_td3.py", "Fujimoto et al. 2018, TD3 (published curves)"):
        for measure in ("50k", "final", "best"):
            if other not in values or measure not in values[other]:
                continue
            r = verdict.verdict(mlp[measure], values[other][measure], "parity")
            shown = "-" if r["verdict"] == verdict.NOT_MEASURED else verdict.fmt(r)
            label = {"50k": "eval return at 50k", "final": "eval return at 100k", "best": "best up to 100k"}[measure]
            lines.append(f"| {other} | {label} | {shown} | **{r['verdict']}** |")
    lines.append("")
    write_report(opts.out, lines + provenance(command, 1), command)


if __name__ == "__main__":
    main()
