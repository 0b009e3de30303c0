"""The replay buffers the off-policy agents used up to 5d41b48 (the state agents', and the RGB agents' with frames):
the stream in numpy arrays on the host, the final observations in a dict, every batch copied to the device. Kept as
the oracle of tests/test_buffer_on_device.py: the agents' torch buffers, whose stream lives on the training device,
must draw the same batches from the same stream."""

from typing import NamedTuple, Optional

import numpy as np
import torch


class Window(NamedTuple):
    obs: torch.Tensor
    prev_actions: torch.Tensor
    prev_rewards: torch.Tensor


class FrameWindow(NamedTuple):
    frames: torch.Tensor
    state: torch.Tensor
    prev_actions: torch.Tensor
    prev_rewards: torch.Tensor


class SequenceBatch(NamedTuple):
    window: Window
    next_window: Window
    read_step: Optional[torch.Tensor]
    actions: torch.Tensor
    rewards: torch.Tensor
    terminations: torch.Tensor
    loss_mask: torch.Tensor


class NumpySequenceReplayBuffer:
    """Each env's stream stored once, in order; windows are gathered by index at sample time (RQ3).

    Per step n of each env: o_n, a_n, the reward of a_n (the token r_{n+1}), terminated, truncated, and the
    step's index within its episode; where an episode ended, its final observation is kept aside (one per episode).
    The slot at the write head holds the pending observation, the one the agent is about to act on, so
    acting reads its context with the same code that builds training windows.

    A worked example (tests/test_td3_gpt.py checks it): context 3, one env whose observations are o_n = n + 1,
    actions a_n = 100 + o_n and the reward of a_n 200 + o_n; episode A is steps 0-1 (terminated at 1), B steps 2-4
    (truncated at 4); the final observation of an episode that ends at step n is 300 + o_n. Tokens are
    (o_n, a_{n-1}, r_n), r_n the reward of a_{n-1}; the heads read the window's last token (read_step 2).

        trained step  slicing (masking)           window                            next window
        2 (B's first) cross_episode (none)        (1,0,0) (2,101,201) (3,0,0)      (2,101,201) (3,0,0) (4,103,203)
        2             cross_episode (zeros)       (0,0,0) (0,0,0) (3,0,0)          (0,0,0) (3,0,0) (4,103,203)
        2             cross_episode (first_obs)   (3,0,0) (3,0,0) (3,0,0)          (3,0,0) (3,0,0) (4,103,203)
        1 (A's last)  cross_episode (none)        (0,0,0) (1,0,0) (2,101,201)      (1,0,0) (2,101,201) (302,102,202)
        4 (B's last)  within_episode (any)        (3,0,0) (4,103,203) (5,104,204)  (4,103,203) (5,104,204) (305,105,205)

    Step -1, before the stream, is zeros under every masking; within_episode trains none of steps 0-3 (fewer than
    2 earlier steps in their episode) but acts on them with the steps seen so far.
    """

    def __init__(self, buffer_size, num_envs, obs_dim, act_dim, *, context_len, slicing, masking, device, seed=0):
        self.capacity = buffer_size // num_envs  # steps per env
        self.num_envs, self.context_len, self.slicing, self.masking = num_envs, context_len, slicing, masking
        self.device = device
        L, E = self.capacity, num_envs
        self.obs = np.zeros((L, E, obs_dim), dtype=np.float32)
        self.actions = np.zeros((L, E, act_dim), dtype=np.float32)
        self.rewards = np.zeros((L, E), dtype=np.float32)
        self.terminations = np.zeros((L, E), dtype=bool)
        self.truncations = np.zeros((L, E), dtype=bool)
        self.episode_step = np.zeros((L, E), dtype=np.int32)  # 0 at an episode's first step
        self.final_obs = {}  # (slot, env) -> final observation of the episode that ended at that step
        self.t = 0  # completed steps per env; step t is the pending one
        self.pending_episode_step = np.zeros(E, dtype=np.int32)
        self.rng = np.random.default_rng(seed)

    def observe(self, obs):
        """Write the observations the envs are about to act on (step t) into the head slot."""
        slot = self.t % self.capacity
        self.obs[slot] = obs
        self.episode_step[slot] = self.pending_episode_step
        for env in range(self.num_envs):
            self.final_obs.pop((slot, env), None)

    def add(self, actions, rewards, terminations, truncations, final_obs):
        """Complete step t; final_obs[env] is read only where that env's episode ended."""
        slot = self.t % self.capacity
        self.actions[slot] = actions
        self.rewards[slot] = rewards
        self.terminations[slot] = terminations
        self.truncations[slot] = truncations
        done = np.logical_or(terminations, truncations)
        for env in np.flatnonzero(done):
            self.final_obs[(slot, env)] = np.array(final_obs[env], dtype=np.float32)
        self.pending_episode_step = np.where(done, 0, self.episode_step[slot] + 1).astype(np.int32)
        self.t += 1

    def end_episodes(self):
        """End every env's episode at the last complete step, as truncated, with the pending observation as its
        final one: for a resumed run, whose envs start new episodes outside the stored stream."""
        last, head = (self.t - 1) % self.capacity, self.t % self.capacity
        for env in range(self.num_envs):
            if self.t > 0 and not (self.terminations[last, env] or self.truncations[last, env]):
                self.truncations[last, env] = True
                self.final_obs[(last, env)] = self.obs[head, env].copy()
        self.pending_episode_step[:] = 0

    def oldest(self):
        """The first step still stored (the head slot overwrote the one before it)."""
        return max(0, self.t - self.capacity + 1)

    def nbytes(self):
        """Bytes of the stored arrays once every slot is written (numpy allocates them as they are)."""
        return sum(
            a.nbytes for a in (self.obs, self.actions, self.rewards, self.terminations, self.truncations, self.episode_step)
        )

    def bytes_per_transition(self):
        row = self.nbytes() / (self.capacity * self.num_envs)
        finals = sum(v.nbytes for v in self.final_obs.values())
        stored = max(1, (self.t - self.oldest()) * self.num_envs)
        return row + finals / stored

    def _tokens(self, n, env, episode_start, shifted):
        """The tokens (o_n, a_{n-1}, r_n) of stream steps n (B, W) of envs env (B, 1), in windows of the episodes that
        began at episode_start (B, 1); a step outside the stored stream is all zeros.

        shifted: a next-step window, in which the step after its episode's last one holds that episode's final
        observation.
        """
        L = self.capacity
        stored = (n >= 0) & (n <= self.t)  # (B, W); step t is the pending observation
        slot, prev_slot = n % L, (n - 1) % L
        obs = np.where(stored[..., None], self.obs[slot, env], 0.0)
        # in a shifted window, step n is the final observation of the window's episode where step n - 1 is a complete
        # step of that episode and ended it
        prev_complete = (n - 1 >= 0) & (n - 1 < self.t)
        prev_in_episode = prev_complete & (n - 1 - self.episode_step[prev_slot, env] == episode_start)
        prev_done = self.terminations[prev_slot, env] | self.truncations[prev_slot, env]
        is_final = shifted & prev_in_episode & prev_done
        for b, w in zip(*np.nonzero(is_final)):
            obs[b, w] = self.final_obs[(slot[b, w] - 1) % L, env[b, 0]]
        has_prev = is_final | (stored & (self.episode_step[slot, env] > 0))  # a_{n-1}, r_n exist in n's episode
        prev_actions = np.where(has_prev[..., None], self.actions[prev_slot, env], 0.0)
        prev_rewards = np.where(has_prev, self.rewards[prev_slot, env], 0.0)
        earlier = n < episode_start  # tokens of earlier episodes (cross-episode slicing only)
        if self.masking != "none":
            fill = 0.0 if self.masking == "zeros" else self.obs[episode_start % L, env]  # first_obs
            obs = np.where(earlier[..., None], fill, obs)
            prev_actions = np.where(earlier[..., None], 0.0, prev_actions)
            prev_rewards = np.where(earlier, 0.0, prev_rewards)
        return Window(
            *(torch.as_tensor(x, dtype=torch.float32, device=self.device) for x in (obs, prev_actions, prev_rewards))
        )

    def _window_starts(self, steps, env):
        """For steps (B, 1) of envs (B, 1): the first stream step of the window that trains (or acts at) each step, and
        the first step of its episode."""
        episode_start = steps - self.episode_step[steps % self.capacity, env]
        if self.slicing == "cross_episode":
            first = steps - self.context_len + 1
        else:  # within the episode: the policy acts on the steps seen so far
            first = np.maximum(episode_start, steps - self.context_len + 1)
        return first, episode_start

    def acting_window(self):
        """The context of the pending step of every env, and the position to read: the same rule as training."""
        steps = np.full((self.num_envs, 1), self.t)
        env = np.arange(self.num_envs)[:, None]
        first, episode_start = self._window_starts(steps, env)
        n = first + np.arange(self.context_len)
        read_step = torch.as_tensor((steps - first)[:, 0], device=self.device)
        return self._tokens(n, env, episode_start, shifted=False), read_step

    def gather(self, steps, env):
        """The training batch of steps (B,) of envs (B,): windows, next-step windows, targets and loss mask."""
        steps, env = steps[:, None], env[:, None]  # (B, 1)
        M, L = self.context_len, self.capacity
        if self.slicing == "every_token":  # the window starting at each step: a loss at each of its steps
            episode_start = steps - self.episode_step[steps % L, env]
            n = steps + np.arange(M)  # (B, M) stream steps of the windows
            trained = n  # (B, K = M)
            loss_mask = (n < self.t) & (n - self.episode_step[n % L, env] == episode_start)  # none past the episode
            read_step = None
        else:  # the window ending at each step: a loss at that step only
            first, episode_start = self._window_starts(steps, env)
            n = first + np.arange(M)  # (B, M)
            trained = steps  # (B, K = 1)
            loss_mask = np.ones_like(steps, dtype=bool)
            read_step = torch.as_tensor((steps - first)[:, 0], device=self.device)
        slot = trained % L

        def tensor(x):  # x (B, K, ...) of the trained steps, zero where no loss is taken: no stale ring slot reaches a batch
            keep = loss_mask.reshape(loss_mask.shape + (1,) * (x.ndim - 2))
            return torch.as_tensor(np.where(keep, x, 0), dtype=torch.float32, device=self.device)

        return SequenceBatch(
            window=self._tokens(n, env, episode_start, shifted=False),
            next_window=self._tokens(n + 1, env, episode_start, shifted=True),
            read_step=read_step,
            actions=tensor(self.actions[slot, env]),
            rewards=tensor(self.rewards[slot, env]),
            terminations=tensor(self.terminations[slot, env]),
            loss_mask=tensor(loss_mask),
        )

    def sample(self, batch_size):
        """Uniform over stored steps that the slicing trains; within_episode rejects steps with a short history."""
        lo, hi = self.oldest(), self.t  # steps lo..t-1 are complete, step t is the pending observation
        if self.t >= self.capacity and self.slicing != "every_token":
            lo += self.context_len - 1  # their windows must not reach overwritten steps
        steps = np.empty(0, dtype=np.int64)
        env = np.empty(0, dtype=np.int64)
        for _ in range(1000):
            s, e = self.rng.integers(lo, hi, size=batch_size), self.rng.integers(self.num_envs, size=batch_size)
            if self.slicing == "within_episode":
                keep = self.episode_step[s % self.capacity, e] >= self.context_len - 1
                s, e = s[keep], e[keep]
            steps, env = np.concatenate([steps, s]), np.concatenate([env, e])
            if len(steps) >= batch_size:
                return self.gather(steps[:batch_size], env[:batch_size])
        raise RuntimeError(
            f"within_episode slicing found no step with {self.context_len - 1} earlier steps in its episode: "
            "episodes are shorter than --context-len; use a shorter context or cross_episode slicing"
        )

    def state_dict(self):
        # only the slots written so far (steps 0..t, the pending one included): a checkpoint holds the run's steps,
        # not the zeros of a capacity that is sized for 1M-step runs
        n = min(self.t + 1, self.capacity)
        keys = sorted(self.final_obs)
        return {
            "obs": torch.from_numpy(self.obs[:n]),
            "actions": torch.from_numpy(self.actions[:n]),
            "rewards": torch.from_numpy(self.rewards[:n]),
            "terminations": torch.from_numpy(self.terminations[:n]),
            "truncations": torch.from_numpy(self.truncations[:n]),
            "episode_step": torch.from_numpy(self.episode_step[:n]),
            "final_keys": torch.tensor(keys, dtype=torch.int64).reshape(-1, 2),
            "final_obs": torch.from_numpy(np.stack([self.final_obs[k] for k in keys]) if keys else self.obs[:0, 0]),
            "t": self.t,
            "pending_episode_step": torch.from_numpy(self.pending_episode_step),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state):
        for name in ("obs", "actions", "rewards", "terminations", "truncations", "episode_step", "pending_episode_step"):
            getattr(self, name)[: len(state[name])] = state[name].numpy()  # the rest stay unwritten (zeros)
        keys = [tuple(k) for k in state["final_keys"].tolist()]
        self.final_obs = {k: v for k, v in zip(keys, state["final_obs"].numpy())}
        self.t = state["t"]
        self.rng.bit_generator.state = state["rng"]


