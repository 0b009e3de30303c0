"""python -m results COMMAND: figures and tables from tensorboard logs (see `python -m results COMMAND --help`).

PATH arguments are benchmark.sh sweep folders (runs/sweeps/NAME), folders of runs (runs/) or run folders.
"""

import argparse
import json
import os
import sys

from . import figures, logs, table

GROUP_HELP = (
    "how runs are grouped over seeds: 'auto' (the default: the run folder's env and exp_name, split by every "
    "argument that differs between runs of that name, so runs with different settings never share a group), "
    "'name' (the env and exp_name alone), 'args' (the agent and every argument that differs between runs) or "
    "argument names, e.g. 'sharing' or 'conditioning,cross_attn_order'; a seed repeated within a group is an error"
)


def load(options):
    runs, notes = logs.load_runs(options.paths, options.env, options.max_step)
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    if not runs:
        raise SystemExit(f"no runs (folders with tensorboard event files) under {' '.join(options.paths)}")
    try:
        groups = logs.group_runs(runs, options.group_by)
    except ValueError as e:
        raise SystemExit(f"python -m results: error: {e}")
    print(f"{len(runs)} runs in {len(groups)} groups", file=sys.stderr)
    return groups


def tag_file(tag):
    return tag.replace("/", "_")


def cmd_report(options):
    out = options.out or os.path.join(options.paths[0], "report")
    os.makedirs(out, exist_ok=True)
    groups = load(options)
    written = []
    tags = [options.return_tag, "charts/episodic_return", options.success_tag]
    for tag in dict.fromkeys(tags):
        written.append(figures.plot_curves(groups, tag, os.path.join(out, f"curves_{tag_file(tag)}.png"), options.smooth))
    written.append(figures.plot_grad_norms(groups, os.path.join(out, "grad_norms.png"), options.smooth))
    written.append(figures.plot_early_rewards(groups, os.path.join(out, "early_rewards.png")))
    rows = table.summarize(groups, (options.return_tag, options.success_tag))
    text = table.markdown(rows, (options.return_tag, options.success_tag))
    for name, content in (("table.md", text), ("table.json", json.dumps(rows, indent=1) + "\n")):
        with open(os.path.join(out, name), "w") as f:
            f.write(content)
        written.append(os.path.join(out, name))
    print(text)
    for path in written:
        if path:
            print(f"wrote {path}")


def cmd_critic(options):
    from . import critic

    text = ""
    try:
        for checkpoint in options.checkpoints:
            episodes, info = critic.collect(checkpoint, options.agent, options.episodes, options.seed)
            text += critic.markdown(critic.summarize(episodes), info) + "\n"
    except critic.Unsupported as e:
        raise SystemExit(f"results critic: {e}")
    print(text, end="")
    if options.out:
        command = " ".join(
            ["python -m results critic", *options.checkpoints] + (["--agent", options.agent] if options.agent else [])
        )
        command += f" --episodes {options.episodes}" + (f" --seed {options.seed}" if options.seed is not None else "")
        with open(options.out, "w") as f:
            f.write(f"# The critic's Q_t against the discounted return-to-go G_t\n\ncommand: `{command}`\n\n{text}")
        print(f"wrote {options.out}")


def cmd_curves(options):
    groups = load(options)
    if figures.plot_curves(groups, options.tag, options.out, options.smooth) is None:
        raise SystemExit(f"no run logged {options.tag}")
    print(f"wrote {options.out}")


def cmd_table(options):
    rows = table.summarize(load(options), (options.return_tag, options.success_tag))
    text = table.markdown(rows, (options.return_tag, options.success_tag))
    if options.out:
        with open(options.out, "w") as f:
            f.write(text)
        with open(os.path.splitext(options.out)[0] + ".json", "w") as f:
            json.dump(rows, f, indent=1)
    print(text)


def cmd_gradnorm(options):
    if figures.plot_grad_norms(load(options), options.out, options.smooth) is None:
        raise SystemExit("no run logged a grad_norm/* tag")
    print(f"wrote {options.out}")


def cmd_early(options):
    if figures.plot_early_rewards(load(options), options.out) is None:
        raise SystemExit("no run logged eval/early_reward_XX tags")
    print(f"wrote {options.out}")


def cmd_latent(options):
    from . import tsne

    try:
        rows = tsne.latent_table(
            options.checkpoints,
            options.agent,
            options.episodes,
            options.clusters,
            options.neighbours,
            not options.no_untrained,
            options.max_points,
        )
    except tsne.Unsupported as e:
        raise SystemExit(f"results latent: {e}")
    table = tsne.latent_markdown(rows, options.neighbours)
    print(table, end="")
    if options.out:
        with open(options.out, "w") as f:
            f.write(table)
        print(f"wrote {options.out}")
    if options.json:
        with open(options.json, "w") as f:
            json.dump(rows, f, indent=1, default=float)  # numpy scalars among the infos
            f.write("\n")
        print(f"wrote {options.json}")


