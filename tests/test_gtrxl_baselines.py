"""Tests of baselines/td3_gtrxl.py and baselines/ppo_gtrxl.py: the GTrXL backbone (causality, the memory and its
stop-gradient, the gates' near-identity start, relative positions), the memory's episode masking and reset, the
acting state equal to the training state (TD3) and to the update's (PPO, ratio 1), end-to-end runs on Pendulum-v1
with resume and eval-checkpoint, and the code identity (docstrings and comments aside) of everything the baselines
share with their GPT siblings."""

import ast
import copy
import importlib.util
import inspect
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
import tyro  # noqa: E402

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TD3_GTRXL = os.path.join(REPO_ROOT, "baselines", "td3_gtrxl.py")
PPO_GTRXL = os.path.join(REPO_ROOT, "baselines", "ppo_gtrxl.py")

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def load_script(name, path):
    """A script imported by its path (baselines/ is not a package); module level holds only definitions."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # inspect.getsource finds classes through sys.modules
    spec.loader.exec_module(module)
    return module


td3_gtrxl = load_script("td3_gtrxl", TD3_GTRXL)
ppo_gtrxl = load_script("ppo_gtrxl", PPO_GTRXL)
sys.path.insert(0, REPO_ROOT)
import ppo_gpt  # noqa: E402  (the GPT siblings, to compare the shared code)
import td3_gpt  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from family import changed_lines, code_of  # noqa: E402  (the shared code is compared by code: docstrings aside)


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Tiny networks: on a CPU shared with other work, more threads only wait on each other."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


C, MEM = 3, 2  # current segment and memory of the small networks: a window of 5 steps
FRAME = C + MEM


def small_args(module=td3_gtrxl, **kw):
    base = module.Args(context_len=C, mem_len=MEM, n_layer=2, n_head=2, d_model=16, d_ff=32, head_hidden=32)
    return replace(base, **kw)


def random_window(B=4, W=FRAME, obs_dim=3, act_dim=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return td3_gtrxl.Window(
        torch.randn(B, W, obs_dim, generator=g), torch.randn(B, W, act_dim, generator=g), torch.randn(B, W, generator=g)
    )


def perturbed(window, positions, delta=5.0):
    w = td3_gtrxl.Window(*(x.clone() for x in window))
    for x in w:
        x[:, positions] += delta
    return w


def reads(p, B=4):
    return torch.full((B,), p, dtype=torch.long)


# ---------------------------------------------------------------------------- the network


def test_the_two_agents_have_one_gtrxl():
    for name in NETWORK:
        assert code_of(getattr(ppo_gtrxl, name)) == code_of(getattr(td3_gtrxl, name)), name


def test_sizes_are_the_gpt_siblings():
    for gtrxl, gpt in ((td3_gtrxl, td3_gpt), (ppo_gtrxl, ppo_gpt)):
        a, b = gtrxl.Args(), gpt.Args()
        assert (a.n_layer, a.n_head, a.d_model, a.d_ff, a.head_hidden, a.context_len) == (
            b.n_layer,
            b.n_head,
            b.d_model,
            b.d_ff,
            b.head_hidden,
            b.context_len,
        )
        assert a.mem_len == a.context_len == 10
    assert td3_gtrxl.Args().d_ff == 256 and ppo_gtrxl.Args().d_ff == 128


@pytest.mark.parametrize("conditioning", ["obs_only", "embed_concat"])
def test_output_at_t_sees_its_segment_and_memory_and_nothing_after_t(conditioning):
    torch.manual_seed(0)
    gtrxl = td3_gtrxl.GTrXL(3, 2, small_args(conditioning=conditioning)).eval()
    W = FRAME + 2  # a longer window than the frame, so that positions before a read's memory exist
    w = random_window(W=W)
    full = gtrxl(w)
    assert full.shape == (4, W, 16)
    for t in range(W):
        h = gtrxl(w, reads(t))
        assert h.shape == (4, 1, 16)
        assert torch.allclose(h[:, 0], full[:, t], atol=1e-5), t  # the read-only final block is exact
        if t + 1 < W:  # the future, a_t (at position t + 1) included
            assert torch.allclose(gtrxl(perturbed(w, slice(t + 1, None)), reads(t)), h, atol=1e-5), t
            assert torch.allclose(gtrxl(perturbed(w, slice(t + 1, None)))[:, t], full[:, t], atol=1e-5), t
        assert not torch.allclose(gtrxl(perturbed(w, [t]), reads(t)), h, atol=1e-4), t
        for k in range(max(0, t - FRAME + 1), t - C + 1):  # the memory is used
            assert not torch.allclose(gtrxl(perturbed(w, [k]), reads(t)), h, atol=1e-4), (t, k)
        if t - FRAME >= 0:  # nothing before the memory is
            assert torch.allclose(gtrxl(perturbed(w, slice(0, t - FRAME + 1)), reads(t)), h, atol=1e-5), t


def test_the_memory_gets_no_gradient():
    """Stop-gradient: the memory's steps shape h, but no gradient flows through them, neither to their inputs nor
    to the parameters that computed their hidden states (the gradients of h are those of the segment over a
    memory of constants, computed here by hand from the blocks)."""
    torch.manual_seed(0)
    gtrxl = td3_gtrxl.GTrXL(3, 2, small_args(conditioning="embed_concat", n_layer=3))
    w = random_window()
    for x in w:
        x.requires_grad_(True)
    h = gtrxl(w, reads(FRAME - 1))
    probe = torch.randn(h.shape, generator=torch.Generator().manual_seed(1))  # (the sum of a LayerNorm'd h is flat)
    grads = torch.autograd.grad((h * probe).sum(), list(gtrxl.parameters()) + list(w), allow_unused=True)
    for x, grad in zip(w, grads[-3:]):
        grad = grad.abs().reshape(4, FRAME, -1).sum(dim=(0, 2))
        assert torch.all(grad[:MEM] == 0) and torch.all(grad[MEM:] > 0), grad
    x = torch.cat([gtrxl.obs_embed(w.obs), gtrxl.act_embed(w.prev_actions), gtrxl.rew_embed(w.prev_rewards[..., None])], -1)
    valid = torch.ones(4, FRAME, dtype=torch.bool)
    memory = [x[:, :MEM].detach()]
    for block in gtrxl.blocks[:-1]:
        memory.append(block(memory[-1], None, valid[:, :MEM]).detach())
    segment = x[:, MEM:]
    for i, block in enumerate(gtrxl.blocks):
        segment = block(segment, memory[i], valid, last_only=i == 2)
    reference = gtrxl.ln_f(segment)
    assert torch.allclose(reference, h, atol=1e-6)
    expected = torch.autograd.grad((reference * probe).sum(), list(gtrxl.parameters()), allow_unused=True)
    for name, got, want in zip([n for n, _ in gtrxl.named_parameters()], grads, expected):
        assert (got is None) == (want is None) and (got is None or torch.allclose(got, want, rtol=1e-4, atol=1e-5)), name
        assert got is None or name.startswith("ln_f") or got.abs().max() > 1e-4, name  # a gradient to compare


def test_the_gates_start_close_to_the_identity():
    """b_g = 2: z is about sigmoid(-2) ~ 0.12 at initialisation, so each gated output stays near the residual x."""
    torch.manual_seed(0)
    args = replace(td3_gtrxl.Args(), n_layer=3, conditioning="embed_concat")  # the paper's widths, three blocks
    gtrxl = td3_gtrxl.GTrXL(17, 6, args)
    gates = [m for m in gtrxl.modules() if isinstance(m, td3_gtrxl.GRUGate)]
    assert len(gates) == 6 and all(torch.equal(g.gate_bias, torch.full((128,), 2.0)) for g in gates)
    assert all(g.gate_bias.requires_grad for g in gates)  # b_g is learned
    g = torch.Generator().manual_seed(1)
    w = td3_gtrxl.Window(
        torch.randn(16, 20, 17, generator=g), torch.rand(16, 20, 6, generator=g) * 2 - 1, torch.randn(16, 20, generator=g)
    )

    def gate_statistics(bias):
        """Mean z and mean |out - x| / mean |x| of every gate call (the memory's and the segment's)."""
        records, sublayer_inputs = [], []
        handles = [gate.register_forward_hook(lambda mod, inputs, out: records.append((mod, *inputs, out))) for gate in gates]
        for block in gtrxl.blocks:  # identity-map reordering: each sublayer sees a LayerNorm'd input
            for sublayer in (block.attn, block.mlp):
                handles.append(sublayer.register_forward_hook(lambda mod, inputs, out: sublayer_inputs.append(inputs)))
        for gate in gates:
            gate.gate_bias.data.fill_(bias)
        with torch.no_grad():
            gtrxl(w)
        for handle in handles:
            handle.remove()
        zs, ratios = [], []
        for inputs in sublayer_inputs:
            for t in inputs[:2] if len(inputs) == 3 else inputs:  # attention: the query and the keys' tokens
                assert torch.allclose(t.mean(-1), torch.zeros(()), atol=1e-5)
                assert torch.allclose(t.var(-1, unbiased=False), torch.ones(()), atol=1e-2)
        for gate, x, y, out in records:  # the paper's gate, written out, on a ReLU'd sublayer output y
            assert (y >= 0).all() and (y == 0).any()
            wr, wz, wg = gate.w(y).chunk(3, dim=-1)
            ur, uz = gate.u(x).chunk(2, dim=-1)
            r, z = torch.sigmoid(wr + ur), torch.sigmoid(wz + uz - gate.gate_bias)
            assert torch.allclose(out, (1 - z) * x + z * torch.tanh(wg + gate.u_g(r * x)), atol=1e-6)
            zs.append(z.mean().item())
            ratios.append(((out - x).abs().mean() / x.abs().mean()).item())
        assert len(records) == 6 + 4  # the segment's three blocks, the memory's first two
        return zs, ratios

    zs, ratios = gate_statistics(2.0)
    assert all(abs(z - 1 / (1 + math.exp(2.0))) < 0.02 for z in zs), zs
    assert all(r < 0.2 for r in ratios), ratios
    zs, ratios = gate_statistics(0.0)  # without the bias the gates start half open, far from the identity
    assert all(abs(z - 0.5) < 0.03 for z in zs) and all(r > 0.4 for r in ratios), (zs, ratios)


def test_closed_gates_make_each_block_the_identity():
    """The gates replace both residuals: with z = 0 a block passes its input through, so h is the read token's
    embedding (after the final LayerNorm), whatever the attention and the feed-forward compute."""
    torch.manual_seed(0)
    gtrxl = td3_gtrxl.GTrXL(3, 2, small_args()).eval()
    for module in gtrxl.modules():
        if isinstance(module, td3_gtrxl.GRUGate):
            module.gate_bias.data.fill_(1e4)
    w = random_window()
    assert torch.allclose(gtrxl(w), gtrxl.ln_f(gtrxl.obs_embed(w.obs)), atol=1e-5)


def test_relative_attention_is_translation_equivariant():
    """Scores depend on the distance i - j only: tokens added before the context (absent, so masked) change nothing,
    and the model's h of a step is the same wherever its frame sits in a window."""
    torch.manual_seed(0)
    attn = td3_gtrxl.RelativeAttention(16, 2, 0.0)
    context = torch.randn(3, 6, 16)
    valid = torch.ones(3, 6, dtype=torch.bool)
    y = attn(context[:, -4:], context, valid)
    longer = torch.cat([torch.randn(3, 5, 16), context], dim=1)
    shifted = attn(longer[:, -4:], longer, torch.cat([torch.zeros(3, 5, dtype=torch.bool), valid], dim=1))
    assert torch.allclose(y, shifted, atol=1e-5)
    assert not torch.allclose(attn(longer[:, -4:], longer, torch.ones(3, 11, dtype=torch.bool)), y, atol=1e-4)
    # positions count: the last token's keys in another order give another output; without R's keys and v they do not
    order = [1, 0, 3, 2, 4, 5]
    last = attn(context[:, -1:], context, valid)
    assert not torch.allclose(attn(context[:, -1:], context[:, order], valid), last, atol=1e-4)
    with torch.no_grad():  # the learned biases u (content) and v (position) enter the scores
        for bias in (attn.u, attn.v):
            bias.normal_()
            assert not torch.allclose(attn(context[:, -1:], context, valid), last, atol=1e-4)
            bias.zero_()
        attn.pos_key.weight.zero_()
    assert torch.allclose(attn(context[:, -1:], context[:, order], valid), attn(context[:, -1:], context, valid), atol=1e-5)
    gtrxl = td3_gtrxl.GTrXL(3, 2, small_args(conditioning="embed_concat")).eval()
    w = random_window(W=FRAME + 3)
    for s in range(4):
        frame = td3_gtrxl.Window(*(x[:, s : s + FRAME] for x in w))
        assert torch.allclose(gtrxl(w, reads(FRAME - 1 + s)), gtrxl(frame, reads(FRAME - 1)), atol=1e-5), s


