"""Tests of benchmark.sh: dry-run expansion, records, skip-finished, failure reporting, flag checks, a real sweep.

Every sweep runs with its working directory in tmp_path, so runs/ and the sweep records never land in
the repository. Most tests drive a small stand-in agent (argparse, stdlib only) that writes a run folder
and fails on request; one test runs a real 2-run sweep of td3_gpt.py on Pendulum-v1.
"""

import glob
import itertools
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCHMARK = os.path.join(REPO, "benchmark.sh")
TD3_GPT = os.path.join(REPO, "td3_gpt.py")
ENV = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1")
TINY = [
    "--total-timesteps",
    "200",
    "--learning-starts",
    "100",
    "--batch-size",
    "16",
    "--buffer-size",
    "1000",
    "--eval-freq",
    "0",
    "--eval-episodes",
    "1",
    "--d-model",
    "16",
    "--n-head",
    "2",
    "--d-ff",
    "32",
    "--head-hidden",
    "32",
    "--context-len",
    "4",
    "--no-cuda",
]

# A stand-in agent: takes CleanRL's --env-id/--seed/--exp-name, counts its runs, writes its run folder,
# and fails (exit 3) for seed 2 until the file `fixed` exists.
FAKE_AGENT = """
import argparse, os, sys, time
p = argparse.ArgumentParser()
p.add_argument("--env-id", default="Fake-v0")
p.add_argument("--seed", type=int, default=1)
p.add_argument("--exp-name", default="fake_agent")
p.add_argument("--lr", default="0.1")
a = p.parse_args()
with open(f"count_{a.env_id}_{a.exp_name}_{a.seed}", "a") as f:
    f.write("run\\n")
os.makedirs(f"runs/{a.env_id}__{a.exp_name}__{a.seed}__{int(time.time())}", exist_ok=True)
print(f"training {a.env_id} seed {a.seed} lr {a.lr}")
if a.seed == 2 and not os.path.exists("fixed"):
    print(f"diverged at step 7 (seed {a.seed})", file=sys.stderr)
    sys.exit(3)
"""


def bench(cwd, *args, timeout=300):
    return subprocess.run(["bash", BENCHMARK, *args], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=timeout)


def records(sweep_dir):
    return sorted(os.path.dirname(p) for p in glob.glob(os.path.join(sweep_dir, "*", "cmd")))


def read(path):
    with open(path) as f:
        return f.read().strip()


def count(cwd, exp, seed, env="Fake-v0"):
    path = os.path.join(cwd, f"count_{env}_{exp}_{seed}")
    return len(read(path).splitlines()) if os.path.exists(path) else 0


@pytest.fixture
def fake(tmp_path):
    (tmp_path / "fake_agent.py").write_text(FAKE_AGENT)
    return tmp_path


def test_help():
    out = bench(REPO, "--help")
    assert out.returncode == 0
    for option in (
        "--env-ids",
        "--seeds",
        "--workers",
        "--grid",
        "--dry-run",
        "--slurm",
        "--partition",
        "--time",
        "--cpus",
        "--gpus",
        "--mem",
        "--setup",
        "--sweep-dir",
    ):
        assert option in out.stdout


def test_dry_run_the_issue_example(tmp_path):
    out = bench(
        tmp_path,
        "--env-ids",
        "HalfCheetah-v4",
        "Hopper-v4",
        "--seeds",
        "1",
        "2",
        "3",
        "--workers",
        "2",
        "--dry-run",
        "--",
        "python",
        "td3_gpt.py",
        "--conditioning",
        "obs_only",
        "--sharing",
        "frozen",
    )
    assert out.returncode == 0, out.stderr
    expected = [
        f"python td3_gpt.py --conditioning obs_only --sharing frozen --env-id {env} --seed {seed}"
        for env in ("HalfCheetah-v4", "Hopper-v4")
        for seed in (1, 2, 3)
    ]
    assert out.stdout.splitlines() == expected
    assert os.listdir(tmp_path) == []  # a dry run writes nothing


