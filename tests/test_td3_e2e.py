"""End-to-end tests of td3_gpt.py and td3_gpt_pomdp.py.

The agents run as subprocesses on Pendulum-v1 with tiny settings, each in its own temporary working
directory (so `runs/` and `videos/` never land in the repository). The tests read what a run leaves
behind: its exit code, stdout/stderr, the tensorboard event files and the saved checkpoints.

Runs are cached per module (`run_cache`), so one training run serves several tests.
"""

import math
import os
import re
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch

sys.dont_write_bytecode = True  # the in-process import of td3_gpt below must not write __pycache__ into the repo

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TD3_GPT = os.path.join(REPO_ROOT, "td3_gpt.py")
TD3_GPT_POMDP = os.path.join(REPO_ROOT, "td3_gpt_pomdp.py")
RUN_TIMEOUT_S = 300

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

TINY = [
    "--env-id",
    "Pendulum-v1",
    "--total-timesteps",
    "300",
    "--learning-starts",
    "100",
    "--batch-size",
    "16",
    "--buffer-size",
    "1000",
    "--eval-freq",
    "150",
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
    "--log-freq",
    "10",
    "--no-cuda",
]

EARLY_STEPS = 14  # the default --early-steps
REQUIRED_TAGS = [
    "charts/episodic_return",
    "charts/SPS",
    "charts/update_time",
    "losses/qf1_loss",
    "losses/qf2_loss",
    "losses/qf1_values",
    "losses/actor_loss",
    "grad_norm/actor_backbone",
    "grad_norm/critic_backbone",
    "grad_norm/actor",
    "grad_norm/critic",
    "eval/episodic_return",
] + [f"eval/early_reward_{k:02d}" for k in range(EARLY_STEPS)]
CHECKPOINT_KEYS = {"args", "agent", "target", "actor_optimizer", "q_optimizer", "global_step"}

# Run i combines conditioning[i % 5], sharing[i % 3], slicing[i % 3]: every value of each switch appears
# at least once. Masking matters only under cross_episode slicing (runs 1 and 4); "first_obs", the default,
# is covered by the POMDP run below (whose defaults are embed_concat / separate / cross_episode / first_obs).
CONDITIONINGS = [
    ["--conditioning", "obs_only"],
    ["--conditioning", "interleaved"],
    ["--conditioning", "embed_concat"],
    ["--conditioning", "cross_attn", "--cross-attn-order", "actions_query"],
    ["--conditioning", "cross_attn", "--cross-attn-order", "obs_query"],
]
SHARINGS = ["separate", "shared", "frozen"]
SLICINGS = ["within_episode", "cross_episode", "every_token"]
MASKINGS = ["first_obs", "none", "zeros", "first_obs", "zeros"]


def e2e_config(i):
    flags = CONDITIONINGS[i % 5] + ["--sharing", SHARINGS[i % 3], "--slicing", SLICINGS[i % 3], "--masking", MASKINGS[i]]
    return {"script": TD3_GPT, "exp_name": "td3_gpt", "sharing": SHARINGS[i % 3], "flags": TINY + flags}


E2E_CONFIGS = {f"gpt{i}": e2e_config(i) for i in range(5)}
E2E_CONFIGS["pomdp"] = {
    "script": TD3_GPT_POMDP,
    "exp_name": "td3_gpt_pomdp",
    "sharing": "separate",
    "flags": [f if f != "Pendulum-v1" else "Pendulum-P-v1" for f in TINY],
}
E2E_FLAGS = ["--save-model", "--checkpoint-freq", "150"]


# ---------------------------------------------------------------------------------------------- helpers


