"""Tests of ppo_gpt.py: the rollout windows and masks by hand (two envs, episode ends, the rollout boundary),
the bootstrap windows and GAE by hand, causality, the sharing gradient flow, act/train identity of the
log-probabilities and values, the normaliser, the checkpoint round trip, and end-to-end runs on Pendulum-v1."""

import math
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import replace

sys.dont_write_bytecode = True  # the in-process imports below must not write __pycache__ into the repo

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PPO_GPT = os.path.join(REPO_ROOT, "ppo_gpt.py")
sys.path.insert(0, REPO_ROOT)
import ppo_gpt  # noqa: E402
import run_utils  # noqa: E402
import td3_gpt  # noqa: E402  (only to compare the GPT backbone's code)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from family import code_of  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Tiny networks: on a CPU shared with other work, more threads only wait on each other."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


M, S = 3, 4  # context length and rollout length of the hand-written windows


def stream_storage(slicing, masking, steps=8):
    """Two envs, obs_dim = act_dim = 1, rollouts of S = 4 steps: steps 0-3 and 4-7, then step 8 pending.

    o(e, n) = 10 e + n + 1, a = 100 + o, r = 200 + o, the final obs of an episode ending at n is 300 + o.
    env 0: episode A = steps 0-1 (terminated at 1), B = 2-4 (truncated at 4, across the boundary), C = 5-8..
    env 1: episode D = steps 0-3 (truncated at 3, the last step of rollout 1), E = 4-8.. (starts rollout 2)
    Returns the storage after `steps` complete steps and the acting window of every step, as the rollout saw it.
    """
    rb = ppo_gpt.RolloutStorage(S, 2, 1, 1, context_len=M, slicing=slicing, masking=masking, device="cpu")
    terminated, truncated = {(0, 1)}, {(0, 4), (1, 3)}
    acted = {}
    for n in range(steps + 1):
        o = np.array([[n + 1.0], [10 + n + 1.0]])
        rb.observe(o)
        acted[n] = rb.acting_window()
        if n == steps:
            break
        term = np.array([(e, n) in terminated for e in range(2)])
        trunc = np.array([(e, n) in truncated for e in range(2)])
        rb.add(100 + o, 200 + o[:, 0], term, trunc, 300 + o)
    return rb, acted


def rows(window, b, upto=None):
    """A window row as a list of (obs, prev_action, prev_reward) tokens, up to position upto."""
    k_max = window.obs.shape[1] if upto is None else upto + 1
    return [
        (window.obs[b, k, 0].item(), window.prev_actions[b, k, 0].item(), window.prev_rewards[b, k].item())
        for k in range(k_max)
    ]


Z = (0, 0, 0)
# cross_episode windows of rollout 2 (steps 4-7) and of the pending step 8, by masking, written out by hand.
# Steps 2 and 3 in the windows of step 4 are the previous rollout's, kept as context.
CROSS = {
    # the truncated last step of B, the rollout's first step: all of it in one episode, reaching into rollout 1
    (0, 4): {m: [(3, 0, 0), (4, 103, 203), (5, 104, 204)] for m in ("none", "zeros", "first_obs")},
    # the first step of C, after B was truncated
    (0, 5): {
        "none": [(4, 103, 203), (5, 104, 204), (6, 0, 0)],
        "zeros": [Z, Z, (6, 0, 0)],
        "first_obs": [(6, 0, 0), (6, 0, 0), (6, 0, 0)],
    },
    (0, 6): {
        "none": [(5, 104, 204), (6, 0, 0), (7, 106, 206)],
        "zeros": [Z, (6, 0, 0), (7, 106, 206)],
        "first_obs": [(6, 0, 0), (6, 0, 0), (7, 106, 206)],
    },
    (0, 7): {m: [(6, 0, 0), (7, 106, 206), (8, 107, 207)] for m in ("none", "zeros", "first_obs")},
    (0, 8): {m: [(7, 106, 206), (8, 107, 207), (9, 108, 208)] for m in ("none", "zeros", "first_obs")},
    # the first step of E is the rollout's first step: the previous rollout's D lies behind it
    (1, 4): {
        "none": [(13, 112, 212), (14, 113, 213), (15, 0, 0)],
        "zeros": [Z, Z, (15, 0, 0)],
        "first_obs": [(15, 0, 0), (15, 0, 0), (15, 0, 0)],
    },
    (1, 5): {
        "none": [(14, 113, 213), (15, 0, 0), (16, 115, 215)],
        "zeros": [Z, (15, 0, 0), (16, 115, 215)],
        "first_obs": [(15, 0, 0), (15, 0, 0), (16, 115, 215)],
    },
    (1, 6): {m: [(15, 0, 0), (16, 115, 215), (17, 116, 216)] for m in ("none", "zeros", "first_obs")},
    (1, 7): {m: [(16, 115, 215), (17, 116, 216), (18, 117, 217)] for m in ("none", "zeros", "first_obs")},
    (1, 8): {m: [(17, 116, 216), (18, 117, 217), (19, 118, 218)] for m in ("none", "zeros", "first_obs")},
}
# within_episode: the steps seen so far in the episode, read at the last of them (untrained steps act on these)
WITHIN = {
    (0, 4): [(3, 0, 0), (4, 103, 203), (5, 104, 204)],
    (0, 5): [(6, 0, 0)],
    (0, 6): [(6, 0, 0), (7, 106, 206)],
    (0, 7): [(6, 0, 0), (7, 106, 206), (8, 107, 207)],
    (0, 8): [(7, 106, 206), (8, 107, 207), (9, 108, 208)],
    (1, 4): [(15, 0, 0)],
    (1, 5): [(15, 0, 0), (16, 115, 215)],
    (1, 6): [(15, 0, 0), (16, 115, 215), (17, 116, 216)],
    (1, 7): [(16, 115, 215), (17, 116, 216), (18, 117, 217)],
    (1, 8): [(17, 116, 216), (18, 117, 217), (19, 118, 218)],
}