def test_dry_run_expands_every_grid_combination(tmp_path):
    envs, seeds = ["HalfCheetah-v4", "Hopper-v4"], ["1", "2", "3"]
    conditionings, layers = ["obs_only", "embed_concat"], ["1", "2"]
    out = bench(
        tmp_path,
        "--dry-run",
        "--env-ids",
        *envs,
        "--seeds",
        *seeds,
        "--grid",
        "conditioning=" + ",".join(conditionings),
        "--grid",
        "n_layer=" + ",".join(layers),
        "--",
        "python",
        "td3_gpt.py",
        "--sharing",
        "frozen",
    )
    assert out.returncode == 0, out.stderr
    expected = [
        f"python td3_gpt.py --sharing frozen --conditioning {c} --n-layer {n} "
        f"--exp-name td3_gpt+conditioning={c}+n_layer={n} --env-id {env} --seed {seed}"
        for env, c, n, seed in itertools.product(envs, conditionings, layers, seeds)
    ]
    assert out.stdout.splitlines() == expected
    assert len(expected) == 2 * 2 * 2 * 3


def test_dry_run_labels_the_commands_own_exp_name_and_keeps_its_env(tmp_path):
    out = bench(
        tmp_path,
        "--dry-run",
        "--seeds",
        "4",
        "--grid",
        "sharing=shared",
        "--",
        "python",
        "td3_gpt.py",
        "--exp-name",
        "mine",
        "--env-id",
        "Hopper-v4",
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == [
        "python td3_gpt.py --exp-name mine+sharing=shared --env-id Hopper-v4 --sharing shared --seed 4"
    ]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--seeds", "1", "--", "python", "a.py", "--seed", "3"], "--seeds"),
        (["--env-ids", "E", "--", "python", "a.py", "--env-id", "F"], "--env-id"),
        (["--grid", "sharing=a,b", "--", "python", "a.py", "--sharing", "c"], "--grid"),
        (["--seeds", "1", "1", "--", "python", "a.py"], "same run twice"),
        (["--grid", "sharing", "--", "python", "a.py"], "KEY=VALUE"),
        (["--workers", "0", "--", "python", "a.py"], "--workers"),
        (["--bogus", "--", "python", "a.py"], "unknown option"),
        (["--seeds", "1"], "no command"),
    ],
)
def test_bad_sweeps_fail_before_running(tmp_path, args, message):
    out = bench(tmp_path, "--dry-run", *args)
    assert out.returncode == 2
    assert message in out.stderr
    assert out.stdout == ""


def test_missing_script_dry_run_works_real_run_stops_clearly(tmp_path):
    out = bench(tmp_path, "--dry-run", "--seeds", "1", "--", sys.executable, "baselines/td3_mlp.py")
    assert out.returncode == 0
    assert out.stdout.splitlines() == [f"{sys.executable} baselines/td3_mlp.py --seed 1"]
    assert "baselines/td3_mlp.py does not exist" in out.stderr
    out = bench(tmp_path, "--seeds", "1", "--", sys.executable, "baselines/td3_mlp.py")
    assert out.returncode == 2
    assert "baselines/td3_mlp.py not found" in out.stderr
    assert os.listdir(tmp_path) == []  # nothing ran, no records


def test_flag_the_script_does_not_take_stops_clearly(fake):
    out = bench(fake, "--seeds", "1", "--grid", "model_size=51k,5m", "--", sys.executable, "fake_agent.py")
    assert out.returncode == 2
    assert "fake_agent.py does not take --model-size" in out.stderr
    assert count(fake, "fake_agent+model_size=51k", 1) == 0 and not (fake / "runs").exists()