class Result:
    def __init__(self, proc, cwd, seconds):
        self.returncode, self.stdout, self.stderr = proc.returncode, proc.stdout, proc.stderr
        self.cwd, self.seconds = cwd, seconds

    def describe(self):
        return (
            f"exit {self.returncode} after {self.seconds:.1f}s\n--- stdout\n{self.stdout[-3000:]}\n--- "
            f"stderr\n{self.stderr[-3000:]}"
        )

    def run_dirs(self):
        runs = os.path.join(self.cwd, "runs")
        return sorted(os.path.join(runs, d) for d in os.listdir(runs)) if os.path.isdir(runs) else []

    def run_dir(self):
        dirs = self.run_dirs()
        assert len(dirs) == 1, f"expected exactly one run folder, got {dirs}"
        return dirs[0]


def run_script(script, flags, cwd):
    env = dict(os.environ)
    env.update(
        PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", WANDB_MODE="offline", COLUMNS="200"
    )  # wide enough that tyro's error box does not wrap flag names
    start = time.time()
    proc = subprocess.run(
        [sys.executable, script, *flags], cwd=cwd, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S
    )
    return Result(proc, str(cwd), time.time() - start)


def event_files(run_dir):
    return sorted(os.path.join(run_dir, f) for f in os.listdir(run_dir) if f.startswith("events.out.tfevents"))


