# Online Decision Transformer (Zheng, Zhang and Grover, ICML 2022), in one file (CleanRL style): the paper's ODT baseline.
# Paper: "A New Perspective on Transformers in Online Reinforcement Learning for Continuous Control".
"""ODT: a return-conditioned GPT policy trained by maximum likelihood on replayed trajectory segments.

The paper compares TD3-GPT with ODT on MuJoCo and notes that ODT "is not fully online": the published ODT
pretrains on an offline data set and then finetunes online. This file is that algorithm with its published
settings (the ODT paper and the settings of its authors' reference code, facebookresearch/online-dt, main.py):

  * Tokens: three per step, (R_n, o_n, a_n), return-to-go, observation and action, each a linear embedding plus a
    learned embedding of the step's index in its episode, then a LayerNorm; a causal GPT over K = 20 steps
    (60 tokens); the action of step n is predicted from the token of o_n, which sees R_<=n, o_<=n, a_<n only.
  * Policy: a tanh-squashed diagonal Gaussian (log-std squashed into [-5, 2]); loss = -(mean log-likelihood of the
    replayed actions + temperature * mean entropy), both over every real position of the sampled segments; the
    temperature is tuned by a Lagrangian against the target entropy -act_dim (its own Adam, lr 1e-4).
  * Optimiser: LAMB (lr 1e-4, weight decay 5e-4, eps 1e-8), linear warm-up over 10000 updates, gradient norm
    clipped at 0.25, batch 256, dropout 0.1, ReLU feed-forward of 4 x d, d = 512, 4 layers, 4 heads.
  * Replay: the most recent --replay-size (1000) trajectories (a count of trajectories, not steps), the oldest
    evicted first; a trajectory is drawn with probability proportional to its length and a segment start
    uniformly in it; the return-to-go of every step is relabelled in hindsight from the rewards the trajectory
    achieved (undiscounted), divided by --rtg-scale (1000).
  * Online phase: each iteration rolls out one whole episode, sampling actions conditioned on --online-rtg, adds it
    to the replay, then makes --updates-per-rollout (300) updates. Evaluation acts with the Gaussian's mean,
    conditioned on --eval-rtg; both act on the last --eval-context-len (5) steps of the episode.
  * Offline pretraining: --pretrain-buffer PATH reads the replay buffer of any checkpoint this project's agents
    write with --save-model --save-buffer (e.g. a baselines/td3_mlp.py run), splits it into trajectories and makes
    --pretrain-updates (5000) updates on them before the online phase; the replay starts with them (the
    highest-return --replay-size of them). Without it ODT starts online from --prefill-episodes random-policy
    episodes: that is NOT the published setting (ODT always starts from offline data).

Choices the paper leaves open, made here:
  * The timestep embedding follows the ODT paper (DT's architecture); the reference code's default (ordering 0)
    adds no timestep or position embedding at all. Indices >= the env's episode limit share its last embedding.
  * The entropy of the squashed Gaussian at a position is estimated from one reparameterised sample,
    -log pi(a~), as in the reference code; the reference averages it over padding positions too, here it is
    averaged over real positions only, like the log-likelihood.
  * Replayed actions are clipped to (1 - 1e-6) of the action box before the inverse tanh (the reference clamps them
    to the action range +- 1e-6). The reference assumes a [-1, 1] box; here the tanh output is rescaled to the
    env's box, and the log-likelihood and entropy are those of the normalised action (a - bias) / scale, so the
    target entropy -act_dim means the same on every env.
  * Observations are normalised by the mean and std of the trajectories the run starts from (the offline data, or
    the random prefill) and these stay fixed, as the reference keeps the offline data's statistics.
  * Segments shorter than K (at an episode's end) are padded on the left with zeros and masked, as in the
    reference; a padded token attends to itself only, real tokens never attend to padding.
  * Acting builds its context with the code that builds training segments (segment()): the last
    --eval-context-len steps of the current episode, the running return-to-go (target minus the rewards received
    so far), the current action slot zero; since attention is causal and padding masked, the action is the one
    training predicts at that step of a segment starting --eval-context-len - 1 steps earlier.
  * Reading a checkpoint's ring buffer: each env's stream from the oldest stored step to the last complete one is
    cut at every termination or truncation; an episode cut at its start by the ring (its first steps overwritten)
    is kept with its true step indices (its return-to-go is exact, the rest of the episode is stored); an episode
    still in progress at the head is dropped (its return is not known).
  * --eval-rtg and --online-rtg default to the ODT paper's values for Hopper, HalfCheetah, Walker2d and Ant (any
    version, and their -P/-V POMDP ids). For Pendulum (and -P/-V) they default to 0, the largest return Pendulum
    allows (every reward is <= 0; ODT's online target of twice the eval one has no meaning below 0); for any other
    env both flags must be given.
  * --total-timesteps counts online env steps (the random prefill included, pretraining excluded); the last rollout
    stops at the budget, and the steps it took are stored as a trajectory ended there.
  * One env (ODT rolls out one episode per iteration, num_online_rollouts = 1); --eval-freq and --checkpoint-freq
    are in env steps and act at the first iteration end past each multiple.
  * --resume continues a run with the checkpoint's own arguments except --cuda (this machine's choice); continuing the
    online phase needs the replay in the checkpoint (--save-buffer); a run resumed during pretraining re-reads
    --pretrain-buffer.
  * SIGTERM (a job's time limit, a preemption, `kill`) ends the run after the pretraining update or the online
    iteration it is in, with a checkpoint of it under --save-model (exit status 143), so --resume loses no work.
"""

import math
import os
import random
import sys
import time
from dataclasses import asdict, dataclass
from typing import NamedTuple, Optional

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro
from torch.utils.tensorboard import SummaryWriter

# run as `python baselines/odt.py`: the repository root holds pomdp_wrappers.py
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import pomdp_wrappers  # noqa: E402, F401  (registers the MuJoCo-POMDP ids, e.g. HalfCheetah-P-v4)
import run_utils  # noqa: E402

