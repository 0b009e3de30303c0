"""Read runs' tensorboard logs and group the runs over seeds.

A run is a folder holding tensorboard event files, as every agent writes them:
runs/{env_id}__{exp_name}__{seed}__{time}, with a "hyperparameters" text (CleanRL's |param|value| table).
Runs are found under any folder, or through a benchmark.sh sweep folder, whose run records name the
run folders they wrote (the `run_dir` file of each record whose `exit_code` is 0).
"""

import glob
import math
import os
from dataclasses import dataclass, field
from typing import Dict, Optional, Tuple

import numpy as np

# run settings that do not change what a run learns: left out when runs are grouped by their arguments
NOT_SETTINGS = {
    "seed",
    "exp_name",
    "env_id",
    "cuda",
    "track",
    "wandb_project_name",
    "wandb_entity",
    "capture_video",
    "save_model",
    "save_buffer",
    "checkpoint_freq",
    "resume",
    "eval_checkpoint",
    "log_freq",
    "threads",
    "compile",
}


@dataclass
class Run:
    path: str
    env: str
    exp_name: str
    seed: Optional[int]
    args: Dict[str, str] = field(default_factory=dict)  # the hyperparameters text; {} where a run has none
    scalars: Dict[str, Tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # tag -> (steps, values)

    @property
    def agent(self):
        """The exp name without the `+key=value` labels that benchmark.sh adds for a grid."""
        return self.exp_name.split("+")[0]


def find_run_dirs(paths):
    """The run folders under each path (a sweep folder, a folder of runs, or one run), and notes on what was left out."""
    found, notes = [], []
    for path in paths:
        if not os.path.exists(path):
            raise FileNotFoundError(f"{path}: no such file or folder")
        records = sorted(os.path.dirname(p) for p in glob.glob(os.path.join(path, "*", "cmd")))
        if records:  # a benchmark.sh sweep folder
            unfinished = 0
            for record in records:
                exit_code = _read(os.path.join(record, "exit_code"))
                run_dir = _read(os.path.join(record, "run_dir"))
                if exit_code != "0":
                    unfinished += 1
                elif run_dir and glob.glob(os.path.join(run_dir, "events.out.tfevents.*")):
                    found.append(run_dir)
                else:
                    notes.append(f"{record}: finished, but no run folder with tensorboard logs was recorded")
            if unfinished:
                notes.append(f"{path}: {unfinished} of {len(records)} runs have not finished: left out")
        for root, dirs, files in os.walk(path):
            dirs.sort()
            if any(f.startswith("events.out.tfevents.") for f in files):
                found.append(root)
                dirs[:] = []  # a run's subfolders belong to it (odt.py's pretrain/ log): not runs of their own
    unique = []
    for run_dir in found:
        if os.path.abspath(run_dir) not in {os.path.abspath(u) for u in unique}:
            unique.append(run_dir)
    return unique, notes


def _read(path):
    try:
        with open(path) as f:
            return f.read().strip()
    except OSError:
        return None


def parse_hyperparameters(text):
    """CleanRL's `|param|value|` markdown table -> {param: value} (strings)."""
    args = {}
    for line in text.splitlines():
        cells = line.strip().strip("|").split("|")
        if len(cells) >= 2 and cells[0] not in ("param", "-"):
            args[cells[0]] = "|".join(cells[1:])
    return args


def load_run(run_dir):
    """Every scalar tag of a run (each step once: the last value logged at a step wins) and its arguments."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(run_dir, size_guidance={"scalars": 0, "tensors": 0})
    acc.Reload()
    tags = acc.Tags()
    scalars = {}
    for tag in tags.get("scalars", []):
        events = acc.Scalars(tag)
        steps = np.array([e.step for e in events], dtype=np.int64)
        values = np.array([e.value for e in events], dtype=np.float64)
        last = len(steps) - 1 - np.unique(steps[::-1], return_index=True)[1]  # the last event of each step
        scalars[tag] = (steps[last], values[last])
    args = {}
    if "hyperparameters/text_summary" in tags.get("tensors", []):
        proto = acc.Tensors("hyperparameters/text_summary")[-1].tensor_proto
        args = parse_hyperparameters(proto.string_val[0].decode())
    name = os.path.basename(os.path.normpath(run_dir))
    parts = name.rsplit("__", 2)
    env_exp, seed = (parts[0], parts[1]) if len(parts) == 3 else (name, None)
    env, _, exp = env_exp.partition("__")
    seed = args.get("seed", seed)
    return Run(
        path=run_dir,
        env=args.get("env_id", env),
        exp_name=args.get("exp_name", exp or env),
        seed=int(seed) if seed is not None and str(seed).isdigit() else None,
        args=args,
        scalars=scalars,
    )


def load_runs(paths, envs=None, max_step=None):
    """The runs found under paths (optionally only those of the given env ids), and notes on what was left out.
    max_step: every run read up to that env step only, as if it had stopped there (the first N steps of a longer run
    are an N-step run: nothing in an agent but its loop's end depends on --total-timesteps)."""
    run_dirs, notes = find_run_dirs(paths)
    runs = [load_run(d) for d in run_dirs]
    if envs:
        runs = [r for r in runs if r.env in envs]
    if max_step is not None:
        for r in runs:
            r.scalars = {tag: (s[s <= max_step], v[s <= max_step]) for tag, (s, v) in r.scalars.items()}
    return runs, notes


def grid_labels(exp_name):
    """benchmark.sh's grid labels of an exp name: td3_gpt+slicing=x+masking=y -> [("slicing", "x"), ("masking", "y")]."""
    return [tuple(part.split("=", 1)) for part in exp_name.split("+")[1:] if "=" in part]


def differing(runs):
    """The arguments (run settings, not NOT_SETTINGS) whose values differ between runs."""
    keys = sorted({k for r in runs for k in r.args} - NOT_SETTINGS)
    return [k for k in keys if len({r.args.get(k, "-") for r in runs}) > 1]


def group_runs(runs, by="auto"):
    """{(env, label): [runs]}, sorted; runs of one group differ only by their seed, and no seed is repeated.

    by: "auto" (the default) groups by the run folder's name without seed and time (env and exp_name) and splits a
    name further by every argument that differs between its runs, so runs with different settings never share a
    group; "name" by the name alone; "args" by the agent (exp name without benchmark.sh's grid labels) and every
    argument that differs between runs; a comma-separated list of argument names (e.g. "conditioning,sharing") by
    those arguments. Two runs of one group with the same seed are a ValueError that names them.
    """
    if by == "auto":
        label = {}
        # a run named without grid labels beside runs of its agent that have them (study 2's separate runs, named td3_gpt
        # beside td3_gpt+sharing=shared) is labelled with its own values of them: td3_gpt+sharing=separate, so a legend
        # says what it is (a run with labels of its own keeps them: within_episode has no masking to name); a value of
        # None (a flag left at no setting: study 1's td3_gpt beside td3_gpt+model_size=51k) names nothing, so it keeps its name
        grid = {}
        for r in runs:
            grid.setdefault((r.env, r.agent), set()).update(k for k, _ in grid_labels(r.exp_name))
        for name in {(r.env, r.exp_name) for r in runs}:
            members = [r for r in runs if (r.env, r.exp_name) == name]
            keys = differing(members)
            for r in members:
                missing = [] if grid_labels(r.exp_name) else sorted(grid[(r.env, r.agent)])
                named = r.exp_name + "".join(f"+{k}={r.args[k]}" for k in missing if r.args.get(k) not in (None, "None"))
                label[id(r)] = named + "".join(f",{k}={r.args.get(k, '-')}" for k in keys)
    elif by == "name":
        label = {id(r): r.exp_name for r in runs}
    else:

        def value(run, key):
            return run.agent if key == "agent" else run.args.get(key, "-")

        if by == "args":
            keys = (["agent"] if len({r.agent for r in runs}) > 1 else []) + differing(runs)
        else:
            keys = [k.strip() for k in by.split(",") if k.strip()]
        label = {id(r): ",".join(f"{k}={value(r, k)}" for k in keys) or "all" for r in runs}
    groups = {}
    for run in sorted(runs, key=lambda r: (r.env, label[id(r)], r.seed if r.seed is not None else -1)):
        groups.setdefault((run.env, label[id(run)]), []).append(run)
    for (env, name), members in groups.items():
        for seed in sorted({r.seed for r in members if r.seed is not None}):
            same = [r.path for r in members if r.seed == seed]
            if len(same) > 1:
                raise ValueError(
                    f"group {env} {name!r} has seed {seed} {len(same)} times: {', '.join(same)}; keep one "
                    "run per seed, or tell the runs apart with --group-by args or argument names"
                )
    return groups


def smooth(values, window):
    """Trailing moving average over `window` points (1: unchanged)."""
    if window <= 1 or len(values) == 0:
        return values
    c = np.cumsum(np.insert(values, 0, 0.0))
    lo = np.maximum(np.arange(1, len(values) + 1) - window, 0)
    return (c[1:] - c[lo]) / (np.arange(1, len(values) + 1) - lo)


def mean_se(values):
    """Mean and standard error of the mean (sample std / sqrt(n); 0 for one value) along the first axis."""
    values = np.asarray(values, dtype=np.float64)
    n = values.shape[0]
    se = values.std(axis=0, ddof=1) / math.sqrt(n) if n > 1 else np.zeros_like(values[0])
    return values.mean(axis=0), se


def aggregate(series, points=200):
    """Mean +- standard error over runs of (steps, values) curves, or None where no step is common to all runs.

    Runs that logged the same steps are compared step by step; otherwise each curve is interpolated
    linearly on steps inside the range every run covers (at most `points` of them).
    """
    series = [(s, v) for s, v in series if len(s)]
    if not series:
        return None
    if all(len(s) == len(series[0][0]) and np.array_equal(s, series[0][0]) for s, _ in series):
        steps, values = series[0][0], np.stack([v for _, v in series])
    else:
        lo, hi = max(s[0] for s, _ in series), min(s[-1] for s, _ in series)
        if lo > hi:
            return None
        steps = np.unique(np.concatenate([s[(s >= lo) & (s <= hi)] for s, _ in series]))
        if len(steps) > points:
            steps = np.linspace(lo, hi, points)
        values = np.stack([np.interp(steps, s, v) for s, v in series])
    mean, se = mean_se(values)
    return steps, mean, se, len(series)


def cut_note(series):
    """ ", to step S: the shortest run" where the runs' curves end at different steps (aggregate stops where every run has
    data), else ""."""
    ends = [s[-1] for s, _ in series if len(s)]
    return f", to step {int(min(ends))}: the shortest run" if ends and min(ends) != max(ends) else ""
