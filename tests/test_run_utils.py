"""run_utils.py, the plumbing every agent imports: each helper on its own, that no agent keeps a copy of one, and that a
run's printed lines reach a redirected log while it runs."""

import ast
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np
import pytest
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
import run_utils  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from family import code_of  # noqa: E402

AGENTS = [
    "td3_gpt.py",
    "td3_gpt_pomdp.py",
    "sac_gpt.py",
    "sac_gpt_rgb.py",
    "ppo_gpt.py",
    *(f"baselines/{name}.py" for name in ("td3_mlp", "td3_lstm", "td3_gtrxl", "sac_mlp", "sac_lstm", "sac_cnn")),
    *(f"baselines/{name}.py" for name in ("ppo_mlp", "ppo_gru", "ppo_gtrxl", "odt")),
]


@pytest.fixture(autouse=True)
def sigterm_handler_restored():
    """A RunGuard installs its SIGTERM handler in this process: each test leaves the test process's own in place."""
    previous = signal.getsignal(signal.SIGTERM)
    yield
    signal.signal(signal.SIGTERM, previous)


def definitions(path):
    with open(os.path.join(ROOT, path)) as f:
        tree = ast.parse(f.read())
    names = {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    names |= {t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets if isinstance(t, ast.Name)}
    imports = {a.name for n in tree.body if isinstance(n, ast.Import) for a in n.names}
    return names, imports


@pytest.mark.parametrize("path", AGENTS)
def test_no_agent_keeps_a_copy_of_the_plumbing(path):
    names, imports = definitions(path)
    assert "run_utils" in imports
    moved = {"cpu_threads", "check_memory", "nonfinite", "stop_run", "stop_requests", "exit_on_request"}
    moved |= {"load_checkpoint", "grad_norm", "PROGRESS_SECONDS"}
    assert not names & moved, f"{path} defines {sorted(names & moved)}: run_utils has them"
    # the one helper an agent may keep is its own variant, not run_utils' code
    if "nonfinite_env_output" in names:
        with open(os.path.join(ROOT, path)) as f:
            source = f.read()
        (node,) = [n for n in ast.parse(source).body if getattr(n, "name", None) == "nonfinite_env_output"]
        assert code_of(ast.get_source_segment(source, node)) != code_of(run_utils.nonfinite_env_output), path


def test_threads_come_from_omp_num_threads_then_the_affinity_mask(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert run_utils.cpu_threads() == 3
    monkeypatch.delenv("OMP_NUM_THREADS")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})  # a SLURM cpuset of one CPU
    assert run_utils.cpu_threads() == 1
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3, 4, 5})
    expected = 6
    if os.path.exists("/sys/fs/cgroup/cpu.max"):  # a container's CPU quota caps it
        quota, period = open("/sys/fs/cgroup/cpu.max").read().split()
        expected = 6 if quota == "max" else min(6, max(1, int(quota) // int(period)))
    assert run_utils.cpu_threads() == expected
    monkeypatch.setenv("OMP_NUM_THREADS", "")  # set but empty: ignored, as torch ignores it
    assert run_utils.cpu_threads() == expected


def test_set_up_process_sets_threads_and_line_buffering(monkeypatch, capsys):
    threads = torch.get_num_threads()
    try:
        run_utils.set_up_process(2)
        assert torch.get_num_threads() == 2 and capsys.readouterr().out == "torch threads: 2\n"
        monkeypatch.setenv("OMP_NUM_THREADS", "1")
        run_utils.set_up_process(None)
        assert capsys.readouterr().out.startswith("torch threads: 1 (OMP_NUM_THREADS, else the CPUs")
    finally:
        torch.set_num_threads(threads)
        torch.set_flush_denormal(False)


def test_nonfinite_names_each_bad_value():
    named = [("a", torch.ones(3)), ("b", torch.tensor([1.0, float("nan")])), ("c", float("inf")), ("d", 2.0)]
    assert run_utils.nonfinite(named) == ["b", "c"]
    infos = {"final_obs": np.array([None, np.array([1.0, np.inf])], dtype=object)}
    ok = (np.zeros((2, 1)), np.zeros((2, 3)), np.zeros(2))
    assert run_utils.nonfinite_env_output(*ok, {}) is None
    assert run_utils.nonfinite_env_output(*ok, infos).startswith("env 1's final observation")
    assert run_utils.nonfinite_env_output(np.array([[0.0], [np.nan]]), *ok[1:], {}).startswith("env 1's action")
    assert run_utils.nonfinite_env_output(*ok[:2], np.array([0.0, np.inf]), {}) == "env 1's reward [inf]"


def test_the_guard_stops_on_a_nonfinite_value_naming_the_last_good_checkpoint():
    guard = run_utils.RunGuard("agent.py")
    with pytest.raises(SystemExit) as stop:
        guard.stop(50, "env 0's reward [nan]")
    assert str(stop.value) == (
        "agent.py: error: step 50: non-finite env 0's reward [nan]; stopped without writing a checkpoint; the last "
        "good one: none (no checkpoint was written)"
    )
    net = torch.nn.Linear(2, 2)
    guard.last_checkpoint = "runs/x/checkpoint.pt"
    guard.check_weights(60, net, net)  # finite: nothing happens
    with torch.no_grad():
        net.bias[1] = float("inf")
    with pytest.raises(SystemExit) as stop:
        guard.check_weights(70, torch.nn.Linear(2, 2), net)
    assert str(stop.value).endswith(
        "step 70: non-finite weights bias; stopped without writing a checkpoint; the last good one: runs/x/checkpoint.pt"
    )


def test_sigterm_is_a_request_that_exits_143_naming_the_checkpoint(capsys):
    guard = run_utils.RunGuard("agent.py", last_checkpoint="runs/x/checkpoint.pt")
    assert not guard.stop_requested
    os.kill(os.getpid(), signal.SIGTERM)  # handled, not fatal: the run decides when to stop
    time.sleep(0.01)
    assert guard.stop_requested
    with pytest.raises(SystemExit) as stop:
        guard.exit_on_request("step 300")
    assert stop.value.code == 143
    err = capsys.readouterr().err
    assert err == "agent.py: stopped by SIGTERM at step 300: continue with --resume runs/x/checkpoint.pt\n"
    guard.last_checkpoint = None
    with pytest.raises(SystemExit):
        guard.exit_on_request("step 400")
    assert capsys.readouterr().err.endswith("at step 400: no checkpoint (no --save-model)\n")


def test_random_states_round_trip_and_an_older_checkpoint_without_cuda_states_loads():
    state = run_utils.rng_state()
    assert set(state) == {"torch_rng", "cuda_rng"}
    assert state["cuda_rng"] == [] or torch.cuda.is_available()  # one state per CUDA device, none on a CPU
    drawn = torch.rand(4)
    run_utils.restore_rng(state)
    assert torch.equal(torch.rand(4), drawn)
    run_utils.restore_rng({"torch_rng": state["torch_rng"]})  # written before checkpoints held cuda_rng
    assert torch.equal(torch.rand(4), drawn)


def test_grad_norm_is_the_global_norm_and_a_zero_on_the_parameters_device_without_gradients():
    net = torch.nn.Linear(3, 2)
    net(torch.ones(1, 3)).sum().backward()
    expected = torch.cat([p.grad.reshape(-1) for p in net.parameters()]).norm()
    assert torch.allclose(run_utils.grad_norm(net.parameters()), expected)
    frozen = torch.nn.Linear(3, 2, device="meta")  # no gradient, on another device than the CPU
    zero = run_utils.grad_norm(frozen.parameters())
    assert zero.shape == () and zero.device.type == "meta"
    assert run_utils.grad_norm([]).item() == 0.0


@dataclass
class Args:
    seed: int = 1
    threads: Optional[int] = None
    eval_episodes: int = 10
    resume: Optional[str] = None
    eval_checkpoint: Optional[str] = None


def test_a_checkpoint_is_written_whole_or_not_at_all_and_loaded_only_by_its_script(tmp_path, monkeypatch):
    path = str(tmp_path / "checkpoint.pt")
    state = {"script": "agent.py", "format": 2, "args": {"seed": 3}, "global_step": 100}
    run_utils.save_atomically(state, path)
    assert run_utils.load_checkpoint(path, "agent.py", 2, Args)["global_step"] == 100

    def killed(*args, **kwargs):  # the process dies between the write and the rename
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        run_utils.save_atomically(dict(state, global_step=200), path)
    monkeypatch.undo()
    assert run_utils.load_checkpoint(path, "agent.py", 2, Args)["global_step"] == 100
    assert os.listdir(tmp_path) == ["checkpoint.pt"]  # no temporary file left behind
    for script, fmt, args_class, words in (
        ("other.py", 2, Args, "was written by agent.py, not other.py: load it with agent.py"),
        ("agent.py", 1, Args, "has checkpoint format 2; this agent.py reads format 1"),
    ):
        with pytest.raises(ValueError, match=words):
            run_utils.load_checkpoint(path, script, fmt, args_class)
    run_utils.save_atomically(dict(state, args={"seed": 3, "new_flag": 1}), path)
    with pytest.raises(ValueError, match="has arguments this version of agent.py does not know: new_flag"):
        run_utils.load_checkpoint(path, "agent.py", 2, Args)
    (tmp_path / "junk.pt").write_text("not a checkpoint\n")
    with pytest.raises(ValueError, match="is not a readable checkpoint"):
        run_utils.load_checkpoint(str(tmp_path / "junk.pt"), "agent.py", 2, Args)


def test_resumed_args_are_the_checkpoints_but_for_this_machines_fields():
    checkpoint = {"args": {"seed": 7, "threads": 4, "eval_episodes": 10, "resume": None, "eval_checkpoint": None}}
    resumed = run_utils.resumed_args(
        Args(seed=1, threads=1, eval_episodes=2, resume="c.pt"), checkpoint, ("resume", "threads"), ("eval_episodes",)
    )
    assert resumed == Args(seed=7, threads=1, eval_episodes=10, resume="c.pt")  # the run's episodes: not an evaluation
    evaluated = run_utils.resumed_args(
        Args(seed=1, threads=1, eval_episodes=2, eval_checkpoint="c.pt"),
        checkpoint,
        ("eval_checkpoint", "threads"),
        ("eval_episodes",),
    )
    assert evaluated == Args(seed=7, threads=1, eval_episodes=2, eval_checkpoint="c.pt")


class Writer:
    def __init__(self):
        self.scalars, self.calls = [], []

    def add_scalar(self, tag, value, step):
        self.scalars.append((tag, value, step))

    def flush(self):
        self.calls.append("flush")

    def close(self):
        self.calls.append("close")


def test_reached_is_the_iteration_that_reaches_or_passes_a_multiple():
    # 3 env steps an iteration, every 10: steps 12, 21 and 30 are the first at or past 10, 20 and 30
    assert [step for step in range(3, 46, 3) if run_utils.reached(step, 10, 3)] == [12, 21, 30, 42]
    assert [step for step in range(1, 6) if run_utils.reached(step, 2, 1)] == [2, 4]
    assert not any(run_utils.reached(step, 0, 1) for step in range(1, 100))  # 0: never


def test_an_evaluation_is_logged_under_the_eval_tags_and_printed(capsys):
    writer = Writer()
    returns, lengths = np.array([10.0, 20.0]), np.array([100.0, 50.0])
    early = np.array([[1.0, 2.0], [3.0, np.nan]])  # episode 2 ended after one step: its second step is NaN
    run_utils.write_evaluation(writer, 500, returns, lengths, early)
    assert writer.scalars == [
        ("eval/episodic_return", 15.0, 500),
        ("eval/episodic_length", 75.0, 500),
        ("eval/early_reward_00", 2.0, 500),
        ("eval/early_reward_01", 2.0, 500),
    ]
    assert capsys.readouterr().out == "eval at step 500: eval/episodic_return 15.00 +- 5.00\n"
    writer = Writer()  # a task without success: no success tags; one with it: both rates
    run_utils.write_evaluation(writer, 1, returns, lengths, np.zeros((2, 0)), np.full((2, 2), np.nan))
    assert [tag for tag, _, _ in writer.scalars] == ["eval/episodic_return", "eval/episodic_length"]
    writer = Writer()
    run_utils.write_evaluation(writer, 1, returns, lengths, np.zeros((2, 0)), np.array([[1.0, 0.0], [1.0, 1.0]]))
    assert writer.scalars[2:] == [("eval/success_once", 1.0, 1), ("eval/success_at_end", 0.5, 1)]


def test_the_guards_checkpoint_flushes_the_log_first_and_keeps_the_last_good_one():
    writer, saved = Writer(), []
    guard = run_utils.RunGuard("agent.py", last_checkpoint="runs/x/old.pt")

    def save(path, global_step):
        saved.append((path, global_step, list(writer.calls)))

    net = torch.nn.Linear(2, 2)
    guard.checkpoint("runs/x/checkpoint.pt", save, 200, writer, net)
    assert saved == [("runs/x/checkpoint.pt", 200, ["flush"])] and guard.last_checkpoint == "runs/x/checkpoint.pt"
    with torch.no_grad():
        net.weight[0, 0] = float("nan")
    with pytest.raises(SystemExit, match="step 300: non-finite weights weight; .* the last good one: runs/x/checkpoint.pt"):
        guard.checkpoint("runs/x/checkpoint.pt", save, 300, writer, net)
    assert len(saved) == 1  # nothing written over the good checkpoint


def test_exit_if_requested_closes_the_log_only_after_sigterm(capsys):
    writer, guard = Writer(), run_utils.RunGuard("agent.py")
    guard.exit_if_requested("step 1", writer)  # no request: the run goes on
    assert writer.calls == []
    os.kill(os.getpid(), signal.SIGTERM)
    time.sleep(0.01)
    with pytest.raises(SystemExit) as stop:
        guard.exit_if_requested("step 2", writer)
    assert stop.value.code == 143 and writer.calls == ["close"]
    assert "stopped by SIGTERM at step 2" in capsys.readouterr().err


def test_the_log_window_writes_each_statistics_mean_once_per_window():
    writer, window = Writer(), run_utils.LogWindow(3, run_utils.RunGuard("agent.py"))
    for i, stats in enumerate([{"q": 1.0}, {"q": 2.0, "pi": 10.0}, {"q": 6.0}]):
        window.add({k: torch.tensor(v) for k, v in stats.items()}, update_seconds=0.5, env_steps=1)
        window.write_if_full(writer, i + 1, sps=123)
    # each mean over the updates that computed it: pi only in the second
    assert writer.scalars == [
        ("q", 3.0, 3),
        ("pi", 10.0, 3),
        ("charts/SPS", 123, 3),
        ("charts/update_time", 0.5, 3),
    ]
    window.add({"q": torch.tensor(float("nan"))}, 0.1, 1)
    window.write_if_full(writer, 4, sps=1)  # not full: nothing written, nothing checked
    assert len(writer.scalars) == 4
    window.add({"q": torch.tensor(1.0)}, 0.1, 1)
    window.add({"q": torch.tensor(1.0)}, 0.1, 1)
    with pytest.raises(SystemExit, match="step 6: non-finite q = nan"):
        window.write_if_full(writer, 6, sps=1)


def test_a_ppo_iteration_is_one_window_of_its_minibatch_updates_even_with_none():
    writer, window = Writer(), run_utils.LogWindow(1, run_utils.RunGuard("agent.py"))
    window.add([{"loss": torch.tensor(1.0)}, {"loss": torch.tensor(3.0)}], update_seconds=2.0, env_steps=4)
    window.write_if_full(writer, 4, sps=7)
    assert writer.scalars == [("loss", 2.0, 4), ("charts/SPS", 7, 4), ("charts/update_time", 0.5, 4)]
    window.add([], update_seconds=1.0, env_steps=4)  # an iteration without updates still logs its speed
    window.write_if_full(writer, 8, sps=7)
    assert writer.scalars[3:] == [("charts/SPS", 7, 8), ("charts/update_time", 0.25, 8)]


def test_the_progress_lines_rate_and_eta_come_from_the_recent_window(monkeypatch, capsys):
    clock = [1000.0]
    monkeypatch.setattr(time, "time", lambda: clock[0])
    progress = run_utils.Progress(start_step=0, total_steps=100_000, seconds=30.0, window=2)
    # 10000 fast random-action steps in 10 s, then 100 steps per second
    clock[0] += 10
    assert not progress.due()
    clock[0] += 21
    progress.print(12_100, "last return -3.0")
    clock[0] += 30
    progress.print(15_100, "last return -2.0")
    clock[0] += 30
    progress.print(18_100, "last return -1.0")
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "step 12100/100000 | SPS 390 | ETA 3.8 min | last return -3.0"  # since the start: no earlier line
    # the last two lines' stretch only: 100 steps per second, 81900 steps left
    assert lines[2] == "step 18100/100000 | SPS 100 | ETA 13.7 min | last return -1.0"
    assert progress.sps(18_100) == pytest.approx(18_100 / 91)  # CleanRL's charts/SPS: since the start
    assert progress.due() is False
    clock[0] += 31
    assert progress.due()


def test_a_runs_lines_reach_a_redirected_log_while_it_runs(tmp_path):
    """Without PYTHONUNBUFFERED, as `python td3_gpt.py > train.log` runs: the start lines are in the file within
    seconds, while the run still runs (Python would hold them in an 8 KB block)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    env.update(PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", WANDB_MODE="offline")
    log = tmp_path / "train.log"
    flags = ["--env-id", "Pendulum-v1", "--total-timesteps", "1000000", "--no-cuda", "--buffer-size", "10000"]
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, os.path.join(ROOT, "td3_gpt.py"), *flags], cwd=tmp_path, env=env, stdout=out)
    try:
        deadline = time.time() + 120
        while "replay buffer:" not in log.read_text() and time.time() < deadline and proc.poll() is None:
            time.sleep(0.5)
        assert proc.poll() is None, "the run ended: " + log.read_text()[-2000:]
        text = log.read_text()
        assert text.startswith("torch threads: 1") and "replay buffer:" in text, text
    finally:
        proc.kill()
        proc.wait()


def test_under_compile_the_adam_step_is_traced_into_the_update_and_matches_the_eager_fused_one(monkeypatch):
    # td3_gpt's critic update, compiled as --compile compiles it, with the Adam each mode gets on CUDA
    # (run_utils.adam_options): the eager run's fused kernel is one torch.compile would skip (torch.compiler.disable),
    # the compiled run's foreach capturable step is traced; its losses equal the eager fused run's up to float rounding
    # (Adam's normalised early steps make the weights differ by more than rounding: 6e-4 after 4 updates of lr 1e-3, as
    # eager foreach against eager fused already does), and after the second update (the first also compiles Adam's
    # state initialisation) it adds no graph
    import copy
    from dataclasses import replace

    import gymnasium as gym
    import torch._inductor.config
    from torch._dynamo.utils import counters

    import td3_gpt

    monkeypatch.setattr(torch._inductor.config, "fallback_random", True)  # the target noise: eager's random numbers

    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    fused = dict(fused=True, foreach=False, capturable=False)
    assert (
        run_utils.adam_options(False, cpu) == run_utils.adam_options(False, cuda) == run_utils.adam_options(True, cpu) == fused
    )
    traced = run_utils.adam_options(True, cuda)  # its state on the GPU, as CUDA graphs need; traced here on the CPU
    assert traced == dict(fused=False, foreach=True, capturable=True)
    torch.manual_seed(0)
    args = replace(td3_gpt.Args(), env_id="Pendulum-v1", d_model=16, n_head=2, d_ff=32, context_len=4, batch_size=8)
    envs = gym.vector.SyncVectorEnv([td3_gpt.make_env("Pendulum-v1", 0, 0, False, "x")])
    rb = td3_gpt.SequenceReplayBuffer(500, 1, 3, 1, context_len=4, slicing="cross_episode", masking="none", device="cpu")
    obs, _ = envs.reset(seed=0)
    rb.observe(obs)
    for _ in range(40):
        action = np.array([envs.single_action_space.sample()])
        obs, reward, terminated, truncated, infos = envs.step(action)
        rb.add(action, reward, terminated, truncated, infos.get("final_obs"))
        rb.observe(obs)
    low, high = torch.tensor(envs.single_action_space.low), torch.tensor(envs.single_action_space.high)
    batches = [rb.sample(8) for _ in range(4)]
    start = td3_gpt.ActorCritic(envs, args)
    envs.close()
    losses = {}
    for compiled in (False, True):
        agent, target = copy.deepcopy(start), copy.deepcopy(start)
        torch.manual_seed(1)
        optimizer = torch.optim.Adam(agent.critic_parameters(), lr=1e-3, **(traced if compiled else fused))
        step = td3_gpt.update_critic
        if compiled:
            torch._dynamo.reset()
            counters.clear()
            step = torch.compile(td3_gpt.update_critic)
        losses[compiled] = []
        for k, batch in enumerate(batches):
            losses[compiled].append(float(step(agent, target, optimizer, batch, args, low, high)["losses/qf_loss"]))
            if compiled and k == 1:
                graphs = counters["stats"]["unique_graphs"]
    breaks = " ".join(counters["graph_break"])
    assert "_fused_adam" not in breaks and "compiler.disable" not in breaks, breaks
    assert counters["stats"]["unique_graphs"] == graphs, dict(counters["stats"])
    assert losses[True] == pytest.approx(losses[False], rel=1e-5)
    assert losses[True][3] < 0.5 * losses[True][0]  # the steps did update the critic


def test_float32_is_float32_unless_tf32_and_a_cpu_run_prints_nothing_of_it(capsys):
    for tf32, precision in ((True, "tf32"), (False, "ieee")):
        run_utils.set_precision(torch.device("cpu"), tf32)
        assert torch.backends.cuda.matmul.fp32_precision == precision and torch.backends.cudnn.fp32_precision == precision
    assert capsys.readouterr().out == ""  # a GPU run prints its device and the choice


# ------------------------------------------------------------------------------- where the replay buffer fits


def fake_gpu(monkeypatch, free):
    """A GPU whose driver reports `free` bytes free (the memory check reads nothing else of it)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "mem_get_info", lambda *a: (free, 80 * 2**30))
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda *a: "Fake GPU")


