"""Unit tests of td3_gpt.py: the sequence buffer's windows, causality of every conditioning, the gradient
flow of every sharing mode, acting/training context identity and the checkpoint round trip."""

import copy
import os
import sys
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import run_utils  # noqa: E402
import td3_gpt  # noqa: E402

M = 3  # context length of the hand-written windows


def stream_buffer(slicing, masking, capacity=100, dims=(1, 1), action_scale=1.0):
    """Two envs, obs_dim = act_dim = 1, steps 0..6 complete and step 7 pending.

    o(e, n) = 10 e + n + 1, a = 100 + o, r = 200 + o, the final obs of an episode ending at n is 300 + o.
    env 0: episode A = steps 0-1 (terminated at 1), B = 2-4 (truncated at 4), C = 5-7..
    env 1: episode D = steps 0-3 (truncated at 3), E = 4-7..
    dims (obs_dim, act_dim) repeats each value that many times; action_scale multiplies the actions.
    """
    obs_dim, act_dim = dims
    rb = td3_gpt.SequenceReplayBuffer(
        capacity * 2, 2, obs_dim, act_dim, context_len=M, slicing=slicing, masking=masking, device="cpu"
    )
    terminated = {(0, 1)}
    truncated = {(0, 4), (1, 3)}
    for n in range(8):
        o = np.array([[n + 1.0], [10 + n + 1.0]])
        rb.observe(np.repeat(o, obs_dim, axis=1))
        if n == 7:
            break
        term = np.array([(e, n) in terminated for e in range(2)])
        trunc = np.array([(e, n) in truncated for e in range(2)])
        actions = np.repeat(100 + o, act_dim, axis=1) * action_scale
        rb.add(actions, 200 + o[:, 0], term, trunc, np.repeat(300 + o, obs_dim, axis=1))
    return rb


def rows(window, b):
    """A window row as a list of (obs, prev_action, prev_reward) tokens."""
    return [
        (window.obs[b, k, 0].item(), window.prev_actions[b, k, 0].item(), window.prev_rewards[b, k].item())
        for k in range(window.obs.shape[1])
    ]


