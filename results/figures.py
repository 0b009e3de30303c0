"""The paper's figures from grouped runs: learning curves, RQ2's gradient norms, RQ3's early-episode rewards.

Every curve is the mean over a group's seeds with a band of +- one standard error (the paper's protocol).
"""

import math
import re

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import EngFormatter, MaxNLocator  # noqa: E402

from .logs import aggregate, cut_note, mean_se, smooth  # noqa: E402

EARLY_TAG = re.compile(r"^eval/early_reward_(\d+)$")


def _envs(groups):
    return sorted({env for env, _ in groups})


def _grid(n, width=5.0, height=3.8, ncols=3):
    ncols = min(ncols, n)
    width = max(width, 6.4 / ncols)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, list(axes.flat[:n])


def _steps_axis(ax, label=True):
    """Env steps on x as 15k, 250k, 1.25M, at most 6 of them: the labels stay short and apart in a panel 4 in wide,
    however long the run (plain numbers ran into each other, "1000012000", and 1M runs got a bare "1e6" offset)."""
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax.xaxis.set_major_locator(MaxNLocator(nbins=6, steps=[1, 2, 2.5, 5, 10]))
    if label:
        ax.set_xlabel("env steps")


def _band(ax, x, mean, se, label):
    (line,) = ax.plot(x, mean, label=label, linewidth=1.5)
    ax.fill_between(x, mean - se, mean + se, color=line.get_color(), alpha=0.25, linewidth=0)


def _save(fig, path, title):
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_curves(groups, tag, path, smoothing=1):
    """One panel per env, one curve per group: `tag` against env steps. Returns path, or None where no run logged tag."""
    envs = [e for e in _envs(groups) if any(tag in r.scalars for (env, _), runs in groups.items() if env == e for r in runs)]
    if not envs:
        return None
    fig, axes = _grid(len(envs))
    for ax, env in zip(axes, envs):
        for (group_env, label), runs in groups.items():
            if group_env != env:
                continue
            series = [(r.scalars[tag][0], smooth(r.scalars[tag][1], smoothing)) for r in runs if tag in r.scalars]
            curve = aggregate(series)
            if curve is not None:
                steps, mean, se, n = curve
                _band(ax, steps, mean, se, f"{label} (n={n}{cut_note(series)})")
        ax.set_title(env, fontsize=10)
        _steps_axis(ax)
        ax.set_ylabel(tag)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    smoothed = f", moving average over {smoothing} points" if smoothing > 1 else ""
    return _save(fig, path, f"{tag}\nmean ± standard error over seeds{smoothed}")


def plot_grad_norms(groups, path, smoothing=1):
    """RQ2 (the paper's Fig. 6): every grad_norm/* tag against env steps, one row per env, one curve per group
    (e.g. per --sharing mode), log scale. Returns path, or None where no run logged a gradient norm."""
    tags = sorted({t for runs in groups.values() for r in runs for t in r.scalars if t.startswith("grad_norm/")})
    envs = _envs(groups)
    if not tags:
        return None
    fig, axes = plt.subplots(len(envs), len(tags), figsize=(4.2 * len(tags), 3.4 * len(envs) + 0.6), squeeze=False)
    labels = sorted({label for _, label in groups})
    colors = {label: f"C{i % 10}" for i, label in enumerate(labels)}  # one colour per group in every panel
    for i, (row, env) in enumerate(zip(axes, envs)):
        for ax, tag in zip(row, tags):
            zero = []
            for (group_env, label), runs in groups.items():
                if group_env != env:
                    continue
                series = [(r.scalars[tag][0], smooth(r.scalars[tag][1], smoothing)) for r in runs if tag in r.scalars]
                if series and all(not np.any(values) for _, values in series):
                    zero.append(label)  # no gradient at all (a frozen or absent backbone): said, not drawn as a line
                    continue
                curve = aggregate(series)
                if curve is not None:
                    steps, mean, se, n = curve
                    ax.plot(steps, mean, color=colors[label], linewidth=1.5, label=label)
                    ax.fill_between(steps, mean - se, mean + se, color=colors[label], alpha=0.25, linewidth=0)
            ax.set_yscale("log" if ax.lines else "linear")
            ax.set_title(f"{env}: {tag}", fontsize=9)
            if zero:
                ax.text(0.02, 0.02, "0 throughout: " + ", ".join(zero), transform=ax.transAxes, fontsize=7, va="bottom")
            _steps_axis(ax, label=i == len(envs) - 1)  # one x label per column, under the bottom row
            ax.grid(alpha=0.3)
    # one legend for the figure, under the panels, where it covers no curve and no tick
    counts = {}
    for (_, label), runs in groups.items():
        counts[label] = max(counts.get(label, 0), len(runs))
    handles = [plt.Line2D([], [], color=colors[label], linewidth=1.5) for label in labels]
    names = [f"{label} (n={counts[label]})" for label in labels]
    fig.legend(handles, names, loc="lower center", ncol=min(len(labels), 4), fontsize=8, frameon=False)
    fig.suptitle("gradient norms\nmean ± standard error over seeds", fontsize=10)
    fig.tight_layout(rect=(0, 0.6 / fig.get_figheight() * math.ceil(len(labels) / 4), 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def early_rewards(runs):
    """Per run, the eval/early_reward_XX values at the run's last evaluation: array (runs, K), NaN where missing."""
    ks = sorted({int(m.group(1)) for r in runs for t in r.scalars for m in [EARLY_TAG.match(t)] if m})
    if not ks:
        return ks, np.zeros((len(runs), 0))
    table = np.full((len(runs), ks[-1] + 1), np.nan)
    for i, run in enumerate(runs):
        tags = {int(EARLY_TAG.match(t).group(1)): t for t in run.scalars if EARLY_TAG.match(t)}
        if not tags:
            continue
        last = max(run.scalars[t][0][-1] for t in tags.values())
        for k, tag in tags.items():
            steps, values = run.scalars[tag]
            at = np.flatnonzero(steps == last)
            if len(at):
                table[i, k] = values[at[-1]]
    return list(range(ks[-1] + 1)), table


def plot_early_rewards(groups, path):
    """RQ3 (the paper's Fig. 8): mean reward at each of the first steps of an evaluation episode, at the last
    evaluation, one panel per env, one curve per group. Returns path, or None where no run logged them."""
    envs = [e for e in _envs(groups) if early_rewards([r for (env, _), rs in groups.items() if env == e for r in rs])[0]]
    if not envs:
        return None
    fig, axes = _grid(len(envs))
    for ax, env in zip(axes, envs):
        context = set()
        for (group_env, label), runs in groups.items():
            if group_env != env:
                continue
            ks, table = early_rewards(runs)
            table = table[~np.isnan(table).all(axis=1)]
            if not len(table):
                continue
            mean, se = mean_se(table)
            x = np.array(ks) + 1
            (line,) = ax.plot(x, mean, marker="o", markersize=3, label=f"{label} (n={len(table)})")
            ax.fill_between(x, mean - se, mean + se, color=line.get_color(), alpha=0.25, linewidth=0)
            context |= {r.args.get("context_len") for r in runs}
        if len(context) == 1 and None not in context:
            ax.axvline(int(context.pop()), color="grey", linestyle="--", linewidth=1, label="context length")
        ax.set_title(env, fontsize=10)
        ax.set_xlabel("step of the evaluation episode")
        ax.set_ylabel("reward")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return _save(fig, path, "reward at the first steps of an episode, last evaluation (RQ3)\nmean ± standard error over seeds")