class NumpyFrameReplayBuffer(NumpySequenceReplayBuffer):
    # the index arithmetic (oldest, _window_starts, acting_window, gather, sample) is the state buffer's, word for word
    """Each env's stream stored once, in order; windows are gathered by index at sample time (RQ3).

    Per step n of each env: o_n (its camera frame as uint8, once, and its state vector), a_n, the reward of a_n
    (the token r_{n+1}), terminated, truncated, and the step's index within its episode; where an episode ended, its final
    observation (frame and state) is kept aside (one per episode).
    The slot at the write head holds the pending observation, the one the agent is about to act on, so
    acting reads its context with the same code that builds training windows.

    A worked example (tests/test_td3_gpt.py checks it): context 3, one env whose observations are o_n = n + 1,
    actions a_n = 100 + o_n and the reward of a_n 200 + o_n; episode A is steps 0-1 (terminated at 1), B steps 2-4
    (truncated at 4); the final observation of an episode that ends at step n is 300 + o_n. Tokens are
    (o_n, a_{n-1}, r_n), r_n the reward of a_{n-1}; the heads read the window's last token (read_step 2).

        trained step  slicing (masking)           window                            next window
        2 (B's first) cross_episode (none)        (1,0,0) (2,101,201) (3,0,0)      (2,101,201) (3,0,0) (4,103,203)
        2             cross_episode (zeros)       (0,0,0) (0,0,0) (3,0,0)          (0,0,0) (3,0,0) (4,103,203)
        2             cross_episode (first_obs)   (3,0,0) (3,0,0) (3,0,0)          (3,0,0) (3,0,0) (4,103,203)
        1 (A's last)  cross_episode (none)        (0,0,0) (1,0,0) (2,101,201)      (1,0,0) (2,101,201) (302,102,202)
        4 (B's last)  within_episode (any)        (3,0,0) (4,103,203) (5,104,204)  (4,103,203) (5,104,204) (305,105,205)

    Step -1, before the stream, is zeros under every masking; within_episode trains none of steps 0-3 (fewer than
    2 earlier steps in their episode) but acts on them with the steps seen so far.
    """

    def __init__(
        self, buffer_size, num_envs, frame_shape, state_dim, act_dim, *, context_len, slicing, masking, device, seed=0
    ):
        self.capacity = buffer_size // num_envs  # steps per env
        self.num_envs, self.context_len, self.slicing, self.masking = num_envs, context_len, slicing, masking
        self.device = device
        L, E = self.capacity, num_envs
        self.frames = np.zeros((L, E, *frame_shape), dtype=np.uint8)
        self.state = np.zeros((L, E, state_dim), dtype=np.float32)
        self.actions = np.zeros((L, E, act_dim), dtype=np.float32)
        self.rewards = np.zeros((L, E), dtype=np.float32)
        self.terminations = np.zeros((L, E), dtype=bool)
        self.truncations = np.zeros((L, E), dtype=bool)
        self.episode_step = np.zeros((L, E), dtype=np.int32)  # 0 at an episode's first step
        self.final_obs = {}  # (slot, env) -> final (frame, state) of the episode that ended at that step
        self.t = 0  # completed steps per env; step t is the pending one
        self.pending_episode_step = np.zeros(E, dtype=np.int32)
        self.rng = np.random.default_rng(seed)

    def observe(self, obs):
        """Write the observations the envs are about to act on (step t) into the head slot."""
        slot = self.t % self.capacity
        self.frames[slot] = obs["rgb"]
        self.state[slot] = obs.get("state", 0.0)  # no 'state' without --include-state
        self.episode_step[slot] = self.pending_episode_step
        for env in range(self.num_envs):
            self.final_obs.pop((slot, env), None)

    def add(self, actions, rewards, terminations, truncations, final_obs):
        """Complete step t; final_obs[env] is read only where that env's episode ended."""
        slot = self.t % self.capacity
        self.actions[slot] = actions
        self.rewards[slot] = rewards
        self.terminations[slot] = terminations
        self.truncations[slot] = truncations
        done = np.logical_or(terminations, truncations)
        for env in np.flatnonzero(done):
            self.final_obs[(slot, env)] = (
                np.array(final_obs[env]["rgb"], dtype=np.uint8),
                np.array(final_obs[env].get("state", ()), dtype=np.float32),
            )
        self.pending_episode_step = np.where(done, 0, self.episode_step[slot] + 1).astype(np.int32)
        self.t += 1

    def end_episodes(self):
        """End every env's episode at the last complete step, as truncated, with the pending observation as its
        final one: for a resumed run, whose envs start new episodes outside the stored stream."""
        last, head = (self.t - 1) % self.capacity, self.t % self.capacity
        for env in range(self.num_envs):
            if self.t > 0 and not (self.terminations[last, env] or self.truncations[last, env]):
                self.truncations[last, env] = True
                self.final_obs[(last, env)] = (self.frames[head, env].copy(), self.state[head, env].copy())
        self.pending_episode_step[:] = 0

    def nbytes(self):
        """Bytes of the stored arrays once every slot is written (numpy allocates them as they are)."""
        return sum(
            a.nbytes
            for a in (
                self.frames,
                self.state,
                self.actions,
                self.rewards,
                self.terminations,
                self.truncations,
                self.episode_step,
            )
        )

    def bytes_per_transition(self):
        row = self.nbytes() / (self.capacity * self.num_envs)
        finals = sum(frame.nbytes + state.nbytes for frame, state in self.final_obs.values())
        stored = max(1, (self.t - self.oldest()) * self.num_envs)
        return row + finals / stored

    def _tokens(self, n, env, episode_start, shifted):
        """The tokens (o_n, a_{n-1}, r_n) of stream steps n (B, W) of envs env (B, 1), in windows of the episodes that
        began at episode_start (B, 1); a step outside the stored stream is all zeros.

        shifted: a next-step window, in which the step after its episode's last one holds that episode's final
        observation.
        """
        L = self.capacity
        stored = (n >= 0) & (n <= self.t)  # (B, W); step t is the pending observation
        slot, prev_slot = n % L, (n - 1) % L
        frames = np.where(stored[..., None, None, None], self.frames[slot, env], 0)
        state = np.where(stored[..., None], self.state[slot, env], 0.0)
        # in a shifted window, step n is the final observation of the window's episode where step n - 1 is a complete
        # step of that episode and ended it
        prev_complete = (n - 1 >= 0) & (n - 1 < self.t)
        prev_in_episode = prev_complete & (n - 1 - self.episode_step[prev_slot, env] == episode_start)
        prev_done = self.terminations[prev_slot, env] | self.truncations[prev_slot, env]
        is_final = shifted & prev_in_episode & prev_done
        for b, w in zip(*np.nonzero(is_final)):
            frames[b, w], state[b, w] = self.final_obs[(slot[b, w] - 1) % L, env[b, 0]]
        has_prev = is_final | (stored & (self.episode_step[slot, env] > 0))  # a_{n-1}, r_n exist in n's episode
        prev_actions = np.where(has_prev[..., None], self.actions[prev_slot, env], 0.0)
        prev_rewards = np.where(has_prev, self.rewards[prev_slot, env], 0.0)
        earlier = n < episode_start  # tokens of earlier episodes (cross-episode slicing only)
        if self.masking != "none":
            first = episode_start % L
            frame_fill, state_fill = (self.frames[first, env], self.state[first, env])  # first_obs
            if self.masking == "zeros":
                frame_fill, state_fill = 0, 0.0
            frames = np.where(earlier[..., None, None, None], frame_fill, frames)
            state = np.where(earlier[..., None], state_fill, state)
            prev_actions = np.where(earlier[..., None], 0.0, prev_actions)
            prev_rewards = np.where(earlier, 0.0, prev_rewards)
        frames = torch.as_tensor(frames, dtype=torch.uint8, device=self.device)  # uint8: the CNN scales them
        return FrameWindow(
            frames, *(torch.as_tensor(x, dtype=torch.float32, device=self.device) for x in (state, prev_actions, prev_rewards))
        )

    def state_dict(self):
        # only the slots written so far (steps 0..t, the pending one included): a checkpoint holds the run's steps,
        # not the zeros of a capacity that is sized for 1M-step runs
        n = min(self.t + 1, self.capacity)
        keys = sorted(self.final_obs)
        return {
            "frames": torch.from_numpy(self.frames[:n]),
            "state": torch.from_numpy(self.state[:n]),
            "actions": torch.from_numpy(self.actions[:n]),
            "rewards": torch.from_numpy(self.rewards[:n]),
            "terminations": torch.from_numpy(self.terminations[:n]),
            "truncations": torch.from_numpy(self.truncations[:n]),
            "episode_step": torch.from_numpy(self.episode_step[:n]),
            "final_keys": torch.tensor(keys, dtype=torch.int64).reshape(-1, 2),
            "final_frames": torch.from_numpy(np.stack([self.final_obs[k][0] for k in keys]) if keys else self.frames[:0, 0]),
            "final_state": torch.from_numpy(np.stack([self.final_obs[k][1] for k in keys]) if keys else self.state[:0, 0]),
            "t": self.t,
            "pending_episode_step": torch.from_numpy(self.pending_episode_step),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state):
        for name in (
            "frames",
            "state",
            "actions",
            "rewards",
            "terminations",
            "truncations",
            "episode_step",
            "pending_episode_step",
        ):
            getattr(self, name)[: len(state[name])] = state[name].numpy()  # the rest stay unwritten (zeros)
        keys = [tuple(k) for k in state["final_keys"].tolist()]
        self.final_obs = {k: v for k, v in zip(keys, zip(state["final_frames"].numpy(), state["final_state"].numpy()))}
        self.t = state["t"]
        self.rng.bit_generator.state = state["rng"]