@pytest.mark.parametrize("masking", ["none", "zeros", "first_obs"])
def test_cross_episode_rollout_windows_by_hand(masking):
    rb, acted = stream_storage("cross_episode", masking)
    assert rb.capacity == S + M and rb.t == 8  # steps 0 and 1 are overwritten: only M - 1 steps are kept
    steps, env = rb.trained_steps(S)
    assert sorted(zip(env.tolist(), steps.tolist())) == [(e, n) for e in range(2) for n in range(4, 8)]
    batch = rb.gather(steps, env)
    assert batch.read_step.tolist() == [M - 1] * 8
    for b, (n, e) in enumerate(zip(steps.tolist(), env.tolist())):
        assert rows(batch.window, b) == CROSS[(e, n)][masking], (e, n)
        assert rows(acted[n][0], e) == CROSS[(e, n)][masking], (e, n)  # the window the rollout acted on
        assert int(acted[n][1][e]) == M - 1
        assert batch.actions[b].tolist() == [101 + 10 * e + n] and batch.advantages.shape == (8,)
    window, read_step = rb.acting_window()  # the pending step, the next rollout's first
    for e in range(2):
        assert rows(window, e) == CROSS[(e, 8)][masking] and int(read_step[e]) == M - 1


@pytest.mark.parametrize("masking", ["none", "zeros", "first_obs"])
def test_within_episode_rollout_windows_by_hand(masking):
    rb, acted = stream_storage("within_episode", masking)
    # only steps with M - 1 earlier steps in their episode are trained
    steps, env = rb.trained_steps(S)
    assert sorted(zip(env.tolist(), steps.tolist())) == [(0, 4), (0, 7), (1, 6), (1, 7)]
    for n in range(4, 9):
        for e in range(2):
            window, read_step = rb.windows(np.array([n]), np.array([e]))
            p = int(read_step[0])
            assert p == len(WITHIN[(e, n)]) - 1, (e, n)
            assert rows(window, 0, p) == WITHIN[(e, n)], (e, n)
            assert int(acted[n][1][e]) == p and rows(acted[n][0], e, p) == WITHIN[(e, n)], (e, n)


def test_bootstrap_windows_end_at_the_final_observation():
    for slicing in ("cross_episode", "within_episode"):
        rb, _ = stream_storage(slicing, "zeros", steps=4)  # rollout 1: D truncated at its last step
        window, read_step = rb.windows(np.array([3, 1]), np.array([1, 0]), bootstrap=True)
        assert read_step.tolist() == [2, 2]
        assert rows(window, 0) == [(13, 112, 212), (14, 113, 213), (314, 114, 214)], slicing
        # A (terminated after 2 steps, never bootstrapped): its whole episode, then its final observation
        assert rows(window, 1) == [(1, 0, 0), (2, 101, 201), (302, 102, 202)], slicing
        rb, _ = stream_storage(slicing, "zeros")  # rollout 2: B truncated at the rollout's first step
        window, read_step = rb.windows(np.array([4]), np.array([0]), bootstrap=True)
        assert read_step.tolist() == [2] and rows(window, 0) == [(4, 103, 203), (5, 104, 204), (305, 105, 205)]


class ReadObs:
    """A stand-in critic: the value of a window is the first observation feature at its read position."""

    def get_value(self, window, read_step):
        return window.obs[torch.arange(len(read_step)), read_step, 0]


def test_gae_truncation_bootstraps_and_termination_does_not():
    args = ppo_gpt.Args(num_steps=S, gamma=0.5, gae_lambda=0.5)
    rb, _ = stream_storage("cross_episode", "zeros", steps=4)
    rb.values[:] = rb.obs[..., 0]  # V(o) = o, as ReadObs
    ppo_gpt.compute_advantages(ReadObs(), rb, args)
    # env 0, steps 0-3 (o = 1..4, r = 201..204), A terminates at step 1, pending o = 5:
    #   t3: 204 + .5*5 - 4 = 202.5;  t2: 203 + .5*4 - 3 + .25*202.5 = 252.625
    #   t1 terminated: 202 - 2 = 200 (no bootstrap, no carry);  t0: 201 + .5*2 - 1 + .25*200 = 251
    # env 1, steps 0-3 (o = 11..14), D truncated at step 3: it bootstraps from its final observation 314
    #   t3: 214 + .5*314 - 14 = 357;  t2: 213 + 7 - 13 + .25*357 = 296.25
    #   t1: 212 + 6.5 - 12 + .25*296.25 = 280.5625;  t0: 211 + 6 - 11 + .25*280.5625 = 276.140625
    slots = np.arange(4)
    expected = np.array([[251, 276.140625], [200, 280.5625], [252.625, 296.25], [202.5, 357]])
    np.testing.assert_allclose(rb.advantages[slots], expected, rtol=1e-6)
    np.testing.assert_allclose(rb.returns[slots], expected + rb.obs[slots, :, 0], rtol=1e-6)

    rb, _ = stream_storage("cross_episode", "zeros")
    rb.values[:] = rb.obs[..., 0]
    ppo_gpt.compute_advantages(ReadObs(), rb, args)
    # env 0, steps 4-7 (o = 5..8): B truncated at step 4 bootstraps from 305, not from C's first obs 6
    #   t7: 208 + .5*9 - 8 = 204.5;  t6: 207 + 4 - 7 + .25*204.5 = 255.125
    #   t5: 206 + 3.5 - 6 + .25*255.125 = 267.28125;  t4: 205 + .5*305 - 5 = 352.5
    slots = np.arange(4, 8) % rb.capacity
    np.testing.assert_allclose(rb.advantages[slots, 0], [352.5, 267.28125, 255.125, 204.5], rtol=1e-6)


