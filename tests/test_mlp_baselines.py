"""Tests of the memoryless MLP baselines, baselines/td3_mlp.py, sac_mlp.py and ppo_mlp.py: the code each shares with
its GPT sibling is the same (docstrings and comments aside), the one-step buffer hands the networks o_t (and o_{t+1}
or the final observation) alone, td3_mlp's --encoder gradient flow (App. B, Additional RQ2), the --model-size
presets of td3_mlp.py and td3_gpt.py (App. B scaling: each within 20% of its name), the networks' sizes and
CleanRL's initialisation, the TD targets, and short end-to-end runs (subprocesses on Pendulum-v1 in temporary
folders) with a resume and an evaluation-only run per agent.
"""

import ast
import copy
import functools
import importlib.util
import inspect
import math
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import fields, replace

sys.dont_write_bytecode = True  # the in-process imports below must not write __pycache__ into the repo

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
import tyro  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from family import code_of  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
import ppo_gpt  # noqa: E402
import sac_gpt  # noqa: E402
import td3_gpt  # noqa: E402

PATHS = {name: os.path.join(ROOT, "baselines", f"{name}.py") for name in ("td3_mlp", "sac_mlp", "ppo_mlp")}
PATHS.update({name: os.path.join(ROOT, f"{name}.py") for name in ("td3_gpt", "sac_gpt", "ppo_gpt")})
RUN_TIMEOUT_S = 300
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def import_by_path(name):
    """baselines/ is not a package: a baseline is imported from its file (module level holds only definitions)."""
    spec = importlib.util.spec_from_file_location(name, PATHS[name])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # tyro reads the Args docstrings through the module
    spec.loader.exec_module(module)
    return module


td3_mlp, sac_mlp, ppo_mlp = (import_by_path(name) for name in ("td3_mlp", "sac_mlp", "ppo_mlp"))


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Tiny networks: on a CPU shared with other work, more threads only wait on each other."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


class FakeVecEnv:
    """The spaces of a vector env; the action box is asymmetric so that scale and bias both matter."""

    single_observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    single_action_space = gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 0.25], np.float32))


class HalfCheetahSpaces:
    """HalfCheetah-v4's spaces (obs 17, act 6), the env the --model-size counts are defined on."""

    single_observation_space = gym.spaces.Box(-np.inf, np.inf, (17,), np.float64)
    single_action_space = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)


def n_params(*modules):
    return sum(p.numel() for m in modules for p in m.parameters())


def snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def same(before, module):
    return all(torch.equal(a, b) for a, b in zip(before, module.parameters()))


def one_step_buffer(module, capacity=400, num_envs=2, obs_dim=3, act_dim=2):
    """The baseline's replay buffer, as its main block builds it: a context of one step."""
    return module.SequenceReplayBuffer(
        capacity,
        num_envs,
        obs_dim,
        act_dim,
        context_len=module.CONTEXT_LEN,
        slicing=module.SLICING,
        masking=module.MASKING,
        device="cpu",
    )


def random_stream(rb, steps, seed=0):
    """Feed a random stream with random episode ends (final observations: negative); returns the acting windows."""
    rng = np.random.default_rng(seed)
    E, D, A = rb.num_envs, rb.obs.shape[2], rb.actions.shape[2]
    seen = []
    rb.observe(rng.uniform(0.1, 1, size=(E, D)))
    for _ in range(steps):
        seen.append((rb.t,) + tuple(rb.acting_window()))
        end = rng.random(E) < 0.25
        term = end & (rng.random(E) < 0.5)
        rb.add(rng.uniform(-1, 1, size=(E, A)), rng.normal(size=E), term, end & ~term, -rng.uniform(0.1, 1, size=(E, D)))
        rb.observe(rng.uniform(0.1, 1, size=(E, D)))
    return seen


# ------------------------------------------------------------------- code shared with the GPT siblings


@functools.lru_cache(maxsize=None)
def top_level(name):
    """{function or class name: source} of a script, plus "__main__" (its main block) and "Args.<field>" entries
    (annotation and default of each Args field). Compared by code_of: docstrings and comments do not count."""
    with open(PATHS[name]) as f:
        text = f.read()
    out = {}
    for node in ast.parse(text).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            out[node.name] = ast.get_source_segment(text, node)
        if isinstance(node, ast.ClassDef) and node.name == "Args":
            for field in node.body:
                if isinstance(field, ast.AnnAssign):
                    out[f"Args.{field.target.id}"] = ast.get_source_segment(text, field)
        if isinstance(node, ast.If) and "__main__" in ast.get_source_segment(text, node.test):
            out["__main__"] = ast.get_source_segment(text, node)
    return out


def with_constants(source):
    """A GPT sibling's source with the one-step context in place of the context flags (the memoryless buffer)."""
    for flag, constant in (("args.context_len", "CONTEXT_LEN"), ("args.slicing", "SLICING"), ("args.masking", "MASKING")):
        source = source.replace(flag, constant)
    return source


def without_lines(source, *words):
    return "\n".join(line for line in source.split("\n") if not any(w in line for w in words))