def cmd_tsne(options):
    from . import tsne

    try:
        path, infos = tsne.plot_tsne(
            options.checkpoints,
            options.out,
            options.agent,
            options.episodes,
            options.color,
            options.clusters,
            options.action_dim,
            options.max_points,
        )
    except tsne.Unsupported as e:
        raise SystemExit(f"results tsne: {e}")
    for info in infos:
        print(f"{info['path']}: {info['steps']} steps of {info['episodes']} episodes, eval return {info['return']:.2f}")
    print(f"wrote {path}")


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog="python -m results", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)

    def logs_parser(name, help, out_help, out_required=True):
        p = sub.add_parser(name, help=help, description=help)
        p.add_argument("paths", nargs="+", metavar="PATH")
        p.add_argument("--out", required=out_required, help=out_help)
        p.add_argument("--group-by", default="auto", help=GROUP_HELP)
        p.add_argument("--env", nargs="+", help="only these env ids")
        p.add_argument(
            "--max-step",
            type=int,
            help="read every run up to this env step only, as if it had stopped there (compares runs of a longer "
            "budget with a shorter one's: a longer run's first N steps are an N-step run)",
        )
        return p

    p = logs_parser(
        "report",
        "everything: curves, table (md and json), grad-norm and early-reward figures",
        "output folder (default: PATH/report)",
        out_required=False,
    )
    p.add_argument("--return-tag", default=table.RETURN_TAG)
    p.add_argument("--success-tag", default=table.SUCCESS_TAG)
    p.add_argument("--smooth", type=int, default=1, help="moving average over this many logged points (default: 1, none)")
    p.set_defaults(func=cmd_report)

    p = logs_parser("curves", "learning curves of one tag, mean ± standard error over seeds", "PNG file")
    p.add_argument("--tag", default=table.RETURN_TAG)
    p.add_argument("--smooth", type=int, default=1)
    p.set_defaults(func=cmd_curves)

    p = logs_parser(
        "table",
        "final and best eval return / success rate per group (markdown)",
        "markdown file (a .json beside it gets the numbers)",
        out_required=False,
    )
    p.add_argument("--return-tag", default=table.RETURN_TAG)
    p.add_argument("--success-tag", default=table.SUCCESS_TAG)
    p.set_defaults(func=cmd_table)

    p = logs_parser("gradnorm", "RQ2: grad_norm/* tags per group (e.g. --group-by sharing)", "PNG file")
    p.add_argument("--smooth", type=int, default=1)
    p.set_defaults(func=cmd_gradnorm)

    p = logs_parser("early", "RQ3: eval/early_reward_XX at the last evaluation per group", "PNG file")
    p.set_defaults(func=cmd_early)

    def checkpoint_parser(name, help, description, episodes, checkpoints_help="checkpoint files or run folders"):
        """A subcommand that runs deterministic eval episodes of checkpoints (tsne, latent, critic)."""
        p = sub.add_parser(name, help=help, description=description)
        p.add_argument("checkpoints", nargs="+", metavar="CHECKPOINT", help=checkpoints_help)
        p.add_argument("--agent", help="the agent script (default: <exp_name>.py in the repository or baselines/)")
        p.add_argument("--episodes", type=int, default=episodes, help="deterministic eval episodes per checkpoint")
        return p

    p = checkpoint_parser(
        "tsne",
        "t-SNE of final hidden states h_t coloured by action, from checkpoints",
        "t-SNE of final hidden states h_t coloured by action (td3_gpt-style agents; see results/tsne.py)",
        episodes=5,
        checkpoints_help="checkpoint files or run folders (one panel each)",
    )
    p.add_argument("--out", required=True, help="PNG file")
    p.add_argument(
        "--color",
        choices=["kmeans", "action"],
        default="kmeans",
        help="colour by k-means cluster of the actions, or by one action dimension",
    )
    p.add_argument("--clusters", type=int, default=6)
    p.add_argument("--action-dim", type=int, default=0)
    p.add_argument("--max-points", type=int, default=3000, help="t-SNE on a random subset of at most this many steps")
    p.set_defaults(func=cmd_tsne)

    p = checkpoint_parser(
        "latent",
        "how h_t is organised by action cluster, measured in h-space, against an untrained contrast (study 5)",
        "k-NN agreement, silhouette and adjusted mutual information of the action clusters in the space of the final "
        "hidden states h_t: every checkpoint's backbone and the first one's agent with fresh weights reading the same "
        "contexts (the first checkpoint's episodes, scored against its action clusters), then each model on its own "
        "episodes (td3_gpt-style agents; see results/tsne.py's latent_table)",
        episodes=5,
    )
    p.add_argument("--clusters", type=int, default=6, help="k-means clusters of the actions (the t-SNE's colours)")
    p.add_argument("--neighbours", type=int, default=10)
    p.add_argument("--max-points", type=int, default=3000, help="measure a random subset of at most this many steps")
    p.add_argument("--no-untrained", action="store_true", help="leave out the untrained contrast")
    p.add_argument("--out", help="also write the table to this markdown file")
    p.add_argument("--json", help="also write the rows (every measure, unrounded) to this JSON file")
    p.set_defaults(func=cmd_latent)

    p = checkpoint_parser(
        "critic",
        "the critic's Q along deterministic episodes against the discounted return that followed (TD3 agents)",
        "Q1(s_t, pi(s_t)) beside the discounted return-to-go G_t at each step of deterministic eval episodes, from "
        "checkpoints of the TD3 agents: Q far above G where an episode terminates is value overestimation "
        "(see results/critic.py)",
        episodes=3,
    )
    p.add_argument("--seed", type=int, help="the eval env's seed (default: the run's eval seed, seed + 100000)")
    p.add_argument("--out", help="also write the tables to this markdown file")
    p.set_defaults(func=cmd_critic)

    options = parser.parse_args(argv)
    options.func(options)


if __name__ == "__main__":
    main()