Z = (0, 0, 0)
# cross_episode windows (current, next) for (env, step), by masking, written out by hand
CROSS = {
    # the terminated last step of A at the start of the buffer: the next window ends at A's final obs
    (0, 1): {
        "none": ([Z, (1, 0, 0), (2, 101, 201)], [(1, 0, 0), (2, 101, 201), (302, 102, 202)]),
        "zeros": ([Z, (1, 0, 0), (2, 101, 201)], [(1, 0, 0), (2, 101, 201), (302, 102, 202)]),
        "first_obs": ([(1, 0, 0), (1, 0, 0), (2, 101, 201)], [(1, 0, 0), (2, 101, 201), (302, 102, 202)]),
    },
    # the first step of B, right after A terminated
    (0, 2): {
        "none": ([(1, 0, 0), (2, 101, 201), (3, 0, 0)], [(2, 101, 201), (3, 0, 0), (4, 103, 203)]),
        "zeros": ([Z, Z, (3, 0, 0)], [Z, (3, 0, 0), (4, 103, 203)]),
        "first_obs": ([(3, 0, 0), (3, 0, 0), (3, 0, 0)], [(3, 0, 0), (3, 0, 0), (4, 103, 203)]),
    },
    # the truncated last step of B: all of it in one episode, the next window ends at B's final obs
    (0, 4): {
        m: ([(3, 0, 0), (4, 103, 203), (5, 104, 204)], [(4, 103, 203), (5, 104, 204), (305, 105, 205)])
        for m in ("none", "zeros", "first_obs")
    },
    # the first step of C, after B was truncated
    (0, 5): {
        "none": ([(4, 103, 203), (5, 104, 204), (6, 0, 0)], [(5, 104, 204), (6, 0, 0), (7, 106, 206)]),
        "zeros": ([Z, Z, (6, 0, 0)], [Z, (6, 0, 0), (7, 106, 206)]),
        "first_obs": ([(6, 0, 0), (6, 0, 0), (6, 0, 0)], [(6, 0, 0), (6, 0, 0), (7, 106, 206)]),
    },
    # the newest complete step: its next observation is the pending one
    (0, 6): {
        "none": ([(5, 104, 204), (6, 0, 0), (7, 106, 206)], [(6, 0, 0), (7, 106, 206), (8, 107, 207)]),
        "zeros": ([Z, (6, 0, 0), (7, 106, 206)], [(6, 0, 0), (7, 106, 206), (8, 107, 207)]),
        "first_obs": ([(6, 0, 0), (6, 0, 0), (7, 106, 206)], [(6, 0, 0), (7, 106, 206), (8, 107, 207)]),
    },
    # the start of env 1's stream: nothing earlier exists
    (1, 0): {
        "none": ([Z, Z, (11, 0, 0)], [Z, (11, 0, 0), (12, 111, 211)]),
        "zeros": ([Z, Z, (11, 0, 0)], [Z, (11, 0, 0), (12, 111, 211)]),
        "first_obs": ([(11, 0, 0), (11, 0, 0), (11, 0, 0)], [(11, 0, 0), (11, 0, 0), (12, 111, 211)]),
    },
    # the first step of E, after D was truncated
    (1, 4): {
        "none": ([(13, 112, 212), (14, 113, 213), (15, 0, 0)], [(14, 113, 213), (15, 0, 0), (16, 115, 215)]),
        "zeros": ([Z, Z, (15, 0, 0)], [Z, (15, 0, 0), (16, 115, 215)]),
        "first_obs": ([(15, 0, 0), (15, 0, 0), (15, 0, 0)], [(15, 0, 0), (15, 0, 0), (16, 115, 215)]),
    },
}
# (action, reward, terminated) of the trained step
TARGETS = {
    (0, 1): (102, 202, 1),
    (0, 2): (103, 203, 0),
    (0, 4): (105, 205, 0),
    (0, 5): (106, 206, 0),
    (0, 6): (107, 207, 0),
    (1, 0): (111, 211, 0),
    (1, 4): (115, 215, 0),
}


@pytest.mark.parametrize("masking", ["none", "zeros", "first_obs"])
def test_cross_episode_windows_by_hand(masking):
    rb = stream_buffer("cross_episode", masking)
    keys = list(CROSS)
    batch = rb.gather(np.array([s for _, s in keys]), np.array([e for e, _ in keys]))
    assert batch.read_step.tolist() == [M - 1] * len(keys)
    for b, key in enumerate(keys):
        current, nxt = CROSS[key][masking]
        assert rows(batch.window, b) == current, key
        assert rows(batch.next_window, b) == nxt, key
        action, reward, terminated = TARGETS[key]
        assert batch.actions[b].tolist() == [[action]] and batch.rewards[b].tolist() == [reward], key
        assert batch.terminations[b].tolist() == [terminated] and batch.loss_mask[b].tolist() == [1.0], key


@pytest.mark.parametrize("masking", ["none", "zeros", "first_obs"])
def test_within_episode_windows_by_hand(masking):
    rb = stream_buffer("within_episode", masking)
    batch = rb.gather(np.array([4, 6]), np.array([0, 1]))
    assert rows(batch.window, 0) == [(3, 0, 0), (4, 103, 203), (5, 104, 204)]
    assert rows(batch.next_window, 0) == [(4, 103, 203), (5, 104, 204), (305, 105, 205)]
    assert rows(batch.window, 1) == [(15, 0, 0), (16, 115, 215), (17, 116, 216)]
    assert rows(batch.next_window, 1) == [(16, 115, 215), (17, 116, 216), (18, 117, 217)]
    # only steps with M - 1 earlier steps in their episode are trained: env 0 step 4, env 1 steps 2, 3, 6
    for _ in range(5):
        b = rb.sample(64)
        firsts = {(o[0], o[-1]) for o in b.window.obs[:, :, 0].tolist()}
        assert firsts <= {(3, 5), (11, 13), (12, 14), (15, 17)}
    assert len({(o[0], o[-1]) for o in rb.sample(256).window.obs[:, :, 0].tolist()}) == 4