SHARED = {
    # (baseline, sibling): the definitions whose code the baseline keeps; then those that differ only as stated
    ("td3_mlp", "td3_gpt"): [
        "make_env",
        "check_env",
        "Window",
        "SequenceBatch",
        "SequenceReplayBuffer",
        "update_targets",
        "save_checkpoint",
    ],
    ("sac_mlp", "sac_gpt"): [
        "is_maniskill",
        "gym_make",
        "make_env",
        "check_env",
        "Window",
        "SequenceBatch",
        "SequenceReplayBuffer",
        "update_targets",
        "update_alpha",
        "save_checkpoint",
    ],
    ("ppo_mlp", "ppo_gpt"): [
        "make_env",
        "check_env",
        "Window",
        "layer_init",
        "RolloutBatch",
        "RolloutStorage",
        "RunningMeanStd",
        "Normalizer",
        "compute_advantages",
        "save_checkpoint",
    ],
}
GPT_ONLY_FIELDS = [
    "context_len",
    "n_head",
    "d_model",
    "d_ff",
    "dropout",
    "head_hidden",
    "conditioning",
    "cross_attn_order",
    "sharing",
    "slicing",
    "masking",
]


@pytest.mark.parametrize("pair", list(SHARED), ids=[b for b, _ in SHARED])
def test_shared_code_is_the_gpt_siblings_verbatim(pair):
    baseline, sibling = pair
    mine, theirs = top_level(baseline), top_level(sibling)
    for name in SHARED[pair]:
        assert code_of(mine[name]) == code_of(theirs[name]), f"{baseline}.{name} differs from {sibling}.py's"
    # evaluation and the main block: the one-step context in place of the context flags, nothing else
    assert code_of(mine["evaluate"]) == code_of(with_constants(theirs["evaluate"]))
    assert code_of(mine["__main__"]) == code_of(with_constants(theirs["__main__"]))
    # every Args field the baseline shares keeps its default; no context, sharing or GPT flags
    shared_fields = [k for k in mine if k.startswith("Args.") and k in theirs and k not in ("Args.n_layer", "Args.model_size")]
    assert len(shared_fields) >= 30
    for key in shared_fields:
        assert code_of(mine[key]) == code_of(theirs[key]), key
    module = {"td3_mlp": td3_mlp, "sac_mlp": sac_mlp, "ppo_mlp": ppo_mlp}[baseline]
    names = {f.name for f in fields(module.Args)}
    assert not names & set(GPT_ONLY_FIELDS), names & set(GPT_ONLY_FIELDS)
    assert (module.CONTEXT_LEN, module.SLICING, module.MASKING) == (1, "cross_episode", "none")


def test_td3_updates_are_td3_gpts_with_the_encoder_in_place_of_sharing():
    mine, theirs = top_level("td3_mlp"), top_level("td3_gpt")
    for name in ("update_critic", "update_actor"):
        assert code_of(mine[name]) == code_of(theirs[name].replace("sharing", "encoder")), name
    for method in ("critic_features", "actor_loss_features"):  # the sharing routing of ActorCritic
        ours, gpt = getattr(td3_mlp.ActorCritic, method), getattr(td3_gpt.ActorCritic, method)
        assert code_of(ours) == code_of(inspect.getsource(gpt).replace("sharing", "encoder")), method


def test_ppo_update_is_ppo_gpts_without_the_backbone_norms():
    mine, theirs = top_level("ppo_mlp"), top_level("ppo_gpt")
    assert code_of(mine["update"]) == code_of(without_lines(theirs["update"], "_backbone"))


def test_no_context_or_sharing_flag_is_taken():
    for module in (td3_mlp, sac_mlp, ppo_mlp):
        for flag in ("--context-len", "--sharing", "--slicing", "--masking", "--conditioning"):
            with pytest.raises(SystemExit):
                tyro.cli(module.Args, args=[flag, "1"])
    with pytest.raises(SystemExit):
        tyro.cli(td3_mlp.Args, args=["--encoder", "bogus"])
    assert tyro.cli(td3_mlp.Args, args=["--encoder", "frozen"]).encoder == "frozen"


# ------------------------------------------------------------------------------ memoryless: o_t alone


def hand_stream(module):
    """One env, obs_dim 1: o_n = n + 1, a_n = 100 + o_n, r_n = 200 + o_n, final obs 300 + o_n; steps 0..6 complete.

    Episode A = steps 0-1 (terminated at 1), B = 2-4 (truncated at 4), C = 5.. (step 7 pending).
    """
    rb = one_step_buffer(module, capacity=100, num_envs=1, obs_dim=1, act_dim=1)
    for n in range(8):
        o = np.array([[n + 1.0]])
        rb.observe(o)
        if n == 7:
            break
        rb.add(100 + o, 200 + o[:, 0], np.array([n == 1]), np.array([n == 4]), 300 + o)
    return rb


