"""Benchmark (not a test): baselines/odt.py, the Online Decision Transformer baseline, in two parts.

--part pendulum (default): Pendulum-v1, 3 seeds x 15k env steps, ODT started online from 10 random-policy episodes
(no offline data: not ODT's published setting), against the random policy and baselines/td3_mlp.py at the same
budget. ODT keeps its published settings (K 20, eval context 5, 300 updates per rollout, replay of 1000
trajectories, LAMB lr 1e-4 / wd 5e-4, warm-up 10000 updates, clip 0.25, dropout 0.1, temperature 0.1 tuned against
-act_dim, returns-to-go / 1000) except the sizes, cut for one CPU thread: d_model 32, 1 layer, 4 heads, batch 64
(published: 512, 4 layers, 4 heads, batch 256, about 17.5 s per update on one CPU thread here, 0.035 s at the cut
size). Pendulum has no published return targets: odt.py's rule gives 0 for both (Pendulum's largest return).
td3_mlp.py runs with bench/mlp_pendulum.py's flags (learning starts 1000). The random policy is scored on the same
eval seeds (10 episodes per seed).

--part halfcheetah: HalfCheetah-v4, the paper's ODT setting: td3_mlp.py for 100k steps with --save-model
--save-buffer (the offline data), ODT pretrained on its replay buffer (5000 updates) then 50k online steps, against
td3_gpt.py at the same total, 150k steps; they run in that order: td3_mlp, td3_gpt, ODT. Every run checkpoints and a
rerun of this command resumes each unfinished run from its newest checkpoint.pt. --odt-size published (the default)
is ODT's size (a GPU's work: about 97 hours of updates on one CPU thread; add --cuda on a GPU machine, resumed runs
move to it); --odt-size cpu uses the Pendulum part's cut. --tiny shrinks every budget to check the code path in
minutes.

Runs one at a time as subprocesses (cwd = --work, OMP_NUM_THREADS = --threads), skipping finished runs, then writes
odt_<part>.md (tables, mean +- s.e., the command, machine and date), odt_<part>.png (eval curves) and
odt_<part>.json (the raw curves) into --out.

    .venv/bin/python bench/odt.py                         # Pendulum part: 3 seeds x (ODT, td3_mlp, random)
    .venv/bin/python bench/odt.py --part halfcheetah      # hours; rerun to continue
    .venv/bin/python bench/odt.py --part halfcheetah --only odt   # one run of the part (another on the other core)
    .venv/bin/python bench/odt.py --report-only [--part P]
"""

import argparse
import glob
import json
import math
import os
import shlex
import sys

from benchlib import BENCH, REPO, curve, load_scalars, mean_se, provenance, run_logged

ODT = os.path.join(REPO, "baselines", "odt.py")
TD3_MLP = os.path.join(REPO, "baselines", "td3_mlp.py")
TD3_GPT = os.path.join(REPO, "td3_gpt.py")
CPU_SIZE = ["--d-model", "32", "--n-layer", "1", "--n-head", "4", "--batch-size", "64"]
"""ODT's sizes cut for one CPU thread (published: --d-model 512 --n-layer 4 --n-head 4 --batch-size 256)"""
EVAL = ["--eval-episodes", "10", "--no-cuda"]
"""Pendulum part: eval flags of every run"""


def parse():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--part", choices=["pendulum", "halfcheetah"], default="pendulum")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="default: 1 2 3 (pendulum), 1 (halfcheetah)")
    p.add_argument(
        "--odt-size",
        choices=["published", "cpu"],
        default="published",
        help="halfcheetah part: ODT's published size or the Pendulum part's CPU cut",
    )
    p.add_argument("--cuda", action="store_true", help="halfcheetah part: let the runs use a GPU (default: --no-cuda)")
    p.add_argument(
        "--only",
        nargs="+",
        choices=["source", "td3_gpt", "odt"],
        default=None,
        help="halfcheetah part: run only these runs (the others are reported where finished), e.g. two commands on two cores",
    )
    p.add_argument("--tiny", action="store_true", help="tiny budgets, to check the code path (not a result)")
    p.add_argument("--threads", type=int, default=1, help="OMP_NUM_THREADS of each run")
    p.add_argument("--report-only", action="store_true", help="skip running, rebuild the report from existing logs")
    p.add_argument("--work", default=os.path.join(BENCH, "work", "odt"), help="cwd of the runs (runs/ and logs/ go here)")
    p.add_argument("--out", default=os.path.join(BENCH, "results"), help="where the report, plot and json go")
    args = p.parse_args()
    if args.seeds is None:
        args.seeds = [1, 2, 3] if args.part == "pendulum" else [1]
    return args