# ---------------------------------------------------------------------------- networks


def small_args(**kw):
    base = ppo_gpt.Args(
        context_len=4, n_layer=2, n_head=2, d_model=16, d_ff=32, head_hidden=32, num_steps=16, num_minibatches=4
    )
    return replace(base, **kw)


CONDITIONINGS = [
    ("obs_only", "actions_query"),
    ("interleaved", "actions_query"),
    ("embed_concat", "actions_query"),
    ("cross_attn", "actions_query"),
    ("cross_attn", "obs_query"),
]


def test_gpt_backbone_is_td3_gpts():
    for name in ("Window", "Attention", "Block", "GPT"):
        assert code_of(getattr(ppo_gpt, name)) == code_of(getattr(td3_gpt, name)), name


class FakeVecEnv:
    single_observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    single_action_space = gym.spaces.Box(-2.0, 2.0, (2,), np.float32)


def make_agent(args, seed=0):
    torch.manual_seed(seed)
    agent = ppo_gpt.Agent(FakeVecEnv, args)
    torch.nn.init.normal_(agent.actor_mean[-1].weight, std=1.0)  # so the log-probabilities depend on the context
    return agent


@pytest.mark.parametrize("conditioning,order", CONDITIONINGS)
def test_output_at_t_ignores_the_future(conditioning, order):
    agent = make_agent(small_args(conditioning=conditioning, cross_attn_order=order)).eval()
    g = torch.Generator().manual_seed(0)
    w = ppo_gpt.Window(torch.randn(4, 4, 3, generator=g), torch.randn(4, 4, 2, generator=g), torch.randn(4, 4, generator=g))
    actions = torch.randn(4, 2, generator=g)
    for t in range(4):
        read = torch.full((4,), t)
        _, logprob, _, value = agent.get_action_and_value(w, read, actions)
        future = ppo_gpt.Window(*(x.clone() for x in w))
        future.obs[:, t + 1 :] += 5.0
        future.prev_actions[:, t + 1 :] += 5.0  # includes a_t, the action being scored, at position t + 1
        future.prev_rewards[:, t + 1 :] += 5.0
        _, logprob2, _, value2 = agent.get_action_and_value(future, read, actions)
        assert torch.allclose(logprob, logprob2, atol=1e-5) and torch.allclose(value, value2, atol=1e-5), t
        past = ppo_gpt.Window(w.obs.clone(), w.prev_actions, w.prev_rewards)
        past.obs[:, t] += 5.0
        _, logprob3, _, value3 = agent.get_action_and_value(past, read, actions)
        assert not torch.allclose(value, value3, atol=1e-4) and not torch.allclose(logprob, logprob3, atol=1e-4), t


def run_rollouts(agent, rb, args, rollouts, seed=0):
    """What the training loop does, on a random stream with random terminations and truncations: act on the
    acting window, record, step, store; GAE after each rollout. Column 0 of o_t of env e is 1000 e + t + 1."""
    rng = np.random.default_rng(seed)
    E = rb.num_envs

    def observation(t):
        o = rng.normal(size=(E, 3))
        o[:, 0] = 1000 * np.arange(E) + t + 1
        return o

    rb.observe(observation(0))
    for _ in range(rollouts):
        for _ in range(args.num_steps):
            with torch.no_grad():
                action, logprob, _, value = agent.get_action_and_value(*rb.acting_window())
            rb.record(logprob.numpy(), value.numpy())
            end = rng.random(E) < 0.15
            term = end & (rng.random(E) < 0.5)
            rb.add(action.numpy(), rng.normal(size=E), term, end & ~term, -observation(rb.t))
            rb.observe(observation(rb.t))
        ppo_gpt.compute_advantages(agent, rb, args)


