"""Tests of the image-based agents, sac_gpt_rgb.py (SAC-GPT over per-frame CNN embeddings) and baselines/sac_cnn.py
(SAC-CNN, its memoryless baseline): the CNN's shape, the frame buffer's windows (hand-written) and its bytes per
transition, acting on the training window, the sharing modes' gradient flow through the CNNs, the code each file
shares with sac_gpt.py, sac_mlp.py and each other, bad flags, and, where ManiSkill3 can render here, ManiSkill's
batched env against the CPU wrapper and short end-to-end runs on PushCube-v1 (subprocesses in temporary folders).

mani_skill is never imported in this process (tests/test_sac_gpt.py checks that it is not): what touches it runs in
a subprocess, and those tests skip, with the reason, where mani_skill or a Vulkan device for SAPIEN is missing.
"""

import ast
import copy
import functools
import importlib.util
import inspect
import json
import math
import os
import re
import subprocess
import sys
import time
from dataclasses import fields, replace

sys.dont_write_bytecode = True  # the in-process imports below must not write __pycache__ into the repository

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
import run_utils  # noqa: E402
import sac_gpt  # noqa: E402
import sac_gpt_rgb  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from family import code_of  # noqa: E402

PATHS = {
    "sac_gpt": os.path.join(ROOT, "sac_gpt.py"),
    "sac_gpt_rgb": os.path.join(ROOT, "sac_gpt_rgb.py"),
    "sac_cnn": os.path.join(ROOT, "baselines", "sac_cnn.py"),
    "sac_mlp": os.path.join(ROOT, "baselines", "sac_mlp.py"),
}
RUN_TIMEOUT_S = 300
PROBE_TIMEOUT_S = 120
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def import_by_path(name):
    """baselines/ is not a package: a baseline is imported from its file (module level holds only definitions)."""
    spec = importlib.util.spec_from_file_location(name, PATHS[name])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # tyro reads the Args docstrings through the module
    spec.loader.exec_module(module)
    return module


sac_cnn = import_by_path("sac_cnn")
AGENTS = {"sac_gpt_rgb": sac_gpt_rgb, "sac_cnn": sac_cnn}


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Small networks on a CPU shared with other work: more threads only wait on each other."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_importing_the_agents_does_not_import_mani_skill():
    assert "mani_skill" not in sys.modules


class FakeVecEnv:
    """The spaces of a ManiSkill3 RGB vector env at 16x16, state 5, and an asymmetric action box."""

    single_observation_space = gym.spaces.Dict(
        {"state": gym.spaces.Box(-np.inf, np.inf, (5,), np.float32), "rgb": gym.spaces.Box(0, 255, (16, 16, 3), np.uint8)}
    )
    single_action_space = gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 0.25], np.float32))


def small_args(module, **kw):
    if module is sac_cnn:
        base = sac_cnn.Args(cnn_features=16, n_layer=2, hidden_dim=32, batch_size=8)
    else:
        base = sac_gpt_rgb.Args(
            cnn_features=16, context_len=4, n_layer=1, n_head=2, d_model=16, d_ff=32, head_hidden=32, batch_size=8
        )
    return replace(base, **kw)


def context(module, args):
    """context_len, slicing and masking as the module's main block passes them to its buffer."""
    if module is sac_cnn:
        return dict(context_len=sac_cnn.CONTEXT_LEN, slicing=sac_cnn.SLICING, masking=sac_cnn.MASKING)
    return dict(context_len=args.context_len, slicing=args.slicing, masking=args.masking)


def random_obs(rng, E, size=16, state_dim=5):
    return {
        "rgb": rng.integers(0, 256, (E, size, size, 3), dtype=np.uint8),
        "state": rng.normal(size=(E, state_dim)).astype(np.float32),
    }


def random_stream(rb, steps, seed=0):
    """Feed a random stream of frames with random episode ends; returns the acting windows seen before each step."""
    rng = np.random.default_rng(seed)
    E, size, A = rb.num_envs, rb.frames.shape[2], rb.actions.shape[2]
    seen = []
    rb.observe(random_obs(rng, E, size))
    for _ in range(steps):
        seen.append((rb.t,) + tuple(rb.acting_window()))
        end = rng.random(E) < 0.25
        term = end & (rng.random(E) < 0.5)
        final = random_obs(rng, E, size)
        final_obs = np.array([{k: v[e] for k, v in final.items()} for e in range(E)], dtype=object)
        rb.add(rng.uniform(-1, 1, size=(E, A)), rng.normal(size=E), term, end & ~term, final_obs)
        rb.observe(random_obs(rng, E, size))
    return seen


def snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def same(before, module):
    return all(torch.equal(a, b) for a, b in zip(before, module.parameters()))


# --------------------------------------------------------------------------------------------------- the CNN


@pytest.mark.parametrize("size, blocks", [(8, 3), (32, 3), (64, 4), (128, 5), (50, 4)])
def test_cnn_pools_down_to_at_most_4x4_with_at_most_64_channels(size, blocks):
    torch.manual_seed(0)
    cnn = sac_gpt_rgb.CNN((size, size, 3), 24)
    layers = list(cnn.convs)
    convs = [m for m in layers if isinstance(m, nn.Conv2d)]
    assert len(convs) == blocks
    assert [c.out_channels for c in convs] == [16, 32, 64] + [64] * (blocks - 3)
    assert convs[0].in_channels == 3 and all(c.kernel_size == (3, 3) and c.padding == (1, 1) for c in convs)
    for k, conv in enumerate(convs):  # conv, ReLU, 2x2 max-pool, block after block
        i = layers.index(conv)
        assert isinstance(layers[i + 1], nn.ReLU) and isinstance(layers[i + 2], nn.MaxPool2d), k
        assert layers[i + 2].kernel_size == 2
    side = size // 2**blocks
    assert 1 <= side <= 4 and cnn.fc.in_features == 64 * side * side
    frames = torch.randint(0, 256, (2, 3, size, size, 3), dtype=torch.uint8)
    out = cnn(frames)
    assert out.shape == (2, 3, 24) and (out >= 0).all()  # ReLU output
    # pixels scaled to [0, 1], channels first, every frame alone
    x = frames.reshape(6, size, size, 3).permute(0, 3, 1, 2).float() / 255.0
    assert torch.allclose(out.reshape(6, 24), torch.relu(cnn.fc(cnn.convs(x))), atol=1e-6)
    assert torch.allclose(cnn(frames[1, 2]), out[1, 2], atol=1e-6)