def test_positions_before_the_window_are_absent():
    """A step read near its window's start (a within-episode window, a stream's first steps) has a frame partly
    before the window: those positions are not there, so h is that of a network whose frame is the existing steps."""
    torch.manual_seed(0)
    full = td3_gtrxl.GTrXL(3, 2, small_args(conditioning="embed_concat")).eval()
    w = random_window()
    for p in range(FRAME - 1):
        short = td3_gtrxl.GTrXL(3, 2, small_args(conditioning="embed_concat", context_len=p + 1, mem_len=0)).eval()
        short.load_state_dict(full.state_dict())  # the same weights: C and the memory length are no parameters
        assert torch.allclose(full(w, reads(p)), short(w, reads(p)), atol=1e-5), p


def test_no_memory_and_a_context_of_one_step():
    w = random_window(W=1)
    gtrxl = td3_gtrxl.GTrXL(3, 2, small_args(context_len=1, mem_len=0)).eval()
    assert torch.allclose(gtrxl(w, reads(0)), gtrxl(w), atol=1e-6)
    gtrxl = td3_gtrxl.GTrXL(3, 2, small_args(context_len=1, mem_len=3)).eval()  # the memory is absent
    assert torch.allclose(gtrxl(w, reads(0)), gtrxl(w), atol=1e-6) and torch.isfinite(gtrxl(w)).all()