@pytest.mark.parametrize("module", [td3_mlp, sac_mlp], ids=["td3_mlp", "sac_mlp"])
def test_the_one_step_buffer_gives_o_t_and_o_t_plus_1_or_the_final_observation(module):
    rb = hand_stream(module)
    batch = rb.gather(np.array([1, 4, 2, 6]), np.array([0, 0, 0, 0]))  # terminated, truncated, mid-episode, newest
    assert batch.window.obs.shape == (4, 1, 1) and batch.read_step.tolist() == [0, 0, 0, 0]
    assert batch.window.obs[:, 0, 0].tolist() == [2, 5, 3, 7]
    assert batch.next_window.obs[:, 0, 0].tolist() == [302, 305, 4, 8]  # the final observation where an episode ended
    assert batch.actions[:, 0, 0].tolist() == [102, 105, 103, 107] and batch.rewards[:, 0].tolist() == [202, 205, 203, 207]
    assert batch.terminations[:, 0].tolist() == [1, 0, 0, 0]  # truncation bootstraps
    window, read_step = rb.acting_window()
    assert window.obs.tolist() == [[[8.0]]] and read_step.tolist() == [0]  # the pending observation alone
    for _ in range(5):  # every stored step is trained: nothing is left out for a short history
        assert set(rb.sample(64).window.obs[:, 0, 0].tolist()) <= set(range(1, 8))
    assert set(rb.sample(512).window.obs[:, 0, 0].tolist()) == set(range(1, 8))


def test_acting_context_equals_training_window_and_the_policy_reads_only_o_t():
    rb = one_step_buffer(td3_mlp)
    seen = random_stream(rb, 40)
    torch.manual_seed(0)
    agent = td3_mlp.ActorCritic(FakeVecEnv, td3_mlp.Args(encoder="separate", hidden_dim=16, encoder_dim=8))
    for t, window, read_step in seen[:-1]:
        batch = rb.gather(np.array([t, t]), np.array([0, 1]))
        assert read_step.tolist() == batch.read_step.tolist() == [0, 0]
        for acted, trained in zip(window, batch.window):
            assert torch.equal(acted, trained), t
        noisy = window._replace(prev_actions=window.prev_actions + 5.0, prev_rewards=window.prev_rewards + 5.0)
        assert torch.equal(agent.act(window, read_step), agent.act(noisy, read_step))
    for module, make in (
        (sac_mlp, lambda: sac_mlp.ActorCritic(FakeVecEnv, sac_mlp.Args(hidden_dim=16))),
        (ppo_mlp, lambda: ppo_mlp.Agent(FakeVecEnv, ppo_mlp.Args(hidden_dim=16))),
    ):
        agent = make()
        window, read_step = seen[-1][1:]
        noisy = window._replace(prev_actions=window.prev_actions + 5.0, prev_rewards=window.prev_rewards + 5.0)
        assert torch.equal(agent.act(window, read_step), agent.act(noisy, read_step)), module.__name__


# ------------------------------------------------------------------------ TD3-MLP: the App. B encoder


def td3_args(**kw):
    return replace(td3_mlp.Args(n_layer=2, hidden_dim=32, encoder_dim=16, batch_size=16), **kw)


@pytest.mark.parametrize("encoder", ["none", "shared", "separate", "frozen"])
def test_encoder_gradient_flow(encoder):
    """As td3_gpt.py's --sharing: shared takes both losses, separate one each, frozen only the actor's."""
    torch.manual_seed(0)
    args = td3_args(encoder=encoder)
    agent = td3_mlp.ActorCritic(FakeVecEnv, args)
    target = copy.deepcopy(agent)
    q_opt = torch.optim.Adam(agent.critic_parameters(), lr=1e-3)
    a_opt = torch.optim.Adam(agent.actor_parameters(), lr=1e-3)
    rb = one_step_buffer(td3_mlp)
    random_stream(rb, 40)
    batch = rb.sample(args.batch_size)
    low, high = torch.tensor([-2.0, 0.0]), torch.tensor([2.0, 0.25])
    encoder_params = n_params(agent.actor_backbone)
    assert encoder_params == (0 if encoder == "none" else 3 * 16 + 16)  # Linear(obs_dim, encoder_dim)
    assert agent.actor.fcs[0].in_features == (3 if encoder == "none" else 16)
    assert (agent.critic_backbone is agent.actor_backbone) == (encoder != "separate")
    assert (target.critic_backbone is target.actor_backbone) == (encoder != "separate")  # the copy keeps the wiring
    actor_enc, critic_enc = snapshot(agent.actor_backbone), snapshot(agent.critic_backbone)
    heads, actor_head = snapshot(agent.qf1) + snapshot(agent.qf2), snapshot(agent.actor)

    stats = td3_mlp.update_critic(agent, target, q_opt, batch, args, low, high)
    assert not same(heads, torch.nn.ModuleList([agent.qf1, agent.qf2])) and same(actor_head, agent.actor)
    assert stats["grad_norm/critic"] > 0
    if encoder == "shared":
        assert not same(actor_enc, agent.actor_backbone) and stats["grad_norm/critic_backbone"] > 0
    elif encoder == "separate":
        assert same(actor_enc, agent.actor_backbone) and not same(critic_enc, agent.critic_backbone)
        assert stats["grad_norm/critic_backbone"] > 0
    else:  # frozen: the critic loss never reaches the encoder; none: there is none
        assert same(actor_enc, agent.actor_backbone) and stats["grad_norm/critic_backbone"] == 0
        assert all(p.grad is None for p in agent.actor_backbone.parameters())

    actor_enc, critic_enc = snapshot(agent.actor_backbone), snapshot(agent.critic_backbone)
    heads = snapshot(agent.qf1) + snapshot(agent.qf2)
    stats = td3_mlp.update_actor(agent, a_opt, batch)
    assert not same(actor_head, agent.actor) and stats["grad_norm/actor"] > 0
    assert same(heads, torch.nn.ModuleList([agent.qf1, agent.qf2]))  # the actor loss never moves the critics
    if encoder == "none":
        assert stats["grad_norm/actor_backbone"] == 0
    else:
        assert not same(actor_enc, agent.actor_backbone) and stats["grad_norm/actor_backbone"] > 0
    if encoder == "separate":
        assert same(critic_enc, agent.critic_backbone)  # the actor loss never moves the critic's encoder
    # the optimisers hold each parameter once: frozen leaves the encoder to the actor's
    critic_ids = {id(p) for p in agent.critic_parameters()}
    assert all((id(p) in critic_ids) == (encoder in ("shared", "separate")) for p in agent.critic_backbone.parameters())
    assert len(list(agent.parameters())) == len(list(target.parameters()))
    assert n_params(agent) == n_params(agent.actor_backbone, agent.actor, agent.qf1, agent.qf2) + (
        n_params(agent.critic_backbone) if encoder == "separate" else 0
    )