@pytest.mark.parametrize("masking", ["none", "zeros", "first_obs"])
def test_every_token_windows_by_hand(masking):
    rb = stream_buffer("every_token", masking)
    batch = rb.gather(np.array([0, 5, 2]), np.array([0, 0, 1]))
    assert batch.read_step is None
    # env 0 from step 0: A ends (terminated) at position 1; position 2 is B's first step, no loss there
    assert rows(batch.window, 0) == [(1, 0, 0), (2, 101, 201), (3, 0, 0)]
    assert rows(batch.next_window, 0) == [(2, 101, 201), (302, 102, 202), (4, 103, 203)]
    assert batch.loss_mask[0].tolist() == [1, 1, 0]
    assert batch.actions[0, :, 0].tolist() == [101, 102, 0] and batch.terminations[0].tolist() == [0, 1, 0]
    # env 0 from step 5: step 7 is pending (not complete), the next window runs past the stored stream
    assert rows(batch.window, 1) == [(6, 0, 0), (7, 106, 206), (8, 107, 207)]
    assert rows(batch.next_window, 1) == [(7, 106, 206), (8, 107, 207), Z]
    assert batch.loss_mask[1].tolist() == [1, 1, 0]
    # env 1 from step 2: D is truncated at position 1, so it bootstraps from D's final obs
    assert rows(batch.window, 2) == [(13, 112, 212), (14, 113, 213), (15, 0, 0)]
    assert rows(batch.next_window, 2) == [(14, 113, 213), (314, 114, 214), (16, 115, 215)]
    assert batch.loss_mask[2].tolist() == [1, 1, 0] and batch.terminations[2].tolist() == [0, 0, 0]
    assert batch.rewards[2].tolist() == [213, 214, 0]  # no-loss positions hold zeros


def random_stream(rb, steps, seed=0):
    """Feed a random stream with random episode ends; returns the acting windows seen before each step.

    Column 0 of an observation names it: 1000 env + t + 1 for step t (final observations: negative).
    """
    rng = np.random.default_rng(seed)
    E, D = rb.num_envs, rb.obs.shape[2]
    name = 1000 * np.arange(E)

    def observation(t):
        o = rng.normal(size=(E, D))
        o[:, 0] = name + t + 1
        return o

    seen = []
    rb.observe(observation(0))
    for t in range(steps):
        window, read_step = rb.acting_window()
        seen.append((rb.t, window, read_step))
        actions = rng.normal(size=(E, rb.actions.shape[2]))
        end = rng.random(E) < 0.25
        term = end & (rng.random(E) < 0.5)
        rb.add(actions, rng.normal(size=E), term, end & ~term, -observation(t))
        rb.observe(observation(t + 1))
    return seen


@pytest.mark.parametrize("slicing", ["within_episode", "cross_episode", "every_token"])
@pytest.mark.parametrize("masking", ["none", "zeros", "first_obs"])
def test_acting_context_equals_training_window(slicing, masking):
    """The policy's context at step t is the buffer's window for that step (up to the read position)."""
    context_len = 4
    rb = td3_gpt.SequenceReplayBuffer(1000, 2, 3, 2, context_len=context_len, slicing=slicing, masking=masking, device="cpu")
    seen = random_stream(rb, 60)
    for t, window, read_step in seen[:-1]:
        for env in range(2):
            p = int(read_step[env])
            first = t - p
            if slicing == "every_token":  # the window starting at the acting window's first step, read at p
                batch = rb.gather(np.array([first]), np.array([env]))
            else:
                batch = rb.gather(np.array([t]), np.array([env]))
                assert int(batch.read_step[0]) == p
            if slicing == "cross_episode":
                assert p == context_len - 1
            else:
                assert first == t - min(rb.episode_step[t % rb.capacity, env], context_len - 1)
            for field in ("obs", "prev_actions", "prev_rewards"):
                acted = getattr(window, field)[env, : p + 1]
                trained = getattr(batch.window, field)[0, : p + 1]
                assert torch.equal(acted, trained), (t, env, field)