def test_encoder_puts_the_state_beside_the_frame_features():
    torch.manual_seed(0)
    args = small_args(sac_gpt_rgb)
    encoder = sac_gpt_rgb.Encoder((16, 16, 3), 5, args)
    frames = torch.randint(0, 256, (2, 4, 16, 16, 3), dtype=torch.uint8)
    state = torch.randn(2, 4, 5)
    window = sac_gpt_rgb.FrameWindow(frames, state, torch.zeros(2, 4, 2), torch.zeros(2, 4))
    out = encoder(window)
    assert encoder.out_dim == 16 + 5 and out.shape == (2, 4, 21)
    assert torch.equal(out[..., 16:], state) and torch.allclose(out[..., :16], encoder.cnn(frames))
    no_state = sac_gpt_rgb.Encoder((16, 16, 3), 0, args)
    assert no_state(window._replace(state=state[..., :0])).shape == (2, 4, 16)


def test_the_gpt_reads_the_encoders_vector_as_its_observation():
    torch.manual_seed(0)
    args = small_args(sac_gpt_rgb)
    backbone = sac_gpt_rgb.CNNGPT((16, 16, 3), 5, 2, args)
    assert backbone.gpt.obs_embed.in_features == 16 + 5
    rng = np.random.default_rng(0)
    obs = random_obs(rng, 8)
    window = sac_gpt_rgb.FrameWindow(
        torch.as_tensor(obs["rgb"]).reshape(2, 4, 16, 16, 3),
        torch.as_tensor(obs["state"]).reshape(2, 4, 5),
        torch.randn(2, 4, 2),
        torch.randn(2, 4),
    )
    read = torch.tensor([3, 1])
    expected = backbone.gpt(sac_gpt.Window(backbone.encoder(window), window.prev_actions, window.prev_rewards), read)
    assert torch.equal(backbone(window, read), expected) and expected.shape == (2, 1, 16)


# --------------------------------------------------------------------------------------- the frame buffer


def stream_buffer(slicing="cross_episode", masking="first_obs", capacity=100):
    """One env, 2x2 frames and a 2-vector state, both all n + 1 at step n; a_n = 0.1 (n + 1), r_n = 201 + n; the
    final observation of an episode that ended at step n is all 100 + n. Steps 0..6 complete, 7 pending.

    Episode A = steps 0-1 (terminated at 1), B = 2-4 (truncated at 4), C = 5-7.
    """
    rb = sac_gpt_rgb.SequenceReplayBuffer(
        capacity, 1, (2, 2, 3), 2, 2, context_len=3, slicing=slicing, masking=masking, device="cpu"
    )
    for n in range(8):
        rb.observe({"rgb": np.full((1, 2, 2, 3), n + 1, np.uint8), "state": np.full((1, 2), n + 1.0, np.float32)})
        if n == 7:
            break
        final = np.array(
            [{"rgb": np.full((2, 2, 3), 100 + n, np.uint8), "state": np.full(2, 100.0 + n, np.float32)}], dtype=object
        )
        rb.add(np.full((1, 2), 0.1 * (n + 1)), np.array([201.0 + n]), np.array([n == 1]), np.array([n == 4]), final)
    return rb


def tokens(window):
    """[(o_n, a_{n-1}, r_n)] per position of the one row, each frame and state checked to be one value."""
    frames, state = window.frames[0].reshape(window.frames.shape[1], -1), window.state[0]
    assert window.frames.dtype == torch.uint8
    assert (frames == frames[:, :1]).all() and (state == state[:, :1]).all()
    assert torch.equal(frames[:, 0].float(), state[:, 0]), "frame and state come from the same step"
    assert (window.prev_actions[0] == window.prev_actions[0, :, :1]).all()
    return [
        (int(o), round(float(a), 3), float(r))
        for o, a, r in zip(frames[:, 0], window.prev_actions[0, :, 0], window.prev_rewards[0])
    ]


Z = (0, 0.0, 0.0)  # a zero token
# the unmasked token of each step n in its own episode, and the final observations of A and B
T = {
    0: (1, 0.0, 0.0),
    1: (2, 0.1, 201.0),
    2: (3, 0.0, 0.0),
    3: (4, 0.3, 203.0),
    4: (5, 0.4, 204.0),
    5: (6, 0.0, 0.0),
    6: (7, 0.6, 206.0),
    7: (8, 0.7, 207.0),
}
FINAL_A, FINAL_B = (101, 0.2, 202.0), (104, 0.5, 205.0)
WINDOWS = {
    # (slicing, masking, trained step): (window, next-step window, read step); context 3
    ("cross_episode", "first_obs", 1): ([T[0], T[0], T[1]], [T[0], T[1], FINAL_A], 2),
    ("cross_episode", "first_obs", 3): ([T[2], T[2], T[3]], [T[2], T[3], T[4]], 2),
    ("cross_episode", "first_obs", 4): ([T[2], T[3], T[4]], [T[3], T[4], FINAL_B], 2),
    ("cross_episode", "first_obs", 5): ([T[5], T[5], T[5]], [T[5], T[5], T[6]], 2),
    ("cross_episode", "first_obs", 6): ([T[5], T[5], T[6]], [T[5], T[6], T[7]], 2),
    ("cross_episode", "zeros", 1): ([Z, T[0], T[1]], [T[0], T[1], FINAL_A], 2),
    ("cross_episode", "zeros", 3): ([Z, T[2], T[3]], [T[2], T[3], T[4]], 2),
    ("cross_episode", "zeros", 5): ([Z, Z, T[5]], [Z, T[5], T[6]], 2),
    ("cross_episode", "none", 1): ([Z, T[0], T[1]], [T[0], T[1], FINAL_A], 2),  # nothing before the stream
    ("cross_episode", "none", 3): ([T[1], T[2], T[3]], [T[2], T[3], T[4]], 2),
    ("cross_episode", "none", 5): ([T[3], T[4], T[5]], [T[4], T[5], T[6]], 2),
    ("within_episode", "first_obs", 1): ([T[0], T[1], T[2]], [T[1], FINAL_A, T[3]], 1),
    ("within_episode", "first_obs", 4): ([T[2], T[3], T[4]], [T[3], T[4], FINAL_B], 2),
    ("within_episode", "first_obs", 6): ([T[5], T[6], T[7]], [T[6], T[7], Z], 1),  # step 8 is not stored yet
    ("within_episode", "zeros", 3): ([T[2], T[3], T[4]], [T[3], T[4], FINAL_B], 1),
}