def test_truncation_bootstraps_from_the_final_observation_and_termination_does_not():
    torch.manual_seed(0)
    args = td3_args(gamma=0.5, policy_noise=0.0)
    env = type(
        "OneDim",
        (),
        {"single_observation_space": gym.spaces.Box(-1, 1, (1,)), "single_action_space": gym.spaces.Box(-200.0, 200.0, (1,))},
    )
    agent = td3_mlp.ActorCritic(env, args)
    target = copy.deepcopy(agent)
    seen = []

    class Recorder(torch.nn.Module):  # Q'(o, a) = 10, recording the observation it was asked about
        def forward(self, h, a):
            seen.append(h[:, 0, 0].tolist())
            return torch.full(h.shape[:2], 10.0)

    target.qf1, target.qf2 = Recorder(), Recorder()
    batch = hand_stream(td3_mlp).gather(np.array([1, 4, 2]), np.array([0, 0, 0]))  # terminated, truncated, mid
    with torch.no_grad():
        q1 = agent.qf1(agent.critic_features(batch.window, batch.read_step), batch.actions)
    q_opt = torch.optim.SGD(agent.critic_parameters(), lr=0.0)
    stats = td3_mlp.update_critic(agent, target, q_opt, batch, args, torch.tensor([-200.0]), torch.tensor([200.0]))
    assert seen == [[302, 305, 4]] * 2
    expected = torch.tensor([[202.0], [205.0 + 0.5 * 10], [203.0 + 0.5 * 10]])
    assert torch.allclose(stats["losses/qf1_loss"], ((q1 - expected) ** 2).mean())


def test_cleanrl_td3_and_sac_network_sizes():
    td3 = td3_mlp.ActorCritic(HalfCheetahSpaces, td3_mlp.Args())
    assert [(fc.in_features, fc.out_features) for fc in td3.actor.fcs] == [(17, 256), (256, 256)]  # 2 x 256
    assert [(fc.in_features, fc.out_features) for fc in td3.qf1.fcs] == [(23, 256), (256, 256)]
    assert td3.actor.fc_mu.out_features == 6 and td3.qf1.fc_q.out_features == 1 and n_params(td3.actor) == 71942
    sac = sac_mlp.ActorCritic(HalfCheetahSpaces, sac_mlp.Args())
    assert [(fc.in_features, fc.out_features) for fc in sac.actor.fcs] == [(17, 256), (256, 256), (256, 256)]  # 3 x 256
    assert [(fc.in_features, fc.out_features) for fc in sac.qf2.fcs] == [(23, 256), (256, 256), (256, 256)]
    assert sac.actor.fc_mean.out_features == sac.actor.fc_logstd.out_features == 6


# ---------------------------------------------------------------------- App. B scaling: --model-size

SIZES = {"51k": 51e3, "320k": 320e3, "1m": 1e6, "5m": 5e6}


@pytest.mark.parametrize("size", list(SIZES))
def test_model_size_presets_are_the_scaling_table_and_land_within_20_percent(size):
    # the paper's table: TD3-GPT layers 1, 1, 1, 6, heads 4, d_model 32, 128, 256, 256, d_ff ("Dim Backbone") 256
    gpt_table = {"51k": (1, 32), "320k": (1, 128), "1m": (1, 256), "5m": (6, 256)}[size]
    assert td3_gpt.MODEL_SIZES[size] == dict(n_layer=gpt_table[0], n_head=4, d_model=gpt_table[1], d_ff=256)
    # TD3-MLP layers 2, 5, 4, 5; widths 256, 512, 1024 for the three larger sizes, 224 for 51k
    assert td3_mlp.MODEL_SIZES[size] == dict(
        zip(("n_layer", "hidden_dim"), {"51k": (2, 224), "320k": (5, 256), "1m": (4, 512), "5m": (5, 1024)}[size])
    )
    # td3_gpt.py counts the actor's and the critic's GPT backbones (separate, obs_only), td3_mlp.py the actor MLP
    gpt = td3_gpt.ActorCritic(HalfCheetahSpaces, replace(td3_gpt.Args(), **td3_gpt.MODEL_SIZES[size]))
    mlp = td3_mlp.ActorCritic(HalfCheetahSpaces, replace(td3_mlp.Args(), **td3_mlp.MODEL_SIZES[size]))
    assert gpt.sharing == "separate" and gpt.actor_backbone.conditioning == "obs_only"
    for count in (n_params(gpt.actor_backbone, gpt.critic_backbone), n_params(mlp.actor)):
        assert 0.8 <= count / SIZES[size] <= 1.2, (size, count)
    assert n_params(mlp.actor_backbone) == 0  # --encoder none: the count is the MLP's alone


