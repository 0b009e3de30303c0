"""What the bench scripts share: running an agent as a logged subprocess, reading its tensorboard scalars (and one
tag's (step, value) curve), finding a finished run, mean +- standard error, and the provenance lines of a report.
Not an agent: agents import nothing from here."""

import datetime
import glob
import math
import os
import platform
import shlex
import subprocess

BENCH = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(BENCH)


def load_scalars(run_dir):
    """{tag: [(wall_time, step, value), ...]} of a run's event files."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(run_dir, size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.wall_time, e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def curve(scalars, tag):
    """[(step, value), ...] of one tag of load_scalars' result ([] if the run did not log it)."""
    return [(step, value) for _, step, value in scalars.get(tag, [])]


def find_run(work, prefix, last_step, tag="eval/episodic_return"):
    """The newest run folder runs/{prefix}__<time> under work whose `tag` curve ends exactly at last_step, else None."""
    dirs = glob.glob(os.path.join(work, "runs", f"{prefix}__*"))
    for d in sorted(dirs, key=lambda d: int(d.rsplit("__", 1)[1]), reverse=True):
        values = load_scalars(d).get(tag, [])
        if values and values[-1][1] == last_step:
            return d
    return None


def run_logged(cmd, work, log, threads):
    """Run cmd (cwd = work, OMP_NUM_THREADS = threads) with its output in log; True if it exited 0."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    os.makedirs(os.path.dirname(log), exist_ok=True)
    print(f"[run] {shlex.join(cmd)}\n      log: {log}", flush=True)
    with open(log, "w") as f:
        rc = subprocess.call(cmd, cwd=work, env=env, stdout=f, stderr=subprocess.STDOUT)
    if rc != 0:
        print(f"[run] FAILED (exit {rc}), see {log}", flush=True)
    return rc == 0


def mean_se(xs):
    n = len(xs)
    m = sum(xs) / n
    se = math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1) / n) if n > 1 else float("nan")
    return m, se


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or "unknown CPU"


def provenance(command, threads):
    """The report's closing lines: the command that made it, the machine and the date."""
    import torch

    now = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    return [
        "## Provenance",
        "",
        f"- command: `{command}`",
        f"- machine: {cpu_model()}, {os.cpu_count()} CPUs, {platform.platform()}, Python {platform.python_version()}, "
        f"torch {torch.__version__}, OMP_NUM_THREADS={threads}, one run at a time",
        f"- date: {now}",
        "",
    ]


def write_report(path, lines, command):
    """Write a benchmark's markdown report (its lines, then a newline) and say where, with the command that made it."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {os.path.relpath(path, REPO)}\ncommand: {command}")