@pytest.mark.parametrize("key", list(WINDOWS), ids=["-".join(map(str, k)) for k in WINDOWS])
def test_windows_are_exact(key):
    slicing, masking, step = key
    window, next_window, read_step = WINDOWS[key]
    batch = stream_buffer(slicing, masking).gather(np.array([step]), np.array([0]))
    assert tokens(batch.window) == window
    assert tokens(batch.next_window) == next_window
    assert batch.read_step.tolist() == [read_step]
    assert batch.actions[0, 0].tolist() == pytest.approx([0.1 * (step + 1)] * 2)
    assert batch.rewards.tolist() == [[201.0 + step]] and batch.terminations.tolist() == [[float(step == 1)]]


def test_every_token_windows_and_loss_mask_are_exact():
    rb = stream_buffer("every_token", "first_obs")
    batch = rb.gather(np.array([2, 3]), np.array([0, 0]))
    assert batch.read_step is None
    first, second = (
        batch.window._replace(**{f: getattr(batch.window, f)[b : b + 1] for f in batch.window._fields}) for b in (0, 1)
    )
    assert tokens(first) == [T[2], T[3], T[4]] and tokens(second)[:2] == [T[3], T[4]]
    next_first = batch.next_window._replace(**{f: getattr(batch.next_window, f)[:1] for f in batch.next_window._fields})
    assert tokens(next_first) == [T[3], T[4], FINAL_B]
    assert batch.loss_mask.tolist() == [[1, 1, 1], [1, 1, 0]]  # step 5 belongs to the next episode
    assert batch.rewards.tolist() == [[203.0, 204.0, 205.0], [204.0, 205.0, 0.0]]


def test_frames_are_stored_once_as_uint8_and_bytes_per_transition():
    """64x64 RGB, PushCube's state 25 and action 8: one frame per step and per ended episode, nothing per window."""
    H, S, A, L = 64, 25, 8, 300
    rb = sac_gpt_rgb.SequenceReplayBuffer(
        L, 1, (H, H, 3), S, A, context_len=10, slicing="cross_episode", masking="first_obs", device="cpu"
    )
    assert rb.frames.dtype == torch.uint8 and rb.frames.shape == (L, 1, H, H, 3)
    # the stores of the stream, one row per step: frames, state, action, reward (the last row, zeros, aside)
    stores = [v for v in vars(rb).values() if isinstance(v, torch.Tensor) and v.shape[:1] == (L + 1,)]
    assert sum(a.element_size() * a[:L].nelement() for a in stores) == L * (H * H * 3 + 4 * (S + A + 1))
    assert rb.nbytes() == L * (H * H * 3 + 4 * (S + A + 1) + 10)  # terminated, truncated, step index, final row
    rng = np.random.default_rng(0)
    rb.observe(random_obs(rng, 1, H, S))
    for n in range(200):  # 50-step episodes that end by truncation, as ManiSkill3's
        end = np.array([n % 50 == 49])
        final = random_obs(rng, 1, H, S)
        rb.add(np.zeros((1, A)), np.zeros(1), np.array([False]), end, np.array([{k: v[0] for k, v in final.items()}]))
        rb.observe(random_obs(rng, 1, H, S))
    row = H * H * 3 + 4 * (S + A + 1) + 10
    finals = 4 * (H * H * 3 + 4 * S)  # four ended episodes, one final frame and state each
    assert int((rb.final_row >= 0).sum()) == 4 and len(rb.final_frames) <= 8
    assert rb.bytes_per_transition() == pytest.approx(row + finals / 200)
    assert rb.bytes_per_transition() < 1.03 * (H * H * 3 + 4 * (S + A + 1))
    batch = rb.sample(4)
    assert batch.window.frames.dtype == torch.uint8 and batch.window.frames.shape == (4, 10, H, H, 3)


def test_buffer_state_dict_round_trip_gives_the_same_windows():
    rb = sac_gpt_rgb.SequenceReplayBuffer(
        60, 2, (16, 16, 3), 5, 2, context_len=4, slicing="cross_episode", masking="first_obs", device="cpu"
    )
    random_stream(rb, 50)  # wraps around the ring
    state = rb.state_dict()
    assert state["frames"].dtype == torch.uint8 and state["final_frames"].shape[1:] == (16, 16, 3)
    rb2 = sac_gpt_rgb.SequenceReplayBuffer(
        60, 2, (16, 16, 3), 5, 2, context_len=4, slicing="cross_episode", masking="first_obs", device="cpu"
    )
    rb2.load_state_dict(state)
    steps, env = np.arange(25, 50), np.arange(25) % 2
    for a, b in zip(rb.gather(steps, env), rb2.gather(steps, env)):
        for x, y in zip(a, b) if isinstance(a, tuple) else [(a, b)]:
            assert torch.equal(x, y)


@pytest.mark.parametrize("slicing", ["cross_episode", "within_episode"])
def test_acting_context_equals_training_window(slicing):
    torch.manual_seed(0)
    args = small_args(sac_gpt_rgb, slicing=slicing)
    rb = sac_gpt_rgb.SequenceReplayBuffer(
        1000, 2, (16, 16, 3), 5, 2, context_len=4, slicing=slicing, masking="first_obs", device="cpu"
    )
    seen = random_stream(rb, 40)
    agent = sac_gpt_rgb.ActorCritic(FakeVecEnv, args)
    for t, window, read_step in seen[:-1]:
        batch = rb.gather(np.array([t, t]), np.array([0, 1]))
        assert read_step.tolist() == batch.read_step.tolist()
        for e, read in enumerate(read_step.tolist()):  # within_episode: the steps up to the read one
            assert slicing == "within_episode" or read == 3
            for acted, trained in zip(window, batch.window):
                assert torch.equal(acted[e, : read + 1], trained[e, : read + 1]), (t, e)
        with torch.no_grad():  # the policy acts on what training feeds it (causal: later steps are not read)
            assert torch.allclose(agent.act(window, read_step), agent.act(batch.window, batch.read_step), atol=1e-6), t