def test_model_size_choices_and_default():
    for module in (td3_gpt, td3_mlp):
        assert module.Args().model_size is None
        assert tyro.cli(module.Args, args=["--model-size", "1m"]).model_size == "1m"
        with pytest.raises(SystemExit):
            tyro.cli(module.Args, args=["--model-size", "2m"])
    assert not hasattr(sac_gpt.Args(), "model_size") and not hasattr(ppo_gpt.Args(), "model_size")


# ------------------------------------------------------------------------------------- SAC-MLP and PPO-MLP


def test_sac_soft_target_uses_the_next_observation_and_the_current_policy(monkeypatch):
    """r + gamma (1 - terminated) (min(Q1', Q2')(o', a') - alpha log pi(a' | o')), a' ~ pi(. | o') of the current actor."""
    torch.manual_seed(0)
    args = replace(sac_mlp.Args(hidden_dim=16), gamma=0.5)
    env = type(
        "OneDim",
        (),
        {"single_observation_space": gym.spaces.Box(-1, 1, (1,)), "single_action_space": FakeVecEnv.single_action_space},
    )
    agent = sac_mlp.ActorCritic(env, args)
    target = copy.deepcopy(agent)
    batch = hand_stream(sac_mlp).gather(np.array([1, 4, 2]), np.array([0, 0, 0]))
    batch = batch._replace(actions=batch.actions.expand(-1, -1, 2) / 100)
    next_action, log_pi, alpha = torch.full((3, 1, 2), 0.123), torch.full((3, 1), -2.0), 0.3
    asked = []

    def get_action(h):
        asked.append(h[:, 0, 0].tolist())
        return next_action, log_pi, next_action

    monkeypatch.setattr(agent.actor, "get_action", get_action)

    class Constant(torch.nn.Module):
        def __init__(self, values):
            super().__init__()
            self.values = torch.tensor(values)[:, None]

        def forward(self, h, a):
            assert torch.equal(a, next_action) and h[:, 0, 0].tolist() == [302, 305, 4]
            return self.values

    target.qf1, target.qf2 = Constant([10.0, 10.0, 3.0]), Constant([7.0, 12.0, 8.0])
    with torch.no_grad():
        q1 = agent.qf1(batch.window.obs, batch.actions)
    stats = sac_mlp.update_critic(agent, target, torch.optim.SGD(agent.critic_parameters(), lr=0.0), batch, args, alpha)
    assert asked == [[302, 305, 4]]
    expected = torch.tensor([[202.0], [205.0], [203.0]]) + torch.tensor([[0.0], [0.5], [0.5]]) * (
        torch.tensor([[7.0], [10.0], [3.0]]) + alpha * 2.0
    )
    assert torch.allclose(stats["losses/qf1_loss"], ((q1 - expected) ** 2).mean())
    assert set(stats) >= {"grad_norm/critic", "losses/qf_loss"} and not any("backbone" in k for k in stats)
    monkeypatch.undo()
    stats, log_pi = sac_mlp.update_actor(agent, torch.optim.Adam(agent.actor_parameters()), batch, alpha)
    assert stats["grad_norm/actor"] > 0 and log_pi.shape == (3, 1) and not any("backbone" in k for k in stats)


def test_ppo_networks_are_cleanrls_with_three_hidden_layers_of_64():
    torch.manual_seed(0)
    agent = ppo_mlp.Agent(HalfCheetahSpaces, ppo_mlp.Args())
    for net, out_dim, out_gain in ((agent.critic, 1, 1.0), (agent.actor_mean, 6, 0.01)):
        linears = [m for m in net if isinstance(m, torch.nn.Linear)]
        assert [(m.in_features, m.out_features) for m in linears] == [(17, 64), (64, 64), (64, 64), (64, out_dim)]
        assert sum(isinstance(m, torch.nn.Tanh) for m in net) == 3
        for m, gain in zip(linears, [math.sqrt(2)] * 3 + [out_gain]):  # orthogonal: W W^T = gain^2 I (rows <= cols)
            w = m.weight.detach().double()
            small = w @ w.T if w.shape[0] <= w.shape[1] else w.T @ w
            assert torch.allclose(small, gain**2 * torch.eye(len(small), dtype=torch.float64), atol=1e-5)
            assert torch.equal(m.bias, torch.zeros_like(m.bias))
    assert torch.equal(agent.actor_logstd, torch.zeros(1, 6))
    assert len([m for m in ppo_mlp.Agent(HalfCheetahSpaces, ppo_mlp.Args(n_layer=2)).critic]) == 5  # CleanRL's exactly