@pytest.mark.parametrize(
    "slicing,masking",
    [("cross_episode", "none"), ("cross_episode", "zeros"), ("cross_episode", "first_obs"), ("within_episode", "first_obs")],
)
@pytest.mark.parametrize(
    "conditioning,order,sharing",
    [
        ("obs_only", "actions_query", "separate"),
        ("embed_concat", "actions_query", "shared"),
        ("interleaved", "actions_query", "separate"),
        ("cross_attn", "obs_query", "shared"),
    ],
)
def test_update_recomputes_the_rollouts_log_probs_and_values(slicing, masking, conditioning, order, sharing):
    """Before any step of the first epoch the ratio is exactly 1, on every trained step, the rollout's first ones too."""
    args = small_args(slicing=slicing, masking=masking, conditioning=conditioning, cross_attn_order=order, sharing=sharing)
    agent = make_agent(args)
    rb = ppo_gpt.RolloutStorage(
        args.num_steps, 2, 3, 2, context_len=args.context_len, slicing=slicing, masking=masking, device="cpu", seed=0
    )
    run_rollouts(agent, rb, args, rollouts=3)
    assert rb.terminations.any() and rb.truncations.any()
    steps, env = rb.trained_steps(args.num_steps)
    first = steps < rb.t - args.num_steps + args.context_len - 1  # windows that reach into the previous rollout
    assert first.sum() >= (2 if slicing == "within_episode" else 2 * (args.context_len - 1))
    batch = rb.gather(steps, env)
    with torch.no_grad():
        _, newlogprob, _, newvalue = agent.get_action_and_value(batch.window, batch.read_step, batch.actions)
    assert torch.allclose(newlogprob, batch.logprobs, atol=1e-5, rtol=0)
    assert torch.allclose(newvalue, batch.values, atol=1e-5, rtol=0)
    assert torch.allclose((newlogprob - batch.logprobs).exp(), torch.ones(len(steps)), atol=1e-5, rtol=0)
    # the carried context matters: without the previous rollout's steps the first windows score differently
    if slicing == "cross_episode" and masking == "none":
        cut = rb.gather(steps[first], env[first])
        keep = (
            torch.as_tensor(steps[first])[:, None] - cut.read_step[:, None] + torch.arange(args.context_len)
            >= rb.t - args.num_steps
        )
        blank = ppo_gpt.Window(*(x * keep.reshape(keep.shape + (1,) * (x.ndim - 2)) for x in cut.window))
        with torch.no_grad():
            _, cut_logprob, _, cut_value = agent.get_action_and_value(blank, cut.read_step, cut.actions)
        assert (cut_value - cut.values).abs().max() > 1e-3 and (cut_logprob - cut.logprobs).abs().max() > 1e-3
    # the update's own statistics, computed before its step
    stats = ppo_gpt.update(agent, torch.optim.Adam(agent.parameters(), lr=1e-3), batch, args)
    assert abs(stats["losses/old_approx_kl"].item()) < 1e-6 and stats["losses/clipfrac"].item() == 0.0


# ---------------------------------------------------------------------------- sharing (RQ2)


def snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def same(before, module):
    return all(torch.equal(a, b) for a, b in zip(before, module.parameters()))


@pytest.mark.parametrize("sharing", ["separate", "shared", "frozen"])
def test_sharing_gradient_flow(sharing):
    args = small_args(sharing=sharing, ent_coef=0.0)
    agent = make_agent(args)
    rb = ppo_gpt.RolloutStorage(
        args.num_steps, 2, 3, 2, context_len=args.context_len, slicing=args.slicing, masking=args.masking, device="cpu"
    )
    run_rollouts(agent, rb, args, rollouts=1)
    batch = rb.gather(*rb.trained_steps(args.num_steps))
    optimizer = torch.optim.Adam(agent.parameters(), lr=1e-3, eps=1e-5)
    n_unique = len({id(p) for p in agent.parameters()})
    assert n_unique == sum(len(g["params"]) for g in optimizer.param_groups)  # a shared backbone is optimised once
    assert (agent.critic_backbone is agent.actor_backbone) == (sharing != "separate")

    # the value loss alone (zero advantages: no policy gradient)
    before = {name: snapshot(getattr(agent, name)) for name in ("actor_backbone", "critic_backbone", "actor_mean", "critic")}
    stats = ppo_gpt.update(agent, optimizer, batch._replace(advantages=torch.zeros_like(batch.advantages)), args)
    assert not same(before["critic"], agent.critic) and same(before["actor_mean"], agent.actor_mean)
    if sharing == "frozen":  # the value head reads the backbone detached: the value loss stops at its output
        assert same(before["actor_backbone"], agent.actor_backbone) and stats["grad_norm/critic_backbone"] == 0
    else:
        assert not same(before["critic_backbone"], agent.critic_backbone) and stats["grad_norm/critic_backbone"] > 0
    if sharing == "separate":
        assert same(before["actor_backbone"], agent.actor_backbone) and stats["grad_norm/actor_backbone"] == 0
    elif sharing == "shared":
        assert not same(before["actor_backbone"], agent.actor_backbone)
        assert stats["grad_norm/actor_backbone"] == stats["grad_norm/critic_backbone"] > 0

    # the policy loss alone (no value loss)
    before = {name: snapshot(getattr(agent, name)) for name in ("actor_backbone", "critic_backbone", "actor_mean", "critic")}
    stats = ppo_gpt.update(agent, torch.optim.Adam(agent.parameters(), lr=1e-3), batch, replace(args, vf_coef=0.0))
    assert not same(before["actor_mean"], agent.actor_mean) and same(before["critic"], agent.critic)
    assert not same(before["actor_backbone"], agent.actor_backbone) and stats["grad_norm/actor_backbone"] > 0
    if sharing == "separate":
        assert same(before["critic_backbone"], agent.critic_backbone) and stats["grad_norm/critic_backbone"] == 0
    assert stats["grad_norm/critic"] == 0 and stats["grad_norm/actor"] > 0

    # a minibatch of one step (within_episode can leave so few) still gives a finite update
    one = rb.gather(*(x[:1] for x in rb.trained_steps(args.num_steps)))
    stats = ppo_gpt.update(agent, optimizer, one, args)
    assert all(math.isfinite(v.item()) for v in stats.values()), stats
    assert all(torch.isfinite(p).all() for p in agent.parameters())


