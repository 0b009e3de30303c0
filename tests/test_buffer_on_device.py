"""The replay buffers whose stream lives on the training device (torch tensors, the window arithmetic in torch ops)
draw exactly the batches of the numpy buffers they replaced (tests/numpy_buffer.py, the agents' buffer up to 5d41b48):
the same windows, next windows, targets and masks, for every slicing and masking, at episode starts and ends and
across the ring's wrap, from the same seed; its checkpoints keep their format, in both directions."""

import os
import sys

import numpy as np
import pytest
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from numpy_buffer import NumpyFrameReplayBuffer, NumpySequenceReplayBuffer  # noqa: E402

import sac_gpt_rgb  # noqa: E402
import td3_gpt  # noqa: E402

SLICINGS = ["within_episode", "cross_episode", "every_token"]
MASKINGS = ["none", "zeros", "first_obs"]


def feed(buffers, steps, seed, num_envs=3, obs_dim=4, act_dim=2, end_rate=0.2):
    """The same random stream into every buffer, with random terminations and truncations (episodes of 1 step
    too); the acting windows each buffer gave before every step, as lists of its fields."""
    rng = np.random.default_rng(seed)
    acted = [[] for _ in buffers]
    obs = rng.normal(size=(num_envs, obs_dim))
    for rb in buffers:
        rb.observe(obs)
    for _ in range(steps):
        for seen, rb in zip(acted, buffers):
            window, read_step = rb.acting_window()
            seen.append([*window, read_step])
        actions = rng.normal(size=(num_envs, act_dim)).astype(np.float32)
        rewards = rng.normal(size=num_envs)  # float64, as the envs return them
        end = rng.random(num_envs) < end_rate
        terminations = end & (rng.random(num_envs) < 0.5)
        finals = rng.normal(size=(num_envs, obs_dim))
        obs = rng.normal(size=(num_envs, obs_dim))  # float64: both buffers round it to float32
        for rb in buffers:
            rb.add(actions, rewards, terminations, end & ~terminations, finals)
            rb.observe(obs)
    return acted


def fields(batch):
    tail = [batch.read_step, batch.actions, batch.rewards, batch.terminations, batch.loss_mask]
    return [*batch.window, *batch.next_window, *tail]


def assert_equal(a, b, what):
    assert len(a) == len(b)
    for k, (x, y) in enumerate(zip(a, b)):
        if x is None or y is None:
            assert x is None and y is None, (what, k)
        else:
            assert x.dtype == y.dtype and x.shape == y.shape, (what, k, x.dtype, y.dtype, x.shape, y.shape)
            assert torch.equal(x, y), (what, k)


def pair(slicing, masking, capacity, num_envs=3, seed=7):
    kw = dict(context_len=4, slicing=slicing, masking=masking, device="cpu", seed=seed)
    return td3_gpt.SequenceReplayBuffer(capacity * num_envs, num_envs, 4, 2, **kw), NumpySequenceReplayBuffer(
        capacity * num_envs, num_envs, 4, 2, **kw
    )


@pytest.mark.parametrize("slicing", SLICINGS)
@pytest.mark.parametrize("masking", MASKINGS)
@pytest.mark.parametrize("capacity", [200, 13])  # the ring not yet full; wrapped around many times
def test_the_device_buffer_draws_the_numpy_buffers_batches(slicing, masking, capacity):
    ours, reference = pair(slicing, masking, capacity)
    acted = feed([ours, reference], 90, seed=capacity)
    for t, (a, b) in enumerate(zip(*acted)):
        assert_equal(a, b, f"acting window at step {t}")
    for draw in range(20):
        assert_equal(fields(ours.sample(64)), fields(reference.sample(64)), f"sample {draw}")
    every = np.arange(ours.oldest() + (0 if slicing == "every_token" else 3), ours.t)  # each stored step of each env
    steps, envs = np.repeat(every, 3), np.tile(np.arange(3), len(every))
    assert_equal(fields(ours.gather(steps, envs)), fields(reference.gather(steps, envs)), "every stored step")
    # the same stored arrays, and the final observations' row index: 4 bytes a transition, on the device
    assert ours.nbytes() == reference.nbytes() + 4 * capacity * 3
    assert ours.bytes_per_transition() == pytest.approx(reference.bytes_per_transition() + 4)


@pytest.mark.parametrize("capacity", [200, 13])
def test_checkpoints_keep_their_format_both_ways(capacity):
    """A checkpoint of either buffer restores the other: the same tensors under the same keys, then the same batches
    (and the restored device buffer goes on storing the stream as the original does)."""
    ours, reference = pair("cross_episode", "first_obs", capacity)
    feed([ours, reference], 60, seed=1)
    a, b = ours.state_dict(), reference.state_dict()
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], torch.Tensor):
            assert a[key].dtype == b[key].dtype and torch.equal(a[key], b[key]), key
        else:
            assert a[key] == b[key], key
    restored_ours, restored_reference = pair("cross_episode", "first_obs", capacity, seed=99)
    restored_ours.load_state_dict(b)  # the numpy buffer's checkpoint into the device buffer
    restored_reference.load_state_dict(a)
    for draw in range(5):
        assert_equal(fields(restored_ours.sample(32)), fields(restored_reference.sample(32)), f"restored sample {draw}")
    # both restored buffers end their episodes (a resumed run does) and go on with one more stream
    for rb in (restored_ours, restored_reference):
        rb.end_episodes()
    acted = feed([restored_ours, restored_reference], 40, seed=2)
    for t, (x, y) in enumerate(zip(*acted)):
        assert_equal(x, y, f"acting window {t} after the restore")
    for draw in range(5):
        assert_equal(fields(restored_ours.sample(32)), fields(restored_reference.sample(32)), f"sample {draw} after")


