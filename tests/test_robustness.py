"""Runs that never lose work (td3_gpt.py; the other agents share this code, pinned by the sibling tests): a stop on
the first non-finite value with the last checkpoint intact, atomic checkpoint writes, one-line errors for files that
are not this script's checkpoints, a replay buffer that cannot fit refused before any env is made, and a run killed
with SIGKILL that --resume continues at its checkpoint's step with the buffer restored, and SIGTERM that stops a run
after its step with a checkpoint of that step."""

import os
import re
import runpy
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
import run_utils  # noqa: E402
import td3_gpt  # noqa: E402

SCRIPT = os.path.join(ROOT, "td3_gpt.py")
ENV = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", WANDB_MODE="offline")
TINY = [
    "--env-id",
    "Pendulum-v1",
    "--d-model",
    "16",
    "--n-head",
    "2",
    "--d-ff",
    "16",
    "--head-hidden",
    "16",
    "--context-len",
    "3",
    "--batch-size",
    "16",
    "--buffer-size",
    "4000",
    "--eval-episodes",
    "1",
    "--no-cuda",
    "--threads",
    "1",
]


def run(flags, cwd, timeout=300):
    return subprocess.run([sys.executable, SCRIPT, *flags], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=timeout)


def one_error_line(proc):
    assert proc.returncode != 0, proc.stdout[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("td3_gpt.py: error: "), proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    return lines[0]


def load_checkpoint(path):
    """td3_gpt.py's checkpoint at path, as --resume loads it"""
    return run_utils.load_checkpoint(path, "td3_gpt.py", td3_gpt.CHECKPOINT_FORMAT, td3_gpt.Args)


def finite_checkpoint(path):
    checkpoint = load_checkpoint(path)
    for key in ("agent", "target"):
        assert all(torch.isfinite(v).all() for v in checkpoint[key].values() if v.is_floating_point()), key
    return checkpoint


# ------------------------------------------------------------------------------------------- non-finite values
def test_a_huge_learning_rate_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    flags = [
        *TINY,
        "--total-timesteps",
        "600",
        "--learning-starts",
        "200",
        "--eval-freq",
        "0",
        "--log-freq",
        "5",
        "--save-model",
        "--checkpoint-freq",
        "200",
        "--learning-rate",
        "1e6",
    ]
    proc = run(flags, tmp_path)
    line = one_error_line(proc)
    assert "non-finite" in line and "step 2" in line and "stopped without writing a checkpoint" in line, line
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert f"the last good one: runs/{run_dir.name}/checkpoint.pt" in line
    checkpoint = finite_checkpoint(run_dir / "checkpoint.pt")
    assert checkpoint["global_step"] == 200  # written before the first update, never overwritten after it
    assert not (run_dir / "td3_gpt.cleanrl_model").exists()


class NaNAfter(gym.Wrapper):
    """Pendulum whose observation turns NaN at its 50th step."""

    def __init__(self, env):
        super().__init__(env)
        self.steps = 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        return (obs * np.nan if self.steps == 50 else obs), reward, terminated, truncated, info


def test_a_nan_observation_from_the_env_stops_the_run_before_the_buffer(tmp_path, monkeypatch):
    gym.register("NaNPendulum-v0", entry_point=lambda **kw: NaNAfter(gym.make("Pendulum-v1", **kw)), max_episode_steps=200)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(
        sys,
        "argv",
        [
            SCRIPT,
            *TINY,
            "--env-id",
            "NaNPendulum-v0",
            "--total-timesteps",
            "300",
            "--learning-starts",
            "100",
            "--eval-freq",
            "0",
        ],
    )
    try:
        with pytest.raises(SystemExit) as stop:
            runpy.run_path(SCRIPT, run_name="__main__")
    finally:
        del gym.registry["NaNPendulum-v0"]
    message = str(stop.value)
    assert message.startswith("td3_gpt.py: error: step 50: non-finite env 0's observation [nan, nan, nan]"), message
    assert "none (no checkpoint was written)" in message


# ------------------------------------------------------------------------------------------- checkpoint writes
@pytest.fixture(scope="module")
def checkpoint_file(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("ckpt")
    proc = run(
        [
            *TINY,
            "--total-timesteps",
            "300",
            "--learning-starts",
            "200",
            "--eval-freq",
            "0",
            "--save-model",
            "--checkpoint-freq",
            "300",
        ],
        cwd,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    (run_dir,) = (cwd / "runs").iterdir()
    return run_dir / "checkpoint.pt"


def test_an_interrupted_write_leaves_the_previous_checkpoint_loadable(checkpoint_file, tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(checkpoint_file.read_bytes())
    before = path.read_bytes()
    state = load_checkpoint(str(path))
    agent = td3_gpt.ActorCritic(gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1")]), td3_gpt.Args(**state["args"]))
    opt = torch.optim.Adam(agent.parameters())

    def killed(*args, **kwargs):  # the process dies between the write and the rename
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        td3_gpt.save_checkpoint(
            str(path),
            agent=agent,
            target=agent,
            actor_optimizer=opt,
            q_optimizer=opt,
            args=td3_gpt.Args(**state["args"]),
            run_name="run",
            global_step=999,
        )
    assert path.read_bytes() == before and load_checkpoint(str(path))["global_step"] == 300
    assert os.listdir(tmp_path) == ["checkpoint.pt"]  # no temporary file left behind
    monkeypatch.undo()
    td3_gpt.save_checkpoint(
        str(path),
        agent=agent,
        target=agent,
        actor_optimizer=opt,
        q_optimizer=opt,
        args=td3_gpt.Args(**state["args"]),
        run_name="run",
        global_step=999,
    )
    assert load_checkpoint(str(path))["global_step"] == 999 and os.listdir(tmp_path) == ["checkpoint.pt"]


def test_files_that_are_not_this_scripts_checkpoints_fail_in_one_line(checkpoint_file, tmp_path):
    data = checkpoint_file.read_bytes()
    (tmp_path / "truncated.pt").write_bytes(data[: len(data) // 2])
    (tmp_path / "junk.pt").write_text("not a checkpoint\n")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    state = torch.load(checkpoint_file, weights_only=True)
    torch.save(dict(state, script="sac_gpt.py"), tmp_path / "sac.pt")
    torch.save(dict(state, args=dict(state["args"], bogus_flag=1, other_flag=2)), tmp_path / "newer.pt")
    torch.save(dict(state, format=99), tmp_path / "format.pt")
    expected = {
        "truncated.pt": "is not a readable checkpoint",
        "junk.pt": "is not a readable checkpoint",
        "foreign.pt": "is not a checkpoint of this project's agents",
        "sac.pt": "was written by sac_gpt.py, not td3_gpt.py: load it with sac_gpt.py",
        "newer.pt": "has arguments this version of td3_gpt.py does not know: bogus_flag, other_flag",
        "format.pt": "has checkpoint format 99; this td3_gpt.py reads format 1",
    }
    for name, words in expected.items():
        for flag in ("--eval-checkpoint", "--resume"):
            line = one_error_line(run([flag, str(tmp_path / name)], tmp_path))
            assert words in line, (name, flag, line)
    assert not (tmp_path / "runs").exists()


def test_a_replay_buffer_that_cannot_fit_is_refused_before_any_env(tmp_path):
    line = one_error_line(run([*TINY, "--buffer-size", str(10**12)], tmp_path))
    assert "--buffer-size 1000000000000 needs" in line and "GiB of host memory are available: use --buffer-size" in line, line
    fits = int(line.rsplit("--buffer-size ", 1)[1].split()[0])
    assert 0 < fits < 10**12
    assert not (tmp_path / "runs").exists()
    rb = td3_gpt.SequenceReplayBuffer(
        1000, 2, 17, 6, context_len=10, slicing="cross_episode", masking="first_obs", device="cpu"
    )
    assert rb.nbytes() == 500 * 2 * (17 * 4 + 6 * 4 + 4 + 1 + 1 + 4 + 4)  # ..., episode step, final-observation row


# ------------------------------------------------------------------------------------------- a real kill -9
PENDULUM = ["--env-id", "Pendulum-v1", "--eval-freq", "0", "--eval-episodes", "1", "--no-cuda", "--save-model"]
# one agent of each loop: TD3's and SAC's (their siblings' main blocks are pinned to them), PPO's and ODT's; each run
# long enough to be stopped between its first scheduled checkpoint and its end
SIGTERM_RUNS = {
    "td3_gpt.py": [
        *("--total-timesteps", "3000", "--learning-starts", "100", "--batch-size", "16", "--buffer-size", "4000"),
        *("--d-model", "16", "--n-head", "2", "--d-ff", "16", "--head-hidden", "16", "--context-len", "3"),
        *("--log-freq", "10", "--save-buffer"),
    ],
    "sac_gpt.py": [
        *("--total-timesteps", "3000", "--learning-starts", "100", "--batch-size", "16", "--buffer-size", "4000"),
        *("--d-model", "16", "--n-head", "2", "--d-ff", "32", "--head-hidden", "32", "--context-len", "4"),
        *("--log-freq", "10", "--save-buffer"),
    ],
    "ppo_gpt.py": [
        *("--total-timesteps", "3840", "--num-envs", "2", "--num-steps", "64", "--num-minibatches", "4"),
        *("--update-epochs", "2", "--d-model", "16", "--n-head", "2", "--d-ff", "32", "--head-hidden", "16"),
        *("--context-len", "4"),
    ],
    "baselines/odt.py": [
        *("--total-timesteps", "3000", "--prefill-episodes", "2", "--d-model", "16", "--n-layer", "1", "--n-head", "2"),
        *("--batch-size", "8", "--context-len", "6", "--eval-context-len", "3", "--updates-per-rollout", "4"),
        "--save-buffer",
    ],
}


@pytest.mark.parametrize("script", list(SIGTERM_RUNS))
def test_sigterm_ends_the_run_after_its_step_with_a_checkpoint_of_that_step(script, tmp_path):
    """A job's time limit or a preemption sends SIGTERM: the run finishes the step (the iteration) it is in,
    checkpoints it, exits 143 naming that checkpoint, and --resume continues from there: no step lost, none twice."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    def logged_steps(events):
        return [e.step for e in EventFileLoader(str(events)).Load() if e.HasField("summary")]

    name, flags = os.path.basename(script), SIGTERM_RUNS[script]
    total = int(flags[flags.index("--total-timesteps") + 1])
    command = [sys.executable, os.path.join(ROOT, script), *PENDULUM, *flags, "--checkpoint-freq", "600"]
    proc = subprocess.Popen(command, cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.time() + 240
        while not list(tmp_path.glob("runs/*/checkpoint.pt")):  # the loop runs (its first scheduled checkpoint)
            assert proc.poll() is None and time.time() < deadline, "the run ended or stalled before its first checkpoint"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err[-3000:]
    (run_dir,) = (tmp_path / "runs").iterdir()
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"{name}: stopped by SIGTERM at step "), err[-3000:]
    step = int(last.split(" at step ")[1].split(":")[0])
    assert last.endswith(f": continue with --resume runs/{run_dir.name}/checkpoint.pt")
    saved = torch.load(run_dir / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert saved["global_step"] == step and 600 <= step < total
    (stopped,) = run_dir.glob("events.out.tfevents.*")
    assert max(logged_steps(stopped)) <= step  # the log ends at the checkpointed step

    resumed = subprocess.run(
        [sys.executable, os.path.join(ROOT, script), "--resume", str(run_dir / "checkpoint.pt")],
        cwd=tmp_path,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert re.search(rf"^resumed \S+ at step {step}\b", resumed.stdout, re.M), resumed.stdout[-3000:]
    (model,) = run_dir.glob("*.cleanrl_model")
    final = torch.load(model, map_location="cpu", weights_only=True)
    assert final["global_step"] == total
    (continued,) = set(run_dir.glob("events.out.tfevents.*")) - {stopped}
    assert min(logged_steps(continued)) > step  # the continued run redid no step


def test_a_run_killed_with_sigkill_resumes_at_its_checkpoint_with_the_buffer(tmp_path):
    flags = [
        *TINY,
        "--total-timesteps",
        "1500",
        "--learning-starts",
        "100",
        "--eval-freq",
        "0",
        "--log-freq",
        "10",
        "--save-model",
        "--save-buffer",
        "--checkpoint-freq",
        "300",
    ]
    proc = subprocess.Popen(
        [sys.executable, SCRIPT, *flags], cwd=tmp_path, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 240
    checkpoint = None
    while time.time() < deadline and proc.poll() is None:
        found = list((tmp_path / "runs").glob("*/checkpoint.pt")) if (tmp_path / "runs").exists() else []
        if found:
            checkpoint = found[0]
            break
        time.sleep(0.2)
    assert checkpoint is not None and proc.poll() is None, "the run ended before its first checkpoint"
    time.sleep(1.0)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    saved = load_checkpoint(str(checkpoint))  # whole, whatever the kill interrupted
    step = saved["global_step"]
    assert 300 <= step < 1500 and saved["buffer"]["t"] == step
    resumed = run(["--resume", str(checkpoint)], tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"at step {step} (replay buffer restored)" in resumed.stdout
    final = load_checkpoint(str(checkpoint))
    assert final["global_step"] == 1500 and final["buffer"]["t"] == 1500
    assert len(list((tmp_path / "runs").iterdir())) == 1  # the same run folder