# ---------------------------------------------------------------------------- normalisation and checkpoints


def with_prior(x):
    """Mean and variance of the rows of x together with RunningMeanStd's prior (mean 0, var 1, count 1e-4)."""
    n = len(x) + 1e-4
    mean = x.sum(0) / n
    return mean, (1e-4 * (1.0 + mean**2) + ((x - mean) ** 2).sum(0)) / n


def test_normalizer_is_cleanrls_with_the_final_observation_normalised_alike():
    rng = np.random.default_rng(0)
    norm = ppo_gpt.Normalizer(3, 2, gamma=0.9)
    seen, returns, seen_returns = [], np.zeros(2), []
    for t in range(50):
        obs = rng.normal(3.0, 2.0, size=(2, 3))
        done = np.array([t % 7 == 6, t % 11 == 10])
        final = np.empty(2, dtype=object)  # as infos["final_obs"]: an array where an episode ended, else None
        for e in np.flatnonzero(done):
            final[e] = rng.normal(size=3) * 50
        out, finals = norm.observations(obs, final, update=True)
        seen.append(obs)
        mean, var = with_prior(np.concatenate(seen))  # the final observations are not counted
        np.testing.assert_allclose(norm.obs_rms.mean, mean, rtol=1e-9)
        np.testing.assert_allclose(norm.obs_rms.var, var, rtol=1e-9)
        np.testing.assert_allclose(out, np.clip((obs - mean) / np.sqrt(var + 1e-8), -10, 10), rtol=1e-5)
        for e in range(2):
            if done[e]:  # the same statistics as the step's other observations, clipped to +-10
                np.testing.assert_allclose(finals[e], np.clip((final[e] - mean) / np.sqrt(var + 1e-8), -10, 10), rtol=1e-5)
                assert np.abs(finals[e]).max() == 10.0
            else:
                assert finals[e] is None
        r = rng.normal(-5.0, 1.0, size=2)
        scaled = norm.rewards(r, np.zeros(2, bool), done, update=True)
        returns = returns * 0.9 + r
        seen_returns.append(returns.copy())
        returns[done] = 0.0  # the running return restarts at every episode end
        ret_var = with_prior(np.concatenate(seen_returns))[1]
        np.testing.assert_allclose(norm.return_rms.var, ret_var, rtol=1e-9)
        np.testing.assert_allclose(scaled, np.clip(r / np.sqrt(ret_var + 1e-8), -10, 10), rtol=1e-5)
    frozen = norm.state_dict()
    norm.observations(rng.normal(size=(2, 3)) * 100)
    norm.rewards(np.array([1e3, 1e3]), np.zeros(2, bool), np.zeros(2, bool))
    assert all(torch.equal(v, norm.state_dict()[k]) for k, v in frozen.items())  # update=False: evaluation