# ---------------------------------------------------------------------------- memory in the replay buffer


def stream(rb, steps, seed=0, earlier=None):
    """Feed rb a random stream with random episode ends; returns the acting windows seen before each step.

    Column 0 of o_t of env e is 1000 e + t + 1 (final observations: negative). earlier: (episode_len, seed2): one
    env, the first episode ends (truncated) after episode_len steps and its data come from seed2 instead.
    """
    rng = np.random.default_rng(seed)
    E, D, A = rb.num_envs, rb.obs.shape[2], rb.actions.shape[2]
    other = None if earlier is None else np.random.default_rng(earlier[1])

    def draw(shape, t):
        x = rng.normal(size=shape)
        if other is not None and t < earlier[0]:
            x = other.normal(size=shape)
        return x

    def observation(t):
        o = draw((E, D), t)
        o[:, 0] = 1000 * np.arange(E) + t + 1
        return o

    seen = []
    rb.observe(observation(0))
    for t in range(steps):
        seen.append((rb.t, *rb.acting_window()))
        if earlier is None:
            end = rng.random(E) < 0.2
            term = end & (rng.random(E) < 0.5)
            trunc = end & ~term
        else:
            term, trunc = np.zeros(E, bool), np.array([t == earlier[0] - 1])
        rb.add(draw((E, A), t), draw(E, t), term, trunc, -observation(t))
        rb.observe(observation(t + 1))
    return seen


