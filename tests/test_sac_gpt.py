"""Tests of sac_gpt.py: the SAC parts by formula (tanh-Gaussian log-probability, log-std bounds, deterministic
evaluation action, entropy autotuning, the soft TD target), the sharing modes' gradient flow, the env layer's
ManiSkill3 dispatch, evaluation's success metrics, the code shared with td3_gpt.py, checkpoints, and short
end-to-end runs (subprocesses on Pendulum-v1 in temporary folders) with resume, evaluation-only mode and bad flags.
"""

import ast
import copy
import math
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch

sys.dont_write_bytecode = True  # importing sac_gpt must not write __pycache__ into the repository
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
import run_utils  # noqa: E402
import sac_gpt  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from family import code_of  # noqa: E402

SAC_GPT = os.path.join(ROOT, "sac_gpt.py")
RUN_TIMEOUT_S = 300
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


class FakeVecEnv:
    """The spaces of a vector env; the action box is asymmetric so that scale and bias both matter."""

    single_observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    single_action_space = gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 0.25], np.float32))


SCALE, BIAS = torch.tensor([2.0, 0.125]), torch.tensor([0.0, 0.125])


def small_args(**kw):
    base = sac_gpt.Args(context_len=4, n_layer=1, n_head=2, d_model=16, d_ff=32, head_hidden=32, batch_size=8)
    return replace(base, **kw)