def test_the_cnn_baseline_acts_on_the_one_step_of_the_training_window():
    torch.manual_seed(0)
    args = small_args(sac_cnn)
    rb = sac_cnn.SequenceReplayBuffer(400, 2, (16, 16, 3), 5, 2, **context(sac_cnn, args), device="cpu")
    seen = random_stream(rb, 30)
    agent = sac_cnn.ActorCritic(FakeVecEnv, args)
    for t, window, read_step in seen[:-1]:
        batch = rb.gather(np.array([t, t]), np.array([0, 1]))
        assert window.frames.shape == (2, 1, 16, 16, 3) and read_step.tolist() == [0, 0]
        assert all(torch.equal(a, b) for a, b in zip(window, batch.window))
        for e in range(2):  # the next-step window: o_{t+1}, or the final frame where the episode ended at t
            ended = rb.terminations[t, e] or rb.truncations[t, e]
            expected = rb.final_frames[int(rb.final_row[t, e])] if ended else rb.frames[t + 1, e]
            assert torch.equal(batch.next_window.frames[e, 0], expected), (t, e)
        with torch.no_grad():
            h = agent.actor_backbone(window, read_step)
            assert h.shape == (2, 1, 16 + 5)
            assert torch.equal(agent.act(window, read_step), agent.actor.get_action(h)[2][:, 0])


# ------------------------------------------------------------------------ sharing (RQ2) through the CNNs


def cnns(backbone):
    return backbone.encoder.cnn if hasattr(backbone, "gpt") else backbone.cnn


@pytest.mark.parametrize("sharing", ["separate", "shared", "frozen"])
@pytest.mark.parametrize("name", list(AGENTS))
def test_sharing_gradient_flow_reaches_the_cnns_it_should(name, sharing):
    module = AGENTS[name]
    torch.manual_seed(0)
    args = small_args(module, sharing=sharing)
    agent = module.ActorCritic(FakeVecEnv, args)
    target = copy.deepcopy(agent)
    assert set(target.state_dict()) == set(agent.state_dict())
    assert any(".cnn.convs." in k for k in target.state_dict() if k.startswith("critic_backbone"))  # targets hold CNNs
    q_opt = torch.optim.Adam(agent.critic_parameters(), lr=1e-3)
    a_opt = torch.optim.Adam(agent.actor_parameters(), lr=1e-3)
    rb = module.SequenceReplayBuffer(400, 2, (16, 16, 3), 5, 2, **context(module, args), device="cpu")
    random_stream(rb, 40)
    batch = rb.sample(args.batch_size)
    alpha = torch.full((1,), 0.2)
    actor_cnn, critic_cnn = snapshot(cnns(agent.actor_backbone)), snapshot(cnns(agent.critic_backbone))
    actor_bb, critic_bb = snapshot(agent.actor_backbone), snapshot(agent.critic_backbone)

    stats = module.update_critic(agent, target, q_opt, batch, args, alpha)
    if sharing == "separate":  # the critic loss reaches the critic's CNN only
        assert cnns(agent.critic_backbone) is not cnns(agent.actor_backbone)
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in cnns(agent.critic_backbone).parameters())
        assert all(p.grad is None for p in agent.actor_backbone.parameters())
        assert not same(critic_cnn, cnns(agent.critic_backbone)) and same(actor_bb, agent.actor_backbone)
    elif sharing == "shared":
        assert cnns(agent.critic_backbone) is cnns(agent.actor_backbone)
        assert not same(actor_cnn, cnns(agent.actor_backbone)) and stats["grad_norm/critic_backbone"] > 0
    else:  # frozen: no backbone parameter, CNN included, gets a gradient from the critic loss
        assert all(p.grad is None for p in agent.actor_backbone.parameters())
        assert same(actor_bb, agent.actor_backbone) and stats["grad_norm/critic_backbone"] == 0
        assert all(p.grad is not None for p in agent.qf1.parameters())

    actor_cnn, critic_bb = snapshot(cnns(agent.actor_backbone)), snapshot(agent.critic_backbone)
    stats, _ = module.update_actor(agent, a_opt, batch, alpha)
    assert not same(actor_cnn, cnns(agent.actor_backbone)) and stats["grad_norm/actor_backbone"] > 0
    assert all(p.grad is not None for p in cnns(agent.actor_backbone).parameters())
    if sharing == "separate":
        assert same(critic_bb, agent.critic_backbone)


# ------------------------------------------------------------------------------- code shared by the siblings


@functools.lru_cache(maxsize=None)
def top_level(name):
    """{function or class name: source} of a script, plus "__main__" (its main block), "Args.<field>" entries
    (annotation and default of each Args field) and "<Class>.<method>" entries (whole lines, for code_of).
    Compared by code_of: docstrings and comments do not count."""
    with open(PATHS[name]) as f:
        text = f.read()
    out = {}
    for node in ast.parse(text).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            out[node.name] = ast.get_source_segment(text, node)
        if isinstance(node, ast.ClassDef):
            for item in node.body:
                if isinstance(item, ast.FunctionDef):
                    out[f"{node.name}.{item.name}"] = ast.get_source_segment(text, item, padded=True)
        if isinstance(node, ast.ClassDef) and node.name == "Args":
            for field in node.body:
                if isinstance(field, ast.AnnAssign):
                    out[f"Args.{field.target.id}"] = ast.get_source_segment(text, field)
        if isinstance(node, ast.If) and "__main__" in ast.get_source_segment(text, node.test):
            out["__main__"] = ast.get_source_segment(text, node)
    return out


def replaced(source, *pairs):
    for old, new in pairs:
        assert old in source, old
        source = source.replace(old, new)
    return source


OBS_SHAPES = (
    "obs_dim = int(np.prod(envs.single_observation_space.shape))",
    "frame_shape, state_dim = obs_shapes(envs.single_observation_space)",
)