def test_ring_wraparound_gives_the_windows_of_an_unbounded_buffer():
    for slicing in ("cross_episode", "every_token", "within_episode"):
        small = td3_gpt.SequenceReplayBuffer(2 * 12, 2, 3, 2, context_len=4, slicing=slicing, masking="none", device="cpu")
        big = td3_gpt.SequenceReplayBuffer(2 * 1000, 2, 3, 2, context_len=4, slicing=slicing, masking="none", device="cpu")
        random_stream(small, 50, seed=3)
        random_stream(big, 50, seed=3)
        assert small.oldest() == 50 - 12 + 1
        assert len(small.final_obs) <= 2 * 12  # final observations leave with their steps
        lo = small.oldest() + (0 if slicing == "every_token" else 3)
        for t in range(lo, small.t):
            for e in range(2):
                ref, got = big.gather(np.array([t]), np.array([e])), small.gather(np.array([t]), np.array([e]))
                for a, c in zip(ref, got):
                    if isinstance(a, tuple):
                        assert all(torch.equal(x, y) for x, y in zip(a, c)), (slicing, t, e)
                    elif a is not None:
                        assert torch.equal(a, c), (slicing, t, e)
        for _ in range(10):  # sampling never reaches overwritten steps
            batch = small.sample(64)
            anchor = batch.window.obs[:, 0 if slicing == "every_token" else -1, 0]
            steps = anchor % 1000 - 1
            assert steps.min() >= lo and steps.max() <= small.t - 1, slicing


def test_buffer_stores_each_observation_once():
    rb = td3_gpt.SequenceReplayBuffer(
        10_000, 1, 17, 6, context_len=10, slicing="cross_episode", masking="first_obs", device="cpu"
    )
    random_stream(rb, 200)
    # obs + action + reward + 2 flags + episode step + final-observation row, plus the final observations of ended
    # episodes
    row = 17 * 4 + 6 * 4 + 4 + 2 + 4 + 4
    ended = int((rb.terminations | rb.truncations)[: rb.t].sum())  # each ended episode's final observation, once
    assert ended > 20 and rb.bytes_per_transition() == pytest.approx(row + ended * 17 * 4 / 200)
    assert len(rb.final_obs) <= 2 * ended  # the store of final observations grows by doubling
    assert rb.bytes_per_transition() < 2 * 17 * 4  # less than CleanRL's obs + next_obs alone


# ---------------------------------------------------------------------------- networks


@pytest.mark.parametrize("steps", [30, 130])  # the ring not yet full; wrapped around (capacity 50 per env)
def test_buffer_state_dict_holds_the_written_slots_and_restores_the_same_buffer(steps):
    def buffer():
        return td3_gpt.SequenceReplayBuffer(
            2 * 50, 2, 3, 2, context_len=4, slicing="cross_episode", masking="zeros", device="cpu"
        )

    rb = buffer()
    random_stream(rb, steps, seed=5)
    state = rb.state_dict()
    written = min(steps + 1, 50)  # steps 0..t-1 and the pending step t, until the ring wraps
    for name in ("obs", "actions", "rewards", "terminations", "truncations", "episode_step"):
        assert state[name].shape[0] == written, name
    restored = buffer()
    restored.load_state_dict(state)
    assert_same_buffer(restored, rb)
    a, b = rb.sample(32), restored.sample(32)  # the same draws from the restored generator, the same windows
    flat = lambda batch: [x for f in batch for x in (f if isinstance(f, tuple) else [f]) if x is not None]  # noqa: E731
    assert len(flat(a)) > 6 and all(torch.equal(x, y) for x, y in zip(flat(a), flat(b)))
    # a checkpoint that holds the whole capacity (written before this layout) restores the same buffer too
    full = {k: getattr(rb, k).clone() if k in ("obs", "actions", "rewards") else v for k, v in state.items()}
    old = buffer()
    old.load_state_dict(full)
    assert torch.equal(old.obs, rb.obs) and torch.equal(old.episode_step, rb.episode_step)