def test_under_cuda_the_buffer_must_fit_the_gpus_free_memory(monkeypatch):
    fake_gpu(monkeypatch, free=10 * 2**30)
    assert run_utils.check_memory(8 * 2**30, 1000, 1, cuda=True) is False
    with pytest.raises(ValueError, match=r"needs 12.00 GiB of replay buffer but 10.00 GiB of free memory on Fake GPU"):
        run_utils.check_memory(12 * 2**30, 1200, 1, cuda=True)
    # without --cuda the host's memory counts, whatever the GPU has
    monkeypatch.setattr(run_utils, "host_memory", lambda: 4 * 2**30)
    with pytest.raises(ValueError, match=r"of host memory are available: use --buffer-size 666 or less"):
        run_utils.check_memory(6 * 2**30, 1000, 1, cuda=False)


def test_frames_that_do_not_fit_the_gpu_stay_on_the_host(monkeypatch):
    """The RGB agents' frames (to_host) go to the host's pinned memory where the rest of the buffer fits the GPU and
    the frames fit the host; otherwise the check says which store fits nowhere."""
    fake_gpu(monkeypatch, free=10 * 2**30)
    monkeypatch.setattr(run_utils, "host_memory", lambda: 20 * 2**30)
    assert run_utils.check_memory(9 * 2**30, 1000, 1, cuda=True, to_host=8 * 2**30) is False  # all on the GPU
    assert run_utils.check_memory(24 * 2**30, 1000, 1, cuda=True, to_host=16 * 2**30) is True  # 8 GiB on the GPU
    with pytest.raises(ValueError, match="replay buffer besides its frames but 10.00 GiB of free memory on Fake GPU"):
        run_utils.check_memory(30 * 2**30, 1000, 1, cuda=True, to_host=16 * 2**30)  # 14 GiB of the rest
    with pytest.raises(ValueError, match="GiB of frames, on the host beside the GPU but 20.00 GiB of host memory"):
        run_utils.check_memory(32 * 2**30, 1000, 1, cuda=True, to_host=24 * 2**30)