def test_rgb_agent_keeps_sac_gpts_code_where_rgb_needs_no_change():
    rgb, gpt = top_level("sac_gpt_rgb"), top_level("sac_gpt")
    for name in (
        "is_maniskill",
        "Window",
        "Attention",
        "Block",
        "GPT",
        "Actor",
        "QNetwork",
        "ActorCritic.act",
        "ActorCritic.critic_features",
        "ActorCritic.actor_parameters",
        "ActorCritic.critic_parameters",
        "update_targets",
        "update_critic",
        "update_actor",
        "update_alpha",
        "save_checkpoint",
        "SequenceReplayBuffer._window_starts",
        "SequenceReplayBuffer.acting_window",
        "SequenceReplayBuffer.gather",
        "SequenceReplayBuffer.sample",
        "SequenceReplayBuffer.oldest",
    ):
        assert code_of(rgb[name]) == code_of(gpt[name]), f"sac_gpt_rgb.{name} differs from sac_gpt.py's"
    assert code_of(rgb["SequenceBatch"]) == code_of(gpt["SequenceBatch"].replace("window: Window", "window: FrameWindow"))
    # the substitutions apply to the unparsed code, whose calls sit on one line whatever the formatter did
    assert code_of(rgb["evaluate"]) == code_of(
        replaced(code_of(gpt["evaluate"]), OBS_SHAPES, ("obs_dim, act_dim,", "frame_shape, state_dim, act_dim,"))
    )
    # the env-output check reads an observation's state vector (its uint8 frame is always finite), so it is not
    # run_utils' one that sac_gpt.py calls
    nonfinite_env_output = replaced(
        inspect.getsource(run_utils.nonfinite_env_output),
        ('("observation", next_obs)', '("observation", next_obs.get("state", np.zeros((len(rewards), 0))))'),
        ("np.asarray(o) for o", 'np.asarray(o.get("state", ())) for o'),
    )
    assert code_of(rgb["nonfinite_env_output"]) == code_of(nonfinite_env_output)
    main = replaced(
        code_of(gpt["__main__"]),
        ("obs_dim, act_dim = check_env", "frame_shape, state_dim, act_dim = check_env"),
        (
            "check_env(args.env_id, args.control_mode, args.sim_backend)",
            "check_env(args.env_id, args.control_mode, args.image_size, args.include_state, args.sim_backend)",
        ),
        (
            "SequenceReplayBuffer(args.num_envs, args.num_envs, obs_dim, act_dim,",
            "SequenceReplayBuffer(args.num_envs, args.num_envs, frame_shape, state_dim, act_dim,",
        ),
        (
            "args.buffer_size, args.num_envs, obs_dim, act_dim,",
            "args.buffer_size, args.num_envs, frame_shape, state_dim, act_dim,",
        ),
        ("(each observation stored once)", "(each frame stored once, as uint8)"),  # a printed string: code
        # the frames' store may stay on the host beside a GPU too small for the whole buffer
        ("device='cpu').nbytes()", "device='cpu')"),
        (
            "needed = one_step * (args.buffer_size // args.num_envs)",
            "needed = one_step.nbytes() * (args.buffer_size // args.num_envs)\n"
            + " " * 12  # the statement's indentation in the unparsed code: __main__, try, if
            + "frames = one_step.frames.nelement() * (args.buffer_size // args.num_envs)",
        ),
        (
            "run_utils.check_memory(needed, args.buffer_size, args.num_envs, cuda=args.cuda)",
            "frames_on_host = run_utils.check_memory(needed, args.buffer_size, args.num_envs, cuda=args.cuda, to_host=frames)",
        ),
        ("device=device, seed=args.seed)", "device=device, seed=args.seed, frames_on_host=frames_on_host)"),
        ("run_utils.nonfinite_env_output(", "nonfinite_env_output("),
    )
    assert code_of(rgb["__main__"]) == code_of(main)
    # every Args field but the env's keeps sac_gpt.py's default; the RGB fields are new
    changed = {"Args.env_id", "Args.sim_backend", "Args.control_mode"}
    shared = [k for k in gpt if k.startswith("Args.") and k not in changed]
    differ = [k for k in shared if code_of(rgb[k]) != code_of(gpt[k])]
    assert len(shared) >= 40 and not differ, differ
    assert sorted(k for k in rgb if k.startswith("Args.") and k not in gpt) == [
        "Args.cnn_features",
        "Args.image_size",
        "Args.include_state",
    ]


SHARED_WITH_RGB = [
    "is_maniskill",
    "maniskill_make",
    "gym_make",
    "make_env",
    "ManiSkillBatchedEnvs",
    "make_envs",
    "check_env",
    "obs_shapes",
    "FrameWindow",
    "CNN",
    "Encoder",
    "SequenceBatch",
    "SequenceReplayBuffer",
    "ActorCritic.critic_features",
    "ActorCritic.actor_parameters",
    "ActorCritic.critic_parameters",
    "update_targets",
    "update_critic",
    "update_actor",
    "update_alpha",
    "save_checkpoint",
]


def with_constants(source):
    """sac_gpt_rgb.py's source with the one-step context in place of the context flags (the memoryless buffer)."""
    for flag, constant in (("args.context_len", "CONTEXT_LEN"), ("args.slicing", "SLICING"), ("args.masking", "MASKING")):
        source = source.replace(flag, constant)
    return source


def test_cnn_baseline_keeps_the_rgb_agents_code_and_sac_mlps_heads():
    cnn, rgb, mlp = top_level("sac_cnn"), top_level("sac_gpt_rgb"), top_level("sac_mlp")
    for name in SHARED_WITH_RGB:
        assert code_of(cnn[name]) == code_of(rgb[name]), f"sac_cnn.{name} differs from sac_gpt_rgb.py's"
    for name in ("Actor", "QNetwork"):
        assert code_of(cnn[name]) == code_of(mlp[name]), f"sac_cnn.{name} differs from sac_mlp.py's"
    assert code_of(cnn["evaluate"]) == code_of(with_constants(rgb["evaluate"]))
    assert code_of(cnn["__main__"]) == code_of(with_constants(rgb["__main__"]))
    assert code_of(cnn["ActorCritic.act"]) == code_of(rgb["ActorCritic.act"])
    # --sharing keeps the same choices and default (its docstring is its own, and docstrings do not count)
    shared_fields = [k for k in cnn if k.startswith("Args.") and k in rgb and k != "Args.n_layer"]
    differ = [k for k in shared_fields if code_of(cnn[k]) != code_of(rgb[k])]
    assert len(shared_fields) >= 35 and not differ, differ
    names = {f.name for f in fields(sac_cnn.Args)}
    assert not names & {
        "context_len",
        "n_head",
        "d_model",
        "d_ff",
        "dropout",
        "head_hidden",
        "conditioning",
        "cross_attn_order",
        "slicing",
        "masking",
    }
    assert (sac_cnn.CONTEXT_LEN, sac_cnn.SLICING, sac_cnn.MASKING) == (1, "cross_episode", "none")
    assert (sac_cnn.Args().n_layer, sac_cnn.Args().hidden_dim) == (3, 256)  # the paper's 3 x 256