def read_scalars(event_file):
    """{tag: [(step, value), ...]} of one tensorboard event file."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(event_file, size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def load(path):
    return torch.load(path, map_location="cpu", weights_only=True)


@pytest.fixture(scope="module")
def run_cache(tmp_path_factory):
    """run_cache(key, script, flags): run once per module in a fresh working directory; later calls reuse it."""
    cache = {}

    def get(key, script, flags):
        if key not in cache:
            cache[key] = run_script(script, flags, tmp_path_factory.mktemp(key))
        return cache[key]

    return get


@pytest.fixture(scope="module")
def td3_gpt_module():
    """td3_gpt imported as a module (module level holds only definitions)."""
    sys.path.insert(0, REPO_ROOT)
    try:
        import td3_gpt
    finally:
        sys.path.remove(REPO_ROOT)
    return td3_gpt


def e2e_run(run_cache, key):
    cfg = E2E_CONFIGS[key]
    return run_cache(key, cfg["script"], cfg["flags"] + E2E_FLAGS)


# ------------------------------------------------------------------------------------ 1. end to end


@pytest.mark.parametrize("key", list(E2E_CONFIGS))
def test_end_to_end_run(run_cache, key, td3_gpt_module):
    cfg = E2E_CONFIGS[key]
    res = e2e_run(run_cache, key)
    assert res.returncode == 0, res.describe()
    assert "Traceback" not in res.stderr, res.describe()

    # the progress line
    assert re.search(r"SPS \d+ \| ETA [\d.]+ min", res.stdout), res.describe()
    assert "step 300/300" in res.stdout, res.describe()

    run_dir = res.run_dir()
    assert os.path.basename(run_dir).startswith(
        f"{'Pendulum-P-v1' if key == 'pomdp' else 'Pendulum-v1'}__{cfg['exp_name']}__1__"
    )
    files = event_files(run_dir)
    assert len(files) == 1, files
    scalars = read_scalars(files[0])
    missing = [t for t in REQUIRED_TAGS if t not in scalars]
    assert not missing, f"missing tags {missing}; logged {sorted(scalars)}"

    # eval at every --eval-freq steps and at the end, once each
    for tag in ["eval/episodic_return"] + [f"eval/early_reward_{k:02d}" for k in range(EARLY_STEPS)]:
        assert [s for s, _ in scalars[tag]] == [150, 300], (tag, scalars[tag])
    assert "eval/early_reward_14" not in scalars
    # Pendulum rewards lie in [-16.27, 0]; a 200-step episode's return in [-3254, 0]
    for _, v in scalars["eval/episodic_return"]:
        assert -3300 < v <= 0
    for k in range(EARLY_STEPS):
        for _, v in scalars[f"eval/early_reward_{k:02d}"]:
            assert -16.5 < v <= 0
    # the first training episode ends at step 200
    assert [s for s, _ in scalars["charts/episodic_return"]] == [200]
    # losses every --log-freq updates once learning starts (updates at steps 101..300)
    expected_log_steps = list(range(110, 301, 10))
    for tag in REQUIRED_TAGS:
        if tag.startswith(("losses/", "grad_norm/")) or tag in ("charts/SPS", "charts/update_time"):
            steps = [s for s, _ in scalars[tag]]
            assert steps == expected_log_steps, (tag, steps)
            assert all(math.isfinite(v) for _, v in scalars[tag]), (tag, scalars[tag])
    for tag in (
        "losses/qf1_loss",
        "losses/qf2_loss",
        "grad_norm/actor",
        "grad_norm/critic",
        "grad_norm/actor_backbone",
        "charts/SPS",
        "charts/update_time",
    ):
        assert all(v > 0 for _, v in scalars[tag]), (tag, scalars[tag])

    # checkpoints: the periodic one (last written at step 300) and the final model
    model_path = os.path.join(run_dir, f"{cfg['exp_name']}.cleanrl_model")
    checkpoint_path = os.path.join(run_dir, "checkpoint.pt")
    assert f"model saved to runs/{os.path.basename(run_dir)}/{cfg['exp_name']}.cleanrl_model" in res.stdout
    for path in (model_path, checkpoint_path):
        assert os.path.isfile(path), os.listdir(run_dir)
        ckpt = load(path)
        assert CHECKPOINT_KEYS <= set(ckpt), sorted(ckpt)
        assert ckpt["global_step"] == 300
        assert ckpt["args"]["sharing"] == cfg["sharing"]
        assert ckpt["args"]["env_id"] == ("Pendulum-P-v1" if key == "pomdp" else "Pendulum-v1")

    # the saved weights fit a network built from the saved arguments, and differ from a fresh one (trained)
    ckpt = load(model_path)
    args = td3_gpt_module.Args(**ckpt["args"])
    envs = gym.vector.SyncVectorEnv([lambda: gym.make(args.env_id)])
    try:
        torch.manual_seed(0)
        agent = td3_gpt_module.ActorCritic(envs, args)
    finally:
        envs.close()
    fresh = {k: v.clone() for k, v in agent.state_dict().items()}
    agent.load_state_dict(ckpt["agent"])  # strict
    assert any(not torch.equal(fresh[k], v) for k, v in agent.state_dict().items() if k.startswith("actor."))
    assert set(ckpt["target"]) == set(ckpt["agent"])


def test_frozen_sharing_gives_the_critic_backbone_no_gradient(run_cache):
    """--sharing frozen: the critic loss never reaches the (shared) backbone; shared / separate: it does."""
    norms = {}
    for key, cfg in E2E_CONFIGS.items():
        res = e2e_run(run_cache, key)
        assert res.returncode == 0, res.describe()
        scalars = read_scalars(event_files(res.run_dir())[0])
        norms.setdefault(cfg["sharing"], []).append(
            ([v for _, v in scalars["grad_norm/critic_backbone"]], [v for _, v in scalars["grad_norm/actor_backbone"]])
        )
    assert set(norms) == {"separate", "shared", "frozen"}
    for critic, actor in norms["frozen"]:
        assert critic and all(v == 0.0 for v in critic), critic
        assert all(v > 0 for v in actor), actor  # the actor loss still trains the backbone
    for sharing in ("shared", "separate"):
        for critic, _ in norms[sharing]:
            assert critic and all(v > 0 for v in critic), (sharing, critic)


def _per_update_and_windowed(run_cache):
    """Run gpt0 again with --log-freq 1: same seed, so the same updates, logged one by one."""
    cfg = E2E_CONFIGS["gpt0"]
    windowed = e2e_run(run_cache, "gpt0")
    per_update = run_cache("gpt0_log1", cfg["script"], cfg["flags"] + E2E_FLAGS + ["--log-freq", "1"])
    for res in (windowed, per_update):
        assert res.returncode == 0, res.describe()
    return (read_scalars(event_files(per_update.run_dir())[0]), read_scalars(event_files(windowed.run_dir())[0]))


def _window_means(per_update, windowed, tag, log_freq=10):
    values = dict(per_update[tag])
    for step, logged in windowed[tag]:
        inside = [values[s] for s in range(step - log_freq + 1, step + 1) if s in values]
        yield step, logged, inside


def test_logged_critic_stats_are_the_mean_over_the_log_window(run_cache):
    per_update, windowed = _per_update_and_windowed(run_cache)
    for tag in ("losses/qf1_loss", "losses/qf1_values", "grad_norm/critic", "grad_norm/critic_backbone"):
        assert len(per_update[tag]) == 200, (tag, len(per_update[tag]))  # one update per step 101..300
        for step, logged, inside in _window_means(per_update, windowed, tag):
            assert len(inside) == 10
            assert logged == pytest.approx(np.mean(inside), rel=1e-4, abs=1e-6), (tag, step)


def test_logged_actor_stats_are_the_mean_over_the_actor_updates_of_the_window(run_cache):
    per_update, windowed = _per_update_and_windowed(run_cache)
    for tag in ("losses/actor_loss", "grad_norm/actor", "grad_norm/actor_backbone"):
        assert len(per_update[tag]) == 100, (tag, len(per_update[tag]))  # delayed: every 2nd update
        for step, logged, inside in _window_means(per_update, windowed, tag):
            assert len(inside) == 5
            assert logged == pytest.approx(np.mean(inside), rel=1e-4, abs=1e-6), (tag, step)


# ------------------------------------------------------------------------------------------ 2. resume


def _resume(tmp_path, extra_flags, resume_at):
    first = run_script(TD3_GPT, TINY + ["--save-model", "--checkpoint-freq", str(resume_at)] + extra_flags, tmp_path)
    assert first.returncode == 0, first.describe()
    run_dir = first.run_dir()
    before = set(event_files(run_dir))
    checkpoint = os.path.join("runs", os.path.basename(run_dir), "checkpoint.pt")
    assert load(os.path.join(tmp_path, checkpoint))["global_step"] == resume_at
    resume_start = time.time()
    second = run_script(TD3_GPT, ["--resume", checkpoint], tmp_path)
    return first, second, run_dir, before, resume_start


@pytest.mark.parametrize(
    "save_buffer, slicing",
    # without a stored buffer, within_episode slicing needs the refilled steps before it can sample a window
    [(True, "cross_episode"), (False, "within_episode")],
    ids=["with_buffer", "without_buffer_within_episode"],
)
def test_resume_continues_the_run(tmp_path, save_buffer, slicing):
    flags = ["--slicing", slicing, "--learning-starts", "50"] + (["--save-buffer"] if save_buffer else [])
    first, second, run_dir, before, resume_start = _resume(tmp_path, flags, 200)
    assert second.returncode == 0, second.describe()
    assert re.search(r"resumed \S+ at step 200\b", second.stdout), second.describe()
    assert ("replay buffer restored" if save_buffer else "replay buffer empty") in second.stdout
    assert second.run_dirs() == [run_dir], "the resumed run must write into the same runs/<run> folder"

    model = os.path.join(run_dir, "td3_gpt.cleanrl_model")
    assert os.path.getmtime(model) >= resume_start - 1.0, "the final model was not rewritten by the resumed run"
    ckpt = load(model)
    assert ckpt["global_step"] == 300
    assert ckpt["args"]["slicing"] == slicing  # the checkpoint's own arguments
    assert (ckpt.get("buffer") is not None) == save_buffer
    if save_buffer:
        assert ckpt["buffer"]["t"] == 300  # 200 restored steps + 100 new ones

    new = sorted(set(event_files(run_dir)) - before)
    assert len(new) == 1, new
    scalars = read_scalars(new[0])
    assert [s for s, _ in scalars["eval/episodic_return"]] == [300]
    steps = [s for values in scalars.values() for s, _ in values]
    assert steps and min(steps) > 200, sorted(set(steps))
    # with the buffer, updates go on at once; without it, only after refilling --learning-starts (50) steps
    loss_steps = [s for s, _ in scalars["losses/qf1_loss"]]
    assert loss_steps == (list(range(210, 301, 10)) if save_buffer else list(range(260, 301, 10))), loss_steps
    assert "losses/actor_loss" in scalars
    assert re.search(r"step 300/300 \| SPS \d+ \| ETA", second.stdout)


def test_a_shorter_run_logs_the_start_of_a_longer_one(tmp_path):
    """Nothing but the loop's end depends on --total-timesteps (no schedule, the buffer's size its own flag), so the
    first N steps of a longer run are an N-step run: REPRODUCTION.md reads a study's longer runs at a shorter study's
    budget. Every logged value up to N must be the same, bit for bit; only the clock's tags may differ."""
    flags = ["--eval-freq", "100", "--sharing", "separate", "--slicing", "cross_episode"]
    (tmp_path / "short").mkdir(), (tmp_path / "long").mkdir()
    short = run_script(TD3_GPT, TINY + flags + ["--total-timesteps", "200"], tmp_path / "short")
    long = run_script(TD3_GPT, TINY + flags + ["--total-timesteps", "300"], tmp_path / "long")
    for res in (short, long):
        assert res.returncode == 0, res.describe()
    short_scalars, long_scalars = (read_scalars(event_files(res.run_dir())[0]) for res in (short, long))
    clock = {"charts/SPS", "charts/update_time"}
    assert set(short_scalars) == set(long_scalars)
    for tag in set(short_scalars) - clock:
        assert short_scalars[tag] == [(s, v) for s, v in long_scalars[tag] if s <= 200], tag
    assert [s for s, _ in short_scalars["eval/episodic_return"]] == [100, 200]
    assert max(s for s, _ in long_scalars["losses/qf1_loss"]) == 300  # the longer run went on