def test_ppo_rollout_storage_acts_and_trains_on_o_t():
    args = ppo_mlp.Args(num_steps=8, num_minibatches=2, hidden_dim=16)
    agent = ppo_mlp.Agent(FakeVecEnv, args)
    rb = ppo_mlp.RolloutStorage(
        args.num_steps,
        2,
        3,
        2,
        context_len=ppo_mlp.CONTEXT_LEN,
        slicing=ppo_mlp.SLICING,
        masking=ppo_mlp.MASKING,
        device="cpu",
    )
    assert rb.capacity == args.num_steps + 1  # the rollout and the pending observation
    rng = np.random.default_rng(0)
    rb.observe(rng.normal(size=(2, 3)))
    acted = {}
    for t in range(args.num_steps):
        window, read_step = rb.acting_window()
        with torch.no_grad():
            action, logprob, _, value = agent.get_action_and_value(window, read_step)
        acted[t] = (window.obs[:, 0].clone(), logprob, value)
        rb.record(logprob.numpy(), value.numpy())
        rb.add(
            action.numpy(), rng.normal(size=2), np.array([t == 3, False]), np.array([False, t == 5]), rng.normal(size=(2, 3))
        )
        rb.observe(rng.normal(size=(2, 3)))
    steps, env = rb.trained_steps(args.num_steps)
    assert len(steps) == 2 * args.num_steps  # every step of the rollout is trained
    batch = rb.gather(steps, env)
    _, newlogprob, _, newvalue = agent.get_action_and_value(batch.window, batch.read_step, batch.actions)
    assert torch.allclose(newlogprob, batch.logprobs, atol=1e-6) and torch.allclose(newvalue, batch.values, atol=1e-6)
    for k, (t, e) in enumerate(zip(steps, env)):
        assert torch.equal(batch.window.obs[k, 0], acted[t][0][e])


# ----------------------------------------------------------------------------------------------- end to end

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
    "--log-freq",
    "10",
    "--no-cuda",
]
SAVE = ["--save-model", "--checkpoint-freq", "200"]  # checkpoint.pt at step 200 (the resumes start there), model at 300
PPO_TINY = [
    "--env-id",
    "Pendulum-v1",
    "--total-timesteps",
    "512",
    "--num-envs",
    "2",
    "--num-steps",
    "64",
    "--num-minibatches",
    "4",
    "--update-epochs",
    "2",
    "--eval-freq",
    "256",
    "--eval-episodes",
    "1",
    "--save-model",
    "--checkpoint-freq",
    "384",
    "--no-cuda",
]
E2E = {
    "td3_none": ("td3_mlp", TINY + SAVE + ["--hidden-dim", "32", "--save-buffer"]),
    # the preset wins over the width flags, and the run's args record what it resolved to (td3_gpt.py's main block,
    # which applies its presets by the same lines, is td3_mlp.py's: test_shared_code_is_the_gpt_siblings_verbatim)
    "td3_frozen": (
        "td3_mlp",
        TINY
        + SAVE
        + ["--encoder", "frozen", "--encoder-dim", "16", "--model-size", "51k", "--n-layer", "3", "--hidden-dim", "8"],
    ),
    "sac": ("sac_mlp", TINY + SAVE + ["--hidden-dim", "32", "--utd", "1", "--save-buffer"]),
    "ppo": ("ppo_mlp", PPO_TINY + ["--hidden-dim", "16"]),
}
EARLY = [f"eval/early_reward_{k:02d}" for k in range(14)]
OFF_POLICY_TAGS = [
    "charts/SPS",
    "charts/update_time",
    "losses/qf1_values",
    "losses/qf2_values",
    "losses/qf1_loss",
    "losses/qf2_loss",
    "losses/qf_loss",
    "losses/actor_loss",
    "grad_norm/actor",
    "grad_norm/critic",
]
TAGS = {
    "td3_mlp": OFF_POLICY_TAGS + ["grad_norm/actor_backbone", "grad_norm/critic_backbone"],
    "sac_mlp": OFF_POLICY_TAGS + ["losses/alpha", "losses/alpha_loss"],
    "ppo_mlp": [
        "losses/value_loss",
        "losses/policy_loss",
        "losses/entropy",
        "losses/old_approx_kl",
        "losses/approx_kl",
        "losses/clipfrac",
        "losses/explained_variance",
        "charts/learning_rate",
        "charts/SPS",
        "charts/update_time",
        "grad_norm/actor",
        "grad_norm/critic",
    ],
}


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