def test_the_baseline_builds_sac_mlps_heads_on_the_cnns_features():
    torch.manual_seed(0)
    agent = sac_cnn.ActorCritic(FakeVecEnv, sac_cnn.Args(cnn_features=16))
    assert [fc.out_features for fc in agent.actor.fcs] == [256] * 3 and agent.actor.fcs[0].in_features == 16 + 5
    assert agent.qf1.fcs[0].in_features == 16 + 5 + 2 and agent.critic_backbone is not agent.actor_backbone


# ------------------------------------------------------------------------------------------------ bad flags


@pytest.mark.parametrize("name", list(AGENTS))
@pytest.mark.parametrize(
    "kw, words",
    [
        ({"image_size": 4}, ["--image-size"]),
        ({"cnn_features": 0}, ["--cnn-features"]),
        ({"utd": 0.0}, ["--utd"]),
        ({"env_id": "Pendulum-v1"}, ["Pendulum-v1", "not a ManiSkill3 task", "PushCube-v1"]),
    ],
)
def test_check_args_names_the_bad_flag(name, kw, words):
    module = AGENTS[name]
    args = replace(small_args(module, env_id="Pendulum-v1"), **kw)  # a gymnasium id never imports mani_skill
    with pytest.raises(ValueError) as e:
        module.check_args(args)
    assert all(w in str(e.value) for w in words) and "\n" not in str(e.value), str(e.value)
    assert "mani_skill" not in sys.modules


def test_check_args_of_the_gpt_flags():
    for kw, word in (({"context_len": 0}, "--context-len"), ({"n_head": 3}, "--n-head")):
        with pytest.raises(ValueError, match=word):
            sac_gpt_rgb.check_args(small_args(sac_gpt_rgb, env_id="Pendulum-v1", **kw))
    with pytest.raises(ValueError, match="--hidden-dim"):
        sac_cnn.check_args(small_args(sac_cnn, env_id="Pendulum-v1", hidden_dim=0))


# ------------------------------------------------------------------------------- subprocesses: ManiSkill3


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


def run(argv, cwd, timeout=RUN_TIMEOUT_S, **env):
    """A python subprocess on one core: one torch thread and one lavapipe (SAPIEN's CPU Vulkan) render thread."""
    full_env = dict(
        os.environ,
        PYTHONDONTWRITEBYTECODE="1",
        OMP_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        LP_NUM_THREADS="1",
        WANDB_MODE="offline",
        COLUMNS="200",
        PYTHONPATH=ROOT,
        **env,
    )
    start = time.time()
    proc = subprocess.run([sys.executable, *argv], cwd=cwd, env=full_env, capture_output=True, text=True, timeout=timeout)
    return Result(proc, cwd, time.time() - start)