SCRIPT = os.path.basename(__file__)
"""this script's name: checkpoints record it, and --resume refuses another script's"""
CHECKPOINT_FORMAT = 1
"""the layout of this script's checkpoints: --resume and --eval-checkpoint refuse any other"""
RTG_TARGETS = {
    "Hopper": (3600.0, 7200.0),
    "HalfCheetah": (6000.0, 12000.0),
    "Walker2d": (5000.0, 10000.0),
    "Ant": (6000.0, 12000.0),
    "Pendulum": (0.0, 0.0),
}
"""(eval, online) return targets by env family: the ODT paper's MuJoCo values (its reference settings: hopper
3600/7200 are main.py's defaults); Pendulum: 0, the largest return it allows (this project's rule)"""
MAX_EP_LEN = 1000
"""timestep embeddings when the env has no episode limit (the reference's MAX_EPISODE_LEN)"""
ACTION_EPS = 1e-6
"""replayed actions are clipped to (1 - ACTION_EPS) of the box before the inverse tanh"""


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=False`"""
    cuda: bool = True
    """if toggled, cuda will be enabled by default"""
    tf32: bool = False
    """TensorFloat-32 in CUDA matmuls and cuDNN convolutions (10 mantissa bits, not 23; faster on recent GPUs); off: float32"""
    threads: Optional[int] = None
    """torch's CPU threads (None: OMP_NUM_THREADS, else the CPUs this process may use, from affinity mask and cgroup)"""
    track: bool = False
    """if toggled, this experiment will be tracked with Weights and Biases"""
    wandb_project_name: str = "transformers-online-rl"
    """the wandb's project name"""
    wandb_entity: Optional[str] = None
    """the entity (team) of wandb's project"""
    capture_video: bool = False
    """whether to capture videos of the agent performances (check out `videos` folder)"""
    save_model: bool = False
    """whether to save checkpoints into the `runs/{run_name}` folder (periodic `checkpoint.pt` and the final model)"""

    # Algorithm specific arguments
    env_id: str = "HalfCheetah-v4"
    """the id of the environment (gymnasium Box env, MuJoCo or a MuJoCo-POMDP id such as HalfCheetah-P-v4)"""
    total_timesteps: int = 1000000
    """online env steps of the experiment (random prefill included, offline pretraining not); this project's MuJoCo budget"""
    learning_rate: float = 1e-4
    """LAMB's learning rate (ODT reference: 1e-4)"""
    weight_decay: float = 5e-4
    """LAMB's weight decay (ODT reference: 5e-4)"""
    warmup_steps: int = 10000
    """linear learning-rate warm-up over this many updates, pretraining and online together (ODT reference: 10000)"""
    batch_size: int = 256
    """segments per update (ODT reference: 256)"""
    grad_clip: float = 0.25
    """clip the gradient norm of the policy's parameters at this (ODT reference: 0.25)"""
    init_temperature: float = 0.1
    """initial entropy temperature (ODT reference: 0.1)"""
    temperature_lr: float = 1e-4
    """Adam learning rate of the log-temperature (ODT reference: 1e-4)"""
    rtg_scale: float = 1000.0
    """returns-to-go are divided by this (ODT reference: reward scale 0.001 on MuJoCo)"""
    eval_rtg: Optional[float] = None
    """return target of evaluation episodes (None: RTG_TARGETS by env family, the ODT paper's values)"""
    online_rtg: Optional[float] = None
    """return target of exploration rollouts (None: RTG_TARGETS by env family, the ODT paper's values)"""
    replay_size: int = 1000
    """the replay keeps this many most recent trajectories (ODT reference: 1000)"""
    updates_per_rollout: int = 300
    """gradient updates after each online rollout (ODT reference: num_updates_per_online_iter 300)"""
    pretrain_buffer: Optional[str] = None
    """offline data: a checkpoint of a --save-model --save-buffer run (None: online from random episodes, not ODT's setting)"""
    pretrain_updates: int = 5000
    """offline updates on --pretrain-buffer before the online phase (ODT reference: 1 pretrain iteration of 5000)"""
    prefill_episodes: int = 10
    """without --pretrain-buffer: random-policy episodes that seed the replay before the first update (not ODT's setting)"""

    # GPT
    context_len: int = 20
    """K, steps per training segment, three tokens each (ODT reference: 20)"""
    eval_context_len: int = 5
    """steps of the current episode the policy acts on, in rollouts and evaluation (ODT reference: 5)"""
    n_layer: int = 4
    """transformer blocks (ODT reference: 4)"""
    n_head: int = 4
    """attention heads (ODT reference: 4; must divide d_model)"""
    d_model: int = 512
    """embedding width (ODT reference: embed_dim 512)"""
    d_ff: Optional[int] = None
    """feed-forward width (None: 4 x d_model, ODT reference's n_inner)"""
    dropout: float = 0.1
    """dropout of embeddings, attention output and feed-forward (ODT reference: 0.1)"""

    # Evaluation, logging and checkpoints
    eval_freq: int = 10000
    """evaluate the deterministic policy at the first iteration end past every this many env steps (0: only at the end)"""
    eval_episodes: int = 10
    """the number of evaluation episodes (ODT reference: 10; the paper uses 100)"""
    early_steps: int = 14
    """log the mean eval reward of each of the first this many steps of an episode (RQ3's measure)"""
    checkpoint_freq: int = 50000
    """with --save-model, write `checkpoint.pt` at the first iteration end past every this many env steps"""
    pretrain_checkpoint_freq: int = 1000
    """with --save-model, write `checkpoint.pt` every this many pretraining updates"""
    save_buffer: bool = False
    """with --save-model, also store the replay trajectories in checkpoints (needed to resume the online phase)"""
    resume: Optional[str] = None
    """path of a checkpoint to continue a killed run from (its own arguments are used)"""
    eval_checkpoint: Optional[str] = None
    """evaluation-only mode: load this checkpoint, run --eval-episodes episodes, print the result, exit"""


def make_env(env_id, seed, capture_video, run_name):
    if capture_video:
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo rendering
        env = gym.make(env_id, render_mode="rgb_array")
        env = gym.wrappers.RecordVideo(env, f"videos/{run_name}")
    else:
        env = gym.make(env_id)
    env = gym.wrappers.RecordEpisodeStatistics(env)
    env.action_space.seed(seed)
    return env


def env_family(env_id):
    """Hopper-v4, Hopper-P-v4, Hopper-v5 -> Hopper."""
    return env_id.split("-")[0]


def rtg_targets(args):
    """(eval, online) return targets: the flags, else RTG_TARGETS of the env's family."""
    default = RTG_TARGETS.get(env_family(args.env_id), (None, None))
    return (
        args.eval_rtg if args.eval_rtg is not None else default[0],
        args.online_rtg if args.online_rtg is not None else default[1],
    )


def check_args(args):
    """Fail before any work, in one line that says what to change."""
    if args.n_layer < 1 or args.d_model < 1 or args.n_head < 1 or (args.d_ff is not None and args.d_ff < 1):
        raise ValueError("--n-layer, --n-head, --d-model and --d-ff must be >= 1")
    if args.d_model % args.n_head != 0:
        raise ValueError(f"--n-head {args.n_head} does not divide --d-model {args.d_model}: pick heads that divide the width")
    if args.context_len < 1 or not 1 <= args.eval_context_len <= args.context_len:
        raise ValueError(
            f"--context-len must be >= 1 and --eval-context-len in 1..--context-len (got {args.context_len}, "
            f"{args.eval_context_len})"
        )
    if not 0.0 <= args.dropout < 1.0:
        raise ValueError(f"--dropout must be in [0, 1) (got {args.dropout})")
    if args.batch_size < 1 or args.replay_size < 1 or args.updates_per_rollout < 0 or args.eval_episodes < 1:
        raise ValueError("--batch-size, --replay-size and --eval-episodes must be >= 1, --updates-per-rollout >= 0")
    if args.pretrain_updates < 0 or args.prefill_episodes < 0 or args.warmup_steps < 1:
        raise ValueError("--pretrain-updates and --prefill-episodes must be >= 0, --warmup-steps >= 1")
    if args.pretrain_buffer is None and args.prefill_episodes < 1 and not (args.resume or args.eval_checkpoint):
        raise ValueError("without --pretrain-buffer, --prefill-episodes must be >= 1 (the replay needs trajectories)")
    if args.learning_rate <= 0 or args.temperature_lr <= 0 or args.init_temperature <= 0 or args.grad_clip <= 0:
        raise ValueError("--learning-rate, --temperature-lr, --init-temperature and --grad-clip must be > 0")
    if args.weight_decay < 0 or args.rtg_scale <= 0:
        raise ValueError("--weight-decay must be >= 0 and --rtg-scale > 0")
    if args.total_timesteps < 1 or args.eval_freq < 0 or args.early_steps < 0:
        raise ValueError("--total-timesteps must be >= 1, --eval-freq and --early-steps >= 0")
    if args.checkpoint_freq < 1 or args.pretrain_checkpoint_freq < 1:
        raise ValueError("--checkpoint-freq and --pretrain-checkpoint-freq must be >= 1")
    for flag, path in (
        ("--resume", args.resume),
        ("--eval-checkpoint", args.eval_checkpoint),
        ("--pretrain-buffer", args.pretrain_buffer),
    ):
        if path is not None and not os.path.isfile(path):
            raise ValueError(f"{flag} {path}: no such checkpoint file")
    if args.env_id not in gym.registry:
        raise ValueError(
            f"unknown env id {args.env_id!r}: use a registered gymnasium id (e.g. HalfCheetah-v4, Pusher-v5) "
            f"or a MuJoCo-POMDP id (e.g. HalfCheetah-P-v4, Pendulum-P-v1)"
        )
    if None in rtg_targets(args):
        raise ValueError(
            f"no published return targets for {args.env_id}: give --eval-rtg and --online-rtg "
            f"(defaults exist for {', '.join(RTG_TARGETS)})"
        )


def check_env(env_id):
    """The agent needs a Box action space and a flat Box observation."""
    try:
        env = gym.make(env_id)
    except Exception as e:  # e.g. Pusher-v4 needs mujoco<3 under gymnasium 1.x
        hint = "; for Pusher use Pusher-v5" if env_id.startswith("Pusher") else ""
        raise ValueError(f"cannot make env {env_id!r} ({type(e).__name__}: {e}){hint}") from None
    obs_space, act_space = env.observation_space, env.action_space
    env.close()
    if not isinstance(act_space, gym.spaces.Box):
        raise ValueError(f"{env_id} has a {type(act_space).__name__} action space: ODT needs continuous (Box) actions")
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(f"{env_id} has a {obs_space} observation: this agent needs a flat Box observation vector")


def env_spec(env_id):
    """obs_dim, act_dim, action low and high, the episode limit that sizes the timestep embedding."""
    env = gym.make(env_id)
    spec = (
        int(np.prod(env.observation_space.shape)),
        int(np.prod(env.action_space.shape)),
        env.action_space.low.astype(np.float32),
        env.action_space.high.astype(np.float32),
        env.spec.max_episode_steps or MAX_EP_LEN,
    )
    env.close()
    return spec


# ---------------------------------------------------------------- trajectories, segments and the replay


def returns_to_go(rewards):
    """Hindsight relabelling: R_n = r_n + r_{n+1} + ... + r_{T-1}, the (undiscounted) return still to come."""
    return np.cumsum(np.asarray(rewards, dtype=np.float64)[::-1])[::-1].astype(np.float32)


class Trajectory(NamedTuple):
    obs: np.ndarray  # (T, obs_dim)
    actions: np.ndarray  # (T, act_dim)
    rewards: np.ndarray  # (T,)
    timesteps: np.ndarray  # (T,) index of each step in its episode (0 first, unless the start was cut off)
    rtg: np.ndarray  # (T,) returns-to-go; relabelled in hindsight for stored trajectories, targets while acting


def make_trajectory(obs, actions, rewards, timesteps=None):
    """A finished trajectory, its returns-to-go relabelled from the rewards it achieved."""
    rewards = np.asarray(rewards, dtype=np.float32)
    timesteps = np.arange(len(rewards)) if timesteps is None else np.asarray(timesteps)
    return Trajectory(
        np.asarray(obs, np.float32),
        np.asarray(actions, np.float32),
        rewards,
        timesteps.astype(np.int64),
        returns_to_go(rewards),
    )


class Segments(NamedTuple):
    """A batch of K-step segments, left-padded: (B, K, ...) each; mask 1.0 at real steps."""

    rtg: torch.Tensor  # (B, K) scaled returns-to-go
    obs: torch.Tensor  # (B, K, obs_dim) normalised observations
    actions: torch.Tensor  # (B, K, act_dim)
    timesteps: torch.Tensor  # (B, K) int64
    mask: torch.Tensor  # (B, K)


def segment(traj, start, length, K, obs_mean, obs_std, rtg_scale, max_ep_len):
    """Steps start..start+length-1 of traj (cut at its end) as arrays of K steps, padded on the left with zeros.

    Training and acting both build their inputs here (acting: the last steps of the episode so far)."""
    stop = min(start + length, len(traj.rewards))
    n = stop - start
    pad = K - n
    obs = np.zeros((K, traj.obs.shape[1]), np.float32)
    actions = np.zeros((K, traj.actions.shape[1]), np.float32)
    rtg = np.zeros(K, np.float32)
    timesteps = np.zeros(K, np.int64)
    mask = np.zeros(K, np.float32)
    obs[pad:] = (traj.obs[start:stop] - obs_mean) / obs_std
    actions[pad:] = traj.actions[start:stop]
    rtg[pad:] = traj.rtg[start:stop] / rtg_scale
    timesteps[pad:] = np.minimum(traj.timesteps[start:stop], max_ep_len - 1)
    mask[pad:] = 1.0
    return rtg, obs, actions, timesteps, mask


def stack_segments(parts, device):
    return Segments(*(torch.as_tensor(np.stack(x), device=device) for x in zip(*parts)))


class TrajectoryReplay:
    """The most recent `capacity` trajectories; sampled with probability proportional to length (ODT's replay)."""

    def __init__(self, capacity, seed=0):
        self.capacity = capacity
        self.trajectories = []  # oldest first
        self.rng = np.random.default_rng(seed)

    def __len__(self):
        return len(self.trajectories)

    def add(self, traj):
        """Append one trajectory; past capacity the oldest one is evicted."""
        self.trajectories.append(traj)
        if len(self.trajectories) > self.capacity:
            self.trajectories.pop(0)

    def add_offline(self, trajectories):
        """Seed the replay with offline data: the highest-return `capacity` of them, lowest return first, so the
        lowest-return ones are evicted first (as the reference's initial buffer)."""
        best = sorted(trajectories, key=lambda tr: float(tr.rewards.sum()))[-self.capacity :]
        for traj in best:
            self.add(traj)

    def steps(self):
        return sum(len(tr.rewards) for tr in self.trajectories)

    def sample(self, batch_size, K, obs_mean, obs_std, rtg_scale, max_ep_len, device):
        lengths = np.array([len(tr.rewards) for tr in self.trajectories], dtype=np.float64)
        which = self.rng.choice(len(self.trajectories), size=batch_size, p=lengths / lengths.sum())
        parts = []
        for i in which:
            traj = self.trajectories[i]
            start = int(self.rng.integers(len(traj.rewards)))  # uniform over the trajectory's steps
            parts.append(segment(traj, start, K, K, obs_mean, obs_std, rtg_scale, max_ep_len))
        return stack_segments(parts, device)

    def state_dict(self):
        trajs = self.trajectories
        cat = lambda name: torch.from_numpy(np.concatenate([getattr(tr, name) for tr in trajs]))  # noqa: E731
        return {
            "lengths": torch.tensor([len(tr.rewards) for tr in trajs], dtype=torch.int64),
            "obs": cat("obs"),
            "actions": cat("actions"),
            "rewards": cat("rewards"),
            "timesteps": cat("timesteps"),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state):
        self.trajectories = []
        ends = np.cumsum(state["lengths"].numpy())
        for lo, hi in zip(np.concatenate([[0], ends[:-1]]), ends):
            self.trajectories.append(
                make_trajectory(
                    state["obs"][lo:hi].numpy(),
                    state["actions"][lo:hi].numpy(),
                    state["rewards"][lo:hi].numpy(),
                    state["timesteps"][lo:hi].numpy(),
                )
            )
        self.rng.bit_generator.state = state["rng"]


def buffer_trajectories(buffer):
    """The trajectories in a project agent's SequenceReplayBuffer.state_dict() (a ring of L steps per env; until the
    ring is full, a state_dict holds only its first t + 1 slots, and L = t + 1 reads them the same way).

    Per env, the stored steps are oldest..t-1 (the head slot t % L holds the pending observation, which overwrote
    step t - L); the stream is cut after every terminated or truncated step. The first episode may have lost its
    first steps to the ring: it is kept with its true step indices. The episode still running at the head is
    dropped: its return is not known. Returns (trajectories, number of dropped steps)."""
    obs, actions, rewards = buffer["obs"].numpy(), buffer["actions"].numpy(), buffer["rewards"].numpy()
    done = buffer["terminations"].numpy() | buffer["truncations"].numpy()
    episode_step = buffer["episode_step"].numpy()
    L, E = rewards.shape
    t = int(buffer["t"])
    oldest = max(0, t - L + 1)
    trajectories, dropped = [], 0
    for env in range(E):
        start = oldest
        for n in range(oldest, t):
            if done[n % L, env]:
                slots = np.arange(start, n + 1) % L
                steps = episode_step[slots, env]
                if np.any(np.diff(steps) != 1):
                    raise ValueError(
                        f"the stored stream of env {env} is inconsistent at steps {start}..{n}: "
                        "its episode indices do not count up by one"
                    )
                trajectories.append(make_trajectory(obs[slots, env], actions[slots, env], rewards[slots, env], steps))
                start = n + 1
        dropped += t - start
    return trajectories, dropped


def load_pretrain_trajectories(path, env_id, obs_dim, act_dim):
    """Trajectories of the replay buffer of a checkpoint written with --save-model --save-buffer."""
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"--pretrain-buffer {path}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(checkpoint, dict) or "buffer" not in checkpoint:
        raise ValueError(f"--pretrain-buffer {path}: not a checkpoint of this project's agents (no 'buffer' entry)")
    if checkpoint["buffer"] is None:
        raise ValueError(f"--pretrain-buffer {path} holds no replay buffer: write it with --save-model --save-buffer")
    buffer = checkpoint["buffer"]
    if "episode_step" not in buffer:
        raise ValueError(f"--pretrain-buffer {path}: its buffer is not a SequenceReplayBuffer (no episode_step)")
    source_env = checkpoint.get("args", {}).get("env_id")
    if source_env is not None and source_env != env_id:
        raise ValueError(f"--pretrain-buffer {path} holds {source_env} data, this run is --env-id {env_id}")
    if buffer["obs"].shape[2] != obs_dim or buffer["actions"].shape[2] != act_dim:
        raise ValueError(
            f"--pretrain-buffer {path}: obs/action dims {buffer['obs'].shape[2]}/{buffer['actions'].shape[2]} "
            f"do not match {env_id}'s {obs_dim}/{act_dim}"
        )
    trajectories, dropped = buffer_trajectories(buffer)
    if not trajectories:
        raise ValueError(f"--pretrain-buffer {path} holds no finished episode")
    return trajectories, dropped


# ---------------------------------------------------------------- the network


class Lamb(torch.optim.Optimizer):
    """LAMB (You et al. 2020), the reference's optimiser: an Adam step plus decoupled weight decay, rescaled per parameter
    tensor by the trust ratio ||w|| / ||step|| (1 where either norm is 0)."""

    def __init__(self, params, lr=1e-3, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.0):
        super().__init__(params, dict(lr=lr, betas=betas, eps=eps, weight_decay=weight_decay))

    @torch.no_grad()
    def step(self):
        for group in self.param_groups:
            beta1, beta2 = group["betas"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if not state:
                    state["step"] = torch.zeros(())
                    state["exp_avg"] = torch.zeros_like(p)
                    state["exp_avg_sq"] = torch.zeros_like(p)
                state["step"] += 1
                k = state["step"].item()
                m, v = state["exp_avg"], state["exp_avg_sq"]
                m.mul_(beta1).add_(p.grad, alpha=1 - beta1)
                v.mul_(beta2).addcmul_(p.grad, p.grad, value=1 - beta2)
                update = (m / (1 - beta1**k)) / ((v / (1 - beta2**k)).sqrt() + group["eps"])
                update = update + group["weight_decay"] * p
                w_norm, u_norm = p.norm(), update.norm()
                trust = torch.where((w_norm > 0) & (u_norm > 0), w_norm / u_norm, torch.ones_like(w_norm))
                p.add_(update * trust, alpha=-group["lr"])


class Attention(nn.Module):
    """Multi-head causal self-attention; padded keys are hidden (a padded token sees itself only)."""

    def __init__(self, d_model, n_head, dropout):
        super().__init__()
        self.n_head = n_head
        self.dropout = dropout
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.proj = nn.Linear(d_model, d_model)
        self.resid_dropout = nn.Dropout(dropout)

    def forward(self, x, mask):
        B, T, C = x.shape
        q, k, v = (z.view(B, T, self.n_head, C // self.n_head).transpose(1, 2) for z in self.qkv(x).split(C, dim=2))
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0)
        return self.resid_dropout(self.proj(y.transpose(1, 2).reshape(B, T, C)))


class Block(nn.Module):
    """Pre-LayerNorm block: causal self-attention, then a ReLU feed-forward (ODT's activation), each with a residual."""

    def __init__(self, d_model, n_head, d_ff, dropout):
        super().__init__()
        self.ln_1 = nn.LayerNorm(d_model)
        self.attn = Attention(d_model, n_head, dropout)
        self.ln_2 = nn.LayerNorm(d_model)
        self.mlp = nn.Sequential(nn.Linear(d_model, d_ff), nn.ReLU(), nn.Linear(d_ff, d_model), nn.Dropout(dropout))

    def forward(self, x, mask):
        x = x + self.attn(self.ln_1(x), mask)
        return x + self.mlp(self.ln_2(x))


class DecisionTransformer(nn.Module):
    """Tokens (R_n, o_n, a_n) per step, a causal GPT, a tanh-Gaussian action head on the o_n tokens."""

    LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # the reference's DiagGaussianActor bounds

    def __init__(self, obs_dim, act_dim, action_low, action_high, max_ep_len, args):
        super().__init__()
        d = args.d_model
        self.max_ep_len = max_ep_len
        self.embed_rtg = nn.Linear(1, d)
        self.embed_obs = nn.Linear(obs_dim, d)
        self.embed_action = nn.Linear(act_dim, d)
        self.embed_timestep = nn.Embedding(max_ep_len, d)
        self.embed_ln = nn.LayerNorm(d)
        self.drop = nn.Dropout(args.dropout)
        d_ff = args.d_ff or 4 * d
        self.blocks = nn.ModuleList([Block(d, args.n_head, d_ff, args.dropout) for _ in range(args.n_layer)])
        self.ln_f = nn.LayerNorm(d)
        self.mu = nn.Linear(d, act_dim)
        self.log_std = nn.Linear(d, act_dim)
        for head in (self.mu, self.log_std):  # the reference's actor initialisation
            nn.init.orthogonal_(head.weight)
            nn.init.zeros_(head.bias)
        self.register_buffer("action_scale", torch.as_tensor((action_high - action_low) / 2.0, dtype=torch.float32))
        self.register_buffer("action_bias", torch.as_tensor((action_high + action_low) / 2.0, dtype=torch.float32))
        self.log_temperature = nn.Parameter(torch.tensor(math.log(args.init_temperature)))
        self.target_entropy = -float(act_dim)

    def policy_parameters(self):
        return [p for name, p in self.named_parameters() if name != "log_temperature"]

    def temperature(self):
        return self.log_temperature.exp()

    def tokens(self, seg):
        """(B, 3K, d): R_0, o_0, a_0, R_1, ...; each embedding plus its step's timestep embedding."""
        time_emb = self.embed_timestep(seg.timesteps)
        r = self.embed_rtg(seg.rtg[..., None]) + time_emb
        o = self.embed_obs(seg.obs) + time_emb
        a = self.embed_action(seg.actions) + time_emb
        B, K, d = o.shape
        return self.embed_ln(torch.stack([r, o, a], dim=2).reshape(B, 3 * K, d))

    @staticmethod
    def attention_mask(mask):
        """(B, 1, 3K, 3K) bool: token i sees token j <= i of a real step; a padded token sees only itself."""
        real = mask.bool().repeat_interleave(3, dim=1)  # (B, 3K)
        T = real.shape[1]
        causal = torch.ones(T, T, dtype=torch.bool, device=mask.device).tril()
        eye = torch.eye(T, dtype=torch.bool, device=mask.device)
        return ((causal & real[:, None, :]) | eye)[:, None]

    def forward(self, seg):
        """Mean and log-std (B, K, act_dim) of the pre-tanh Gaussian of a_n, read at the o_n tokens."""
        x = self.drop(self.tokens(seg))
        attn_mask = self.attention_mask(seg.mask)
        for block in self.blocks:
            x = block(x, attn_mask)
        h = self.ln_f(x)[:, 1::3]  # the observation tokens
        log_std = torch.tanh(self.log_std(h))
        log_std = self.LOG_STD_MIN + 0.5 * (self.LOG_STD_MAX - self.LOG_STD_MIN) * (log_std + 1.0)
        return self.mu(h), log_std

    def log_prob(self, mu, log_std, actions):
        """log pi(y) of the normalised actions y = (a - bias) / scale in (-1, 1), per position (summed over action
        dims): the Gaussian of u = atanh(y) minus log|dy/du| = log(1 - y^2)."""
        y = ((actions - self.action_bias) / self.action_scale).clamp(-1 + ACTION_EPS, 1 - ACTION_EPS)
        u = torch.atanh(y)
        log_normal = -0.5 * ((u - mu) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        return (log_normal - torch.log1p(-y * y)).sum(-1)

    def sample(self, mu, log_std):
        """A reparameterised action in the box and the log-probability of its normalised value (per position)."""
        u = mu + log_std.exp() * torch.randn_like(mu)
        log_normal = -0.5 * ((u - mu) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
        log_det = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))  # log(1 - tanh(u)^2), numerically stable
        return torch.tanh(u) * self.action_scale + self.action_bias, (log_normal - log_det).sum(-1)

    def act(self, seg, deterministic):
        """The action of the last position of each segment: the Gaussian's mean through tanh, or a sample."""
        mu, log_std = self(seg)
        mu, log_std = mu[:, -1], log_std[:, -1]
        if deterministic:
            return torch.tanh(mu) * self.action_scale + self.action_bias
        return self.sample(mu, log_std)[0]


def update(model, optimizer, scheduler, temperature_optimizer, seg, args):
    """One ODT step: the policy on -(log-likelihood + temperature * entropy), then the temperature's Lagrangian."""
    mu, log_std = model(seg)
    denom = seg.mask.sum().clamp(min=1.0)
    log_likelihood = (model.log_prob(mu, log_std, seg.actions) * seg.mask).sum() / denom
    entropy = (-model.sample(mu, log_std)[1] * seg.mask).sum() / denom  # one-sample estimate per position
    temperature = model.temperature().detach()
    loss = -(log_likelihood + temperature * entropy)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad = torch.nn.utils.clip_grad_norm_(model.policy_parameters(), args.grad_clip)
    optimizer.step()
    scheduler.step()
    temperature_loss = temperature_step(model, temperature_optimizer, entropy.detach())
    return {
        "losses/loss": loss.detach(),
        "losses/nll": -log_likelihood.detach(),
        "losses/entropy": entropy.detach(),
        "losses/temperature": temperature,
        "losses/temperature_loss": temperature_loss,
        "grad_norm/actor": grad.detach(),
    }


def temperature_step(model, temperature_optimizer, entropy):
    """Lagrangian on the temperature: minimise T * (H - target); T falls while the entropy is above the target."""
    temperature_loss = model.temperature() * (entropy - model.target_entropy)
    temperature_optimizer.zero_grad(set_to_none=True)
    temperature_loss.backward()
    temperature_optimizer.step()
    return temperature_loss.detach()


def make_optimizers(model, args):
    optimizer = Lamb(model.policy_parameters(), lr=args.learning_rate, weight_decay=args.weight_decay, eps=1e-8)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda k: min((k + 1) / args.warmup_steps, 1.0))
    temperature_optimizer = torch.optim.Adam([model.log_temperature], lr=args.temperature_lr, betas=(0.9, 0.999))
    return optimizer, scheduler, temperature_optimizer


# ---------------------------------------------------------------- acting


class Stats(NamedTuple):
    obs_mean: np.ndarray
    obs_std: np.ndarray


def obs_stats(trajectories):
    obs = np.concatenate([tr.obs for tr in trajectories])
    return Stats(obs.mean(0).astype(np.float32), (obs.std(0) + 1e-6).astype(np.float32))


def acting_segment(obs, actions, rewards, target, act_dim, args, stats, max_ep_len):
    """The context of the pending step n = len(obs) - 1, by segment(): the episode's last --eval-context-len steps, the running
    return-to-go target - (r_0 + .. + r_{k-1}) of each step k, the pending action slot zero."""
    n = len(obs)
    acts = np.zeros((n, act_dim), np.float32)
    acts[: n - 1] = np.asarray(actions, np.float32).reshape(n - 1, act_dim)
    achieved = np.concatenate([[0.0], np.cumsum(np.asarray(rewards, np.float64))])
    traj = Trajectory(
        np.asarray(obs, np.float32), acts, np.zeros(n, np.float32), np.arange(n), (target - achieved).astype(np.float32)
    )
    start = max(0, n - args.eval_context_len)
    return segment(traj, start, n - start, args.context_len, stats.obs_mean, stats.obs_std, args.rtg_scale, max_ep_len)


def run_episode(
    model, env, target, deterministic, args, stats, max_ep_len, device, max_steps=None, seed=None, random_policy=False
):
    """One episode (cut at max_steps); returns the Trajectory it made (hindsight returns-to-go) and its rewards."""
    obs, _ = env.reset(seed=seed)
    act_dim = int(np.prod(env.action_space.shape))
    observations, actions, rewards = [np.asarray(obs, np.float32)], [], []
    while True:
        if random_policy:
            action = env.action_space.sample()
        else:
            seg = stack_segments(
                [acting_segment(observations, actions, rewards, target, act_dim, args, stats, max_ep_len)], device
            )
            with torch.no_grad():
                action = model.act(seg, deterministic)[0].cpu().numpy()
        obs, reward, terminated, truncated, _ = env.step(action)
        actions.append(np.asarray(action, np.float32))
        rewards.append(float(reward))
        if terminated or truncated or (max_steps is not None and len(rewards) >= max_steps):
            return make_trajectory(observations, actions, rewards)
        observations.append(np.asarray(obs, np.float32))


def evaluate(model, env, args, stats, max_ep_len, device, seed):
    """Deterministic policy (the Gaussian's mean), conditioned on the eval target; returns, lengths, early rewards."""
    was_training = model.training
    model.eval()
    returns, lengths, early = [], [], []
    for k in range(args.eval_episodes):
        traj = run_episode(
            model, env, rtg_targets(args)[0], True, args, stats, max_ep_len, device, seed=seed if k == 0 else None
        )
        ep = traj.rewards.tolist()
        returns.append(sum(ep))
        lengths.append(len(ep))
        early.append(ep[: args.early_steps] + [np.nan] * (args.early_steps - len(ep[: args.early_steps])))
    model.train(was_training)
    return np.array(returns), np.array(lengths), np.array(early).reshape(args.eval_episodes, args.early_steps)


def nonfinite_trajectory(traj):
    """ "FIELD at step K" for the first non-finite action taken, or observation or reward returned, of a rollout (a
    policy with non-finite weights shows first in its actions)."""
    for field, values in (("action", traj.actions), ("observation", traj.obs), ("reward", traj.rewards)):
        bad = ~np.isfinite(np.asarray(values, dtype=np.float64).reshape(len(values), -1)).all(axis=1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            return f"{field} at step {k} of an episode {np.asarray(values[k]).reshape(-1)[:8].tolist()}"
    return None


def save_checkpoint(path, *, model, optimizer, scheduler, temperature_optimizer, args, run_name, progress, stats, replay=None):
    """Everything --resume needs to continue the run, written atomically (the previous checkpoint stays whole until the
    new one is complete)."""
    state = {
        "script": SCRIPT,
        "format": CHECKPOINT_FORMAT,
        "args": asdict(args),
        "run_name": run_name,
        "global_step": progress["global_step"],
        "pretrain_step": progress["pretrain_step"],
        "iteration": progress["iteration"],
        "agent": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "temperature_optimizer": temperature_optimizer.state_dict(),
        "obs_mean": torch.from_numpy(stats.obs_mean) if stats is not None else None,
        "obs_std": torch.from_numpy(stats.obs_std) if stats is not None else None,
        **run_utils.rng_state(),  # torch_rng, and cuda_rng on a GPU
        "buffer": replay.state_dict() if replay is not None else None,
    }
    run_utils.save_atomically(state, path)


if __name__ == "__main__":
    args = tyro.cli(Args)
    try:
        check_args(args)
        checkpoint = None
        if args.resume or args.eval_checkpoint:  # the checkpoint's own arguments, so the networks match
            checkpoint = run_utils.load_checkpoint(args.resume or args.eval_checkpoint, SCRIPT, CHECKPOINT_FORMAT, Args)
            # the device is this machine's: --cuda / --no-cuda of this command (a CPU run can continue on a GPU)
            args = run_utils.resumed_args(
                args,
                checkpoint,
                machine=("resume", "eval_checkpoint", "cuda", "threads", "tf32"),
                evaluation=("eval_episodes", "capture_video"),
            )
        check_env(args.env_id)
        obs_dim, act_dim, action_low, action_high, max_ep_len = env_spec(args.env_id)
        pretraining_left = checkpoint["pretrain_step"] < args.pretrain_updates if checkpoint is not None else True
        if args.resume and checkpoint["buffer"] is None and not (args.pretrain_buffer and pretraining_left):
            raise ValueError(
                f"--resume {args.resume} holds no replay trajectories: the online phase resumes only from "
                "checkpoints written with --save-model --save-buffer"
            )
        offline, dropped = None, 0
        if args.pretrain_buffer and not args.eval_checkpoint and (checkpoint is None or pretraining_left):
            offline, dropped = load_pretrain_trajectories(args.pretrain_buffer, args.env_id, obs_dim, act_dim)
    except ValueError as e:
        raise SystemExit(f"{SCRIPT}: error: {e}")
    run_name = checkpoint["run_name"] if args.resume else f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"
    eval_rtg, online_rtg = rtg_targets(args)

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic

    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    run_utils.set_up_process(args.threads)  # line-buffered output, this process's CPUs as torch threads, no denormals
    run_utils.set_precision(device, args.tf32)  # float32 unless --tf32; a GPU prints which

    # env setup: one env for the online rollouts, one for evaluation with its own seeds
    env = make_env(args.env_id, args.seed, args.capture_video and not args.eval_checkpoint, run_name)
    eval_env = make_env(args.env_id, args.seed + 100_000, args.capture_video and bool(args.eval_checkpoint), run_name)

    model = DecisionTransformer(obs_dim, act_dim, action_low, action_high, max_ep_len, args).to(device)
    optimizer, scheduler, temperature_optimizer = make_optimizers(model, args)
    stats = None
    if checkpoint is not None:
        model.load_state_dict(checkpoint["agent"])
        if checkpoint["obs_mean"] is not None:
            stats = Stats(checkpoint["obs_mean"].numpy(), checkpoint["obs_std"].numpy())

    if args.eval_checkpoint:
        returns, lengths, early = evaluate(model, eval_env, args, stats, max_ep_len, device, seed=args.seed + 100_000)
        print(
            f"{args.eval_checkpoint}: eval/episodic_return {returns.mean():.2f} +- {returns.std():.2f} "
            f"over {len(returns)} episodes (length {lengths.mean():.1f}); "
            f"early rewards {np.round(np.nanmean(early, axis=0), 3).tolist()}"
        )
        raise SystemExit(0)

    if args.track:
        import wandb

        wandb.init(
            project=args.wandb_project_name,
            entity=args.wandb_entity,
            sync_tensorboard=True,
            config=vars(args),
            name=run_name,
            monitor_gym=True,
            save_code=True,
            resume="allow" if args.resume else None,
        )
    # a resumed run logs into its own folder again; purge_step makes tensorboard drop what the killed run logged after
    # its checkpoint, so the log's steps never repeat
    writer = SummaryWriter(f"runs/{run_name}", purge_step=checkpoint["global_step"] + 1 if args.resume else None)
    if not args.resume:  # written once, by the run's first start
        writer.add_text(
            "hyperparameters",
            "|param|value|\n|-|-|\n%s" % ("\n".join([f"|{key}|{value}|" for key, value in vars(args).items()])),
        )
    n_params = sum(p.numel() for p in model.policy_parameters())
    print(
        f"ODT: {n_params / 1e6:.2f}M parameters; eval target {eval_rtg:g}, online target {online_rtg:g} "
        f"(returns-to-go / {args.rtg_scale:g})"
    )

    replay = TrajectoryReplay(args.replay_size, args.seed)
    progress = {"global_step": 0, "pretrain_step": 0, "iteration": 0}
    if checkpoint is not None:
        optimizer.load_state_dict(checkpoint["optimizer"])
        scheduler.load_state_dict(checkpoint["scheduler"])
        temperature_optimizer.load_state_dict(checkpoint["temperature_optimizer"])
        run_utils.restore_rng(checkpoint)
        progress = {k: checkpoint[k] for k in progress}
        if checkpoint["buffer"] is not None:
            replay.load_state_dict(checkpoint["buffer"])
        print(
            f"resumed {run_name} at step {progress['global_step']} (pretraining update {progress['pretrain_step']}, "
            f"replay {'restored' if checkpoint['buffer'] is not None else 'rebuilt from --pretrain-buffer'})"
        )

    guard = run_utils.RunGuard(SCRIPT, last_checkpoint=args.resume)  # a non-finite value stops the run, SIGTERM after its step
    last_return = float("nan")
    env_seed = args.seed + progress["iteration"]  # the first reset of this process; a resumed run does not replay episodes

    def log_episode(traj, global_step):
        writer.add_scalar("charts/episodic_return", float(traj.rewards.sum()), global_step)
        writer.add_scalar("charts/episodic_length", len(traj.rewards), global_step)
        return float(traj.rewards.sum())

    def log_eval(global_step):
        evaluation = evaluate(model, eval_env, args, stats, max_ep_len, device, seed=args.seed + 100_000)
        run_utils.write_evaluation(writer, global_step, *evaluation)

    def checkpoint_now(path):
        guard.check_weights(progress["global_step"], model)  # non-finite weights: keep the last good checkpoint
        writer.flush()  # the log holds every step up to the checkpoint: a kill after it loses none of them
        save_checkpoint(
            path,
            model=model,
            optimizer=optimizer,
            scheduler=scheduler,
            temperature_optimizer=temperature_optimizer,
            args=args,
            run_name=run_name,
            progress=progress,
            stats=stats,
            replay=replay if args.save_buffer else None,
        )
        if path.endswith("checkpoint.pt"):  # the final model is not one to --resume from
            guard.last_checkpoint = path

    def add_rollout(traj):
        bad = nonfinite_trajectory(traj)
        if bad:  # before it reaches the replay
            guard.stop(progress["global_step"] + len(traj.rewards), bad)
        replay.add(traj)

    # the statistics windows stay here rather than in run_utils.LogWindow: pretraining's go to their own log, by
    # update, without SPS; an online one is one rollout's updates, its update time per env step of that rollout
    def log_window(log, prefix, sums, count, step):
        logged = {k: (v / count).item() for k, v in sums.items()}  # the window's one host sync
        for k, v in logged.items():
            log.add_scalar(prefix + k, v, step)
        bad = [f"{k} = {v}" for k, v in logged.items() if not np.isfinite(v)]
        if bad:
            guard.stop(progress["global_step"], ", ".join(bad))

    # the trajectories the run starts from: the offline data (ODT), or random-policy episodes
    if offline is not None and (checkpoint is None or checkpoint["buffer"] is None):
        replay.add_offline(offline)
    if offline is not None and stats is None:
        stats = obs_stats(offline)
        returns = [float(tr.rewards.sum()) for tr in offline]
        print(
            f"pretraining data {args.pretrain_buffer}: {len(offline)} trajectories, {sum(len(tr.rewards) for tr in offline)} "
            f"steps ({dropped} steps of unfinished episodes left out), returns {min(returns):.1f}..{max(returns):.1f} "
            f"(mean {np.mean(returns):.1f}); the replay starts with {len(replay)} of them"
        )
    if offline is None and checkpoint is None:
        while len(replay) < args.prefill_episodes and progress["global_step"] < args.total_timesteps:
            traj = run_episode(
                None,
                env,
                online_rtg,
                False,
                args,
                stats,
                max_ep_len,
                device,
                max_steps=args.total_timesteps - progress["global_step"],
                seed=env_seed,
                random_policy=True,
            )
            env_seed = None
            add_rollout(traj)
            progress["global_step"] += len(traj.rewards)
            last_return = log_episode(traj, progress["global_step"])
        stats = obs_stats(replay.trajectories)
        print(
            f"no --pretrain-buffer: started online from {len(replay)} random-policy episodes "
            f"({progress['global_step']} env steps), not ODT's published setting"
        )

    # offline pretraining (ODT): --pretrain-updates updates on the offline trajectories
    if offline is not None and progress["pretrain_step"] < args.pretrain_updates:
        pool = TrajectoryReplay(len(offline), args.seed + 1)
        pool.trajectories = list(offline)
        pool.rng = np.random.default_rng(args.seed + 1 + progress["pretrain_step"])
        model.train()
        sums, count = {}, 0
        # its own progress line, every 30 s like run_utils.Progress's, but in updates (Progress counts env steps)
        pretrain_start = last_progress = time.time()
        # pretraining's x axis is the update, not the env step: its own log, in the run folder's pretrain/
        pretrain_writer = SummaryWriter(
            f"runs/{run_name}/pretrain", purge_step=progress["pretrain_step"] + 1 if args.resume else None
        )
        while progress["pretrain_step"] < args.pretrain_updates:
            seg = pool.sample(
                args.batch_size, args.context_len, stats.obs_mean, stats.obs_std, args.rtg_scale, max_ep_len, device
            )
            out = update(model, optimizer, scheduler, temperature_optimizer, seg, args)
            progress["pretrain_step"] += 1
            for k, v in out.items():
                sums[k] = sums.get(k, 0.0) + v
            count += 1
            step = progress["pretrain_step"]
            if count == 100 or step == args.pretrain_updates:
                log_window(pretrain_writer, "pretrain/", {k.split("/", 1)[1]: v for k, v in sums.items()}, count, step)
                sums, count = {}, 0
            if time.time() - last_progress > 30.0 or step == args.pretrain_updates:
                last_progress = time.time()
                rate = step / max(time.time() - pretrain_start, 1e-9)
                print(
                    f"pretraining update {step}/{args.pretrain_updates} | {rate:.1f} updates/s | "
                    f"nll {out['losses/nll'].item():.3f} | temperature {out['losses/temperature'].item():.4f}"
                )
            if args.save_model and (step % args.pretrain_checkpoint_freq == 0 or guard.stop_requested):
                pretrain_writer.flush()
                checkpoint_now(f"runs/{run_name}/checkpoint.pt")
            if guard.stop_requested:  # SIGTERM: the update is whole, and checkpointed with --save-model
                pretrain_writer.close()
                writer.close()
                guard.exit_on_request(f"pretraining update {step}")
        pretrain_writer.close()
        log_eval(progress["global_step"])  # the pretrained policy, before any online step

    # online finetuning: one episode conditioned on the online target, then --updates-per-rollout updates
    progress_line = run_utils.Progress(progress["global_step"], args.total_timesteps)
    while progress["global_step"] < args.total_timesteps:
        before = progress["global_step"]
        model.eval()  # rollouts act without dropout, as the reference's
        traj = run_episode(
            model,
            env,
            online_rtg,
            False,
            args,
            stats,
            max_ep_len,
            device,
            max_steps=args.total_timesteps - before,
            seed=env_seed,
        )
        env_seed = None
        model.train()
        add_rollout(traj)
        progress["global_step"] += len(traj.rewards)
        progress["iteration"] += 1
        global_step = progress["global_step"]
        last_return = log_episode(traj, global_step)

        update_clock = time.time()
        sums = {}
        for _ in range(args.updates_per_rollout):
            seg = replay.sample(
                args.batch_size, args.context_len, stats.obs_mean, stats.obs_std, args.rtg_scale, max_ep_len, device
            )
            for k, v in update(model, optimizer, scheduler, temperature_optimizer, seg, args).items():
                sums[k] = sums.get(k, 0.0) + v
        update_seconds = time.time() - update_clock
        log_window(writer, "", sums, args.updates_per_rollout, global_step)
        writer.add_scalar("charts/SPS", int(progress_line.sps(global_step)), global_step)
        writer.add_scalar("charts/update_time", update_seconds / len(traj.rewards), global_step)
        writer.add_scalar("charts/learning_rate", optimizer.param_groups[0]["lr"], global_step)
        writer.add_scalar("charts/replay_trajectories", len(replay), global_step)

        done = global_step >= args.total_timesteps
        if progress_line.due() or done:
            progress_line.print(global_step, f"last return {last_return:.1f}")

        if (args.eval_freq > 0 and global_step // args.eval_freq > before // args.eval_freq) or done:
            log_eval(global_step)

        if args.save_model and (global_step // args.checkpoint_freq > before // args.checkpoint_freq or guard.stop_requested):
            checkpoint_now(f"runs/{run_name}/checkpoint.pt")
        if guard.stop_requested:  # SIGTERM: the iteration (its episode and updates) is whole, checkpointed with --save-model
            writer.close()
            guard.exit_on_request(f"step {global_step}")

    if args.save_model:
        model_path = f"runs/{run_name}/{args.exp_name}.cleanrl_model"
        checkpoint_now(model_path)
        print(f"model saved to {model_path}")

    env.close()
    eval_env.close()
    writer.close()