def assert_same_buffer(a, b):
    """The same stream, the same final observations at the same (slot, env), the same sampling state."""
    for name in ("obs", "actions", "rewards", "terminations", "truncations", "episode_step"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.host_episode_step, b.host_episode_step)
    assert np.array_equal(a.pending_episode_step, b.pending_episode_step) and a.t == b.t
    assert torch.equal(a.final_row >= 0, b.final_row >= 0)
    held = a.final_row >= 0
    assert torch.equal(a.final_obs[a.final_row[held]], b.final_obs[b.final_row[held]])
    assert a.rng.bit_generator.state == b.rng.bit_generator.state


def small_args(**kw):
    base = td3_gpt.Args(context_len=5, n_layer=2, n_head=2, d_model=16, d_ff=32, head_hidden=32, batch_size=8)
    return replace(base, **kw)


CONDITIONINGS = [
    ("obs_only", "actions_query"),
    ("interleaved", "actions_query"),
    ("embed_concat", "actions_query"),
    ("cross_attn", "actions_query"),
    ("cross_attn", "obs_query"),
]


def random_window(B=4, M=5, obs_dim=3, act_dim=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return td3_gpt.Window(
        torch.randn(B, M, obs_dim, generator=g), torch.randn(B, M, act_dim, generator=g), torch.randn(B, M, generator=g)
    )


@pytest.mark.parametrize("conditioning,order", CONDITIONINGS)
def test_output_at_t_ignores_the_future(conditioning, order):
    torch.manual_seed(0)
    gpt = td3_gpt.GPT(3, 2, small_args(conditioning=conditioning, cross_attn_order=order)).eval()
    w = random_window()
    full = gpt(w)
    assert full.shape == (4, 5, 16)
    for t in range(5):
        read = torch.full((4,), t)
        assert torch.allclose(gpt(w, read)[:, 0], full[:, t], atol=1e-5)  # the read-only final block is exact
        future = td3_gpt.Window(*(x.clone() for x in w))
        future.obs[:, t + 1 :] += 5.0
        future.prev_actions[:, t + 1 :] += 5.0  # includes a_t, the current action, at position t + 1
        future.prev_rewards[:, t + 1 :] += 5.0
        assert torch.allclose(gpt(future, read)[:, 0], full[:, t], atol=1e-5), t
        assert torch.allclose(gpt(future)[:, t], full[:, t], atol=1e-5), t
        past = td3_gpt.Window(w.obs.clone(), w.prev_actions, w.prev_rewards)
        past.obs[:, t] += 5.0
        assert not torch.allclose(gpt(past, read)[:, 0], full[:, t], atol=1e-4), t


@pytest.mark.parametrize("conditioning,order", CONDITIONINGS)
def test_token_layout(conditioning, order):
    """Which inputs reach h: the token layouts of docs/DESIGN.md."""
    torch.manual_seed(0)
    gpt = td3_gpt.GPT(3, 2, small_args(conditioning=conditioning, cross_attn_order=order)).eval()
    w = random_window()
    h = gpt(w)

    def changed(field, pos):
        other = td3_gpt.Window(*(x.clone() for x in w))
        getattr(other, field)[:, pos] += 3.0
        return not torch.allclose(gpt(other)[:, -1], h[:, -1], atol=1e-5)

    assert changed("obs", 0) and changed("obs", 4)
    uses_actions = conditioning != "obs_only"
    assert changed("prev_actions", 4) == uses_actions
    # interleaved starts at o_{t-M+1}: a_{t-M} (the first step's previous action) is not a token
    assert changed("prev_actions", 0) == (uses_actions and conditioning != "interleaved")
    assert changed("prev_rewards", 2) == (conditioning == "embed_concat")
    if conditioning == "interleaved":
        assert gpt.pos_embed.num_embeddings == 2 * 5 - 1


@pytest.mark.parametrize("conditioning,order", CONDITIONINGS)
def test_context_of_one_step(conditioning, order):
    gpt = td3_gpt.GPT(3, 2, small_args(conditioning=conditioning, cross_attn_order=order, context_len=1)).eval()
    w = random_window(M=1)
    assert torch.allclose(gpt(w, torch.zeros(4, dtype=torch.long)), gpt(w), atol=1e-6)


def test_embed_concat_token_is_the_concatenation():
    gpt = td3_gpt.GPT(3, 2, small_args(conditioning="embed_concat"))
    assert (gpt.obs_embed.out_features, gpt.act_embed.out_features, gpt.rew_embed.out_features) == (8, 4, 4)


# ---------------------------------------------------------------------------- sharing (RQ2)


class FakeVecEnv:
    single_observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    single_action_space = gym.spaces.Box(-2.0, 2.0, (2,), np.float32)


def filled_buffer(args, steps=40):
    rb = td3_gpt.SequenceReplayBuffer(
        400, 2, 3, 2, context_len=args.context_len, slicing=args.slicing, masking=args.masking, device="cpu"
    )
    random_stream(rb, steps)
    return rb


def snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def same(before, module):
    return all(torch.equal(a, b) for a, b in zip(before, module.parameters()))


@pytest.mark.parametrize("sharing", ["separate", "shared", "frozen", "shared_detach_q"])
@pytest.mark.parametrize("slicing", ["cross_episode", "every_token"])
def test_sharing_gradient_flow(sharing, slicing):
    torch.manual_seed(0)
    args = small_args(sharing=sharing, slicing=slicing)
    agent = td3_gpt.ActorCritic(FakeVecEnv, args)
    target = copy.deepcopy(agent)
    q_opt = torch.optim.Adam(agent.critic_parameters(), lr=1e-3)
    a_opt = torch.optim.Adam(agent.actor_parameters(), lr=1e-3)
    batch = filled_buffer(args).sample(args.batch_size)
    low, high = torch.full((2,), -2.0), torch.full((2,), 2.0)
    actor_bb, critic_bb, heads = snapshot(agent.actor_backbone), snapshot(agent.critic_backbone), snapshot(agent.qf1)
    actor_head = snapshot(agent.actor)

    stats = td3_gpt.update_critic(agent, target, q_opt, batch, args, low, high)
    assert not same(heads, agent.qf1)
    assert same(actor_head, agent.actor)
    if sharing in ("shared", "shared_detach_q"):
        assert not same(actor_bb, agent.actor_backbone) and stats["grad_norm/critic_backbone"] > 0
    elif sharing == "frozen":
        assert same(actor_bb, agent.actor_backbone) and stats["grad_norm/critic_backbone"] == 0
        assert all(p.grad is None for p in agent.actor_backbone.parameters())
    else:
        assert agent.critic_backbone is not agent.actor_backbone
        assert same(actor_bb, agent.actor_backbone) and not same(critic_bb, agent.critic_backbone)

    critic_bb, heads = snapshot(agent.critic_backbone), snapshot(agent.qf1)
    actor_bb = snapshot(agent.actor_backbone)
    stats = td3_gpt.update_actor(agent, a_opt, batch)
    assert not same(actor_bb, agent.actor_backbone) and stats["grad_norm/actor_backbone"] > 0
    assert same(heads, agent.qf1)  # the actor loss never moves the critic heads
    if sharing == "separate":
        assert same(critic_bb, agent.critic_backbone)
    # the target network copies every parameter once, backbones included
    n_params = len(list(agent.parameters()))
    assert n_params == len(list(target.parameters()))
    assert n_params == len(list(agent.actor_parameters())) + len(list(agent.qf1.parameters())) * 2 + (
        len(list(agent.critic_backbone.parameters())) if sharing == "separate" else 0
    )


def actor_step_backbone_grads(sharing):
    """The backbone's gradients of one actor step of td3_gpt under `sharing`, from the same weights and batch."""
    torch.manual_seed(0)
    args = small_args(sharing=sharing)
    agent = td3_gpt.ActorCritic(FakeVecEnv, args)
    batch = filled_buffer(args).sample(args.batch_size)
    td3_gpt.update_actor(agent, torch.optim.SGD(agent.actor_parameters(), lr=0.0), batch)
    return [p.grad.clone() for p in agent.actor_backbone.parameters()]


def test_shared_detach_q_ablation_cuts_only_the_actor_loss_path_through_q():
    # study 2's ablation: a shared backbone whose actor loss reaches it through pi(h) alone (Q reads h detached), as
    # frozen's does, while the critic loss still trains it, as shared's does
    ablation, frozen, shared = (actor_step_backbone_grads(s) for s in ("shared_detach_q", "frozen", "shared"))
    assert all(torch.equal(a, f) for a, f in zip(ablation, frozen))
    assert not all(torch.allclose(a, s) for a, s in zip(ablation, shared))  # shared's gradient has the Q(h, .) path too
    torch.manual_seed(0)
    args = small_args(sharing="shared_detach_q")
    agent = td3_gpt.ActorCritic(FakeVecEnv, args)
    assert agent.critic_backbone is agent.actor_backbone
    assert {id(p) for p in agent.actor_backbone.parameters()} <= {id(p) for p in agent.critic_parameters()}
    before = snapshot(agent.actor_backbone)
    stats = td3_gpt.update_critic(
        agent,
        copy.deepcopy(agent),
        torch.optim.Adam(agent.critic_parameters(), lr=1e-3),
        filled_buffer(args).sample(args.batch_size),
        args,
        torch.full((2,), -2.0),
        torch.full((2,), 2.0),
    )
    assert stats["grad_norm/critic_backbone"] > 0 and not same(before, agent.actor_backbone)


def test_truncation_bootstraps_and_termination_does_not():
    torch.manual_seed(0)
    args = small_args(context_len=3, gamma=0.5)
    agent = td3_gpt.ActorCritic(FakeVecEnv, args)
    rb = stream_buffer("cross_episode", "first_obs", dims=(3, 2), action_scale=0.01)
    batch = rb.gather(np.array([1, 4]), np.array([0, 0]))  # terminated, truncated
    q_next = []

    class Recorder(torch.nn.Module):
        def forward(self, h, a):
            q_next.append(torch.full(h.shape[:2], 10.0))
            return q_next[-1]

    target = copy.deepcopy(agent)
    target.qf1, target.qf2 = Recorder(), Recorder()
    q_opt = torch.optim.SGD(agent.critic_parameters(), lr=0.0)
    with torch.no_grad():
        h = agent.critic_features(batch.window, batch.read_step)
        q1 = agent.qf1(h, batch.actions)
    stats = td3_gpt.update_critic(agent, target, q_opt, batch, args, torch.full((2,), -2.0), torch.full((2,), 2.0))
    expected = torch.tensor([[202.0], [205.0 + 0.5 * 10.0]])
    assert torch.allclose(stats["losses/qf1_loss"], ((q1 - expected) ** 2).mean())


# ---------------------------------------------------------------------------- checkpoints


def test_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    args = small_args(sharing="shared")
    agent = td3_gpt.ActorCritic(FakeVecEnv, args)
    target = copy.deepcopy(agent)
    q_opt = torch.optim.Adam(agent.critic_parameters(), lr=1e-3)
    a_opt = torch.optim.Adam(agent.actor_parameters(), lr=1e-3)
    rb = filled_buffer(args)
    batch = rb.sample(8)
    td3_gpt.update_critic(agent, target, q_opt, batch, args, torch.full((2,), -2.0), torch.full((2,), 2.0))
    td3_gpt.update_actor(agent, a_opt, batch)
    path = tmp_path / "ckpt.pt"
    td3_gpt.save_checkpoint(
        path,
        agent=agent,
        target=target,
        actor_optimizer=a_opt,
        q_optimizer=q_opt,
        args=args,
        run_name="run",
        global_step=1234,
        rb=rb,
    )

    ckpt = run_utils.load_checkpoint(path, "td3_gpt.py", td3_gpt.CHECKPOINT_FORMAT, td3_gpt.Args)  # weights_only=True
    args2 = td3_gpt.Args(**ckpt["args"])
    assert args2 == args and ckpt["global_step"] == 1234 and ckpt["run_name"] == "run"
    assert ckpt["cuda_rng"] == [] or torch.cuda.is_available()  # the CUDA devices' random states: none on a CPU
    agent2 = td3_gpt.ActorCritic(FakeVecEnv, args2)
    target2 = copy.deepcopy(agent2)
    agent2.load_state_dict(ckpt["agent"])
    target2.load_state_dict(ckpt["target"])
    assert agent2.critic_backbone is agent2.actor_backbone
    for a, b in [(agent, agent2), (target, target2)]:
        for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
            assert torch.equal(x, y), k
    q_opt2 = torch.optim.Adam(agent2.critic_parameters(), lr=1e-3)
    a_opt2 = torch.optim.Adam(agent2.actor_parameters(), lr=1e-3)
    q_opt2.load_state_dict(ckpt["q_optimizer"])
    a_opt2.load_state_dict(ckpt["actor_optimizer"])
    rb2 = td3_gpt.SequenceReplayBuffer(
        400, 2, 3, 2, context_len=args.context_len, slicing=args.slicing, masking=args.masking, device="cpu"
    )
    rb2.load_state_dict(ckpt["buffer"])
    assert_same_buffer(rb2, rb)
    # the same next batch, and the same update from it
    b1, b2 = rb.sample(8), rb2.sample(8)
    assert all(torch.equal(x, y) for x, y in zip(b1.window, b2.window))
    assert all(torch.equal(x, y) for x, y in zip(b1.next_window, b2.next_window))
    torch.manual_seed(1)
    td3_gpt.update_critic(agent, target, q_opt, b1, args, torch.full((2,), -2.0), torch.full((2,), 2.0))
    torch.manual_seed(1)
    td3_gpt.update_critic(agent2, target2, q_opt2, b2, args, torch.full((2,), -2.0), torch.full((2,), 2.0))
    for x, y in zip(agent.parameters(), agent2.parameters()):
        assert torch.allclose(x, y)


def test_end_episodes_closes_the_stream_for_a_resumed_run():
    rb = stream_buffer("cross_episode", "zeros")  # env 0 is in episode C (step 6 complete), env 1 in E
    rb.end_episodes()
    batch = rb.gather(np.array([6, 6]), np.array([0, 1]))
    # step 6 now ends its episode, truncated: it bootstraps from the pending observation as its final one
    assert rows(batch.next_window, 0) == [(6, 0, 0), (7, 106, 206), (8, 107, 207)]
    assert rows(batch.next_window, 1) == [(16, 115, 215), (17, 116, 216), (18, 117, 217)]
    assert batch.terminations.tolist() == [[0], [0]] and rb.truncations[6].tolist() == [True, True]
    rb.observe(np.array([[50.0], [60.0]]))  # the resumed envs' first observations start new episodes
    window, read_step = rb.acting_window()
    assert rows(window, 0) == [Z, Z, (50, 0, 0)] and rows(window, 1) == [Z, Z, (60, 0, 0)]
    assert rows(rb.gather(np.array([6]), np.array([0])).next_window, 0)[-1] == (8, 107, 207)
