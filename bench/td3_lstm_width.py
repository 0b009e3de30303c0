"""td3_lstm.py's update time at LSTM width 128 and 256 against td3_gpt.py's, in one run, one thread (REPRODUCTION.md
study 1): the paper's TD3 table gives TD3-LSTM no width, its SAC table gives SAC-LSTM SAC-GPT's d_model, so by that
rule TD3-LSTM is as wide as TD3-GPT's d_model, 128. Each arm is a short real HalfCheetah-v4 run (bench/flop_bound.py's
update_time: the mean charts/update_time, seconds of update per env step, over 300 env steps of updates). A 100k run's
hours are estimated from study 1's longest finished td3_gpt HalfCheetah-v4 run (a run continued after a kill counts only
its last attempts, so the shorter ones are lower bounds) times the ratio of update times measured here: the ratio, not
the milliseconds, is what carries over from a machine as loaded as this one may be while it runs.

    python bench/td3_lstm_width.py          # writes bench/results/td3_lstm_width.md
"""

import argparse
import glob
import json
import os
import shlex
import sys

BENCH = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, BENCH)
from benchlib import REPO, provenance, write_report  # noqa: E402
from flop_bound import update_time  # noqa: E402

ARMS = [
    ("td3_gpt.py (d_model 128)", "td3_gpt.py", []),
    ("td3_lstm.py --lstm-hidden 128", "baselines/td3_lstm.py", ["--lstm-hidden", "128"]),
    ("td3_lstm.py --lstm-hidden 256", "baselines/td3_lstm.py", ["--lstm-hidden", "256"]),
]


def td3_gpt_seconds():
    """Wall seconds of study 1's finished td3_gpt HalfCheetah-v4 runs (their committed records)."""
    pattern = os.path.join(BENCH, "results", "paper", "runs", "mujoco", "HalfCheetah-v4__td3_gpt__*", "record.json")
    return [json.load(open(p))["seconds"] for p in sorted(glob.glob(pattern))]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=2, help="runs per arm, interleaved (the table gives the mean)")
    p.add_argument("--out", default=os.path.join(BENCH, "results", "td3_lstm_width.md"))
    p.add_argument("--note", default="", help="what else ran on the machine meanwhile (written into the report)")
    p.add_argument("--work", default=os.path.join(BENCH, "work", "td3_lstm_width"))
    opts = p.parse_args()
    command = shlex.join(["python", os.path.relpath(sys.argv[0], REPO)] + sys.argv[1:])
    os.makedirs(opts.work, exist_ok=True)
    times = {name: [] for name, _, _ in ARMS}
    for _ in range(opts.repeats):  # interleaved, so that a change of the machine's load falls on every arm
        for name, script, flags in ARMS:
            times[name].append(update_time(REPO, script, "td3", flags, 1, opts.work))
            print(f"{name}: {times[name][-1] * 1000:.1f} ms of update per env step", flush=True)
    gpt = sum(times[ARMS[0][0]]) / opts.repeats
    seconds = td3_gpt_seconds()
    base = max(seconds) if seconds else None
    lines = [
        "# td3_lstm.py's update time by LSTM width, against td3_gpt.py's",
        "",
        __doc__.split("\n\n")[0].replace("\n", " "),
        "",
        f"Study 1's td3_gpt HalfCheetah-v4 runs took {', '.join(str(s) for s in seconds)} s for 100k steps on one core "
        f"beside another run; the estimates scale the longest, {base / 3600:.2f} h."
        if base
        else "No td3_gpt run is committed.",
        "",
        f"While this ran: {opts.note or 'nothing else said to be running'} ({os.cpu_count()} CPUs). The arms run in turn, "
        f"{opts.repeats} times, so that a change of load falls on each.",
        "",
        "| arm | update time per env step (ms), each run | mean | / td3_gpt.py | estimated 100k-step run (h) |",
        "|---|---|---|---|---|",
    ]
    for name, _, _ in ARMS:
        mean = sum(times[name]) / opts.repeats
        each = ", ".join(f"{t * 1000:.1f}" for t in times[name])
        estimate = "-" if base is None else f"{base * mean / gpt / 3600:.2f}"
        lines.append(f"| {name} | {each} | {mean * 1000:.1f} | {mean / gpt:.2f} | {estimate} |")
    lines += [
        "",
        "The estimate scales the whole run by the update-time ratio; the env steps and evaluations, the same for every "
        "arm, make it slightly high for the arms slower than td3_gpt.py.",
        "",
    ]
    write_report(opts.out, lines + provenance(command, 1), command)


if __name__ == "__main__":
    main()