def run(script, argv, cwd):
    env = dict(
        os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", WANDB_MODE="offline", COLUMNS="200"
    )
    start = time.time()
    proc = subprocess.run(
        [sys.executable, PATHS[script], *argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S
    )
    return Result(proc, cwd, time.time() - start)


def scalars(run_dir):
    """{tag: [(step, value), ...]} of a run's newest tensorboard event file."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(
        (f for f in os.listdir(run_dir) if f.startswith("events.out.tfevents")),
        key=lambda f: os.path.getmtime(os.path.join(run_dir, f)),
    )
    acc = EventAccumulator(os.path.join(run_dir, files[-1]), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def load(path):
    return torch.load(path, map_location="cpu", weights_only=True)


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    """e2e(key): the run of E2E[key], made once per module in its own temporary working directory."""
    cache = {}

    def get(key):
        if key not in cache:
            script, flags = E2E[key]
            cache[key] = run(script, flags, tmp_path_factory.mktemp(key))
        return cache[key]

    return get


@pytest.mark.parametrize("key", list(E2E))
def test_end_to_end_run(e2e, key):
    script = E2E[key][0]
    res = e2e(key)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    total = 512 if script == "ppo_mlp" else 300
    assert re.search(rf"step {total}/{total} \| SPS \d+ \| ETA [\d.]+ min", res.stdout), res.describe()
    run_dir = res.run_dir()
    assert os.path.basename(run_dir).startswith(f"Pendulum-v1__{script}__1__")
    logged = scalars(run_dir)
    missing = [t for t in TAGS[script] + ["charts/episodic_return", "eval/episodic_return"] + EARLY if t not in logged]
    assert not missing, f"missing tags {missing}; logged {sorted(logged)}"
    if script != "td3_mlp":
        assert not any("backbone" in t for t in logged), sorted(logged)  # no backbone, no backbone norms
    evals = [128 * k for k in (2, 4)] if script == "ppo_mlp" else [150, 300]
    for tag in ["eval/episodic_return"] + EARLY:
        assert [s for s, _ in logged[tag]] == evals, (tag, logged[tag])
    assert all(-3300 < v <= 0 for _, v in logged["eval/episodic_return"] + logged["charts/episodic_return"])
    updates = [128, 256, 384, 512] if script == "ppo_mlp" else list(range(110, 301, 10))
    for tag in TAGS[script]:
        assert [s for s, _ in logged[tag]] == updates, (tag, logged[tag])
        assert all(math.isfinite(v) for _, v in logged[tag]), (tag, logged[tag])
    for tag in ("grad_norm/actor", "grad_norm/critic", "charts/update_time"):
        assert all(v > 0 for _, v in logged[tag]), (tag, logged[tag])
    if script == "td3_mlp":  # none: no encoder to measure; frozen: the critic loss never reaches it
        assert all(v == 0 for _, v in logged["grad_norm/critic_backbone"]), logged["grad_norm/critic_backbone"]
        assert all((v > 0) == (key == "td3_frozen") for _, v in logged["grad_norm/actor_backbone"])

    # checkpoints: loadable with weights_only=True, every network rebuilt strictly from the saved arguments
    model = load(os.path.join(run_dir, f"{script}.cleanrl_model"))
    checkpoint = load(os.path.join(run_dir, "checkpoint.pt"))
    assert f"model saved to runs/{os.path.basename(run_dir)}/{script}.cleanrl_model" in res.stdout
    assert (model["global_step"], checkpoint["global_step"]) == ((512, 384) if script == "ppo_mlp" else (300, 200))
    module = {"td3_mlp": td3_mlp, "sac_mlp": sac_mlp, "ppo_mlp": ppo_mlp}[script]
    args = module.Args(**model["args"])
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1")])
    agent = (module.Agent if script == "ppo_mlp" else module.ActorCritic)(envs, args)
    envs.close()
    agent.load_state_dict(model["agent"])
    if script == "ppo_mlp":
        assert {"optimizer", "normalizer", "rollout"} <= set(model) and model["rollout"]["t"] == 256
    else:
        assert {"target", "actor_optimizer", "q_optimizer"} <= set(model) and set(model["target"]) == set(model["agent"])
        assert (model["buffer"] is not None) == (key != "td3_frozen")
    if key == "td3_frozen":
        assert (args.model_size, args.n_layer, args.hidden_dim, args.encoder) == ("51k", 2, 224, "frozen")
        assert "actor_backbone.fc.weight" in model["agent"] and "critic_backbone.fc.weight" in model["agent"]


@pytest.mark.parametrize("key", ["td3_none", "sac", "ppo"])
def test_resume_continues_the_run(e2e, key, tmp_path):
    script = E2E[key][0]
    first = e2e(key)
    assert first.returncode == 0, first.describe()
    shutil.copytree(os.path.join(first.cwd, "runs"), tmp_path / "runs")  # leave the cached run as it was
    run_dir = os.path.join(tmp_path, "runs", os.path.basename(first.run_dir()))
    at = 384 if script == "ppo_mlp" else 200
    time.sleep(1.0)  # a new event file name
    res = run(script, ["--resume", os.path.join("runs", os.path.basename(run_dir), "checkpoint.pt")], tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    assert re.search(rf"resumed \S+ at step {at}\b", res.stdout), res.describe()
    assert res.run_dir() == run_dir
    model = load(os.path.join(run_dir, f"{script}.cleanrl_model"))
    logged = scalars(run_dir)
    assert model["global_step"] == (512 if script == "ppo_mlp" else 300)
    assert [s for s, _ in logged["eval/episodic_return"]] == [model["global_step"]]
    if script == "ppo_mlp":
        assert [s for s, _ in logged["losses/value_loss"]] == [512]
        assert [v for _, v in logged["charts/learning_rate"]] == pytest.approx([0.75e-4])  # the annealing goes on
    else:
        assert "replay buffer restored" in res.stdout and model["buffer"]["t"] == 300
        assert [s for s, _ in logged["losses/qf1_loss"]] == list(range(210, 301, 10))  # no refill with the buffer


def test_a_resume_without_its_buffer_refills_it_as_a_fresh_run_does(e2e, tmp_path):
    # one threshold: a run resumed without its replay buffer acts randomly for learning_starts (100) steps and updates
    # only after them, as a fresh run does. td3_frozen (no --save-buffer) resumes at 200 of its 300 steps: no update,
    # and no exploration noise drawn (the policy never acts in training), so torch's random state ends as it was saved
    first = e2e("td3_frozen")
    assert first.returncode == 0, first.describe()
    shutil.copytree(os.path.join(first.cwd, "runs"), tmp_path / "runs")
    run_dir = os.path.join(tmp_path, "runs", os.path.basename(first.run_dir()))
    checkpoint = load(os.path.join(run_dir, "checkpoint.pt"))
    assert checkpoint["buffer"] is None and checkpoint["global_step"] == 200
    time.sleep(1.0)  # a new event file name
    res = run("td3_mlp", ["--resume", os.path.join("runs", os.path.basename(run_dir), "checkpoint.pt")], tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    assert re.search(r"resumed \S+ at step 200 \(replay buffer empty\)", res.stdout), res.describe()
    logged = scalars(run_dir)  # the resumed process's event file
    assert not any(tag.startswith("losses/") for tag in logged), sorted(logged)
    assert [s for s, _ in logged["eval/episodic_return"]] == [300]
    model = load(os.path.join(run_dir, "td3_mlp.cleanrl_model"))
    assert all(torch.equal(model["agent"][k], v) for k, v in checkpoint["agent"].items())
    assert torch.equal(model["torch_rng"], checkpoint["torch_rng"])


@pytest.mark.parametrize("key", ["td3_frozen", "sac", "ppo"])
def test_eval_checkpoint_mode(e2e, key, tmp_path):
    script = E2E[key][0]
    trained = e2e(key)
    assert trained.returncode == 0, trained.describe()
    model = os.path.join(trained.run_dir(), f"{script}.cleanrl_model")
    res = run(script, ["--eval-checkpoint", model, "--eval-episodes", "1", "--no-cuda"], tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    lines = [line for line in res.stdout.splitlines() if "eval/episodic_return" in line]
    assert len(lines) == 1 and "over 1 episodes" in lines[0] and "length 200.0" in lines[0], res.describe()
    value = float(re.search(r"eval/episodic_return (-?[\d.]+)", lines[0]).group(1))
    # the run's final evaluation: the same weights (the frozen statistics for PPO) and the same eval env seed
    assert value == pytest.approx(scalars(trained.run_dir())["eval/episodic_return"][-1][1], abs=0.02)
    assert not os.path.exists(tmp_path / "runs")


@pytest.mark.parametrize(
    "module, changes, names",
    [
        (td3_mlp, {"n_layer": 0}, ["--n-layer"]),
        (td3_mlp, {"encoder_dim": 0}, ["--encoder-dim"]),
        (td3_mlp, {"buffer_size": 2}, ["--buffer-size"]),
        (sac_mlp, {"hidden_dim": 0}, ["--hidden-dim"]),
        (sac_mlp, {"utd": 0.0}, ["--utd"]),
        (ppo_mlp, {"n_layer": 0}, ["--n-layer"]),
        (ppo_mlp, {"total_timesteps": 100}, ["--total-timesteps", "2048"]),
    ],
    ids=["td3_layers", "td3_encoder_dim", "td3_buffer", "sac_width", "sac_utd", "ppo_layers", "ppo_rollout"],
)
def test_check_args_names_the_flag(module, changes, names):
    with pytest.raises(ValueError) as error:
        module.check_args(replace(module.Args(env_id="Pendulum-v1"), **changes))
    assert all(name in str(error.value) for name in names) and "\n" not in str(error.value)


def test_cleanrl_td3_evaluates_as_td3_mlp_does():
    # bench/cleanrl_td3.py, study 1's independent TD3: its deterministic evaluation runs whole episodes of an env whose
    # first reset is seeded, so that two evaluations of one policy agree and a 200-step Pendulum episode counts 200
    spec = importlib.util.spec_from_file_location("cleanrl_td3", os.path.join(ROOT, "bench", "cleanrl_td3.py"))
    cleanrl_td3 = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cleanrl_td3)
    env = gym.make("Pendulum-v1")
    torch.manual_seed(0)
    actor = cleanrl_td3.Actor(3, 1, env.action_space.low, env.action_space.high)
    first = cleanrl_td3.evaluate(actor, env, 2, 100_001, torch.device("cpu"))
    again = cleanrl_td3.evaluate(actor, env, 2, 100_001, torch.device("cpu"))
    other = cleanrl_td3.evaluate(actor, env, 2, 7, torch.device("cpu"))
    assert list(first[1]) == [200, 200] and np.array_equal(first[0], again[0])
    assert first[0][0] != first[0][1] and not np.array_equal(first[0], other[0])  # each episode its own start
    env.close()