def test_resume_mid_episode_starts_a_new_episode_in_the_buffer(tmp_path):
    """The resumed envs start fresh episodes: the stored stream must end its episode at the resume step."""
    # Pendulum's first episode runs steps 0..199; step 250 is 50 steps into the second one
    first, second, run_dir, _, _ = _resume(tmp_path, ["--save-buffer", "--total-timesteps", "260", "--eval-freq", "0"], 250)
    assert second.returncode == 0, second.describe()
    assert re.search(r"resumed \S+ at step 250\b", second.stdout), second.describe()
    restored = load(os.path.join(run_dir, "checkpoint.pt"))["buffer"]  # written at step 250 by the first run
    buffer = load(os.path.join(run_dir, "td3_gpt.cleanrl_model"))["buffer"]
    assert restored["t"] == 250 and buffer["t"] == 260
    last_old = 249  # capacity 1000: slots are steps
    assert int(restored["episode_step"][last_old, 0]) == 49 and not bool(restored["truncations"][last_old, 0])
    assert not bool(buffer["terminations"][last_old, 0])
    assert bool(buffer["truncations"][last_old, 0]), "the step before the resume must end its episode (truncated)"
    # it bootstraps from the observation that was pending when the checkpoint was written
    finals = {tuple(k): v for k, v in zip(buffer["final_keys"].tolist(), buffer["final_obs"])}
    assert (last_old, 0) in finals, sorted(finals)
    assert torch.equal(finals[(last_old, 0)], restored["obs"][250, 0])
    assert buffer["episode_step"][250:260, 0].tolist() == list(range(10)), "the fresh episode starts at step 250"
    assert not torch.equal(buffer["obs"][250, 0], restored["obs"][250, 0])  # a reset, not the old pending obs