def test_records_skip_finished_and_failure_report(fake):
    sweep = [
        "--env-ids",
        "Fake-v0",
        "--seeds",
        "1",
        "2",
        "3",
        "--workers",
        "2",
        "--grid",
        "lr=0.1,0.2",
        "--",
        sys.executable,
        "fake_agent.py",
    ]
    sweep_dir = fake / "runs" / "sweeps" / "fake_agent"  # the default: runs/sweeps/<script name>
    exps = ["fake_agent+lr=0.1", "fake_agent+lr=0.2"]

    first = bench(fake, *sweep)
    # the failed runs do not stop the others; the report lists each with its command, exit code and log
    assert first.returncode == 1
    assert "6 runs: 4 finished, 2 failed" in first.stdout
    for exp, lr in zip(exps, ("0.1", "0.2")):
        line = f"{sys.executable} fake_agent.py --lr {lr} --exp-name {exp} --env-id Fake-v0 --seed 2"
        assert f"FAILED (exit 3): {line}" in first.stdout
        assert all(count(fake, exp, seed) == 1 for seed in (1, 2, 3))
    assert first.stdout.count("diverged at step 7 (seed 2)") == 2  # the end of each failed run's log

    recs = records(sweep_dir)
    assert len(recs) == 6
    for rec in recs:
        cmd = read(os.path.join(rec, "cmd"))
        seed = cmd.split()[-1]
        assert read(os.path.join(rec, "exit_code")) == ("3" if seed == "2" else "0")
        assert read(os.path.join(rec, "cwd")) == str(fake)
        assert f"training Fake-v0 seed {seed}" in read(os.path.join(rec, "log"))
        exp = cmd.split("--exp-name ")[1].split()[0]
        assert os.path.basename(rec).startswith(f"Fake-v0__{exp}__{seed}__")
        run_dir = read(os.path.join(rec, "run_dir"))
        assert os.path.dirname(run_dir) == str(fake / "runs")
        assert os.path.basename(run_dir).startswith(f"Fake-v0__{exp}__{seed}__")

    second = bench(fake, *sweep)  # finished runs are skipped, failed ones run again
    assert second.returncode == 1
    assert "4 of 6 runs finished earlier: skipped" in second.stderr
    for exp in exps:
        assert [count(fake, exp, seed) for seed in (1, 2, 3)] == [1, 2, 1]

    (fake / "fixed").write_text("")
    third = bench(fake, *sweep)
    assert third.returncode == 0, third.stdout
    assert "6 runs: 6 finished, 0 failed" in third.stdout
    for exp in exps:
        assert [count(fake, exp, seed) for seed in (1, 2, 3)] == [1, 3, 1]

    status = bench(fake, "--status", "--sweep-dir", str(sweep_dir))
    assert status.returncode == 0 and "6 runs: 6 finished" in status.stdout

    assert bench(fake, "--force", *sweep).returncode == 0
    for exp in exps:
        assert [count(fake, exp, seed) for seed in (1, 2, 3)] == [2, 4, 2]


def test_status_reports_runs_that_have_not_ended(fake):
    sweep_dir = fake / "sweep"
    assert bench(fake, "--sweep-dir", str(sweep_dir), "--seeds", "1", "--", sys.executable, "fake_agent.py").returncode == 0
    (rec,) = records(sweep_dir)
    os.remove(os.path.join(rec, "exit_code"))  # as if the run were killed
    status = bench(fake, "--status", "--sweep-dir", str(sweep_dir))
    assert status.returncode == 1
    assert "NOT ENDED" in status.stdout


# A stand-in agent that counts its starts, then runs until the file `release` exists (60 s at most).
SLOW_AGENT = """
import argparse, os, time
p = argparse.ArgumentParser()
p.add_argument("--env-id", default="Fake-v0")
p.add_argument("--seed", type=int, default=1)
p.add_argument("--exp-name", default="slow_agent")
a = p.parse_args()
with open("starts", "a") as f:
    f.write(f"start {a.seed}\\n")
os.makedirs(f"runs/{a.env_id}__{a.exp_name}__{a.seed}__{int(time.time())}", exist_ok=True)
deadline = time.time() + 60  # runs until the file release (every seed) or release_SEED is there
while not (os.path.exists("release") or os.path.exists(f"release_{a.seed}")) and time.time() < deadline:
    time.sleep(0.05)
"""


