"""The results table: final and best evaluation return (and success rate) per group, mean +- standard error over seeds."""

import numpy as np

from .logs import mean_se

RETURN_TAG = "eval/episodic_return"
SUCCESS_TAG = "eval/success_once"


def learning_starts(run):
    """The run's --learning-starts (0 where its hyperparameters do not say)."""
    try:
        return int(float(run.args.get("learning_starts", 0)))
    except (TypeError, ValueError):
        return 0


def best_after_learning_starts(run, steps, values):
    """The highest value logged after the run's learning starts: an evaluation before it (at 5k and 10k steps of a run
    with --learning-starts 10000) scores the untrained policy, which is no one's best. All values where none is after."""
    after = values[np.asarray(steps) > learning_starts(run)]
    return (after if len(after) else values).max()


def summarize(groups, tags=(RETURN_TAG, SUCCESS_TAG)):
    """One row per group: env, group label, seeds, and for each tag that the group logged: the last step
    of its shortest and longest run, final (each run's last value) and best (each run's highest value after its
    learning starts), mean and standard error over the runs that logged it."""
    rows = []
    for (env, label), runs in groups.items():
        row = {"env": env, "group": label, "seeds": [r.seed for r in runs], "n": len(runs), "runs": [r.path for r in runs]}
        for tag in tags:
            logged = [(r, *r.scalars[tag]) for r in runs if tag in r.scalars and len(r.scalars[tag][0])]
            if not logged:
                continue
            final_mean, final_se = mean_se([values[-1] for _, _, values in logged])
            best_mean, best_se = mean_se([best_after_learning_starts(r, steps, values) for r, steps, values in logged])
            row[tag] = {
                "n": len(logged),
                "steps": int(min(steps[-1] for _, steps, _ in logged)),
                "steps_max": int(max(steps[-1] for _, steps, _ in logged)),
                "final": float(final_mean),
                "final_se": float(final_se),
                "best": float(best_mean),
                "best_se": float(best_se),
            }
        rows.append(row)
    return rows


def markdown(rows, tags=(RETURN_TAG, SUCCESS_TAG), digits=2):
    """The rows as a markdown table; a tag's columns appear where some group logged it."""
    tags = [t for t in tags if any(t in row for row in rows)]
    header = ["env", "run", "seeds", "steps"]
    for tag in tags:
        header += [f"final {tag}", f"best {tag}"]
    lines = [
        "Mean ± standard error over seeds. final: each run's last evaluation; best: each run's best evaluation after its "
        "learning starts (--learning-starts).",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "|".join(["---"] * len(header)) + "|",
    ]
    for row in rows:
        lo = min((row[t]["steps"] for t in tags if t in row), default=None)
        hi = max((row[t]["steps_max"] for t in tags if t in row), default=None)
        steps = "-" if lo is None else str(lo) if lo == hi else f"{lo}-{hi}"  # a range: runs ended at different steps
        seeds = ",".join(str(s) for s in row["seeds"])
        cells = [row["env"], row["group"], f"{row['n']} ({seeds})", steps]
        for tag in tags:
            if tag in row:
                s = row[tag]
                n = "" if s["n"] == row["n"] else f" (n={s['n']})"
                cells += [
                    f"{s['final']:.{digits}f} ± {s['final_se']:.{digits}f}{n}",
                    f"{s['best']:.{digits}f} ± {s['best_se']:.{digits}f}{n}",
                ]
            else:
                cells += ["-", "-"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