def td3_buffer(args, capacity=400, num_envs=2, obs_dim=3):
    return td3_gtrxl.SequenceReplayBuffer(
        capacity,
        num_envs,
        obs_dim,
        2,
        context_len=args.context_len + args.mem_len,
        slicing=args.slicing,
        masking=args.masking,
        device="cpu",
    )


@pytest.mark.parametrize(
    "slicing,masking",
    [
        ("cross_episode", "none"),
        ("cross_episode", "zeros"),
        ("cross_episode", "first_obs"),
        ("within_episode", "none"),
        ("every_token", "first_obs"),
    ],
)
def test_memory_is_masked_by_episode_as_the_gpt_windows(slicing, masking):
    """Two streams that differ only in their first episode: from the second episode's first step on, the policy's
    h is the same in both, unless cross_episode keeps the earlier tokens (masking none) within the frame's reach."""
    torch.manual_seed(0)
    args = small_args(slicing=slicing, masking=masking)
    gtrxl = td3_gtrxl.GTrXL(3, 2, args).eval()
    first_len = 6
    runs = []
    for seed2 in (1, 2):
        rb = td3_buffer(args, num_envs=1)
        runs.append((rb, stream(rb, 16, earlier=(first_len, seed2))))
    for (t, w1, r1), (_, w2, r2) in zip(runs[0][1], runs[1][1]):
        if t < first_len:
            continue
        same = torch.allclose(gtrxl(w1, r1), gtrxl(w2, r2), atol=1e-6)
        reaches_back = t - FRAME + 1 < first_len
        assert same == (not (slicing == "cross_episode" and masking == "none" and reaches_back)), t
    # within the episode, the memory resets: the first step's h is that of a window of that one step
    if slicing != "cross_episode":
        rb, seen = runs[0]
        t, window, read_step = seen[first_len]
        assert int(read_step[0]) == 0
        alone = td3_gtrxl.Window(*(x[:, :1] for x in window))
        assert torch.allclose(gtrxl(window, read_step), gtrxl(alone, read_step), atol=1e-6)


def test_the_buffer_windows_are_the_gpt_windows_of_context_plus_memory():
    for slicing, masking in (("cross_episode", "first_obs"), ("within_episode", "zeros"), ("every_token", "none")):
        args = small_args(slicing=slicing, masking=masking)
        ours = td3_buffer(args)
        gpt = td3_gpt.SequenceReplayBuffer(400, 2, 3, 2, context_len=FRAME, slicing=slicing, masking=masking, device="cpu")
        for (_, w1, r1), (_, w2, r2) in zip(stream(ours, 30), stream(gpt, 30)):
            assert all(torch.equal(a, b) for a, b in zip(w1, w2)) and torch.equal(r1, r2)
            assert w1.obs.shape[1] == FRAME


def as_float64(window):
    return td3_gtrxl.Window(*(x.double() for x in window))


@pytest.mark.parametrize("slicing", ["cross_episode", "within_episode", "every_token"])
@pytest.mark.parametrize("masking", ["none", "zeros", "first_obs"])
def test_acting_state_equals_training_state(slicing, masking):
    """The h the policy acts on at step t (current segment AND memory) is the h training computes for step t.

    In float64, so that the two computations must agree to rounding (1e-10) on any machine: in float32 the order of
    a batch-of-2 and a batch-of-1 matrix product's sums differs by BLAS kernel, and through two blocks of gates that
    reached 1e-4 on one CPU."""
    torch.manual_seed(0)
    args = small_args(slicing=slicing, masking=masking, conditioning="embed_concat")
    gtrxl = td3_gtrxl.GTrXL(3, 2, args).double().eval()
    rb = td3_buffer(args)
    seen = stream(rb, 40)
    checked = 0
    for t, window, read_step in seen:
        with torch.no_grad():
            acted = gtrxl(as_float64(window), read_step)[:, 0]
        for env in range(2):
            p = int(read_step[env])
            if slicing == "every_token":  # the window starting at the acting window's first step, read at p
                batch = rb.gather(np.array([t - p]), np.array([env]))
                trained = gtrxl(as_float64(batch.window))[:, p]
            else:
                batch = rb.gather(np.array([t]), np.array([env]))
                assert int(batch.read_step[0]) == p
                trained = gtrxl(as_float64(batch.window), batch.read_step)[:, 0]
            assert torch.allclose(acted[env], trained[0], rtol=0, atol=1e-10), (t, env)
            checked += p >= C  # a step whose memory holds at least one step
    assert checked > 10