@pytest.mark.parametrize(
    "name, flags, words",
    [
        ("sac_gpt_rgb", ["--n-head", "3", "--d-model", "16"], ["--n-head", "--d-model"]),
        ("sac_cnn", ["--env-id", "Pendulum-v1"], ["Pendulum-v1", "not a ManiSkill3 task", "sac_mlp.py"]),
    ],
)
def test_bad_flags_fail_fast_with_one_line(tmp_path, name, flags, words):
    res = run([PATHS[name], *flags, "--no-cuda"], tmp_path)
    assert res.returncode != 0 and "Traceback" not in res.stderr, res.describe()
    errors = [line for line in res.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and errors[0].startswith(f"{name}.py: error:"), res.describe()
    assert all(w in errors[0] for w in words) and not os.path.exists(tmp_path / "runs"), res.describe()


@pytest.fixture(scope="session")
def maniskill(tmp_path_factory):
    """Probe once: can mani_skill be imported, and SAPIEN render a PushCube-v1 frame here? Skips with the reason."""
    probe = (
        "import sac_gpt_rgb as m; m.check_args(m.Args(cuda=False, image_size=16)); m.check_env('PushCube-v1', image_size=16)"
    )
    try:
        res = run(["-c", probe], tmp_path_factory.mktemp("probe"), timeout=PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.skip(f"ManiSkill3 probe timed out after {PROBE_TIMEOUT_S}s")
    if res.returncode != 0:
        lines = [line for line in res.stderr.splitlines() if line.strip()]
        pytest.skip(f"ManiSkill3 cannot render PushCube-v1 here: {lines[-1] if lines else 'exit ' + str(res.returncode)}")


BATCHED_VS_CPU = """
import json, sys
import numpy as np
import sac_gpt_rgb as m

args = m.Args(env_id="PushCube-v1", image_size=16, cuda=False)
m.check_args(args)
cpu = m.make_envs(args, 1, 3, False, "run")
batched = m.ManiSkillBatchedEnvs("PushCube-v1", 1, 3, "physx_cpu", image_size=16)
spaces = (cpu.single_observation_space, batched.single_observation_space)
assert spaces[0] == spaces[1], spaces
rng = np.random.default_rng(0)
out = {"obs": [], "rewards": [], "dones": [], "final": None}
obs = [env.reset(seed=5)[0] for env in (cpu, batched)]
for step in range(51):
    keys = [sorted(o) for o in obs]
    out["obs"].append((keys[0] == keys[1] == ["rgb", "state"], [str(o["rgb"].dtype) for o in obs],
                       float(np.abs(obs[0]["state"] - obs[1]["state"]).max()),
                       float(np.abs(obs[0]["rgb"].astype(int) - obs[1]["rgb"]).mean())))
    actions = rng.uniform(-1, 1, size=(1, 8)).astype(np.float32)
    results = [env.step(actions) for env in (cpu, batched)]
    (o0, r0, te0, tr0, i0), (o1, r1, te1, tr1, i1) = results
    out["rewards"].append(float(abs(r0[0] - r1[0])))
    out["dones"].append([bool(te0[0]), bool(tr0[0]), bool(te1[0]), bool(tr1[0])])
    if tr0[0]:
        f0, f1 = i0["final_obs"][0], i1["final_obs"][0]
        e0, e1 = i0["final_info"], i1["final_info"]
        out["final"] = dict(keys=[sorted(f0), sorted(f1)], masks=[i0["_final_obs"].tolist(), i1["_final_obs"].tolist()],
                            state=float(np.abs(f0["state"] - f1["state"]).max()),
                            rgb=float(np.abs(f0["rgb"].astype(int) - f1["rgb"]).mean()),
                            r=[float(e0["episode"]["r"][0]), float(e1["episode"]["r"][0])],
                            l=[int(e0["episode"]["l"][0]), int(e1["episode"]["l"][0])],
                            success=[bool(e0["success"][0]), bool(e1["success"][0])],
                            episode_masks=[e0["_episode"].tolist(), e1["_episode"].tolist()],
                            success_masks=[e0["_success"].tolist(), e1["_success"].tolist()])
    obs = [o0, o1]
print("RESULT " + json.dumps(out))
"""


def test_batched_maniskill_env_matches_the_cpu_wrapper(maniskill, tmp_path):
    """ManiSkill's vector env on physx_cpu, one env, against the CPUGymWrapper path: same seed, same actions."""
    res = run(["-c", BATCHED_VS_CPU], tmp_path)
    assert res.returncode == 0, res.describe()
    out = json.loads(res.stdout.split("RESULT ", 1)[1])
    # the first episode, step by step (the next one starts from each vector env's own reset randomness)
    assert len(out["obs"]) == 51 and all(same_keys and dtypes == ["uint8"] * 2 for same_keys, dtypes, _, _ in out["obs"])
    for _, _, state_diff, rgb_diff in out["obs"][:50]:
        assert state_diff < 1e-4 and rgb_diff < 1.0
    assert max(out["rewards"][:50]) < 1e-4
    assert out["dones"][49] == [False, True, False, True] and not any(any(d) for d in out["dones"][:49])
    final = out["final"]
    assert final["keys"] == [["rgb", "state"]] * 2 and final["masks"] == [[True]] * 2
    assert final["state"] < 1e-4 and final["rgb"] < 1.0
    assert final["r"][0] == pytest.approx(final["r"][1], abs=1e-3) and final["l"] == [50, 50]
    assert final["success"][0] == final["success"][1] and final["episode_masks"] == [[True]] * 2
    assert final["success_masks"] == [[True]] * 2


def scalars(run_dir):
    """{tag: [(step, value), ...]} of a run's only tensorboard event file."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(f for f in os.listdir(run_dir) if f.startswith("events.out.tfevents"))
    assert len(files) == 1, files
    acc = EventAccumulator(os.path.join(run_dir, files[0]), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


TINY = [
    "--env-id",
    "PushCube-v1",
    "--image-size",
    "32",
    "--cnn-features",
    "32",
    "--total-timesteps",
    "150",
    "--learning-starts",
    "60",
    "--batch-size",
    "16",
    "--buffer-size",
    "1000",
    "--eval-freq",
    "0",
    "--eval-episodes",
    "1",
    "--utd",
    "1",
    "--log-freq",
    "10",
    "--no-cuda",
    "--save-model",
    "--checkpoint-freq",
    "100",
]
E2E = {
    "sac_gpt_rgb": [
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
        "--save-buffer",
    ],
    "sac_cnn": ["--hidden-dim", "32", "--sharing", "frozen", "--no-include-state"],
}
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
    "eval/success_once",
    "eval/success_at_end",
] + [f"eval/early_reward_{k:02d}" for k in range(14)]


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    """e2e(name): the run of E2E[name], made once per module in its own temporary working directory."""
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = run([PATHS[name], *TINY, *E2E[name]], tmp_path_factory.mktemp(name))
        return cache[name]

    return get


def fake_envs(size, state_dim):
    class Spaces:
        single_observation_space = gym.spaces.Dict(
            {"rgb": gym.spaces.Box(0, 255, (size, size, 3), np.uint8)}
            | ({"state": gym.spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)} if state_dim else {})
        )
        single_action_space = gym.spaces.Box(-1.0, 1.0, (8,), np.float32)  # PushCube's pd_joint_delta_pos

    return Spaces


def load(path):
    return torch.load(path, map_location="cpu", weights_only=True)


@pytest.mark.parametrize("name", list(E2E))
def test_end_to_end_run_on_pushcube(maniskill, e2e, name):
    res = e2e(name)
    assert res.returncode == 0, res.describe()
    assert "Traceback" not in res.stderr, res.describe()
    assert re.search(r"step 150/150 \| SPS \d+ \| ETA [\d.]+ min", res.stdout), res.describe()
    state_dim = 0 if "--no-include-state" in E2E[name] else 25
    bytes_line = re.search(r"replay buffer: (\d+) bytes per stored transition", res.stdout)
    # frame, state, action, reward; terminated, truncated, step index, final-observation row
    assert bytes_line and int(bytes_line.group(1)) == 32 * 32 * 3 + 4 * (state_dim + 8 + 1) + 10, res.describe()
    run_dir = res.run_dir()
    assert os.path.basename(run_dir).startswith(f"PushCube-v1__{name}__1__")
    logged = scalars(run_dir)
    missing = [t for t in TAGS if t not in logged]
    assert not missing, f"missing tags {missing}; logged {sorted(logged)}"
    assert [s for s, _ in logged["charts/episodic_return"]] == [50, 100, 150]  # 50-step episodes
    assert [s for s, _ in logged["eval/episodic_return"]] == [150] and logged["eval/episodic_length"] == [(150, 50.0)]
    assert logged["eval/success_once"][0][1] in (0.0, 1.0) and logged["eval/success_at_end"][0][1] in (0.0, 1.0)
    assert 0 <= logged["eval/episodic_return"][0][1] <= 50  # normalized dense rewards lie in [0, 1]
    for tag in TAGS:  # one update per env step from step 61 on, logged every 10 updates
        if tag.startswith(("losses/", "grad_norm/")) or tag in ("charts/SPS", "charts/update_time"):
            assert [s for s, _ in logged[tag]] == list(range(70, 151, 10)), tag
            assert all(math.isfinite(v) for _, v in logged[tag]), (tag, logged[tag])
    critic_backbone = [v for _, v in logged["grad_norm/critic_backbone"]]
    assert all((v == 0) if "frozen" in E2E[name] else (v > 0) for v in critic_backbone), critic_backbone
    assert all(v > 0 for _, v in logged["grad_norm/actor_backbone"])

    model, checkpoint = (load(os.path.join(run_dir, f)) for f in (f"{name}.cleanrl_model", "checkpoint.pt"))
    assert (model["global_step"], checkpoint["global_step"]) == (150, 100)
    assert model["q_optimizer"]["state"][0]["step"] == 90 and model["actor_optimizer"]["state"][0]["step"] == 90
    module = AGENTS[name]
    args = module.Args(**model["args"])
    agent = module.ActorCritic(fake_envs(32, state_dim), args)
    agent.load_state_dict(model["agent"])  # strict: the saved arguments rebuild the saved networks, CNNs included
    assert set(model["target"]) == set(model["agent"]) and any(".cnn." in k for k in model["target"])
    if "--save-buffer" in E2E[name]:
        buffer = model["buffer"]
        # the written slots only, of a capacity of 1000: the 150 steps and the pending observation
        assert buffer["frames"].dtype == torch.uint8 and tuple(buffer["frames"].shape) == (151, 1, 32, 32, 3)
        assert buffer["t"] == 150 and tuple(buffer["final_frames"].shape) == (3, 32, 32, 3)
    else:
        assert model["buffer"] is None


def test_eval_checkpoint_mode_with_video(maniskill, e2e, tmp_path):
    trained = e2e("sac_gpt_rgb")
    assert trained.returncode == 0, trained.describe()
    res = run(
        [
            PATHS["sac_gpt_rgb"],
            "--eval-checkpoint",
            os.path.join(trained.run_dir(), "sac_gpt_rgb.cleanrl_model"),
            "--eval-episodes",
            "1",
            "--capture-video",
            "--no-cuda",
        ],
        tmp_path,
    )
    assert res.returncode == 0, res.describe()
    lines = [line for line in res.stdout.splitlines() if "eval/episodic_return" in line]
    assert len(lines) == 1 and "over 1 episodes" in lines[0] and "length 50.0" in lines[0], res.describe()
    assert re.search(r"eval/success_once [01]\.000, eval/success_at_end [01]\.000", lines[0]), lines[0]
    assert not os.path.exists(tmp_path / "runs")
    videos = [f for _, _, files in os.walk(tmp_path / "videos") for f in files]
    assert any(f.endswith(".mp4") for f in videos), videos


# ------------------------------------------- code the five SAC agents share; evaluation's quota per eval env

SAC_FAMILY = {
    "sac_gpt": os.path.join(ROOT, "sac_gpt.py"),
    "sac_gpt_rgb": os.path.join(ROOT, "sac_gpt_rgb.py"),
    "sac_mlp": os.path.join(ROOT, "baselines", "sac_mlp.py"),
    "sac_lstm": os.path.join(ROOT, "baselines", "sac_lstm.py"),
    "sac_cnn": os.path.join(ROOT, "baselines", "sac_cnn.py"),
}
SHARED_BY_THE_FIVE = ["is_maniskill", "setup_maniskill", "update_alpha", "update_policy"]


def shared_pieces(path):
    """By code_of: the ManiSkill3 predicate and set-up, the alpha step and the policy phase, the main loop's --utd update
    statement (`for _ in range(n_updates):`) and check_args's eval-quota check."""
    with open(path) as f:
        text = f.read()
    tree = ast.parse(text)
    functions = {node.name: node for node in tree.body if isinstance(node, ast.FunctionDef)}
    pieces = {name: code_of(ast.get_source_segment(text, functions[name])) for name in SHARED_BY_THE_FIVE}
    (loop,) = [n for n in ast.walk(tree) if isinstance(n, ast.For) and ast.unparse(n.iter) == "range(n_updates)"]
    pieces["the loop's updates"] = code_of(ast.get_source_segment(text, loop))
    (check,) = [n for n in functions["check_args"].body if isinstance(n, ast.If) and "num_eval_envs !=" in ast.unparse(n.test)]
    pieces["the eval quota check"] = code_of(ast.get_source_segment(text, check))
    return pieces


def test_the_five_sac_agents_share_the_update_loop_the_policy_phase_and_the_maniskill_set_up():
    gpt = shared_pieces(SAC_FAMILY["sac_gpt"])
    assert "update_policy(" in gpt["the loop's updates"] and "actor_step=actor_step" in gpt["the loop's updates"]
    for name, path in SAC_FAMILY.items():
        for piece, code in shared_pieces(path).items():
            assert code == gpt[piece], f"{name}: {piece} differs from sac_gpt.py's"


class FixedLengthFrames(gym.Env):
    """Camera-frame episodes of `length` steps, each rewarded `reward` (a return tells its env apart), ended by truncation
    as ManiSkill3's are."""

    observation_space = FakeVecEnv.single_observation_space
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)

    def __init__(self, length, reward):
        self.length, self.reward = length, reward

    def observation(self):
        return {
            "state": self.np_random.normal(size=5).astype(np.float32),
            "rgb": self.np_random.integers(0, 256, (16, 16, 3), np.uint8),
        }

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.observation(), {}

    def step(self, action):
        self.t += 1
        return self.observation(), self.reward, False, self.t >= self.length, {"success": self.t == 1}


@pytest.mark.parametrize("name", list(AGENTS))
def test_evaluate_takes_as_many_episodes_from_each_eval_env(name):
    module = AGENTS[name]
    envs = gym.vector.SyncVectorEnv(
        [lambda: FixedLengthFrames(2, 1.0), lambda: FixedLengthFrames(5, 10.0)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    args = small_args(module, eval_episodes=4, num_eval_envs=2, early_steps=3)
    torch.manual_seed(0)
    agent = module.ActorCritic(envs, args)
    returns, lengths, early, success = module.evaluate(agent, envs, args, "cpu", seed=0)
    # env 0 ends 5 episodes before env 1 ends its 2nd: only its first 2 count, env by env
    assert lengths.tolist() == [2, 2, 5, 5] and returns.tolist() == [2.0, 2.0, 50.0, 50.0]
    assert early.shape == (4, 3) and np.array_equal(early[1], [1.0, 1.0, np.nan], equal_nan=True)
    assert success.tolist() == [[1.0, 0.0]] * 4  # success at the first step only: once, not at the end
    envs.close()


@pytest.mark.parametrize("name", list(AGENTS))
def test_check_args_wants_eval_episodes_a_multiple_of_num_eval_envs(name):
    module = AGENTS[name]
    with pytest.raises(ValueError) as e:
        module.check_args(small_args(module, env_id="Pendulum-v1", eval_episodes=5, num_eval_envs=2))
    message = str(e.value)
    assert message.startswith("--eval-episodes 5 is not a multiple of --num-eval-envs 2"), message
    assert message.endswith("use --eval-episodes 4 or 6") and "\n" not in message, message
    with pytest.raises(ValueError, match="not a ManiSkill3 task"):  # a multiple passes on to the env check
        module.check_args(small_args(module, env_id="Pendulum-v1", eval_episodes=4, num_eval_envs=2))
    assert "mani_skill" not in sys.modules