def test_the_final_observation_store_grows_and_reuses_its_rows():
    """Episodes of one step end at every step: the store grows until it holds every final still stored, then reuses
    the rows of the steps the ring overwrote; each final observation stays readable while its step is stored."""
    capacity, num_envs = 6, 2
    kw = dict(context_len=2, slicing="cross_episode", masking="none", device="cpu")
    rb = td3_gpt.SequenceReplayBuffer(capacity * num_envs, num_envs, 1, 1, **kw)
    for n in range(40):
        rb.observe(np.full((num_envs, 1), n))
        ended, running = np.ones(num_envs, bool), np.zeros(num_envs, bool)
        rb.add(np.zeros((num_envs, 1)), np.zeros(num_envs), ended, running, -np.array([[n], [1000 + n]]))
        assert int((rb.final_row >= 0).sum()) == num_envs * min(n + 1, capacity)  # steps n-L+1..n
    rb.observe(np.full((num_envs, 1), 40))
    assert len(rb.final_obs) <= 2 * num_envs * capacity  # grown by doubling to what the ring holds, no further
    steps = np.arange(rb.oldest(), rb.t)
    batch = rb.gather(np.repeat(steps, 2), np.tile([0, 1], len(steps)))
    expected = -np.stack([steps, 1000 + steps], 1).reshape(-1)  # each step's own final observation
    assert batch.next_window.obs[:, -1, 0].tolist() == expected.tolist()


def feed_frames(buffers, steps, seed, num_envs=2, size=6, state_dim=3, act_dim=2, end_rate=0.2):
    """feed() for the RGB buffers: observations are dicts of a uint8 frame and a state vector."""
    rng = np.random.default_rng(seed)

    def observation():
        frames = rng.integers(0, 256, size=(num_envs, size, size, 3), dtype=np.uint8)
        return {"rgb": frames, "state": rng.normal(size=(num_envs, state_dim))}

    acted = [[] for _ in buffers]
    obs = observation()
    for rb in buffers:
        rb.observe(obs)
    for _ in range(steps):
        for seen, rb in zip(acted, buffers):
            window, read_step = rb.acting_window()
            seen.append([*window, read_step])
        actions = rng.normal(size=(num_envs, act_dim)).astype(np.float32)
        end = rng.random(num_envs) < end_rate
        terminations = end & (rng.random(num_envs) < 0.5)
        final = observation()
        finals = np.array([{k: v[e] for k, v in final.items()} for e in range(num_envs)], dtype=object)
        obs = observation()
        rewards = rng.normal(size=num_envs)
        for rb in buffers:
            rb.add(actions, rewards, terminations, end & ~terminations, finals)
            rb.observe(obs)
    return acted


@pytest.mark.parametrize("slicing", SLICINGS)
@pytest.mark.parametrize("masking", MASKINGS)
@pytest.mark.parametrize("capacity", [120, 11])
def test_the_rgb_device_buffer_draws_the_numpy_buffers_batches(slicing, masking, capacity):
    """The RGB agents' buffer (sac_gpt_rgb.py's, sac_cnn.py's): the same windows from one gather of M + 1 frames (and
    one final frame) as the numpy buffer's two gathers of M, and checkpoints both ways."""
    kw = dict(context_len=4, slicing=slicing, masking=masking, device="cpu", seed=3)
    ours = sac_gpt_rgb.SequenceReplayBuffer(capacity * 2, 2, (6, 6, 3), 3, 2, **kw)
    reference = NumpyFrameReplayBuffer(capacity * 2, 2, (6, 6, 3), 3, 2, **kw)
    acted = feed_frames([ours, reference], 70, seed=capacity)
    for t, (a, b) in enumerate(zip(*acted)):
        assert_equal(a, b, f"acting window at step {t}")
    for draw in range(10):
        assert_equal(fields(ours.sample(32)), fields(reference.sample(32)), f"sample {draw}")
    a, b = ours.state_dict(), reference.state_dict()
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], torch.Tensor):
            assert a[key].dtype == b[key].dtype and torch.equal(a[key], b[key]), key
        else:
            assert a[key] == b[key], key
    restored = sac_gpt_rgb.SequenceReplayBuffer(capacity * 2, 2, (6, 6, 3), 3, 2, **dict(kw, seed=0))
    restored.load_state_dict(b)
    for draw in range(3):
        assert_equal(fields(restored.sample(32)), fields(reference.sample(32)), f"restored sample {draw}")