# -------------------------------------------------------------------------------- 3. evaluation only


def test_eval_checkpoint_mode(run_cache, tmp_path):
    trained = e2e_run(run_cache, "gpt3")  # cross_attn: the architecture must come from the checkpoint
    assert trained.returncode == 0, trained.describe()
    model = os.path.join(trained.run_dir(), "td3_gpt.cleanrl_model")
    res = run_script(TD3_GPT, ["--eval-checkpoint", model, "--eval-episodes", "2", "--no-cuda"], tmp_path)
    assert res.returncode == 0, res.describe()
    lines = [line for line in res.stdout.splitlines() if "eval/episodic_return" in line]
    assert len(lines) == 1, res.describe()
    assert "over 2 episodes" in lines[0] and "length 200.0" in lines[0], lines[0]
    value = float(re.search(r"eval/episodic_return (-?[\d.]+)", lines[0]).group(1))
    assert -3300 < value <= 0
    assert not os.path.exists(os.path.join(tmp_path, "runs")), os.listdir(tmp_path)
    assert trained.run_dirs() == [trained.run_dir()]


# ----------------------------------------------------------------------------------------- 4. bad flags


@pytest.mark.parametrize(
    "flags, names",
    [
        (["--context-len", "0"], ["--context-len"]),
        (["--n-head", "3", "--d-model", "128"], ["--n-head", "--d-model"]),
        (["--env-id", "NoSuchEnv-v0"], ["NoSuchEnv-v0"]),
        (["--env-id", "CartPole-v1"], ["CartPole-v1", "continuous"]),
    ],
    ids=["context_len_0", "heads_do_not_divide", "unknown_env", "discrete_actions"],
)
def test_bad_flags_fail_fast_with_one_line(tmp_path, flags, names):
    res = run_script(TD3_GPT, flags + ["--no-cuda"], tmp_path)
    assert res.returncode != 0, res.describe()
    assert "Traceback" not in res.stderr, res.describe()
    errors = [line for line in res.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1, res.describe()
    for name in names:
        assert name in errors[0], (name, errors[0])
    assert not os.path.exists(os.path.join(tmp_path, "runs")), "a run started before the error"
    assert "replay buffer" not in res.stdout, res.describe()
    assert res.seconds < 60, res.describe()


def test_bad_choice_rejected_by_tyro(tmp_path):
    res = run_script(TD3_GPT, ["--conditioning", "bogus", "--no-cuda"], tmp_path)
    assert res.returncode != 0, res.describe()
    assert "Traceback" not in res.stderr, res.describe()
    assert "bogus" in res.stderr and "--conditioning" in res.stderr, res.describe()
    assert "obs_only" in res.stderr  # it lists the choices
    assert not os.path.exists(os.path.join(tmp_path, "runs"))
    assert res.seconds < 60, res.describe()


class _DictObsEnv(gym.Env):
    """A tiny env with a Dict observation and a Box action."""

    observation_space = gym.spaces.Dict(
        {"position": gym.spaces.Box(-1.0, 1.0, (2,), np.float32), "velocity": gym.spaces.Box(-1.0, 1.0, (2,), np.float32)}
    )
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def test_check_env_rejects_a_dict_observation(td3_gpt_module):
    env_id = "TestDictObs-v0"
    if env_id not in gym.registry:
        gym.register(id=env_id, entry_point=_DictObsEnv, max_episode_steps=10)
    try:
        with pytest.raises(ValueError, match="observation"):
            td3_gpt_module.check_env(env_id)
        td3_gpt_module.check_env("Pendulum-v1")  # a flat Box observation and Box actions pass
        with pytest.raises(ValueError, match="continuous"):
            td3_gpt_module.check_env("CartPole-v1")
    finally:
        gym.registry.pop(env_id, None)