def test_a_second_sweep_leaves_a_running_run_alone(tmp_path):
    (tmp_path / "slow_agent.py").write_text(SLOW_AGENT)
    sweep = ["--sweep-dir", str(tmp_path / "sweep"), "--seeds", "1", "--", sys.executable, "slow_agent.py"]
    first = subprocess.Popen(["bash", BENCHMARK, *sweep], cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 60
        while not (tmp_path / "starts").exists() and time.time() < deadline:
            time.sleep(0.05)
        assert (tmp_path / "starts").exists(), "the first sweep never started its run"
        second = bench(tmp_path, *sweep)  # the same record, while the first sweep's run is running
        assert "BUSY" in second.stdout and "left alone" in second.stdout
        assert "1 runs: 0 finished, 1 failed or not ended" in second.stdout and second.returncode == 1
        assert read(tmp_path / "starts").splitlines() == ["start 1"]  # not started a second time
        (rec,) = records(tmp_path / "sweep")
        assert not os.path.exists(os.path.join(rec, "exit_code"))  # the second sweep wrote nothing into the record
    finally:
        (tmp_path / "release").write_text("")
        out, _ = first.communicate(timeout=120)
    assert first.returncode == 0 and "1 runs: 1 finished" in out
    assert read(os.path.join(rec, "exit_code")) == "0"
    third = bench(tmp_path, *sweep)  # the lock went with the first sweep: a later sweep sees the finished run
    assert third.returncode == 0 and "1 of 1 runs finished earlier" in third.stderr


def test_a_sweep_leaves_alone_a_run_that_another_sweep_finished_meanwhile(tmp_path):
    (tmp_path / "slow_agent.py").write_text(SLOW_AGENT)
    sweep = ["--sweep-dir", str(tmp_path / "sweep"), "--", sys.executable, "slow_agent.py"]
    first = subprocess.Popen(  # seeds 1 then 2, one at a time: seed 2 waits in its queue while seed 1 runs
        ["bash", BENCHMARK, "--seeds", "1", "2", *sweep], cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, text=True
    )
    try:
        deadline = time.time() + 60
        while not (tmp_path / "starts").exists() and time.time() < deadline:
            time.sleep(0.05)
        assert read(tmp_path / "starts").splitlines() == ["start 1"], "the first sweep never started seed 1"
        (tmp_path / "release_2").write_text("")
        second = bench(tmp_path, "--seeds", "2", *sweep)  # seed 2, run to the end while the first sweep runs seed 1
        assert second.returncode == 0 and "1 runs: 1 finished" in second.stdout, second.stdout + second.stderr
    finally:
        (tmp_path / "release_1").write_text("")
        out, _ = first.communicate(timeout=120)
    assert first.returncode == 0 and "2 runs: 2 finished" in out, out
    assert "SKIPPED" in out and "finished meanwhile by another process" in out
    assert read(tmp_path / "starts").splitlines() == ["start 1", "start 2"]  # seed 2 ran once, not twice
    forced = bench(tmp_path, "--seeds", "2", "--force", *sweep)  # --force still runs a finished run again
    assert forced.returncode == 0 and "SKIPPED" not in forced.stdout
    assert read(tmp_path / "starts").splitlines() == ["start 1", "start 2", "start 2"]


def test_real_two_run_sweep_of_td3_gpt(tmp_path):
    out = bench(
        tmp_path,
        "--env-ids",
        "Pendulum-v1",
        "--seeds",
        "1",
        "2",
        "--workers",
        "2",
        "--sweep-dir",
        "sweep",
        "--",
        sys.executable,
        TD3_GPT,
        *TINY,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "2 runs: 2 finished, 0 failed" in out.stdout
    recs = records(tmp_path / "sweep")
    assert len(recs) == 2
    for rec, seed in zip(sorted(recs, key=lambda r: read(os.path.join(r, "cmd")).split()[-1]), ("1", "2")):
        assert read(os.path.join(rec, "exit_code")) == "0"
        assert read(os.path.join(rec, "cmd")).endswith(f"--env-id Pendulum-v1 --seed {seed}")
        log = read(os.path.join(rec, "log"))
        assert "step 200/200" in log and "eval at step 200: eval/episodic_return" in log
        run_dir = read(os.path.join(rec, "run_dir"))
        assert os.path.basename(run_dir).startswith(f"Pendulum-v1__td3_gpt__{seed}__")
        assert glob.glob(os.path.join(run_dir, "events.out.tfevents.*"))
    again = bench(
        tmp_path, "--env-ids", "Pendulum-v1", "--seeds", "1", "2", "--sweep-dir", "sweep", "--", sys.executable, TD3_GPT, *TINY
    )
    assert again.returncode == 0 and "2 of 2 runs finished earlier: skipped" in again.stderr
    assert len(glob.glob(str(tmp_path / "runs" / "Pendulum-v1__*"))) == 2  # nothing ran again


SWEEP_FILES = sorted(glob.glob(os.path.join(REPO, "sweeps", "*.sh")))


def test_there_is_a_sweep_file_for_each_study():
    names = {os.path.basename(p) for p in SWEEP_FILES}
    for study in (
        "rq1_conditioning_pomdp",
        "rq1_conditioning_mdp",
        "rq2_sharing",
        "rq3_slicing_masking",
        "compare_mujoco",
        "compare_pomdp",
        "compare_maniskill",
        "appb_scaling",
        "appb_mlp_sharing",
        # the CPU-scale studies of REPRODUCTION.md
        "cpu_compare_mujoco",
        "cpu_rq2_sharing",
        "cpu_rq3_slicing",
        "cpu_rq3_masking",
        "cpu_rq1_pendulum_p",
        "cpu_rq1_hopper_p",
        "cpu_compare_pomdp",
        "cpu_rq1_hopper_p_all",
        "cpu_rq1_mdp",
        "cpu_compare_mujoco_rest",
        "cpu_compare_gtrxl",
        "cpu_appb_scaling",
        "cpu_appb_mlp_sharing",
    ):
        assert f"{study}.sh" in names


def test_the_campaign_lanes_run_every_cpu_scale_run_once():
    """bench/campaign.sh's two lanes run at once, a sweep or some seeds of it each: a run in both would start twice,
    one in neither never. Its dry run (the lanes' real sweep calls with --dry-run) must plan each run of every
    sweeps/cpu_*.sh exactly once, in one lane or the other, and both lanes must have work."""
    env = dict(ENV, PYTHON=sys.executable)
    out = subprocess.run(
        ["bash", os.path.join(REPO, "bench", "campaign.sh")],
        env=dict(env, DRY_RUN="1"),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    lanes = {"1": [], "2": []}
    for line in out.stdout.splitlines():
        lane, _, rest = line.partition(" ")
        if lane != "===" and not rest.startswith("==="):  # not a sweep's or the campaign's start and end
            lanes[lane.strip("[]")].append(rest)
    assert all(lanes.values()), lanes
    planned = lanes["1"] + lanes["2"]
    assert len(planned) == len(set(planned)), sorted(r for r in planned if planned.count(r) > 1)[:2]
    every = []
    for path in SWEEP_FILES:
        if os.path.basename(path).startswith("cpu_"):
            sweep = subprocess.run(["bash", path, "--dry-run"], env=env, capture_output=True, text=True, timeout=120)
            assert sweep.returncode == 0, sweep.stderr
            every += sweep.stdout.splitlines()
    assert sorted(planned) == sorted(every)


ARM_SWEEPS = [p for p in SWEEP_FILES if 'ARMS="${ARMS:-' in pathlib.Path(p).read_text()]


@pytest.mark.parametrize("path", ARM_SWEEPS, ids=os.path.basename)
def test_a_sweeps_arms_split_its_runs(path):
    """ARMS=<arm> plans that arm's runs alone: the arms one at a time plan every run of the whole sweep once (so a
    session can run one arm, another the rest), and an arm the sweep does not have fails before anything runs."""
    arms = re.search(r'ARMS="\$\{ARMS:-([^}]*)\}"', pathlib.Path(path).read_text()).group(1).split()
    assert len(arms) >= 2

    def plan(env):
        out = subprocess.run(["bash", path, "--dry-run"], env=env, capture_output=True, text=True, timeout=120)
        return out.returncode, out.stdout.splitlines(), out.stderr

    rc, every, _ = plan(ENV)
    assert rc == 0 and every
    each = [plan(dict(ENV, ARMS=arm)) for arm in arms]
    assert all(rc == 0 and lines for rc, lines, _ in each)
    assert sorted(line for _, lines, _ in each for line in lines) == sorted(every)
    rc, lines, err = plan(dict(ENV, ARMS="no_such_arm"))
    assert rc == 2 and not lines and f"unknown arm no_such_arm (ARMS: {' '.join(arms)})" in err


@pytest.mark.parametrize("path", SWEEP_FILES, ids=os.path.basename)
def test_sweep_file_dry_run(path):
    out = subprocess.run(["bash", path, "--dry-run"], env=ENV, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines
    seeds = set()
    for line in lines:
        words = line.split()
        assert "--env-id" in words and "--total-timesteps" in words and "--seed" in words
        seeds.add(words[words.index("--seed") + 1])
    assert 3 <= len(seeds) <= 6  # the paper: 3 to 6 seeds


@pytest.mark.parametrize("path", [p for p in SWEEP_FILES if "maniskill" not in p], ids=os.path.basename)
def test_sweep_scale_is_one_value(path):
    """STEPS=N runs the same study at another budget: every run of the sweep gets --total-timesteps N."""
    out = subprocess.run(
        ["bash", path, "--dry-run"], env=dict(ENV, STEPS="100000"), capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    budgets = {line.split()[line.split().index("--total-timesteps") + 1] for line in out.stdout.splitlines()}
    assert budgets == {"100000"}, budgets


def test_a_killed_sweep_continues_its_run_from_the_checkpoint(tmp_path):
    """SIGKILL of the whole sweep (benchmark.sh, its workers and the agent) mid-run, then the same command again: the
    run continues from its checkpoint in its own folder, and its log has every step once, up to the run's total."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    def logged_steps(path):
        return [e.step for e in EventFileLoader(path).Load() if e.HasField("summary")]

    total, every = 4000, 1000
    flags = [
        *TINY,
        "--total-timesteps",
        str(total),
        "--eval-freq",
        str(every),
        "--checkpoint-freq",
        str(every),
        "--save-model",
        "--save-buffer",
        "--log-freq",
        "5",
    ]
    sweep = [
        "bash",
        BENCHMARK,
        "--env-ids",
        "Pendulum-v1",
        "--seeds",
        "1",
        "--sweep-dir",
        "sweep",
        "--",
        sys.executable,
        TD3_GPT,
        *flags,
    ]
    first = subprocess.Popen(
        sweep, cwd=tmp_path, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:  # killed once a checkpoint exists and the log on disk has steps past it (which the continuation must drop)
        deadline = time.time() + 240
        while not (
            glob.glob(str(tmp_path / "runs" / "*" / "checkpoint.pt"))
            and max(logged_steps(glob.glob(str(tmp_path / "runs" / "*" / "events.*"))[0]), default=0) > every + 200
        ):
            assert first.poll() is None and time.time() < deadline, "the run ended or stalled before its first checkpoint"
            time.sleep(0.05)
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait()
    (rec,) = records(tmp_path / "sweep")
    assert not os.path.exists(os.path.join(rec, "exit_code"))  # killed: the record never ended
    (run_dir,) = glob.glob(str(tmp_path / "runs" / "Pendulum-v1__*"))

    again = bench(tmp_path, *sweep[2:])
    assert again.returncode == 0, again.stdout + again.stderr
    assert "1 runs: 1 finished, 0 failed" in again.stdout
    assert glob.glob(str(tmp_path / "runs" / "Pendulum-v1__*")) == [run_dir]  # one run folder
    assert read(os.path.join(rec, "run_dir")) == run_dir and read(os.path.join(rec, "exit_code")) == "0"
    log = read(os.path.join(rec, "log"))
    assert f"benchmark.sh: continuing from {run_dir}/checkpoint.pt" in log
    resumed_at = int(log.split("resumed ")[1].split(" at step ")[1].split()[0])
    assert resumed_at > 0 and resumed_at % every == 0 and f"step {total}/{total}" in log

    acc = EventAccumulator(run_dir, size_guidance={"scalars": 0})
    acc.Reload()
    assert acc.Tags()["scalars"]
    for tag in acc.Tags()["scalars"]:  # each step once, in order (tensorboard drops what the kill left after the checkpoint)
        steps = [e.step for e in acc.Scalars(tag)]
        assert steps == sorted(set(steps)), (tag, steps)
    evals = [e.step for e in acc.Scalars("eval/episodic_return")]
    assert evals == list(range(every, total + 1, every))  # the evals before the checkpoint reached the log before it
    files = sorted(glob.glob(os.path.join(run_dir, "events.out.tfevents.*")), key=os.path.getmtime)
    assert len(files) == 2
    assert max(logged_steps(files[0])) > resumed_at  # the killed run's log went past the checkpoint ...
    continued = logged_steps(files[1])
    assert continued and min(continued) > resumed_at  # ... and the continued run did not redo the steps before it


@pytest.mark.parametrize("path", [p for p in SWEEP_FILES if os.path.basename(p).startswith("cpu_")], ids=os.path.basename)
def test_cpu_scale_studies_checkpoint_every_run(path):
    """The CPU-scale studies run for hours: every run writes checkpoints, so a rerun of the sweep continues killed runs;
    the off-policy runs longer than 15k steps store their replay buffer with them (PPO's rollouts have none)."""
    out = subprocess.run(["bash", path, "--dry-run"], env=ENV, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    for line in out.stdout.splitlines():
        words = line.split()
        assert "--save-model" in words and "--checkpoint-freq" in words, line
        steps = int(words[words.index("--total-timesteps") + 1])
        assert int(words[words.index("--checkpoint-freq") + 1]) < steps, line
        script = os.path.basename(next(w for w in words if w.endswith(".py")))
        if steps > 15000 and not script.startswith("ppo_"):
            assert "--save-buffer" in words, line