class FakeVecEnv:
    single_observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    single_action_space = gym.spaces.Box(-2.0, 2.0, (2,), np.float32)


@pytest.mark.parametrize(
    "sharing,slicing", [("separate", "cross_episode"), ("shared", "every_token"), ("frozen", "within_episode")]
)
def test_td3_updates_for_every_sharing_and_slicing(sharing, slicing):
    torch.manual_seed(0)
    args = small_args(sharing=sharing, slicing=slicing)
    agent = td3_gtrxl.ActorCritic(FakeVecEnv, args)
    target = copy.deepcopy(agent)
    q_opt = torch.optim.Adam(agent.critic_parameters(), lr=1e-3)
    a_opt = torch.optim.Adam(agent.actor_parameters(), lr=1e-3)
    rb = td3_buffer(args)
    stream(rb, 60)
    batch = rb.sample(8)
    low, high = torch.full((2,), -2.0), torch.full((2,), 2.0)
    stats = td3_gtrxl.update_critic(agent, target, q_opt, batch, args, low, high)
    stats.update(td3_gtrxl.update_actor(agent, a_opt, batch))
    assert all(torch.isfinite(v) for v in stats.values()), stats
    assert (stats["grad_norm/critic_backbone"] == 0) == (sharing == "frozen")
    assert stats["grad_norm/actor_backbone"] > 0
    assert (agent.critic_backbone is agent.actor_backbone) == (sharing != "separate")


def test_check_args_names_the_memory_flag():
    for module in (td3_gtrxl, ppo_gtrxl):
        with pytest.raises(ValueError, match="--mem-len"):
            module.check_args(replace(module.Args(), mem_len=-1))
        module.check_args(replace(module.Args(), mem_len=0))
    with pytest.raises(ValueError, match="mem_len"):
        td3_gtrxl.check_args(replace(td3_gtrxl.Args(), buffer_size=20))


def test_gpt_only_conditionings_are_rejected(capsys):
    for module in (td3_gtrxl, ppo_gtrxl):
        with pytest.raises(SystemExit) as exit_:
            tyro.cli(module.Args, args=["--conditioning", "interleaved"])
        assert exit_.value.code != 0
        err = capsys.readouterr().err
        assert "interleaved" in err and "--conditioning" in err and "embed_concat" in err


# ---------------------------------------------------------------------------- PPO: memory across rollouts


def run_rollouts(agent, rb, args, rollouts, seed=0):
    """What the training loop does, on a random stream with random terminations and truncations."""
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
        ppo_gtrxl.compute_advantages(agent, rb, args)


@pytest.mark.parametrize(
    "slicing,masking,conditioning,sharing",
    [
        ("cross_episode", "none", "obs_only", "separate"),
        ("cross_episode", "zeros", "embed_concat", "shared"),
        ("cross_episode", "first_obs", "embed_concat", "separate"),
        ("within_episode", "first_obs", "obs_only", "shared"),
    ],
)
def test_ppo_update_recomputes_the_rollouts_log_probs_and_values(slicing, masking, conditioning, sharing):
    """The memory reaches back into the previous rollout, and the first epoch's ratio is exactly 1 on every step."""
    args = small_args(
        ppo_gtrxl,
        slicing=slicing,
        masking=masking,
        conditioning=conditioning,
        sharing=sharing,
        num_steps=16,
        num_minibatches=4,
    )
    torch.manual_seed(0)
    agent = ppo_gtrxl.Agent(FakeVecEnv, args)
    torch.nn.init.normal_(agent.actor_mean[-1].weight, std=1.0)  # so the log-probabilities depend on the context
    rb = ppo_gtrxl.RolloutStorage(
        args.num_steps, 2, 3, 2, context_len=FRAME, slicing=slicing, masking=masking, device="cpu", seed=0
    )
    assert rb.capacity == args.num_steps + C + MEM
    run_rollouts(agent, rb, args, rollouts=3)
    assert rb.terminations.any() and rb.truncations.any()
    steps, env = rb.trained_steps(args.num_steps)
    rollout_start = rb.t - args.num_steps
    memory_before = steps - FRAME + 1 < rollout_start  # the frame reaches into the previous rollout
    assert memory_before.sum() >= 2
    batch = rb.gather(steps, env)
    with torch.no_grad():
        _, newlogprob, _, newvalue = agent.get_action_and_value(batch.window, batch.read_step, batch.actions)
    assert torch.allclose(newlogprob, batch.logprobs, atol=1e-5, rtol=0)
    assert torch.allclose(newvalue, batch.values, atol=1e-5, rtol=0)
    stats = ppo_gtrxl.update(agent, torch.optim.Adam(agent.parameters(), lr=1e-3), batch, args)
    assert abs(stats["losses/old_approx_kl"].item()) < 1e-5 and stats["losses/clipfrac"].item() == 0.0
    # the memory of such a step holds steps of the previous rollout, of its own episode, and they shape its value
    own_episode = rb.episode_step[steps % rb.capacity, env] >= FRAME - 1
    ks = np.flatnonzero(memory_before & own_episode & (batch.read_step.numpy() == FRAME - 1))
    assert len(ks) > 0
    window = ppo_gtrxl.Window(*(x[ks] for x in batch.window))
    with torch.no_grad():
        value = agent.get_value(window, batch.read_step[ks])
        window.obs[:, 0] += 3.0  # the first memory step, one of the previous rollout's
        assert not torch.allclose(agent.get_value(window, batch.read_step[ks]), value, atol=1e-4)