def random_window(B=5, M=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return sac_gpt.Window(torch.randn(B, M, 3, generator=g), torch.randn(B, M, 2, generator=g), torch.randn(B, M, generator=g))


def random_stream(rb, steps, seed=0):
    """Feed a random stream with random episode ends; returns the acting windows seen before each step."""
    rng = np.random.default_rng(seed)
    E, D, A = rb.num_envs, rb.obs.shape[2], rb.actions.shape[2]
    seen = []
    rb.observe(rng.normal(size=(E, D)))
    for _ in range(steps):
        window, read_step = rb.acting_window()
        seen.append((rb.t, window, read_step))
        end = rng.random(E) < 0.25
        term = end & (rng.random(E) < 0.5)
        rb.add(rng.uniform(-1, 1, size=(E, A)), rng.normal(size=E), term, end & ~term, rng.normal(size=(E, D)))
        rb.observe(rng.normal(size=(E, D)))
    return seen


def filled_buffer(args, steps=40):
    rb = sac_gpt.SequenceReplayBuffer(
        400, 2, 3, 2, context_len=args.context_len, slicing=args.slicing, masking=args.masking, device="cpu"
    )
    random_stream(rb, steps)
    return rb


def snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def same(before, module):
    return all(torch.equal(a, b) for a, b in zip(before, module.parameters()))


# ------------------------------------------------------------------------------------------- the policy


def test_log_prob_is_the_tanh_gaussian_formula():
    torch.manual_seed(0)
    actor = sac_gpt.Actor(FakeVecEnv, 16, 32)
    h = torch.randn(6, 3, 16)
    action, log_prob, _ = actor.get_action(h)
    assert action.shape == (6, 3, 2) and log_prob.shape == (6, 3)
    mean, log_std = (x.double() for x in actor(h))
    # invert the squashing: y = (a - bias) / scale = tanh(u), u ~ N(mean, std)
    y = ((action.double() - BIAS.double()) / SCALE.double()).clamp(-1 + 1e-12, 1 - 1e-12)
    u = torch.atanh(y)
    gaussian = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    expected = (gaussian - torch.log(SCALE.double()) - torch.log(1 - y**2)).sum(-1)
    assert torch.allclose(log_prob.double(), expected, atol=2e-3), (log_prob - expected).abs().max()
    assert ((action >= torch.tensor([-2.0, 0.0])) & (action <= torch.tensor([2.0, 0.25]))).all()
    action.sum().backward()  # reparameterised: the sample carries gradients into the mean and the log-std
    assert actor.fc_mean.weight.grad.abs().sum() > 0 and actor.fc_logstd.weight.grad.abs().sum() > 0


def test_log_std_stays_within_cleanrl_bounds():
    torch.manual_seed(0)
    actor = sac_gpt.Actor(FakeVecEnv, 16, 32)
    _, log_std = actor(1e3 * torch.randn(2000, 16))
    assert log_std.min() >= sac_gpt.LOG_STD_MIN and log_std.max() <= sac_gpt.LOG_STD_MAX
    assert log_std.min() < -4.9 and log_std.max() > 1.9  # the whole range is reachable
    assert (sac_gpt.LOG_STD_MIN, sac_gpt.LOG_STD_MAX) == (-5, 2)


def test_evaluation_acts_with_tanh_of_the_mean_rescaled():
    torch.manual_seed(0)
    agent = sac_gpt.ActorCritic(FakeVecEnv, small_args())
    window, read_step = random_window(), torch.tensor([3, 2, 1, 0, 3])
    mean, _ = agent.actor(agent.actor_backbone(window, read_step))
    expected = torch.tanh(mean[:, 0]) * SCALE + BIAS
    assert torch.allclose(agent.act(window, read_step), expected)
    assert torch.equal(agent.act(window, read_step), agent.act(window, read_step))
    sampled = agent.act(window, read_step, sample=True)
    assert sampled.shape == (5, 2) and not torch.allclose(sampled, expected)


def test_alpha_autotune_moves_alpha_toward_the_target_entropy():
    target_entropy = -2.0
    mask = torch.tensor([[1.0], [1.0], [0.0]])
    for log_pi_value, direction in ((5.0, -1), (-5.0, +1)):  # entropy -5 (below the target), +5 (above)
        log_alpha = torch.full((1,), math.log(0.2), requires_grad=True)
        opt = torch.optim.Adam([log_alpha], lr=0.01)
        log_pi = torch.tensor([[-log_pi_value], [-log_pi_value], [100.0 * log_pi_value]])  # the masked row is ignored
        stats = sac_gpt.update_alpha(log_alpha, opt, log_pi, mask, target_entropy)
        assert stats["losses/alpha_loss"].item() == pytest.approx(-0.2 * (-log_pi_value + target_entropy), rel=1e-5)
        moved = log_alpha.item() - math.log(0.2)
        assert moved * direction > 0, (log_pi_value, moved)
        assert abs(moved) == pytest.approx(0.01, rel=1e-3)  # one Adam step


def stream_buffer(capacity=100):
    """One env, obs_dim 3, act_dim 2; o_n = (n+1) * [1, 1, 1], r_n = 200 + n + 1; steps 0..6 complete, 7 pending.

    Episode A = steps 0-1 (terminated at 1), B = 2-4 (truncated at 4), C = 5-7..
    """
    rb = sac_gpt.SequenceReplayBuffer(
        capacity, 1, 3, 2, context_len=3, slicing="cross_episode", masking="first_obs", device="cpu"
    )
    for n in range(8):
        rb.observe(np.full((1, 3), n + 1.0))
        if n == 7:
            break
        rb.add(
            np.full((1, 2), 0.01 * n),
            np.array([201.0 + n]),
            np.array([n == 1]),
            np.array([n == 4]),
            np.full((1, 3), 300.0 + n),
        )
    return rb


def test_soft_target_takes_the_min_of_the_twin_targets_minus_alpha_log_pi(monkeypatch):
    """r + gamma (1 - terminated) (min(Q1', Q2')(h', a') - alpha log pi(a' | h')), a' from the current policy."""
    torch.manual_seed(0)
    args = small_args(context_len=3, gamma=0.5)
    agent = sac_gpt.ActorCritic(FakeVecEnv, args)
    target = copy.deepcopy(agent)
    batch = stream_buffer().gather(np.array([1, 4, 2, 3]), np.array([0, 0, 0, 0]))  # terminated, truncated, mid, mid
    next_action, log_pi, alpha = torch.full((4, 1, 2), 0.123), torch.full((4, 1), -2.0), 0.3
    monkeypatch.setattr(agent.actor, "get_action", lambda h: (next_action, log_pi, next_action))

    class Constant(torch.nn.Module):
        def __init__(self, values):
            super().__init__()
            self.values = torch.tensor(values)[:, None]

        def forward(self, h, a):
            assert torch.equal(a, next_action), "the next action must come from the current policy"
            return self.values

    target.qf1, target.qf2 = Constant([10.0, 10.0, 3.0, 6.0]), Constant([7.0, 12.0, 8.0, 6.0])
    with torch.no_grad():
        q1 = agent.qf1(agent.critic_features(batch.window, batch.read_step), batch.actions)
    q_opt = torch.optim.SGD(agent.critic_parameters(), lr=0.0)
    stats = sac_gpt.update_critic(agent, target, q_opt, batch, args, alpha)
    rewards = torch.tensor([[202.0], [205.0], [203.0], [204.0]])
    soft_min = torch.tensor([[7.0], [10.0], [3.0], [6.0]]) - alpha * -2.0
    expected = rewards + torch.tensor([[0.0], [1.0], [1.0], [1.0]]) * 0.5 * soft_min  # no bootstrap where terminated
    assert batch.terminations[:, 0].tolist() == [1, 0, 0, 0]
    assert torch.allclose(stats["losses/qf1_loss"], ((q1 - expected) ** 2).mean())


def test_policy_loss_is_alpha_log_pi_minus_the_min_of_the_twin_qs():
    torch.manual_seed(0)
    args = small_args(context_len=3)
    agent = sac_gpt.ActorCritic(FakeVecEnv, args)
    batch = stream_buffer().gather(np.array([1, 4, 2, 3]), np.array([0, 0, 0, 0]))

    class Values(torch.nn.Module):  # Q(h, a) = a fixed value per row, still differentiable in a
        def __init__(self, values):
            super().__init__()
            self.values = torch.tensor(values)[:, None]

        def forward(self, h, a):
            return self.values + 0.0 * a.sum(-1)

    agent.qf1, agent.qf2 = Values([1.0, 5.0, -2.0, 0.0]), Values([3.0, 4.0, -1.0, 0.5])
    a_opt = torch.optim.SGD(agent.actor_parameters(), lr=0.0)
    stats, log_pi = sac_gpt.update_actor(agent, a_opt, batch, 0.3)
    expected = (0.3 * log_pi - torch.tensor([[1.0], [4.0], [-2.0], [0.0]])).mean()
    assert torch.allclose(stats["losses/actor_loss"], expected)


# ------------------------------------------------------------------------------------------ sharing (RQ2)


@pytest.mark.parametrize("sharing", ["separate", "shared", "frozen"])
@pytest.mark.parametrize("slicing", ["cross_episode", "every_token"])
def test_sharing_gradient_flow(sharing, slicing):
    torch.manual_seed(0)
    args = small_args(sharing=sharing, slicing=slicing)
    agent = sac_gpt.ActorCritic(FakeVecEnv, args)
    target = copy.deepcopy(agent)
    q_opt = torch.optim.Adam(agent.critic_parameters(), lr=1e-3)
    a_opt = torch.optim.Adam(agent.actor_parameters(), lr=1e-3)
    batch = filled_buffer(args).sample(args.batch_size)
    alpha = torch.full((1,), 0.2)
    actor_bb, critic_bb = snapshot(agent.actor_backbone), snapshot(agent.critic_backbone)
    heads, actor_head = snapshot(agent.qf1) + snapshot(agent.qf2), snapshot(agent.actor)

    stats = sac_gpt.update_critic(agent, target, q_opt, batch, args, alpha)
    assert not same(heads[: len(heads) // 2], agent.qf1) and not same(heads[len(heads) // 2 :], agent.qf2)
    assert same(actor_head, agent.actor)
    if sharing == "shared":
        assert not same(actor_bb, agent.actor_backbone) and stats["grad_norm/critic_backbone"] > 0
    elif sharing == "frozen":
        assert same(actor_bb, agent.actor_backbone) and stats["grad_norm/critic_backbone"] == 0
        assert all(p.grad is None for p in agent.actor_backbone.parameters())
    else:
        assert agent.critic_backbone is not agent.actor_backbone
        assert same(actor_bb, agent.actor_backbone) and not same(critic_bb, agent.critic_backbone)

    critic_bb, heads, actor_bb = (
        snapshot(agent.critic_backbone),
        snapshot(agent.qf1) + snapshot(agent.qf2),
        snapshot(agent.actor_backbone),
    )
    stats, log_pi = sac_gpt.update_actor(agent, a_opt, batch, alpha)
    assert not same(actor_bb, agent.actor_backbone) and stats["grad_norm/actor_backbone"] > 0
    assert same(heads, torch.nn.ModuleList([agent.qf1, agent.qf2]))  # the actor loss never moves the critic heads
    assert log_pi.shape == batch.loss_mask.shape and not log_pi.requires_grad
    if sharing == "separate":
        assert same(critic_bb, agent.critic_backbone)


# ------------------------------------------------------------------------- code shared with td3_gpt.py


def top_level_sources(path):
    """{name: code} of a file's top-level functions and classes, by code_of: docstrings and comments do not count."""
    with open(path) as f:
        text = f.read()
    return {
        node.name: code_of(ast.get_source_segment(text, node))
        for node in ast.parse(text).body
        if isinstance(node, (ast.FunctionDef, ast.ClassDef))
    }


def test_backbone_buffer_and_heads_are_td3_gpts_verbatim():
    sac, td3 = top_level_sources(SAC_GPT), top_level_sources(os.path.join(ROOT, "td3_gpt.py"))
    for name in (
        "Window",
        "Attention",
        "Block",
        "GPT",
        "QNetwork",
        "SequenceBatch",
        "SequenceReplayBuffer",
        "update_targets",
    ):
        assert sac[name] == td3[name], f"{name} differs from td3_gpt.py's"


def test_acting_context_equals_training_window():
    rb = sac_gpt.SequenceReplayBuffer(1000, 2, 3, 2, context_len=4, slicing="cross_episode", masking="first_obs", device="cpu")
    seen = random_stream(rb, 40)
    for t, window, read_step in seen[:-1]:
        batch = rb.gather(np.array([t, t]), np.array([0, 1]))
        assert read_step.tolist() == batch.read_step.tolist() == [3, 3]
        for acted, trained in zip(window, batch.window):
            assert torch.equal(acted, trained), t


# ------------------------------------------------------------------------------- env layer and evaluation


@pytest.fixture
def sentinel_mani_skill(tmp_path, monkeypatch):
    """A `mani_skill` package first on sys.path that records an import attempt and then fails like a missing one."""
    package = tmp_path / "sentinel" / "mani_skill"
    package.mkdir(parents=True)
    marker = tmp_path / "imported"
    (package / "__init__.py").write_text(f"open({str(marker)!r}, 'w').close()\nraise ImportError('no mani_skill here')\n")
    monkeypatch.syspath_prepend(str(package.parent))
    assert "mani_skill" not in sys.modules
    return package.parent, marker


def test_gymnasium_ids_never_import_mani_skill(sentinel_mani_skill):
    _, marker = sentinel_mani_skill
    for env_id in ("Pendulum-v1", "Pendulum-P-v1"):
        assert not sac_gpt.is_maniskill(env_id)
        sac_gpt.check_args(small_args(env_id=env_id))
        sac_gpt.check_env(env_id)
        sac_gpt.make_env(env_id, 0, 0, False, "run")().close()
    assert not marker.exists() and "mani_skill" not in sys.modules


def test_a_maniskill_id_without_mani_skill_asks_for_its_requirements(sentinel_mani_skill):
    _, marker = sentinel_mani_skill
    with pytest.raises(ValueError, match="requirements-maniskill.txt") as e:
        sac_gpt.check_args(small_args(env_id="PickCube-v1"))
    assert marker.exists(), "a non-gymnasium id looks in ManiSkill3's registry"
    assert "PickCube-v1" in str(e.value) and "\n" not in str(e.value)


class SuccessEnv(gym.Env):
    """6-step episodes reporting info["success"]: at step 3 unless episode % 4 == 3, at step 6 if episode is even.

    So episodes 0..3 give (success_once, success_at_end) = (1, 1), (1, 0), (1, 1), (0, 0).
    """

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = FakeVecEnv.single_action_space

    def __init__(self):
        self.episode, self.t = -1, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode, self.t = self.episode + 1, 0
        return self.np_random.uniform(-1, 1, 3).astype(np.float32), {}

    def step(self, action):
        self.t += 1
        success = (self.t == 3 and self.episode % 4 != 3) or (self.t == 6 and self.episode % 2 == 0)
        obs = self.np_random.uniform(-1, 1, 3).astype(np.float32)
        return obs, -float(np.abs(action).sum()), False, self.t >= 6, {"success": success}


def test_evaluate_reports_success_once_and_at_end():
    torch.manual_seed(0)
    args = small_args(eval_episodes=4, early_steps=3)
    agent = sac_gpt.ActorCritic(FakeVecEnv, args)
    envs = gym.vector.SyncVectorEnv([SuccessEnv], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    returns, lengths, early, success = sac_gpt.evaluate(agent, envs, args, "cpu", seed=0)
    assert lengths.tolist() == [6] * 4 and early.shape == (4, 3)
    assert success.tolist() == [[1, 1], [1, 0], [1, 1], [0, 0]]
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1")], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    agent = sac_gpt.ActorCritic(envs, replace(args, eval_episodes=1))
    assert np.isnan(sac_gpt.evaluate(agent, envs, replace(args, eval_episodes=1), "cpu", seed=0)[3]).all()


# ------------------------------------------------------------------------------------------- checkpoints


def test_checkpoint_round_trip_keeps_alpha_and_its_optimizer(tmp_path):
    torch.manual_seed(0)
    args = small_args(sharing="shared")
    agent = sac_gpt.ActorCritic(FakeVecEnv, args)
    target = copy.deepcopy(agent)
    q_opt = torch.optim.Adam(agent.critic_parameters(), lr=1e-3)
    a_opt = torch.optim.Adam(agent.actor_parameters(), lr=1e-3)
    log_alpha = torch.full((1,), math.log(0.2), requires_grad=True)
    alpha_opt = torch.optim.Adam([log_alpha], lr=1e-2)
    rb = filled_buffer(args)
    batch = rb.sample(8)
    sac_gpt.update_critic(agent, target, q_opt, batch, args, log_alpha.detach().exp())
    _, log_pi = sac_gpt.update_actor(agent, a_opt, batch, log_alpha.detach().exp())
    sac_gpt.update_alpha(log_alpha, alpha_opt, log_pi, batch.loss_mask, -2.0)
    path = tmp_path / "ckpt.pt"
    sac_gpt.save_checkpoint(
        path,
        agent=agent,
        target=target,
        actor_optimizer=a_opt,
        q_optimizer=q_opt,
        log_alpha=log_alpha,
        a_optimizer=alpha_opt,
        args=args,
        run_name="run",
        global_step=1234,
        rb=rb,
    )

    ckpt = run_utils.load_checkpoint(path, "sac_gpt.py", sac_gpt.CHECKPOINT_FORMAT, sac_gpt.Args)  # weights_only=True
    args2 = sac_gpt.Args(**ckpt["args"])
    assert args2 == args and ckpt["global_step"] == 1234 and ckpt["run_name"] == "run"
    agent2 = sac_gpt.ActorCritic(FakeVecEnv, args2)
    target2 = copy.deepcopy(agent2)
    agent2.load_state_dict(ckpt["agent"])
    target2.load_state_dict(ckpt["target"])
    for a, b in [(agent, agent2), (target, target2)]:
        for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
            assert torch.equal(x, y), k
    log_alpha2 = torch.full((1,), math.log(0.2), requires_grad=True)
    alpha_opt2 = torch.optim.Adam([log_alpha2], lr=1e-2)
    with torch.no_grad():
        log_alpha2.copy_(ckpt["log_alpha"])
    alpha_opt2.load_state_dict(ckpt["a_optimizer"])
    assert log_alpha2.item() == log_alpha.item() != pytest.approx(math.log(0.2))
    assert alpha_opt2.state_dict()["state"][0]["step"] == 1
    rb2 = sac_gpt.SequenceReplayBuffer(
        400, 2, 3, 2, context_len=args.context_len, slicing=args.slicing, masking=args.masking, device="cpu"
    )
    rb2.load_state_dict(ckpt["buffer"])
    assert rb2.t == rb.t
    # the same next alpha step from the restored state (Adam's moments included)
    for la, opt in ((log_alpha, alpha_opt), (log_alpha2, alpha_opt2)):
        sac_gpt.update_alpha(la, opt, log_pi, batch.loss_mask, -2.0)
    assert log_alpha2.item() == log_alpha.item()


# ------------------------------------------------------------------------------------------ end to end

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
    "--utd",
    "1",
    "--log-freq",
    "10",
    "--no-cuda",
]
SAVE = ["--save-model", "--checkpoint-freq", "200"]  # checkpoint.pt at step 200, the final model at 300
# each sharing and each slicing value once
E2E = {
    "separate": ["--sharing", "separate", "--slicing", "within_episode", "--masking", "zeros"],
    "shared": ["--sharing", "shared", "--slicing", "cross_episode", "--save-buffer"],
    "frozen": ["--sharing", "frozen", "--slicing", "every_token", "--conditioning", "embed_concat"],
}
EARLY_STEPS = 14
TAGS = [
    "charts/episodic_return",
    "charts/episodic_length",
    "charts/SPS",
    "charts/update_time",
    "losses/qf1_values",
    "losses/qf2_values",
    "losses/qf1_loss",
    "losses/qf2_loss",
    "losses/qf_loss",
    "losses/actor_loss",
    "losses/alpha",
    "losses/alpha_loss",
    "grad_norm/actor_backbone",
    "grad_norm/critic_backbone",
    "grad_norm/actor",
    "grad_norm/critic",
    "eval/episodic_return",
    "eval/episodic_length",
]
TAGS += [f"eval/early_reward_{k:02d}" for k in range(EARLY_STEPS)]


class Result:
    def __init__(self, proc, cwd, seconds):
        self.returncode, self.stdout, self.stderr, self.cwd, self.seconds = (
            proc.returncode,
            proc.stdout,
            proc.stderr,
            str(cwd),
            seconds,
        )

    def describe(self):
        return (
            f"exit {self.returncode} after {self.seconds:.1f}s\n--- stdout\n{self.stdout[-3000:]}\n--- "
            f"stderr\n{self.stderr[-3000:]}"
        )

    def run_dir(self):
        runs = os.path.join(self.cwd, "runs")
        dirs = sorted(os.listdir(runs)) if os.path.isdir(runs) else []
        assert len(dirs) == 1, f"expected exactly one run folder, got {dirs}"
        return os.path.join(runs, dirs[0])


def run(argv, cwd, **env):
    full_env = dict(
        os.environ,
        PYTHONDONTWRITEBYTECODE="1",
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        WANDB_MODE="offline",
        COLUMNS="200",
        **env,
    )
    start = time.time()
    proc = subprocess.run(
        [sys.executable, *argv], cwd=cwd, env=full_env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S
    )
    return Result(proc, cwd, time.time() - start)


def scalars(run_dir, newest=False):
    """{tag: [(step, value), ...]} of a run's (only, or newest) tensorboard event file."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(f for f in os.listdir(run_dir) if f.startswith("events.out.tfevents"))
    assert newest or len(files) == 1, files
    acc = EventAccumulator(os.path.join(run_dir, files[-1]), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    """e2e(key): the run of E2E[key], made once per module in its own temporary working directory."""
    cache = {}

    def get(key):
        if key not in cache:
            cache[key] = run([SAC_GPT, *TINY, *SAVE, *E2E[key]], tmp_path_factory.mktemp(key))
        return cache[key]

    return get


@pytest.mark.parametrize("key", list(E2E))
def test_end_to_end_run(e2e, key):
    res = e2e(key)
    assert res.returncode == 0, res.describe()
    assert "Traceback" not in res.stderr, res.describe()
    assert re.search(r"step 300/300 \| SPS \d+ \| ETA [\d.]+ min", res.stdout), res.describe()
    run_dir = res.run_dir()
    assert os.path.basename(run_dir).startswith("Pendulum-v1__sac_gpt__1__")
    logged = scalars(run_dir)
    missing = [t for t in TAGS if t not in logged]
    assert not missing, f"missing tags {missing}; logged {sorted(logged)}"
    assert not any(t.startswith("eval/success") for t in logged)  # Pendulum reports no success
    for tag in ["eval/episodic_return"] + [f"eval/early_reward_{k:02d}" for k in range(EARLY_STEPS)]:
        assert [s for s, _ in logged[tag]] == [150, 300], (tag, logged[tag])
    assert all(-3300 < v <= 0 for _, v in logged["eval/episodic_return"])
    assert [s for s, _ in logged["charts/episodic_return"]] == [200]
    for tag in TAGS:  # one update per env step from step 101 on, logged every 10 updates
        if tag.startswith(("losses/", "grad_norm/")) or tag in ("charts/SPS", "charts/update_time"):
            assert [s for s, _ in logged[tag]] == list(range(110, 301, 10)), tag
            assert all(math.isfinite(v) for _, v in logged[tag]), (tag, logged[tag])
    for tag in ("losses/qf1_loss", "losses/qf2_loss", "grad_norm/actor", "grad_norm/critic", "charts/update_time"):
        assert all(v > 0 for _, v in logged[tag]), (tag, logged[tag])
    alphas = [v for _, v in logged["losses/alpha"]]
    assert all(0 < a < 0.2 for a in alphas), alphas  # autotuned down from 0.2: the policy starts above -act_dim
    assert alphas == sorted(alphas, reverse=True), alphas

    # checkpoints: every network, the optimisers and the entropy coefficient with its optimiser
    model, checkpoint = (load(os.path.join(run_dir, f)) for f in ("sac_gpt.cleanrl_model", "checkpoint.pt"))
    assert f"model saved to runs/{os.path.basename(run_dir)}/sac_gpt.cleanrl_model" in res.stdout
    assert (model["global_step"], checkpoint["global_step"]) == (300, 200)
    for ckpt in (model, checkpoint):
        assert {"args", "agent", "target", "actor_optimizer", "q_optimizer", "log_alpha", "a_optimizer"} <= set(ckpt)
        assert ckpt["args"]["sharing"] == key and (ckpt["buffer"] is not None) == (key == "shared")
    assert math.exp(model["log_alpha"].item()) == pytest.approx(alphas[-1], rel=0.02)
    # 200 critic updates; the policy every 2nd update, twice: 200 policy and alpha steps
    assert model["q_optimizer"]["state"][0]["step"] == 200
    assert model["actor_optimizer"]["state"][0]["step"] == 200 and model["a_optimizer"]["state"][0]["step"] == 200
    args = sac_gpt.Args(**model["args"])
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1")])
    agent = sac_gpt.ActorCritic(envs, args)
    envs.close()
    agent.load_state_dict(model["agent"])  # strict: the saved arguments rebuild the saved networks
    assert set(model["target"]) == set(model["agent"])


def load(path):
    return torch.load(path, map_location="cpu", weights_only=True)


def test_frozen_sharing_gives_the_critic_backbone_no_gradient(e2e):
    for key in E2E:
        res = e2e(key)
        assert res.returncode == 0, res.describe()
        logged = scalars(res.run_dir())
        critic = [v for _, v in logged["grad_norm/critic_backbone"]]
        assert critic and all((v == 0.0) if key == "frozen" else (v > 0) for v in critic), (key, critic)
        assert all(v > 0 for _, v in logged["grad_norm/actor_backbone"]), key


def test_resume_continues_from_the_stored_step_alpha_and_buffer(e2e, tmp_path):
    first = e2e("shared")
    assert first.returncode == 0, first.describe()
    shutil.copytree(os.path.join(first.cwd, "runs"), tmp_path / "runs")  # leave the cached run as it was
    run_dir = os.path.join(tmp_path, "runs", os.path.basename(first.run_dir()))
    stored = load(os.path.join(run_dir, "checkpoint.pt"))
    start = time.time()
    res = run([SAC_GPT, "--resume", os.path.join("runs", os.path.basename(run_dir), "checkpoint.pt")], tmp_path)
    assert res.returncode == 0, res.describe()
    assert re.search(r"resumed \S+ at step 200\b", res.stdout) and "replay buffer restored" in res.stdout, res.describe()
    assert res.run_dir() == run_dir
    model = load(os.path.join(run_dir, "sac_gpt.cleanrl_model"))
    assert os.path.getmtime(os.path.join(run_dir, "sac_gpt.cleanrl_model")) >= start - 1.0
    assert model["global_step"] == 300 and model["buffer"]["t"] == 300
    assert model["a_optimizer"]["state"][0]["step"] == stored["a_optimizer"]["state"][0]["step"] + 100
    logged = scalars(run_dir, newest=True)
    assert [s for s, _ in logged["eval/episodic_return"]] == [300]
    assert [s for s, _ in logged["losses/qf1_loss"]] == list(range(210, 301, 10))  # the buffer is there: no refill
    # alpha goes on from the stored value, not from 0.2 again
    first_alpha, stored_alpha = math.log(logged["losses/alpha"][0][1]), stored["log_alpha"].item()
    assert abs(first_alpha - stored_alpha) < 0.5 * abs(stored_alpha - math.log(0.2)), (first_alpha, stored_alpha)


def test_eval_checkpoint_mode(e2e, tmp_path):
    trained = e2e("frozen")  # embed_concat / every_token: the architecture must come from the checkpoint
    assert trained.returncode == 0, trained.describe()
    res = run(
        [
            SAC_GPT,
            "--eval-checkpoint",
            os.path.join(trained.run_dir(), "sac_gpt.cleanrl_model"),
            "--eval-episodes",
            "2",
            "--no-cuda",
        ],
        tmp_path,
    )
    assert res.returncode == 0, res.describe()
    lines = [line for line in res.stdout.splitlines() if "eval/episodic_return" in line]
    assert len(lines) == 1 and "over 2 episodes" in lines[0] and "length 200.0" in lines[0], res.describe()
    assert "success" not in lines[0]
    assert -3300 < float(re.search(r"eval/episodic_return (-?[\d.]+)", lines[0]).group(1)) <= 0
    assert not os.path.exists(tmp_path / "runs")


RUN_ON_SUCCESS_ENV = f"""
import runpy, sys
sys.path.insert(0, {os.path.dirname(os.path.abspath(__file__))!r})
import gymnasium as gym
from test_sac_gpt import SuccessEnv
gym.register("SuccessEnv-v0", entry_point=SuccessEnv)
sys.argv = [{SAC_GPT!r}] + sys.argv[1:]
runpy.run_path({SAC_GPT!r}, run_name="__main__")
"""


def test_parallel_envs_utd_fixed_alpha_and_success_metrics(tmp_path):
    """2 envs, --utd 0.75: 1.5 updates per vector-env step (1, 2, 1, 2, ..); --no-autotune keeps alpha at 0.2."""
    flags = [
        "--env-id",
        "SuccessEnv-v0",
        "--num-envs",
        "2",
        "--utd",
        "0.75",
        "--no-autotune",
        "--total-timesteps",
        "60",
        "--learning-starts",
        "20",
        "--batch-size",
        "8",
        "--buffer-size",
        "200",
        "--context-len",
        "3",
        "--d-model",
        "16",
        "--n-head",
        "2",
        "--d-ff",
        "32",
        "--head-hidden",
        "32",
        "--eval-freq",
        "0",
        "--eval-episodes",
        "4",
        "--log-freq",
        "1",
        "--save-model",
        "--no-cuda",
    ]
    res = run(["-c", RUN_ON_SUCCESS_ENV, *flags], tmp_path)
    assert res.returncode == 0, res.describe()
    logged = scalars(res.run_dir())
    assert logged["eval/success_once"] == [(60, 0.75)] and logged["eval/success_at_end"] == [(60, 0.5)]
    assert "losses/alpha_loss" not in logged
    assert all(v == pytest.approx(0.2) for _, v in logged["losses/alpha"])
    assert [s for s, _ in logged["losses/qf1_loss"]] == list(range(22, 61, 2))  # logged after each vector-env step
    model = load(os.path.join(res.run_dir(), "sac_gpt.cleanrl_model"))
    assert model["q_optimizer"]["state"][0]["step"] == 30  # 20 vector-env steps x 2 envs x 0.75
    assert model["actor_optimizer"]["state"][0]["step"] == 30 and "step" not in str(model["a_optimizer"]["state"])
    assert model["log_alpha"].item() == pytest.approx(math.log(0.2))
    assert len(logged["charts/episodic_return"]) == 10  # 2 envs x 30 steps each, 6-step episodes


# -------------------------------------------------------------------------------------------- bad flags


@pytest.mark.parametrize(
    "kw, names",
    [
        ({"context_len": 0}, ["--context-len"]),
        ({"n_head": 3}, ["--n-head", "--d-model"]),
        ({"utd": 0.0}, ["--utd"]),
        ({"alpha": -0.1}, ["--alpha"]),
        ({"target_network_frequency": 0}, ["--target-network-frequency"]),
        ({"policy_frequency": 0}, ["--policy-frequency"]),
        ({"buffer_size": 5}, ["--buffer-size"]),
    ],
)
def test_check_args_names_the_bad_flag(kw, names):
    with pytest.raises(ValueError) as e:
        sac_gpt.check_args(small_args(**kw))
    assert all(name in str(e.value) for name in names), str(e.value)


def test_check_env_needs_box_actions_and_a_flat_box_observation():
    with pytest.raises(ValueError, match="continuous"):
        sac_gpt.check_env("CartPole-v1")
    sac_gpt.check_env("Pendulum-v1")


@pytest.mark.parametrize(
    "flags, names",
    [
        (["--n-head", "3", "--d-model", "16"], ["--n-head", "--d-model"]),
        (["--env-id", "PickCube-v1"], ["PickCube-v1", "requirements-maniskill.txt"]),
        (["--env-id", "NoSuchEnv-v0"], ["NoSuchEnv-v0"]),
    ],
    ids=["heads_do_not_divide", "maniskill_without_mani_skill", "unknown_env"],
)
def test_bad_flags_fail_fast_with_one_line(tmp_path, sentinel_mani_skill, flags, names):
    sentinel, _ = sentinel_mani_skill
    res = run([SAC_GPT, *flags, "--no-cuda"], tmp_path, PYTHONPATH=str(sentinel))  # as if mani_skill were missing
    assert res.returncode != 0, res.describe()
    assert "Traceback" not in res.stderr, res.describe()
    errors = [line for line in res.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and errors[0].startswith("sac_gpt.py: error:"), res.describe()
    assert all(name in errors[0] for name in names), errors[0]
    assert not os.path.exists(tmp_path / "runs") and res.seconds < 60, res.describe()


def test_bad_choice_rejected_by_tyro(tmp_path):
    res = run([SAC_GPT, "--sharing", "bogus", "--no-cuda"], tmp_path)
    assert res.returncode != 0 and "Traceback" not in res.stderr, res.describe()
    assert "bogus" in res.stderr and "--sharing" in res.stderr and "frozen" in res.stderr, res.describe()
    assert not os.path.exists(tmp_path / "runs")


# ------------------------------------------- the main loop's updates, evaluation's quota, the ManiSkill3 predicate


def main_loop_updates(path):
    """The main loop's `for _ in range(n_updates):` statement (the --utd updates a vector-env step earned),
    compiled from the script's source, so that a test runs the loop's own code rather than a copy of it."""
    with open(path) as f:
        tree = ast.parse(f.read())
    (loop,) = [n for n in ast.walk(tree) if isinstance(n, ast.For) and ast.unparse(n.iter) == "range(n_updates)"]
    return compile(ast.Module(body=[loop], type_ignores=[]), path, "exec")


def masked_mean(x, mask):
    return (x * mask).sum() / mask.sum().clamp(min=1.0)


def grads_norm(params):
    """A plain gradient norm: one norm per parameter, then the norm of those."""
    grads = [p.grad.norm() for p in params if p.grad is not None]
    return torch.linalg.vector_norm(torch.stack(grads)) if grads else torch.zeros(())


def plain_sac(agent, target, rb, args, n_updates):
    """n_updates of CleanRL's SAC (sac_continuous_action.py) written out plainly, with this file's choices: separate GPT
    backbones, masked means, the alpha step on the policy step's log-probabilities, targets with their backbones. Default
    Adam, alpha a float as CleanRL keeps it. Returns the logged values' sums and counts, as the loop keeps them."""
    q_opt = torch.optim.Adam(agent.critic_parameters(), lr=args.learning_rate, foreach=False)
    a_opt = torch.optim.Adam(agent.actor_parameters(), lr=args.learning_rate, foreach=False)
    log_alpha = torch.full((1,), math.log(args.alpha), requires_grad=True)
    alpha_opt = torch.optim.Adam([log_alpha], lr=args.learning_rate, foreach=False)
    alpha, target_entropy = log_alpha.exp().item(), -2.0
    sums, counts = {}, {}

    def log(**values):
        for k, v in values.items():
            k = k.replace("__", "/")
            sums[k], counts[k] = sums.get(k, 0.0) + v.detach(), counts.get(k, 0) + 1

    for update in range(n_updates):
        batch = rb.sample(args.batch_size)
        mask = batch.loss_mask
        with torch.no_grad():
            next_actions, next_log_pi, _ = agent.actor.get_action(agent.actor_backbone(batch.next_window, batch.read_step))
            h_next = target.critic_backbone(batch.next_window, batch.read_step)
            q_next = torch.min(target.qf1(h_next, next_actions), target.qf2(h_next, next_actions)) - alpha * next_log_pi
            y = batch.rewards + (1 - batch.terminations) * args.gamma * q_next
        h = agent.critic_backbone(batch.window, batch.read_step)
        q1, q2 = agent.qf1(h, batch.actions), agent.qf2(h, batch.actions)
        qf1_loss, qf2_loss = masked_mean((q1 - y) ** 2, mask), masked_mean((q2 - y) ** 2, mask)
        q_opt.zero_grad()
        (qf1_loss + qf2_loss).backward()
        log(grad_norm__critic_backbone=grads_norm(agent.critic_backbone.parameters()))
        log(grad_norm__critic=grads_norm(list(agent.qf1.parameters()) + list(agent.qf2.parameters())))
        q_opt.step()
        log(losses__qf1_values=masked_mean(q1, mask), losses__qf2_values=masked_mean(q2, mask))
        log(losses__qf1_loss=qf1_loss, losses__qf2_loss=qf2_loss, losses__qf_loss=(qf1_loss + qf2_loss) / 2)
        if update % args.policy_frequency == 0:  # delayed, then made up for
            for _ in range(args.policy_frequency):
                h_actor = agent.actor_backbone(batch.window, batch.read_step)
                with torch.no_grad():
                    h_critic = agent.critic_backbone(batch.window, batch.read_step)
                pi, log_pi, _ = agent.actor.get_action(h_actor)
                actor_loss = masked_mean(alpha * log_pi - torch.min(agent.qf1(h_critic, pi), agent.qf2(h_critic, pi)), mask)
                a_opt.zero_grad()
                actor_loss.backward()
                log(grad_norm__actor_backbone=grads_norm(agent.actor_backbone.parameters()))
                log(grad_norm__actor=grads_norm(agent.actor.parameters()))
                a_opt.step()
                log(losses__actor_loss=actor_loss)
                if args.autotune:
                    alpha_loss = masked_mean(-log_alpha.exp() * (log_pi.detach() + target_entropy), mask)
                    alpha_opt.zero_grad()
                    alpha_loss.backward()
                    alpha_opt.step()
                    alpha = log_alpha.exp().item()
                    log(losses__alpha_loss=alpha_loss)
        if update % args.target_network_frequency == 0:
            with torch.no_grad():
                for param, target_param in zip(agent.parameters(), target.parameters()):
                    target_param.data.copy_(args.tau * param.data + (1 - args.tau) * target_param.data)
        log(losses__alpha=torch.tensor(alpha))
    return sums, counts, log_alpha


def assert_close_modules(fast, reference, what):
    for (name, a), b in zip(fast.named_parameters(), reference.parameters()):
        if name.endswith("key_value.bias"):  # its key half's gradient is rounding noise (tests/test_fast_update.py)
            a, b = a[a.shape[0] // 2 :], b[b.shape[0] // 2 :]
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-6), f"{what}: {name} differs by {(a - b).abs().max():.2e}"


@pytest.mark.parametrize(
    "policy_frequency, target_network_frequency, autotune", [(2, 1, True), (3, 2, True), (1, 3, True), (2, 2, False)]
)
def test_the_main_loops_updates_are_plain_sac(policy_frequency, target_network_frequency, autotune):
    """The loop's own update statements (the policy phase every --policy-frequency updates, an alpha step after each policy
    step with --autotune, the targets every --target-network-frequency) against plain SAC, from the same seed and
    batches: the same parameters, alpha, and logged values with the same counts; the steps called are the loop's
    critic_step and actor_step (the compiled ones under --compile)."""
    n_updates = 7
    args = small_args(
        policy_frequency=policy_frequency,
        target_network_frequency=target_network_frequency,
        autotune=autotune,
        learning_rate=1e-3,
        tau=0.5,  # the targets move visibly: a skipped or extra target update shows
        batch_size=16,
    )
    torch.manual_seed(0)
    agent = sac_gpt.ActorCritic(FakeVecEnv, args)
    target = copy.deepcopy(agent)
    ref_agent, ref_target = copy.deepcopy(agent), copy.deepcopy(target)
    rb = filled_buffer(args)
    ref_rb = copy.deepcopy(rb)  # its sampler's state too: the same batches
    log_alpha = torch.full((1,), math.log(args.alpha), requires_grad=True)
    adam = dict(lr=args.learning_rate, fused=True)  # as the main block makes them
    calls = {"critic_step": 0, "actor_step": 0}

    def counted(name, step):
        def call(*a):
            calls[name] += 1
            return step(*a)

        return call

    loop = dict(
        vars(sac_gpt),
        args=args,
        rb=rb,
        agent=agent,
        target=target,
        q_optimizer=torch.optim.Adam(agent.critic_parameters(), **adam),
        actor_optimizer=torch.optim.Adam(agent.actor_parameters(), **adam),
        a_optimizer=torch.optim.Adam([log_alpha], **adam),
        log_alpha=log_alpha,
        target_entropy=-2.0,
        critic_step=counted("critic_step", sac_gpt.update_critic),
        actor_step=counted("actor_step", sac_gpt.update_actor),
        agent_params=list(agent.parameters()),
        target_params=list(target.parameters()),
        update_credit=n_updates + 0.5,
        global_update=0,
        n_updates=n_updates,  # int(update_credit)
        logged=[],
    )
    torch.manual_seed(1)
    exec(main_loop_updates(SAC_GPT), loop)
    torch.manual_seed(1)
    ref_sums, ref_counts, ref_log_alpha = plain_sac(ref_agent, ref_target, ref_rb, args, n_updates)

    assert (loop["update_credit"], loop["global_update"]) == (0.5, n_updates)
    policy_steps = len(range(0, n_updates, policy_frequency)) * policy_frequency
    assert calls == {"critic_step": n_updates, "actor_step": policy_steps}
    window = run_utils.LogWindow(n_updates, guard=None)  # as the loop adds what its updates logged
    window.add(loop["logged"], 0.0, 1, updates=n_updates)
    assert window.counts == ref_counts and window.updates == n_updates
    assert ref_counts["losses/actor_loss"] == policy_steps and ref_counts["losses/alpha"] == n_updates
    for k, v in ref_sums.items():
        assert torch.allclose(window.sums[k], v, rtol=1e-4, atol=1e-6), f"{k}: {window.sums[k]} != {v}"
    assert_close_modules(agent, ref_agent, "agent")
    assert_close_modules(target, ref_target, "target")
    assert torch.allclose(log_alpha, ref_log_alpha, rtol=1e-5, atol=1e-7)
    assert autotune or torch.equal(log_alpha, torch.full((1,), math.log(args.alpha)))  # no alpha step without --autotune


class FixedLengthEnv(gym.Env):
    """Episodes of `length` steps, each rewarded `reward` whatever the action (a return tells its env apart); they end
    by termination, as a fall does, or by truncation."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, length, reward, terminate):
        self.length, self.reward, self.terminate = length, reward, terminate

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.uniform(-1, 1, 3).astype(np.float32), {}

    def step(self, action):
        self.t += 1
        end = self.t >= self.length
        return self.np_random.uniform(-1, 1, 3).astype(np.float32), self.reward, end and self.terminate, end, {}


def sibling(name):
    """sac_gpt.py, or a SAC baseline imported from its file (baselines/ is not a package)."""
    if name == "sac_gpt":
        return sac_gpt
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, "baselines", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(name, module)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", ["sac_gpt", "sac_mlp", "sac_lstm"])
def test_evaluate_takes_as_many_episodes_from_each_eval_env(name):
    module = sibling(name)
    envs = gym.vector.SyncVectorEnv(
        [lambda: FixedLengthEnv(2, 1.0, True), lambda: FixedLengthEnv(5, 10.0, False)],  # falls early; runs its length
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    args = replace(module.Args(), eval_episodes=6, num_eval_envs=2, early_steps=3)
    module.check_args(replace(args, env_id="Pendulum-v1"))
    torch.manual_seed(0)
    agent = module.ActorCritic(envs, args)
    returns, lengths, early, success = module.evaluate(agent, envs, args, "cpu", seed=0)
    # env 0 ends 5 episodes before env 1 ends its 3rd: only its first 3 count, env by env
    assert lengths.tolist() == [2, 2, 2, 5, 5, 5] and returns.tolist() == [2.0, 2.0, 2.0, 50.0, 50.0, 50.0]
    assert early.shape == (6, 3) and np.array_equal(early[0], [1.0, 1.0, np.nan], equal_nan=True)
    assert early[3].tolist() == [10.0] * 3 and success.shape == (6, 2) and np.isnan(success).all()
    envs.close()


@pytest.mark.parametrize("name", ["sac_gpt", "sac_mlp", "sac_lstm"])
def test_check_args_wants_eval_episodes_a_multiple_of_num_eval_envs(name):
    module = sibling(name)
    for (episodes, envs), nearest in (((5, 2), "use --eval-episodes 4 or 6"), ((3, 4), "use --eval-episodes 4")):
        with pytest.raises(ValueError) as e:
            module.check_args(replace(module.Args(), env_id="Pendulum-v1", eval_episodes=episodes, num_eval_envs=envs))
        message = str(e.value)
        assert f"--eval-episodes {episodes} " in message and f"--num-eval-envs {envs} " in message, message
        assert message.endswith(nearest) and "\n" not in message, message
    module.check_args(replace(module.Args(), env_id="Pendulum-v1", eval_episodes=6, num_eval_envs=3))


def test_eval_episodes_not_a_multiple_of_eval_envs_fails_fast_with_one_line(tmp_path):
    # were the check missing, a short Pendulum run would end at once with exit 0
    flags = ["--eval-episodes", "5", "--num-eval-envs", "2", "--env-id", "Pendulum-v1", "--total-timesteps", "1"]
    res = run([SAC_GPT, *flags, "--no-cuda"], tmp_path)
    errors = [line for line in res.stderr.splitlines() if "error:" in line]
    assert res.returncode != 0 and "Traceback" not in res.stderr and len(errors) == 1, res.describe()
    assert errors[0].startswith("sac_gpt.py: error: --eval-episodes 5 is not a multiple of --num-eval-envs 2"), errors[0]
    assert errors[0].endswith("use --eval-episodes 4 or 6") and not os.path.exists(tmp_path / "runs"), res.describe()


PREDICATE_IS_PURE = """
import os, sys
import sac_gpt
sac_gpt.LAVAPIPE_ICD = {icd!r}  # an installed lavapipe: the set-up would choose it
ids = ["FakeTask-v1", "PickCube-v1", "Pendulum-v1", "HalfCheetah-P-v4"]

def state():
    return sorted(m for m in sys.modules if m.split(".")[0] == "mani_skill"), os.environ.get("VK_ICD_FILENAMES")

before = state()
answers = [sac_gpt.is_maniskill(env_id) for env_id in ids]
assert before == state() == ([], None), (before, state())
assert answers == [True, True, False, False], answers  # before the set-up: any id gymnasium does not know
assert not os.path.exists({marker!r}), "the predicate imported mani_skill"
sac_gpt.setup_maniskill("FakeTask-v1")
assert os.environ["VK_ICD_FILENAMES"] == {icd!r} and "mani_skill.envs" in sys.modules, state()
assert [sac_gpt.is_maniskill(env_id) for env_id in ids] == [True, False, False, False]  # now the registry answers
print("pure")
"""


def test_is_maniskill_is_a_pure_predicate_and_setup_maniskill_sets_up(tmp_path):
    """In a subprocess: is_maniskill imports nothing and sets no VK_ICD_FILENAMES, for any id; setup_maniskill does both
    (a stand-in mani_skill that registers one task and records its import)."""
    package, marker, icd = tmp_path / "fake" / "mani_skill", tmp_path / "imported", tmp_path / "lvp_icd.json"
    (package / "envs").mkdir(parents=True)
    (package / "utils").mkdir()
    icd.write_text("{}")
    (package / "__init__.py").write_text(f"open({str(marker)!r}, 'w').close()\n")
    (package / "envs" / "__init__.py").write_text("import mani_skill.utils.registration\n")
    (package / "utils" / "__init__.py").write_text("")
    (package / "utils" / "registration.py").write_text("REGISTERED_ENVS = {'FakeTask-v1': None}\n")
    env = {k: v for k, v in os.environ.items() if k != "VK_ICD_FILENAMES"}
    env.update(PYTHONPATH=os.pathsep.join([str(package.parent), ROOT]), PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1")
    code = PREDICATE_IS_PURE.format(icd=str(icd), marker=str(marker))
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "pure", proc.stdout + proc.stderr