class Run:
    """One agent run: its command flags, the step its eval curve must end at, and its run-folder prefix."""

    def __init__(self, label, script, env_id, exp_name, seed, last_step, flags):
        self.label, self.script, self.env_id, self.exp_name = label, script, env_id, exp_name
        self.seed, self.last_step, self.flags = seed, last_step, flags

    def argv(self):
        return [*self.flags, "--env-id", self.env_id, "--exp-name", self.exp_name, "--seed", str(self.seed)]

    def dirs(self, work):
        """This run's folders, newest first."""
        found = glob.glob(os.path.join(work, "runs", f"{self.env_id}__{self.exp_name}__{self.seed}__*"))
        return sorted(found, key=lambda d: int(d.rsplit("__", 1)[1]), reverse=True)

    def finished(self, work):
        for d in self.dirs(work):
            values = curve(load_scalars(d), "eval/episodic_return")
            if (
                values
                and values[-1][0] == self.last_step
                and os.path.exists(os.path.join(d, f"{self.exp_name}.cleanrl_model"))
            ):
                return d
            if values and values[-1][0] == self.last_step and "--save-model" not in self.flags:
                return d
        return None

    def resumable(self, work):
        for d in self.dirs(work):
            if os.path.exists(os.path.join(d, "checkpoint.pt")):
                return os.path.join(d, "checkpoint.pt")
        return None


def execute(run, args, extra=()):
    """Run unless finished; resume from the newest checkpoint.pt where one exists."""
    done = run.finished(args.work)
    if done:
        print(f"[skip] {run.label} seed {run.seed}: {done} is finished", flush=True)
        return done
    log = os.path.join(args.work, "logs", f"{run.exp_name}__{run.seed}.log")
    resume = run.resumable(args.work)
    if resume:  # odt.py takes this command's --cuda/--no-cuda on a resume; the other agents keep the checkpoint's
        cuda = [f for f in run.flags if f in ("--cuda", "--no-cuda")]
        cmd = [sys.executable, run.script, "--resume", os.path.relpath(resume, args.work), *cuda]
        log = log[: -len(".log")] + f"__resume{len(glob.glob(log[: -len('.log')] + '__resume*'))}.log"
    else:
        cmd = [sys.executable, run.script, *run.argv(), *extra]
    run_logged(cmd, args.work, log, args.threads)
    return run.finished(args.work)


def edge_actions(model_path, low=-1.0, high=1.0):
    """Of a checkpoint's replay buffer: the fraction of action components at the edge of the action box (within
    odt.py's 1e-6, where the inverse tanh of ODT's likelihood is largest), and of steps with one such component."""
    import torch

    buffer = torch.load(model_path, map_location="cpu", weights_only=False)["buffer"]
    actions = buffer["actions"][: min(buffer["t"], len(buffer["actions"]))]
    actions = actions.reshape(-1, actions.shape[-1])
    edge = (actions <= low + 1e-6) | (actions >= high - 1e-6)
    return edge.float().mean().item(), edge.any(1).float().mean().item()


def summary(d, tag="eval/episodic_return"):
    s = load_scalars(d)
    evals = curve(s, tag)
    walls = [w for values in s.values() for w, _, _ in values]
    return {
        "run_dir": d,
        "eval": evals,
        "final": evals[-1][1] if evals else float("nan"),
        "best": max(v for _, v in evals) if evals else float("nan"),
        "minutes": (max(walls) - min(walls)) / 60 if walls else float("nan"),
    }


def fmt(m_se):
    m, se = m_se
    return f"{m:.1f} +- {se:.1f}" if not math.isnan(se) else f"{m:.1f}"


def random_returns(env_id, seeds, episodes=10):
    """The uniform random policy on each seed's eval env seeds (the agents' eval env: seed + 100000)."""
    import gymnasium as gym

    out = {}
    for seed in seeds:
        env = gym.make(env_id)
        env.action_space.seed(seed + 100_000)
        returns = []
        for k in range(episodes):
            env.reset(seed=seed + 100_000 if k == 0 else None)
            total, done = 0.0, False
            while not done:
                _, r, term, trunc, _ = env.step(env.action_space.sample())
                total += float(r)
                done = term or trunc
            returns.append(total)
        env.close()
        out[seed] = sum(returns) / len(returns)
    return out