# ---------------------------------------------------------------------------- end to end


def run_script(script, flags, cwd):
    env = dict(
        os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", WANDB_MODE="offline", COLUMNS="200"
    )
    start = time.time()
    proc = subprocess.run([sys.executable, script, *flags], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    proc.seconds = time.time() - start
    proc.describe = f"exit {proc.returncode}\n--- stdout\n{proc.stdout[-3000:]}\n--- stderr\n{proc.stderr[-3000:]}"
    return proc


def run_dir(cwd):
    dirs = os.listdir(os.path.join(cwd, "runs"))
    assert len(dirs) == 1, dirs
    return os.path.join(cwd, "runs", dirs[0])


def scalars(directory):
    """{tag: [(step, value)]} of the newest event file of a run folder."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(
        (f for f in os.listdir(directory) if f.startswith("events.out.tfevents")),
        key=lambda f: os.path.getmtime(os.path.join(directory, f)),
    )
    acc = EventAccumulator(os.path.join(directory, files[-1]), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def load(path):
    return torch.load(path, map_location="cpu", weights_only=True)


SIZES = ["--d-model", "16", "--n-head", "2", "--d-ff", "32", "--context-len", "4", "--mem-len", "3", "--no-cuda"]
TD3_TINY = [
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
    "--head-hidden",
    "32",
    "--log-freq",
    "10",
    "--save-model",
    "--save-buffer",
    "--checkpoint-freq",
    "200",
    "--conditioning",
    "embed_concat",
    "--sharing",
    "frozen",
] + SIZES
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
    "--head-hidden",
    "16",
    "--save-model",
    "--checkpoint-freq",
    "384",
    "--slicing",
    "within_episode",
    "--sharing",
    "shared",
] + SIZES
EARLY = [f"eval/early_reward_{k:02d}" for k in range(14)]
TD3_TAGS = [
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
]
PPO_TAGS = [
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


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    cache = {}

    def get(key):
        if key not in cache:
            cwd = tmp_path_factory.mktemp(key)
            script, flags = {"td3": (TD3_GTRXL, TD3_TINY), "ppo": (PPO_GTRXL, PPO_TINY)}[key]
            cache[key] = (run_script(script, flags, cwd), cwd)
        return cache[key]

    return get


def test_td3_end_to_end(e2e):
    res, cwd = e2e("td3")
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe
    assert re.search(r"step 300/300 \| SPS \d+ \| ETA [\d.]+ min", res.stdout), res.describe
    directory = run_dir(cwd)
    assert os.path.basename(directory).startswith("Pendulum-v1__td3_gtrxl__1__")
    s = scalars(directory)
    missing = [t for t in TD3_TAGS + ["eval/episodic_return"] + EARLY if t not in s]
    assert not missing, (missing, sorted(s))
    for tag in TD3_TAGS[1:]:  # every --log-freq updates from step 101 on
        assert [step for step, _ in s[tag]] == list(range(110, 301, 10)), tag
        assert all(math.isfinite(v) for _, v in s[tag]), (tag, s[tag])
    assert all(v == 0.0 for _, v in s["grad_norm/critic_backbone"])  # frozen: no critic gradient in the backbone
    assert all(v > 0 for _, v in s["grad_norm/actor_backbone"] + s["losses/qf1_loss"] + s["grad_norm/critic"])
    for tag in ["eval/episodic_return"] + EARLY:
        assert [step for step, _ in s[tag]] == [150, 300], tag
    assert all(-3300 < v <= 0 for _, v in s["eval/episodic_return"])
    model = os.path.join(directory, "td3_gtrxl.cleanrl_model")
    assert f"model saved to runs/{os.path.basename(directory)}/td3_gtrxl.cleanrl_model" in res.stdout
    assert load(os.path.join(directory, "checkpoint.pt"))["global_step"] == 200
    ckpt = load(model)
    assert {"args", "agent", "target", "actor_optimizer", "q_optimizer", "global_step", "buffer"} <= set(ckpt)
    assert ckpt["global_step"] == 300 and ckpt["args"]["mem_len"] == 3 and ckpt["buffer"]["t"] == 300
    args = td3_gtrxl.Args(**ckpt["args"])
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1")])
    torch.manual_seed(0)
    agent = td3_gtrxl.ActorCritic(envs, args)
    envs.close()
    fresh = {k: v.clone() for k, v in agent.state_dict().items()}
    agent.load_state_dict(ckpt["agent"])  # strict
    assert any(not torch.equal(fresh[k], v) for k, v in agent.state_dict().items() if "gate" in k)  # trained


def test_td3_resume_and_eval_checkpoint(e2e, tmp_path):
    first, cwd = e2e("td3")
    assert first.returncode == 0, first.describe
    shutil.copytree(os.path.join(cwd, "runs"), tmp_path / "runs")
    directory = run_dir(tmp_path)
    checkpoint = os.path.join("runs", os.path.basename(directory), "checkpoint.pt")
    time.sleep(1.0)  # a new event file name
    res = run_script(TD3_GTRXL, ["--resume", checkpoint], tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe
    assert re.search(r"resumed \S+ at step 200 \(replay buffer restored\)", res.stdout), res.describe
    s = scalars(directory)
    assert [step for step, _ in s["losses/qf1_loss"]] == list(range(210, 301, 10))
    assert [step for step, _ in s["eval/episodic_return"]] == [300]
    ckpt = load(os.path.join(directory, "td3_gtrxl.cleanrl_model"))
    assert ckpt["global_step"] == 300 and ckpt["buffer"]["t"] == 300 and ckpt["args"]["sharing"] == "frozen"

    model = os.path.join(run_dir(cwd), "td3_gtrxl.cleanrl_model")
    evaluation = tmp_path / "eval"
    evaluation.mkdir()
    res = run_script(TD3_GTRXL, ["--eval-checkpoint", model, "--eval-episodes", "1", "--no-cuda"], evaluation)
    assert res.returncode == 0, res.describe
    lines = [line for line in res.stdout.splitlines() if "eval/episodic_return" in line]
    assert len(lines) == 1 and "over 1 episodes" in lines[0] and "length 200.0" in lines[0], res.describe
    value = float(re.search(r"eval/episodic_return (-?[\d.]+)", lines[0]).group(1))
    assert value == pytest.approx(scalars(run_dir(cwd))["eval/episodic_return"][-1][1], abs=0.02)  # the same episode
    assert not os.path.exists(evaluation / "runs")


def test_ppo_end_to_end(e2e):
    res, cwd = e2e("ppo")
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe
    assert re.search(r"step 512/512 \| SPS \d+ \| ETA [\d.]+ min", res.stdout), res.describe
    directory = run_dir(cwd)
    assert os.path.basename(directory).startswith("Pendulum-v1__ppo_gtrxl__1__")
    s = scalars(directory)
    missing = [t for t in PPO_TAGS + ["charts/episodic_return", "eval/episodic_return"] + EARLY if t not in s]
    assert not missing, (missing, sorted(s))
    for tag in PPO_TAGS:
        assert [step for step, _ in s[tag]] == [128, 256, 384, 512], (tag, s[tag])
        assert all(math.isfinite(v) for _, v in s[tag]), (tag, s[tag])
    assert all(a == b > 0 for (_, a), (_, b) in zip(s["grad_norm/actor_backbone"], s["grad_norm/critic_backbone"]))
    assert [step for step, _ in s["charts/episodic_return"]] == [400, 400]
    for tag in ["eval/episodic_return"] + EARLY:
        assert [step for step, _ in s[tag]] == [256, 512], tag
    model = os.path.join(directory, "ppo_gtrxl.cleanrl_model")
    for path in (model, os.path.join(directory, "checkpoint.pt")):
        ckpt = load(path)
        assert {"args", "run_name", "agent", "optimizer", "normalizer", "rollout", "torch_rng", "global_step"} <= set(ckpt)
    assert load(os.path.join(directory, "checkpoint.pt"))["global_step"] == 384
    ckpt = load(model)
    assert ckpt["global_step"] == 512 and ckpt["rollout"]["t"] == 256 and ckpt["args"]["mem_len"] == 3
    assert ckpt["rollout"]["obs"].shape[0] == 64 + 4 + 3  # the ring keeps the previous rollout's memory steps
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1")])
    ppo_gtrxl.Agent(envs, ppo_gtrxl.Args(**ckpt["args"])).load_state_dict(ckpt["agent"])  # strict
    envs.close()


def test_ppo_resume_and_eval_checkpoint(e2e, tmp_path):
    first, cwd = e2e("ppo")
    assert first.returncode == 0, first.describe
    shutil.copytree(os.path.join(cwd, "runs"), tmp_path / "runs")
    directory = run_dir(tmp_path)
    checkpoint = os.path.join("runs", os.path.basename(directory), "checkpoint.pt")
    time.sleep(1.0)  # a new event file name
    res = run_script(PPO_GTRXL, ["--resume", checkpoint], tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe
    assert re.search(r"resumed \S+ at step 384\b", res.stdout), res.describe
    s = scalars(directory)
    assert [step for step, _ in s["losses/value_loss"]] == [512] and [step for step, _ in s["eval/episodic_return"]] == [512]
    ckpt = load(os.path.join(directory, "ppo_gtrxl.cleanrl_model"))
    assert ckpt["global_step"] == 512 and ckpt["args"]["slicing"] == "within_episode"

    model = os.path.join(run_dir(cwd), "ppo_gtrxl.cleanrl_model")
    evaluation = tmp_path / "eval"
    evaluation.mkdir()
    res = run_script(PPO_GTRXL, ["--eval-checkpoint", model, "--eval-episodes", "1", "--no-cuda"], evaluation)
    assert res.returncode == 0, res.describe
    lines = [line for line in res.stdout.splitlines() if "eval/episodic_return" in line]
    assert len(lines) == 1 and "over 1 episodes" in lines[0] and "length 200.0" in lines[0], res.describe
    value = float(re.search(r"eval/episodic_return (-?[\d.]+)", lines[0]).group(1))
    assert value == pytest.approx(scalars(run_dir(cwd))["eval/episodic_return"][-1][1], abs=0.02)  # the same episode
    assert not os.path.exists(evaluation / "runs")


# ---------------------------------------------------------------------------- the GPT siblings


def main_block(module):
    source = inspect.getsource(module)
    node = [n for n in ast.parse(source).body if isinstance(n, ast.If)][-1]
    return ast.get_source_segment(source, node)


def top_level_names(module):
    """The functions and classes a script defines."""
    return {n.name for n in ast.parse(inspect.getsource(module)).body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}


NETWORK = ["relative_positions", "RelativeAttention", "GRUGate", "GatedBlock", "GTrXL"]
GPT_ONLY = re.compile(r"model_size|MODEL_SIZES")  # App. B's --model-size presets are td3_gpt.py's (and td3_mlp.py's)
ARGS_REMOVED = [  # as changed_lines gives them: ast.unparse's code, its quotes
    "    conditioning: Literal['obs_only', 'interleaved', 'embed_concat', 'cross_attn'] = 'obs_only'",
    "    cross_attn_order: Literal['actions_query', 'obs_query'] = 'actions_query'",
]
ARGS_ADDED = [
    "    mem_len: int = 10",
    "    conditioning: Literal['obs_only', 'embed_concat'] = 'obs_only'",
]
SHARED = {
    "td3": [
        "make_env",
        "check_env",
        "Window",
        "Actor",
        "QNetwork",
        "SequenceBatch",
        "SequenceReplayBuffer",
        "update_targets",
        "update_critic",
        "update_actor",
        "save_checkpoint",
    ],
    "ppo": [
        "make_env",
        "check_env",
        "Window",
        "layer_init",
        "RolloutBatch",
        "RolloutStorage",
        "RunningMeanStd",
        "Normalizer",
        "compute_advantages",
        "update",
        "save_checkpoint",
    ],
}


@pytest.mark.parametrize("algo", ["td3", "ppo"])
def test_shared_code_is_the_gpt_siblings(algo):
    """Everything but the network is the GPT sibling's: the same code, or (Args, check_args, evaluate, the training
    loop) differences that only add the memory flag (and leave out the GPT-only presets and cross_attn)."""
    gtrxl, gpt = (td3_gtrxl, td3_gpt) if algo == "td3" else (ppo_gtrxl, ppo_gpt)
    for name in SHARED[algo]:
        ours, theirs = getattr(gtrxl, name), getattr(gpt, name)
        if isinstance(ours, float):
            assert ours == theirs, name
        else:
            assert code_of(ours) == code_of(theirs), name
    agent = "ActorCritic" if algo == "td3" else "Agent"
    # no definition is left out of the comparison: the GPT sibling's are the shared ones, the GPT's and the rest
    assert top_level_names(gpt) - {"Attention", "Block", "GPT"} == top_level_names(gtrxl) - set(NETWORK)
    assert top_level_names(gpt) - {"Attention", "Block", "GPT"} == set(SHARED[algo]) | {
        agent,
        "Args",
        "check_args",
        "evaluate",
    }
    assert code_of(inspect.getsource(getattr(gtrxl, agent)).replace("GTrXL", "GPT")) == code_of(getattr(gpt, agent))
    assert not hasattr(gtrxl, "GPT") and not hasattr(gtrxl, "Block")

    removed, added = changed_lines(gpt.Args, gtrxl.Args)
    assert [line for line in removed if not GPT_ONLY.search(line)] == ARGS_REMOVED
    assert added == ARGS_ADDED
    for ours, theirs in ((gtrxl.check_args, gpt.check_args), (gtrxl.evaluate, gpt.evaluate), (gtrxl, gpt)):
        left, right = (main_block(theirs), main_block(ours)) if ours is gtrxl else (theirs, ours)
        removed, added = changed_lines(left, right)
        assert added and all("mem_len" in line for line in added), added
        assert all(GPT_ONLY.search(line) or "context_len" in line for line in removed), removed
        assert len([line for line in removed if not GPT_ONLY.search(line)]) <= len(added)
        # and the memory is the only difference: without `+ args.mem_len` (and its help text) the code is the GPT sibling's
        ours_text = ours if isinstance(ours, str) else main_block(ours) if ours is gtrxl else inspect.getsource(ours)
        removed, added = changed_lines(left, ours_text.replace(" + args.mem_len", "").replace(" + mem_len", ""))
        assert all(GPT_ONLY.search(line) for line in removed), removed
        assert all("mem_len" in line for line in added) and len(added) <= 2, added  # check_args: the --mem-len check