def test_checkpoint_round_trip(tmp_path):
    args = small_args(sharing="shared", env_id="Pendulum-v1", context_len=3, num_steps=8)
    envs = gym.vector.SyncVectorEnv([ppo_gpt.make_env("Pendulum-v1", 0, 0, False, "x")])
    torch.manual_seed(0)
    agent = ppo_gpt.Agent(envs, args)
    optimizer = torch.optim.Adam(agent.parameters(), lr=1e-3, eps=1e-5)
    norm = ppo_gpt.Normalizer(3, 1, args.gamma)
    rng = np.random.default_rng(1)
    for _ in range(30):
        norm.observations(rng.normal(size=(1, 3)) * 4, update=True)
        norm.rewards(np.array([-3.0]), np.zeros(1, bool), np.zeros(1, bool), update=True)
    rb = ppo_gpt.RolloutStorage(
        args.num_steps, 1, 3, 1, context_len=args.context_len, slicing=args.slicing, masking=args.masking, device="cpu", seed=5
    )
    obs, _ = envs.reset(seed=0)
    rb.observe(norm.observations(obs)[0])
    for _ in range(args.num_steps):
        with torch.no_grad():
            action, logprob, _, value = agent.get_action_and_value(*rb.acting_window())
        rb.record(logprob.numpy(), value.numpy())
        obs, r, te, tr, infos = envs.step(action.numpy())
        obs, final = norm.observations(obs, infos.get("final_obs"), update=True)
        rb.add(action.numpy(), norm.rewards(r, te, tr, update=True), te, tr, final)
        rb.observe(obs)
    ppo_gpt.compute_advantages(agent, rb, args)
    ppo_gpt.update(agent, optimizer, rb.gather(*rb.trained_steps(args.num_steps)), args)
    path = tmp_path / "ckpt.pt"
    ppo_gpt.save_checkpoint(
        path, agent=agent, optimizer=optimizer, normalizer=norm, rb=rb, args=args, run_name="run", global_step=1234
    )

    ckpt = run_utils.load_checkpoint(path, "ppo_gpt.py", ppo_gpt.CHECKPOINT_FORMAT, ppo_gpt.Args)  # weights_only=True
    args2 = ppo_gpt.Args(**ckpt["args"])
    assert args2 == args and ckpt["global_step"] == 1234 and ckpt["run_name"] == "run"
    agent2 = ppo_gpt.Agent(envs, args2)
    agent2.load_state_dict(ckpt["agent"])
    assert agent2.critic_backbone is agent2.actor_backbone
    for (k, x), (_, y) in zip(agent.state_dict().items(), agent2.state_dict().items()):
        assert torch.equal(x, y), k
    optimizer2 = torch.optim.Adam(agent2.parameters(), lr=1e-3, eps=1e-5)
    optimizer2.load_state_dict(ckpt["optimizer"])
    norm2 = ppo_gpt.Normalizer(3, 1, args.gamma)
    norm2.load_state_dict(ckpt["normalizer"])
    for name in ("obs_rms", "return_rms"):
        a, b = getattr(norm, name), getattr(norm2, name)
        assert np.array_equal(a.mean, b.mean) and np.array_equal(a.var, b.var) and a.count == b.count == pytest.approx(38.0001)
    rb2 = ppo_gpt.RolloutStorage(
        args.num_steps, 1, 3, 1, context_len=args.context_len, slicing=args.slicing, masking=args.masking, device="cpu"
    )
    rb2.load_state_dict(ckpt["rollout"])
    assert rb2.t == rb.t and rb2.final_obs.keys() == rb.final_obs.keys()
    assert all(torch.equal(x, y) for x, y in zip(rb.acting_window()[0], rb2.acting_window()[0]))
    # the same next update (the minibatch order comes from the stored generator)
    steps, env = rb.trained_steps(args.num_steps)
    b1, b2 = rb.rng.permutation(len(steps)), rb2.rng.permutation(len(steps))
    assert np.array_equal(b1, b2)
    ppo_gpt.update(agent, optimizer, rb.gather(steps[b1[:4]], env[b1[:4]]), args)
    ppo_gpt.update(agent2, optimizer2, rb2.gather(steps[b2[:4]], env[b2[:4]]), args)
    for x, y in zip(agent.parameters(), agent2.parameters()):
        assert torch.allclose(x, y)
    # evaluation with the restored statistics is the original's; with fresh statistics it is not
    e_args = replace(args, eval_episodes=1, early_steps=3)
    eval_env = gym.vector.SyncVectorEnv(
        [ppo_gpt.make_env("Pendulum-v1", 0, 0, False, "x")], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    ret1 = ppo_gpt.evaluate(agent, norm, eval_env, e_args, "cpu", seed=7)[0]
    ret2 = ppo_gpt.evaluate(agent2, norm2, eval_env, e_args, "cpu", seed=7)[0]
    ret3 = ppo_gpt.evaluate(agent2, ppo_gpt.Normalizer(3, 1, args.gamma), eval_env, e_args, "cpu", seed=7)[0]
    assert ret1 == pytest.approx(ret2, abs=1e-3) and ret1 != pytest.approx(ret3, abs=1e-3)
    assert norm.obs_rms.count == pytest.approx(38.0001)  # evaluation does not update the statistics
    envs.close()
    eval_env.close()


def test_end_episodes_closes_the_stream_for_a_resumed_run():
    rb, _ = stream_storage("cross_episode", "zeros")
    rb.end_episodes()
    window, read_step = rb.windows(np.array([7, 7]), np.array([0, 1]), bootstrap=True)
    assert rows(window, 0) == [(7, 106, 206), (8, 107, 207), (9, 108, 208)]  # the pending obs as the final one
    assert rb.truncations[7 % rb.capacity].tolist() == [True, True]
    rb.observe(np.array([[50.0], [60.0]]))  # the resumed envs' first observations start new episodes
    window, _ = rb.acting_window()
    assert rows(window, 0) == [Z, Z, (50, 0, 0)] and rows(window, 1) == [Z, Z, (60, 0, 0)]


# ---------------------------------------------------------------------------- end to end

TINY = [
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
    "--d-model",
    "16",
    "--n-head",
    "2",
    "--d-ff",
    "32",
    "--head-hidden",
    "16",
    "--context-len",
    "4",
    "--eval-freq",
    "256",
    "--eval-episodes",
    "1",
    "--save-model",
    "--no-cuda",
]
# every conditioning once, every sharing, slicing and masking value at least once
E2E = {
    "obs_only": ["--checkpoint-freq", "256", "--conditioning", "obs_only", "--sharing", "separate", "--masking", "first_obs"],
    "interleaved": [
        "--checkpoint-freq",
        "256",
        "--conditioning",
        "interleaved",
        "--sharing",
        "shared",
        "--slicing",
        "within_episode",
    ],
    "embed_concat": [
        "--checkpoint-freq",
        "256",
        "--conditioning",
        "embed_concat",
        "--sharing",
        "separate",
        "--masking",
        "none",
    ],
    # one minibatch, one epoch: every update is computed before its step, so its ratio is exactly 1
    "cross_actions": [
        "--checkpoint-freq",
        "256",
        "--conditioning",
        "cross_attn",
        "--cross-attn-order",
        "actions_query",
        "--sharing",
        "shared",
        "--masking",
        "zeros",
        "--update-epochs",
        "1",
        "--num-minibatches",
        "1",
    ],
    # the periodic checkpoint is the one at step 384: the resume test continues it
    "cross_obs": [
        "--conditioning",
        "cross_attn",
        "--cross-attn-order",
        "obs_query",
        "--sharing",
        "separate",
        "--slicing",
        "within_episode",
        "--checkpoint-freq",
        "384",
    ],
}
EARLY = [f"eval/early_reward_{k:02d}" for k in range(14)]
PER_ITERATION = [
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
    "grad_norm/actor_backbone",
    "grad_norm/critic_backbone",
    "grad_norm/actor",
    "grad_norm/critic",
]


def run_script(flags, cwd):
    env = dict(
        os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", WANDB_MODE="offline", COLUMNS="200"
    )
    start = time.time()
    proc = subprocess.run([sys.executable, PPO_GPT, *flags], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    proc.seconds = time.time() - start
    proc.describe = f"exit {proc.returncode}\n--- stdout\n{proc.stdout[-3000:]}\n--- stderr\n{proc.stderr[-3000:]}"
    return proc


def run_dir(cwd):
    dirs = os.listdir(os.path.join(cwd, "runs"))
    assert len(dirs) == 1, dirs
    return os.path.join(cwd, "runs", dirs[0])


def scalars(directory, newest=True):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(
        (f for f in os.listdir(directory) if f.startswith("events.out.tfevents")),
        key=lambda f: os.path.getmtime(os.path.join(directory, f)),
    )
    acc = EventAccumulator(os.path.join(directory, files[-1 if newest else 0]), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    cache = {}

    def get(key):
        if key not in cache:
            cwd = tmp_path_factory.mktemp(key)
            cache[key] = (run_script(TINY + E2E[key], cwd), cwd)
        return cache[key]

    return get


@pytest.mark.parametrize("key", list(E2E))
def test_end_to_end_run(e2e, key):
    res, cwd = e2e(key)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe
    assert re.search(r"step 512/512 \| SPS \d+ \| ETA [\d.]+ min", res.stdout), res.describe
    directory = run_dir(cwd)
    assert os.path.basename(directory).startswith("Pendulum-v1__ppo_gpt__1__")
    s = scalars(directory)
    missing = [t for t in PER_ITERATION + ["charts/episodic_return", "eval/episodic_return"] + EARLY if t not in s]
    assert not missing, (missing, sorted(s))
    for tag in PER_ITERATION:  # once per iteration of 2 x 64 steps
        assert [step for step, _ in s[tag]] == [128, 256, 384, 512], (tag, s[tag])
        assert all(math.isfinite(v) for _, v in s[tag]), (tag, s[tag])
    for tag in (
        "losses/value_loss",
        "charts/SPS",
        "charts/update_time",
        "grad_norm/actor_backbone",
        "grad_norm/critic_backbone",
        "grad_norm/actor",
        "grad_norm/critic",
    ):
        assert all(v > 0 for _, v in s[tag]), (tag, s[tag])
    assert [v for _, v in s["charts/learning_rate"]] == pytest.approx([3e-4, 2.25e-4, 1.5e-4, 0.75e-4])  # annealed
    shared = "shared" in E2E[key]
    assert all((a == b) == shared for (_, a), (_, b) in zip(s["grad_norm/actor_backbone"], s["grad_norm/critic_backbone"]))
    if key == "cross_actions":  # the rollout's own log-probabilities
        assert all(abs(v) < 1e-6 for _, v in s["losses/old_approx_kl"]) and all(v == 0 for _, v in s["losses/clipfrac"])
    # raw returns: both envs end their first 200-step episode at global step 400
    assert [step for step, _ in s["charts/episodic_return"]] == [400, 400]
    assert all(-3300 < v <= 0 for _, v in s["charts/episodic_return"] + s["eval/episodic_return"])
    for tag in ["eval/episodic_return"] + EARLY:
        assert [step for step, _ in s[tag]] == [256, 512], tag
    assert all(-16.5 < v <= 0 for tag in EARLY for _, v in s[tag])
    # checkpoints: every network, the optimiser, the normaliser, the rollout storage
    model = os.path.join(directory, "ppo_gpt.cleanrl_model")
    assert f"model saved to runs/{os.path.basename(directory)}/ppo_gpt.cleanrl_model" in res.stdout
    for path in (model, os.path.join(directory, "checkpoint.pt")):
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        assert {"args", "run_name", "agent", "optimizer", "normalizer", "rollout", "torch_rng", "global_step"} <= set(ckpt)
    ckpt = torch.load(model, map_location="cpu", weights_only=True)
    assert ckpt["global_step"] == 512 and ckpt["rollout"]["t"] == 256
    assert float(ckpt["normalizer"]["obs_count"]) == pytest.approx(2 + 512 + 1e-4)  # the reset obs + one per env step
    assert float(ckpt["normalizer"]["return_count"]) == pytest.approx(512 + 1e-4)
    if key == "cross_obs":
        assert torch.load(os.path.join(directory, "checkpoint.pt"), weights_only=True)["global_step"] == 384


def test_resume_continues_the_run(e2e, tmp_path):
    first, cwd = e2e("cross_obs")
    assert first.returncode == 0, first.describe
    shutil.copytree(os.path.join(cwd, "runs"), tmp_path / "runs")
    directory = run_dir(tmp_path)
    checkpoint = os.path.join("runs", os.path.basename(directory), "checkpoint.pt")
    restored = torch.load(tmp_path / checkpoint, weights_only=True)
    time.sleep(1.0)  # a new event file name
    res = run_script(["--resume", checkpoint], tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe
    assert re.search(r"resumed \S+ at step 384\b", res.stdout), res.describe
    assert os.listdir(tmp_path / "runs") == [os.path.basename(directory)]
    s = scalars(directory)
    assert [step for step, _ in s["losses/value_loss"]] == [512] and [step for step, _ in s["eval/episodic_return"]] == [512]
    assert [v for _, v in s["charts/learning_rate"]] == pytest.approx([0.75e-4])  # the annealing goes on
    ckpt = torch.load(os.path.join(directory, "ppo_gpt.cleanrl_model"), weights_only=True)
    assert ckpt["global_step"] == 512 and ckpt["args"]["slicing"] == "within_episode"
    assert ckpt["rollout"]["t"] == 256
    # the normaliser goes on from the checkpoint's statistics (plus the resumed envs' reset observations)
    assert float(ckpt["normalizer"]["obs_count"]) == pytest.approx(float(restored["normalizer"]["obs_count"]) + 2 + 128)
    # the stored stream ends its episode at the resume: the step before it is truncated
    last = (192 - 1) % (64 + 4)
    assert not bool(restored["rollout"]["truncations"][last].any())
    assert bool(ckpt["rollout"]["truncations"][last].all())


def test_eval_checkpoint_uses_the_saved_normaliser(e2e, tmp_path):
    trained, cwd = e2e("embed_concat")
    assert trained.returncode == 0, trained.describe
    model = os.path.join(run_dir(cwd), "ppo_gpt.cleanrl_model")
    res = run_script(["--eval-checkpoint", model, "--eval-episodes", "1", "--no-cuda"], tmp_path)
    assert res.returncode == 0, res.describe
    lines = [line for line in res.stdout.splitlines() if "eval/episodic_return" in line]
    assert len(lines) == 1 and "over 1 episodes" in lines[0] and "length 200.0" in lines[0], res.describe
    value = float(re.search(r"eval/episodic_return (-?[\d.]+)", lines[0]).group(1))
    # the same episode as the run's final evaluation: same weights, same frozen statistics, same env seed
    assert value == pytest.approx(scalars(run_dir(cwd))["eval/episodic_return"][-1][1], abs=0.02)
    assert not os.path.exists(tmp_path / "runs")


@pytest.mark.parametrize(
    "flags, names",
    [
        (["--slicing", "every_token"], ["every_token", "PPO"]),
        (["--env-id", "CartPole-v1"], ["CartPole-v1", "continuous"]),
    ],
    ids=["every_token", "discrete_actions"],
)
def test_bad_flags_fail_fast_with_one_line(tmp_path, flags, names):
    res = run_script(flags + ["--no-cuda"], tmp_path)
    assert res.returncode != 0 and "Traceback" not in res.stderr, res.describe
    errors = [line for line in res.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1, res.describe
    assert all(name in errors[0] for name in names), errors[0]
    assert not os.path.exists(tmp_path / "runs") and res.seconds < 60


@pytest.mark.parametrize(
    "changes, names",
    [
        ({"dropout": 0.1}, ["--dropout"]),
        ({"total_timesteps": 100}, ["--total-timesteps", "2048"]),
        ({"n_head": 3}, ["--n-head", "--d-model"]),
        ({"num_minibatches": 0}, ["--num-minibatches"]),
        ({"context_len": 0}, ["--context-len"]),
    ],
    ids=["dropout", "less_than_a_rollout", "heads_do_not_divide", "no_minibatch", "context_len_0"],
)
def test_check_args_names_the_flag(changes, names):
    with pytest.raises(ValueError) as error:
        ppo_gpt.check_args(replace(ppo_gpt.Args(), **changes))
    assert all(name in str(error.value) for name in names) and "\n" not in str(error.value)


# every PPO agent: the backbone's width flags, for a run of seconds
FROZEN_SIZES = {
    "ppo_gpt.py": ["--d-model", "16", "--n-head", "2", "--d-ff", "32", "--context-len", "4"],
    "baselines/ppo_gtrxl.py": ["--d-model", "16", "--n-head", "2", "--d-ff", "32", "--context-len", "4", "--mem-len", "3"],
    "baselines/ppo_gru.py": ["--gru-hidden", "16", "--bptt-len", "16"],
}


@pytest.mark.parametrize("script", list(FROZEN_SIZES))
def test_frozen_sharing_trains_the_backbone_by_the_policy_loss_alone(script, tmp_path):
    """--sharing frozen in a real run of each PPO agent: one backbone under both names, trained (the joint loss's
    gradient reaches it through the policy term; test_sharing_gradient_flow shows the value term stops at its output)."""
    flags = ["--env-id", "Pendulum-v1", "--total-timesteps", "256", "--num-envs", "2", "--num-steps", "64",
             "--num-minibatches", "2", "--update-epochs", "1", "--head-hidden", "16", "--eval-freq", "0",
             "--eval-episodes", "1", "--no-cuda", "--sharing", "frozen", *FROZEN_SIZES[script]]  # fmt: skip
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", WANDB_MODE="offline")
    proc = subprocess.run([sys.executable, os.path.join(REPO_ROOT, script), *flags], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    logged = scalars(run_dir(tmp_path))
    assert len(logged["grad_norm/critic_backbone"]) == 2  # one per iteration
    assert logged["grad_norm/critic_backbone"] == logged["grad_norm/actor_backbone"]  # one module
    assert all(v > 0 for _, v in logged["grad_norm/actor_backbone"] + logged["grad_norm/critic"])