def plot(path, title, series, xlabel="env steps"):
    """series: {label: [(step, mean, se), ...]} -> one line each with its s.e. band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, points in series.items():
        if not points:
            continue
        xs, ms = [p[0] for p in points], [p[1] for p in points]
        es = [0.0 if math.isnan(p[2]) else p[2] for p in points]
        if len(points) == 1:
            ax.axhline(ms[0], ls="--", lw=1, color="k", label=label)
            continue
        ax.plot(xs, ms, label=label)
        ax.fill_between(xs, [m - e for m, e in zip(ms, es)], [m + e for m, e in zip(ms, es)], alpha=0.25)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("eval/episodic_return")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def mean_curve(runs):
    """[(step, mean, se)] over the steps every run evaluated at."""
    if not runs:
        return []
    steps = sorted(set.intersection(*[{s for s, _ in r["eval"]} for r in runs]))
    curves = [dict(r["eval"]) for r in runs]
    return [(s, *mean_se([c[s] for c in curves])) for s in steps]


# ------------------------------------------------------------------------------------------ Pendulum


def pendulum(args, command):
    steps = 1200 if args.tiny else 15000
    odt_flags = [*CPU_SIZE, "--total-timesteps", str(steps), "--eval-freq", "1000", *EVAL]
    if args.tiny:
        odt_flags += ["--updates-per-rollout", "3", "--prefill-episodes", "2"]
    mlp_flags = [
        "--total-timesteps",
        str(steps),
        "--learning-starts",
        str(min(1000, steps // 3)),
        "--eval-freq",
        "1000",
        *EVAL,
    ]
    env_id = "Pendulum-v1"
    agents = {"odt": (ODT, "odt_pendulum", odt_flags), "td3_mlp": (TD3_MLP, "td3_mlp_pendulum", mlp_flags)}
    results = {name: {} for name in agents}
    for seed in args.seeds:
        for name, (script, exp, flags) in agents.items():
            run = Run(name, script, env_id, exp, seed, steps, flags)
            d = run.finished(args.work) if args.report_only else execute(run, args)
            if d is None:
                print(f"[report] {name} seed {seed}: no finished run, left out")
            else:
                results[name][seed] = summary(d)
    rand = random_returns(env_id, args.seeds)

    lines = [
        f"# baselines/odt.py on {env_id}: {steps} env steps, {len(args.seeds)} seed(s), vs td3_mlp.py and random",
        "",
        "ODT starts online from 10 random-policy episodes (no offline data, not ODT's published setting), with its "
        "published settings except the sizes, cut for one CPU thread (see the flags). Eval: deterministic policy, "
        "10 episodes, every 1000 steps; ODT's eval and online return targets are 0 (odt.py's rule for Pendulum).",
        "",
        f"- ODT flags: `{' '.join(odt_flags)}` (the rest are odt.py's defaults)",
        f"- td3_mlp flags: `{' '.join(mlp_flags)}` (bench/mlp_pendulum.py's)",
        "",
        "| seed | ODT final | ODT best | td3_mlp final | td3_mlp best | random policy | ODT wall (min) | td3_mlp wall (min) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    nan = float("nan")
    for seed in args.seeds:
        o, m = results["odt"].get(seed, {}), results["td3_mlp"].get(seed, {})
        lines.append(
            f"| {seed} | {o.get('final', nan):.1f} | {o.get('best', nan):.1f} | {m.get('final', nan):.1f} "
            f"| {m.get('best', nan):.1f} | {rand[seed]:.1f} | {o.get('minutes', nan):.1f} | {m.get('minutes', nan):.1f} |"
        )
    lines += ["", "| agent | final eval return (mean +- s.e.) | best eval return | seeds |", "|---|---|---|---|"]
    for name in agents:
        rs = list(results[name].values())
        if rs:
            lines.append(
                f"| {name} | **{fmt(mean_se([r['final'] for r in rs]))}** | {fmt(mean_se([r['best'] for r in rs]))} | "
                f"{len(rs)} |"
            )
    lines.append(f"| random policy | {fmt(mean_se(list(rand.values())))} | | {len(rand)} |")
    if not args.tiny:  # Pendulum's episodes are 200 steps: 10 random ones, then one rollout + 300 updates per 200 steps
        updates = (steps - 10 * 200) // 200 * 300
        lines += [
            "",
            f"ODT makes {updates} updates in this budget (300 after each 200-step rollout); its learning rate "
            "warms up linearly over the first 10000 of them (the published warm-up).",
        ]
    lines += ["", *provenance(command, args.threads)]
    name = "odt_pendulum" + ("_tiny" if args.tiny else "")
    write(
        args,
        name,
        lines,
        {
            "env_id": env_id,
            "steps": steps,
            "command": command,
            "random": rand,
            "runs": {a: {str(s): r for s, r in rs.items()} for a, rs in results.items()},
        },
    )
    plot(
        os.path.join(args.out, f"{name}.png"),
        f"ODT vs td3_mlp on {env_id}: mean +- s.e. over seeds",
        {
            f"odt.py ({len(results['odt'])} seeds)": mean_curve(list(results["odt"].values())),
            f"td3_mlp.py ({len(results['td3_mlp'])} seeds)": mean_curve(list(results["td3_mlp"].values())),
            "random policy": [(0, *mean_se(list(rand.values())))],
        },
    )


# ------------------------------------------------------------------------------------------ HalfCheetah


def halfcheetah(args, command):
    env_id = "HalfCheetah-v4"
    if args.tiny:
        offline, online, ls, ck, episodes = 2000, 2000, 1000, 1000, "1"
        odt_extra = ["--pretrain-updates", "4", "--updates-per-rollout", "2", *CPU_SIZE, "--pretrain-checkpoint-freq", "2"]
        gpt_extra = ["--d-model", "16", "--d-ff", "16", "--batch-size", "16"]
    else:
        offline, online, ls, ck, episodes = 100_000, 50_000, 25_000, 10_000, "10"
        odt_extra = [*(CPU_SIZE if args.odt_size == "cpu" else []), "--pretrain-checkpoint-freq", "250"]
        gpt_extra = []
    total = offline + online
    common = ["--eval-episodes", episodes, "--cuda" if args.cuda else "--no-cuda", "--save-model", "--save-buffer"]
    mlp_flags = [
        "--total-timesteps",
        str(offline),
        "--learning-starts",
        str(ls),
        "--eval-freq",
        str(ck),
        "--checkpoint-freq",
        str(ck),
        *common,
    ]
    gpt_flags = [
        "--total-timesteps",
        str(total),
        "--learning-starts",
        str(ls),
        "--eval-freq",
        str(ck),
        "--checkpoint-freq",
        str(ck),
        *common,
        *gpt_extra,
    ]
    odt_flags = [
        "--total-timesteps",
        str(online),
        "--eval-freq",
        str(ck // 2),
        "--checkpoint-freq",
        str(ck // 2),
        *common,
        *odt_extra,
    ]
    size = "cpu" if args.odt_size == "cpu" or args.tiny else "published"
    tag = "_tiny" if args.tiny else ""
    results = {}

    def run_or_find(key, run, extra=()):  # the finished run's folder, or None
        skip = args.report_only or (args.only is not None and key not in args.only)
        return run.finished(args.work) if skip else execute(run, args, extra)

    # order: the offline data, td3_gpt (about 2 h on one CPU thread), then ODT (the longest; resumable)
    for seed in args.seeds:
        r = results.setdefault(seed, {})
        source = Run("td3_mlp (offline data)", TD3_MLP, env_id, f"td3_mlp_halfcheetah_source{tag}", seed, offline, mlp_flags)
        d_src = run_or_find("source", source)
        if d_src is not None:
            r["source"] = summary(d_src)
        gpt = Run("td3_gpt", TD3_GPT, env_id, f"td3_gpt_halfcheetah{tag}", seed, total, gpt_flags)
        d = run_or_find("td3_gpt", gpt)
        if d is not None:
            r["td3_gpt"] = summary(d)
        if d_src is None:
            print(f"[report] seed {seed}: the td3_mlp source run has not finished; ODT waits for it")
            continue
        model = os.path.join(d_src, f"{source.exp_name}.cleanrl_model")
        r["edge"] = edge_actions(model)
        run = Run("odt", ODT, env_id, f"odt_halfcheetah_{size}{tag}", seed, online, odt_flags)
        d = run_or_find("odt", run, ["--pretrain-buffer", os.path.relpath(model, args.work)])
        if d is not None:
            r["odt"] = summary(d)

    lines = [
        f"# baselines/odt.py on {env_id}: {offline} offline steps (td3_mlp.py's replay) + {online} online, "
        f"vs td3_gpt.py at {total} steps" + (" (TINY: a code-path check, not a result)" if args.tiny else ""),
        "",
        f"- offline data: td3_mlp.py `{' '.join(mlp_flags)}`; its replay buffer (every step it took) is ODT's "
        "--pretrain-buffer",
        f"- ODT (size: {size}): `--pretrain-buffer <the td3_mlp model> {' '.join(odt_flags)}`; return targets 6000 "
        "(eval) / 12000 (online), the ODT paper's",
        f"- td3_gpt.py: `{' '.join(gpt_flags)}` (the paper's TD3-GPT defaults otherwise)",
        "",
        "ODT's steps count the offline data's: ODT's eval at online step s is plotted at offline + s.",
        "",
        *(
            f"- seed {seed}'s offline data: {100 * r['edge'][0]:.1f}% of its action components lie at the edge of "
            f"the action box ({100 * r['edge'][1]:.1f}% of its steps have one: TD3's saturated tanh plus exploration "
            "noise, clipped to the box); ODT's negative log-likelihood (tanh-Gaussian, actions clipped to 1 - 1e-6) "
            "is largest on those"
            for seed, r in results.items()
            if "edge" in r
        ),
        "",
        "| seed | td3_mlp at offline end | ODT after pretraining | ODT final | ODT best | td3_gpt final | td3_gpt best |",
        "|---|---|---|---|---|---|---|",
    ]
    nan = float("nan")
    for seed, r in results.items():
        s, o, g = r.get("source", {}), r.get("odt", {}), r.get("td3_gpt", {})
        first = o["eval"][0][1] if o.get("eval") and o["eval"][0][0] == 0 else nan
        lines.append(
            f"| {seed} | {s.get('final', nan):.1f} | {first:.1f} | {o.get('final', nan):.1f} | {o.get('best', nan):.1f} "
            f"| {g.get('final', nan):.1f} | {g.get('best', nan):.1f} |"
        )
    missing = [f"{k} seed {seed}" for seed, r in results.items() for k in ("source", "odt", "td3_gpt") if k not in r]
    if missing:
        lines += ["", f"Not finished yet: {', '.join(missing)} (rerun the command to continue them)."]
    lines += ["", *provenance(command, args.threads)]
    name = f"odt_halfcheetah{tag}"
    write(
        args,
        name,
        lines,
        {
            "env_id": env_id,
            "offline": offline,
            "online": online,
            "command": command,
            "runs": {str(s): r for s, r in results.items()},
        },
    )
    series = {}
    for key, label, shift in (
        ("source", "td3_mlp (the offline data)", 0),
        ("odt", "odt.py, pretrained", offline),
        ("td3_gpt", "td3_gpt.py", 0),
    ):
        rs = [dict(r[key], eval=[(st + shift, v) for st, v in r[key]["eval"]]) for r in results.values() if key in r]
        series[f"{label} ({len(rs)} seeds)"] = mean_curve(rs)
    plot(os.path.join(args.out, f"{name}.png"), f"ODT vs td3_gpt on {env_id}", series, "env steps (offline + online)")


def write(args, name, lines, data):
    md = os.path.join(args.out, f"{name}.md")
    with open(md, "w") as f:
        f.write("\n".join(lines))
    with open(os.path.join(args.out, f"{name}.json"), "w") as f:
        json.dump(data, f, indent=1)
    print(open(md).read())
    print(f"wrote {args.out}/{name}.{{md,png,json}}")


def main():
    args = parse()
    command = shlex.join([sys.executable, os.path.abspath(sys.argv[0])] + sys.argv[1:])
    os.makedirs(os.path.join(args.work, "logs"), exist_ok=True)
    os.makedirs(args.out, exist_ok=True)
    (pendulum if args.part == "pendulum" else halfcheetah)(args, command)
    print(f"made by: {command}")


if __name__ == "__main__":
    main()
