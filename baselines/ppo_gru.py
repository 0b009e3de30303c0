# PPO with a GRU backbone for online continuous control, in one file (CleanRL style): a baseline of the paper.
# Paper: "A New Perspective on Transformers in Online Reinforcement Learning for Continuous Control".
"""PPO-GRU: ppo_gpt.py with a GRU carried along each episode in place of the GPT over a context window.

The recurrent PPO of the paper's MuJoCo-POMDP comparison (its PPO-GRU numbers are Luo et al. 2024's). Apart from the
network and what a recurrent network needs of the rollout storage, everything is ppo_gpt.py's
(`diff ppo_gpt.py baselines/ppo_gru.py`): CleanRL's PPO losses, normalisation, GAE with the truncation bootstrap,
evaluation, checkpoints and logging. The paper's switches that apply:
  --conditioning  RQ1: what each step's GRU input holds: obs_only (ObsOnly), embed_concat (EmbedConcat)
  --sharing       RQ2: separate GRUs for actor and critic, or one shared GRU trained by the joint loss
                  (shared), or by the policy loss alone, the value head reading it detached (frozen)

Choices the paper leaves open, made here:
  * Inputs of step n are o_n, a_{n-1} and r_n (the reward that came with o_n); at an episode's first step
    a_{n-1} = 0 and r_n = 0. Observations and rewards are the normalised ones the agent trains on; an action
    input is the policy's action before the env clips it to its bounds (CleanRL's ClipAction).
  * embed_concat feeds concat(o_n, a_{n-1}, r_n) to the GRU as is: its input weights are the (linear) embedding.
    interleaved and cross_attn are token layouts of a transformer and are not offered.
  * The GRU (--gru-layers 1, --gru-hidden 256) is carried through the rollout and across rollouts and reset to
    zeros at every episode start, so its context is the episode so far: --context-len, --slicing and --masking
    have no counterpart (no state crosses an episode start). Its weights are initialised as CleanRL's
    ppo_atari_lstm.py initialises its LSTM (orthogonal, biases zero).
  * The rollout storage keeps each env's stream in a ring of num_steps + 2 steps: the rollout, the previous
    rollout's last step (whose action and reward are the inputs of the rollout's first step) and the pending
    observation, and for every step the GRU states it started from (actor's and critic's; zeros at an episode's
    first step), recorded as the rollout acted.
  * Truncated backpropagation: the update cuts every env's rollout into chunks of --bptt-len steps and runs each
    chunk from the states recorded at its first step (detached: no gradient reaches earlier chunks), resetting at
    the episode starts inside it. It computes what the rollout computed: before the first optimiser step the ratio
    is 1 at every step, across chunk and rollout boundaries too. Minibatches split a rollout's chunks into
    --num-minibatches parts; at the PPO defaults (1 env, 2048 steps, 32 minibatches) --bptt-len 32 makes 2 chunks
    of 32 steps per minibatch, as many steps as a minibatch of ppo_gpt.py.
  * GAE bootstraps from the value of o_{t+1}: at a truncation, the critic's GRU run from the state step t started
    from over step t and then the episode's final observation (unlike CleanRL's PPO, which treats truncation as
    termination); termination does not bootstrap.
  * Normalisation as CleanRL's (gymnasium's NormalizeObservation and NormalizeReward, each clipped to +-10),
    with one set of running statistics over all envs, updated by the observations the agent acts on; the final
    observation of an ended episode is normalised with the statistics of its step. The running return restarts
    at every episode end. Evaluation uses the training statistics frozen and reports raw rewards.
  * Losses and gradient norms are averaged over the updates of an iteration (CleanRL logs the last minibatch's).
  * Evaluation runs a fresh stream for each evaluation, its GRU from zeros at every episode start.
  * --resume continues a run with the checkpoint's own arguments; the envs start a fresh episode, so the GRU
    starts from zeros there (the checkpoint holds the storage with its recorded states, but an episode start
    resets them in any case).
  * SIGTERM (a job's time limit, a preemption, `kill`) ends the run after the iteration (rollout and update) it is
    in, with a checkpoint of it under --save-model (exit status 143), so --resume loses no step.
"""

import os
import random
import sys
import time
from dataclasses import asdict, dataclass
from functools import partial
from typing import Literal, NamedTuple, Optional

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.optim as optim
import tyro
from torch.distributions.normal import Normal
from torch.utils.tensorboard import SummaryWriter

# pomdp_wrappers.py lives in the repo root, one level above baselines/
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import pomdp_wrappers  # noqa: F401  (registers the MuJoCo-POMDP ids, e.g. HalfCheetah-P-v4)
import run_utils

SCRIPT = os.path.basename(__file__)
"""this script's name: checkpoints record it, and --resume refuses another script's"""
CHECKPOINT_FORMAT = 1
"""the layout of this script's checkpoints: --resume and --eval-checkpoint refuse any other"""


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
    # on CUDA the compiled steps are also captured in CUDA graphs (mode reduce-overhead)
    compile: bool = False
    """torch.compile the updates (Adam step included) and acting, CUDA graphs on CUDA; ~1 min at start; not yet run on a GPU"""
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
    """the id of the environment (gymnasium MuJoCo, or a MuJoCo-POMDP id such as HalfCheetah-P-v4)"""
    total_timesteps: int = 1000000
    """total env steps of the experiments (over all parallel envs)"""
    learning_rate: float = 3e-4
    """the learning rate of the optimizer"""
    num_envs: int = 1
    """the number of parallel game environments (each env's stream is kept separate)"""
    num_steps: int = 2048
    """the number of steps to run in each environment per policy rollout (batch = num_envs x num_steps)"""
    anneal_lr: bool = True
    """Toggle learning rate annealing for policy and value networks"""
    gamma: float = 0.99
    """the discount factor gamma"""
    gae_lambda: float = 0.95
    """the lambda for the general advantage estimation"""
    num_minibatches: int = 32
    """the number of mini-batches"""
    update_epochs: int = 10
    """the K epochs to update the policy"""
    norm_adv: bool = True
    """Toggles advantages normalization"""
    clip_coef: float = 0.2
    """the surrogate clipping coefficient"""
    clip_vloss: bool = True
    """Toggles whether or not to use a clipped loss for the value function, as per the paper."""
    ent_coef: float = 0.0
    """coefficient of the entropy"""
    vf_coef: float = 0.5
    """coefficient of the value function"""
    max_grad_norm: float = 0.5
    """the maximum norm for the gradient clipping"""
    target_kl: Optional[float] = None
    """the target KL divergence threshold"""

    # GRU backbone
    gru_hidden: int = 256
    """the width of the GRU (its hidden state)"""
    gru_layers: int = 1
    """the number of stacked GRU layers"""
    bptt_len: int = 32
    """the length of the chunks of each env's rollout that the update backpropagates through (must divide num_steps)"""
    head_hidden: int = 64
    """the hidden width of the actor and critic heads (MLPs on the backbone's output token)"""

    # The paper's research switches
    conditioning: Literal["obs_only", "embed_concat"] = "obs_only"
    """RQ1: what each step's GRU input holds: ObsOnly (o_n), EmbedConcat (the concatenation of o_n, a_{n-1}, r_n)"""
    sharing: Literal["separate", "shared", "frozen"] = "separate"
    """RQ2: separate backbones; one trained by the joint loss (shared), or by the policy loss alone (frozen)"""

    # Evaluation, logging and checkpoints
    eval_freq: int = 10000
    """evaluate the deterministic policy every this many env steps, after the update (0: only at the end)"""
    eval_episodes: int = 10
    """the number of evaluation episodes (the paper uses 100)"""
    early_steps: int = 14
    """log the mean eval reward of each of the first this many steps of an episode (RQ3)"""
    checkpoint_freq: int = 50000
    """with --save-model, write `checkpoint.pt` every this many env steps, after the update"""
    resume: Optional[str] = None
    """path of a checkpoint to continue a killed run from (its own arguments are used)"""
    eval_checkpoint: Optional[str] = None
    """evaluation-only mode: load this checkpoint, run --eval-episodes episodes, print the result, exit"""


def make_env(env_id, seed, idx, capture_video, run_name):
    def thunk():
        if capture_video and idx == 0:
            os.environ.setdefault("MUJOCO_GL", "egl")  # headless MuJoCo rendering
            env = gym.make(env_id, render_mode="rgb_array")
            env = gym.wrappers.RecordVideo(env, f"videos/{run_name}")
        else:
            env = gym.make(env_id)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env.action_space.seed(seed)
        return env

    return thunk


def check_args(args):
    """Fail before any work, in one line that says what to change."""
    if args.gru_hidden < 1 or args.gru_layers < 1:
        raise ValueError(f"--gru-hidden and --gru-layers must be >= 1 (got {args.gru_hidden} and {args.gru_layers})")
    if args.num_envs < 1 or args.num_steps < 1 or args.num_minibatches < 1 or args.update_epochs < 1 or args.eval_episodes < 1:
        raise ValueError("--num-envs, --num-steps, --num-minibatches, --update-epochs and --eval-episodes must be >= 1")
    if args.total_timesteps < args.num_envs * args.num_steps:
        raise ValueError(
            f"--total-timesteps {args.total_timesteps} is less than one rollout "
            f"(--num-envs x --num-steps = {args.num_envs * args.num_steps})"
        )
    if args.bptt_len < 1 or args.num_steps % args.bptt_len != 0:
        raise ValueError(
            f"--bptt-len {args.bptt_len} must divide --num-steps {args.num_steps}: the update cuts each env's "
            "rollout into chunks of that length"
        )
    if args.num_minibatches > args.num_envs * args.num_steps // args.bptt_len:
        raise ValueError(
            f"--num-minibatches {args.num_minibatches} is more than the rollout's chunks (--num-envs x "
            f"--num-steps / --bptt-len = {args.num_envs * args.num_steps // args.bptt_len}): use fewer or shorter chunks"
        )
    if args.eval_freq < 0 or args.early_steps < 0 or args.checkpoint_freq < 1:
        raise ValueError("--eval-freq and --early-steps must be >= 0, --checkpoint-freq >= 1")
    for flag, path in (("--resume", args.resume), ("--eval-checkpoint", args.eval_checkpoint)):
        if path is not None and not os.path.isfile(path):
            raise ValueError(f"{flag} {path}: no such checkpoint file")
    if args.env_id not in gym.registry:
        raise ValueError(
            f"unknown env id {args.env_id!r}: use a registered gymnasium id (e.g. HalfCheetah-v4, Pusher-v5) "
            f"or a MuJoCo-POMDP id (e.g. HalfCheetah-P-v4, Pendulum-P-v1)"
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
        raise ValueError(f"{env_id} has a {type(act_space).__name__} action space: PPO needs continuous (Box) actions")
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise ValueError(f"{env_id} has a {obs_space} observation: this agent needs a flat Box observation vector")
    return int(np.prod(obs_space.shape)), int(np.prod(act_space.shape))


class Window(NamedTuple):
    """Consecutive steps of one env's stream, one row each: for each of the T steps n, o_n, a_{n-1} and r_n
    (docs/DESIGN.md's notation) and whether n starts an episode; and the GRU states the rollout had before the first
    of them."""

    obs: torch.Tensor  # (B, T, obs_dim)
    prev_actions: torch.Tensor  # (B, T, act_dim)
    prev_rewards: torch.Tensor  # (B, T)
    starts: torch.Tensor  # (B, T) 1.0 where n is an episode's first step: the GRU state is reset to zeros before it
    hidden: torch.Tensor  # (B, 2, gru_layers, gru_hidden) the actor's and the critic's GRU states (the same if shared)


# ALGO LOGIC: initialize agent here:
class GRU(nn.Module):
    """The backbone: each step's input by --conditioning (RQ1), a GRU carried along the episode -> h."""

    def __init__(self, obs_dim, act_dim, args):
        super().__init__()
        self.conditioning = args.conditioning
        input_dim = obs_dim + act_dim + 1 if self.conditioning == "embed_concat" else obs_dim
        self.gru = nn.GRU(input_dim, args.gru_hidden, args.gru_layers, batch_first=True)
        for name, param in self.gru.named_parameters():
            if "bias" in name:
                nn.init.constant_(param, 0)
            elif "weight" in name:
                nn.init.orthogonal_(param, 1.0)

    def forward(self, window, hidden, read_step=None):
        """h of step read_step (B,) of each window as (B, 1, d), or of every step as (B, T, d) when None, and the
        GRU state after the window's last step; hidden (B, gru_layers, gru_hidden) is the state before its first."""
        x = window.obs
        if self.conditioning == "embed_concat":
            x = torch.cat([x, window.prev_actions, window.prev_rewards[..., None]], dim=-1)
        state = hidden.transpose(0, 1).contiguous()  # (gru_layers, B, gru_hidden), as nn.GRU takes it
        h = []
        for k in range(x.shape[1]):  # step by step, as the rollout acted: zeros at an episode's first step
            state = state * (1.0 - window.starts[:, k])[None, :, None]
            out, state = self.gru(x[:, k : k + 1], state)
            h.append(out)
        h = torch.cat(h, dim=1)
        if read_step is not None:
            h = h[torch.arange(h.shape[0], device=h.device), read_step][:, None]
        return h, state.transpose(0, 1)


def layer_init(layer, std=np.sqrt(2), bias_const=0.0):
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    """CleanRL's PPO agent on GRU features: an actor mean head with a state-independent log-std, and a critic value head; the
    backbone(s) wired by --sharing (RQ2)."""

    def __init__(self, envs, args):
        super().__init__()
        obs_dim = int(np.prod(envs.single_observation_space.shape))
        act_dim = int(np.prod(envs.single_action_space.shape))
        self.sharing = args.sharing
        self.actor_backbone = GRU(obs_dim, act_dim, args)
        # shared: one module under two names, trained by the joint loss
        self.critic_backbone = GRU(obs_dim, act_dim, args) if args.sharing == "separate" else self.actor_backbone
        d, hidden = args.gru_hidden, args.head_hidden
        self.critic = nn.Sequential(
            layer_init(nn.Linear(d, hidden)),
            nn.Tanh(),
            layer_init(nn.Linear(hidden, hidden)),
            nn.Tanh(),
            layer_init(nn.Linear(hidden, 1), std=1.0),
        )
        self.actor_mean = nn.Sequential(
            layer_init(nn.Linear(d, hidden)),
            nn.Tanh(),
            layer_init(nn.Linear(hidden, hidden)),
            nn.Tanh(),
            layer_init(nn.Linear(hidden, act_dim), std=0.01),
        )
        self.actor_logstd = nn.Parameter(torch.zeros(1, act_dim))

    def features(self, window, read_step):
        """The actor's and the critic's h at the read steps, as (B,) rows (every step: (B * T,) rows), and the GRU
        states after the window (B, 2, gru_layers, gru_hidden)."""
        h_actor, actor_state = self.actor_backbone(window, window.hidden[:, 0], read_step)
        if self.sharing != "separate":  # frozen: the value loss stops at the GRU's output, the policy loss trains it
            h_critic, critic_state = (h_actor.detach() if self.sharing == "frozen" else h_actor), actor_state
        else:
            h_critic, critic_state = self.critic_backbone(window, window.hidden[:, 1], read_step)
        return h_actor.flatten(0, 1), h_critic.flatten(0, 1), torch.stack([actor_state, critic_state], dim=1)

    def get_value(self, window, read_step):
        return self.critic(self.critic_backbone(window, window.hidden[:, 1], read_step)[0].flatten(0, 1)).squeeze(-1)

    def get_action_and_value(self, window, read_step, action=None):
        h_actor, h_critic, hidden = self.features(window, read_step)
        action_mean = self.actor_mean(h_actor)
        action_logstd = self.actor_logstd.expand_as(action_mean)
        action_std = torch.exp(action_logstd)
        # no argument check (a host sync per call): non-finite weights reach the run's own checks, which stop it in a line
        probs = Normal(action_mean, action_std, validate_args=False)
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(h_critic).squeeze(-1), hidden

    def act(self, window, read_step):
        """The deterministic policy (the action mean), for evaluation, and the GRU states after the window."""
        h_actor, _, hidden = self.features(window, read_step)
        return self.actor_mean(h_actor), hidden


class RolloutBatch(NamedTuple):
    window: Window  # chunks of bptt_len steps of the rollout, each from the GRU states the rollout had at its start
    actions: torch.Tensor  # (B * bptt_len, act_dim) the sampled actions, chunk by chunk
    logprobs: torch.Tensor  # (B * bptt_len,) their log-probabilities when the rollout acted
    values: torch.Tensor  # (B * bptt_len,) the values when the rollout acted
    advantages: torch.Tensor  # (B * bptt_len,)
    returns: torch.Tensor  # (B * bptt_len,)


class RolloutStorage:
    """Each env's stream stored once, in order, in a ring of num_steps + 2 steps, with the GRU states of every step.

    The ring holds the rollout's steps, the previous rollout's last step (its action and reward are inputs of the
    rollout's first step) and, in the slot at the write head, the pending observation, the one the agent is about to
    act on. Per step n of each env: o_n, a_n (the sampled action), r_n (the reward of a_n), terminated, truncated, the
    step's index within its episode, the actor's and the critic's GRU states before step n (zeros at an episode's
    first step), and the log-probability and value of a_n when the rollout acted; where an episode ended, its final
    observation is kept aside (one per episode). Acting and the update read a step's GRU inputs and states with the
    same code.
    """

    ARRAYS = (
        "obs",
        "actions",
        "rewards",
        "terminations",
        "truncations",
        "episode_step",
        "hidden",
        "logprobs",
        "values",
        "advantages",
        "returns",
        "pending_episode_step",
        "pending_hidden",
    )

    def __init__(self, num_steps, num_envs, obs_dim, act_dim, *, bptt_len, hidden_shape, device, seed=0):
        self.capacity = num_steps + 2  # steps per env
        self.num_envs, self.bptt_len = num_envs, bptt_len
        self.device = device
        L, E = self.capacity, num_envs
        self.obs = np.zeros((L, E, obs_dim), dtype=np.float32)
        self.actions = np.zeros((L, E, act_dim), dtype=np.float32)
        self.rewards = np.zeros((L, E), dtype=np.float32)
        self.terminations = np.zeros((L, E), dtype=bool)
        self.truncations = np.zeros((L, E), dtype=bool)
        self.episode_step = np.zeros((L, E), dtype=np.int32)  # 0 at an episode's first step
        self.hidden = np.zeros((L, E) + tuple(hidden_shape), dtype=np.float32)  # the GRU states before each step
        self.logprobs = np.zeros((L, E), dtype=np.float32)
        self.values = np.zeros((L, E), dtype=np.float32)
        self.advantages = np.zeros((L, E), dtype=np.float32)
        self.returns = np.zeros((L, E), dtype=np.float32)
        self.final_obs = {}  # (slot, env) -> final observation of the episode that ended at that step
        self.t = 0  # completed steps per env; step t is the pending one
        self.pending_episode_step = np.zeros(E, dtype=np.int32)
        self.pending_hidden = np.zeros((E,) + tuple(hidden_shape), dtype=np.float32)  # the GRU states after step t - 1
        self.rng = np.random.default_rng(seed)  # shuffles the minibatches

    def observe(self, obs):
        """Write the observations the envs are about to act on (step t) into the head slot, with the GRU states it
        starts from: those after step t - 1, or zeros where step t starts an episode."""
        slot = self.t % self.capacity
        self.obs[slot] = obs
        self.episode_step[slot] = self.pending_episode_step
        self.hidden[slot] = np.where((self.pending_episode_step > 0)[:, None, None, None], self.pending_hidden, 0.0)
        for env in range(self.num_envs):
            self.final_obs.pop((slot, env), None)

    def record(self, logprobs, values):
        """The log-probabilities and values of the pending step's actions, as the rollout acted."""
        slot = self.t % self.capacity
        self.logprobs[slot] = logprobs
        self.values[slot] = values

    def carry(self, hidden):
        """The GRU states after the pending step, as the rollout acted: the next step starts from them."""
        self.pending_hidden = np.asarray(hidden, dtype=np.float32)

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

    def _window(self, n, env, final=False):
        """The GRU inputs of stream steps n (B, T) of envs (B, 1), from the states recorded before the first of them.

        final: one step more, the final observation of the episode that ended at each row's last step.
        """
        L = self.capacity
        slot, prev_slot = n % L, (n - 1) % L
        starts = self.episode_step[slot, env] == 0  # a_{n-1} and r_n exist after an episode's first step only
        obs = self.obs[slot, env]
        prev_actions = np.where(starts[..., None], 0.0, self.actions[prev_slot, env])
        prev_rewards = np.where(starts, 0.0, self.rewards[prev_slot, env])
        if final:
            last = slot[:, -1:]
            finals = np.stack([self.final_obs[(s, e)] for s, e in zip(last[:, 0], env[:, 0])])
            obs = np.concatenate([obs, finals[:, None]], axis=1)
            prev_actions = np.concatenate([prev_actions, self.actions[last, env]], axis=1)
            prev_rewards = np.concatenate([prev_rewards, self.rewards[last, env]], axis=1)
            starts = np.concatenate([starts, np.zeros_like(last, dtype=bool)], axis=1)
        arrays = (obs, prev_actions, prev_rewards, starts, self.hidden[slot[:, 0], env[:, 0]])
        return Window(*(torch.as_tensor(x, dtype=torch.float32, device=self.device) for x in arrays))

    def windows(self, steps, env, bootstrap=False):
        """The one-step windows that act at steps (B,) of envs (B,), and the position to read in each: one rule for
        acting and training. bootstrap: two steps, each step and the final observation of the episode ending at it,
        read at the final observation.
        """
        window = self._window(steps[:, None], env[:, None], final=bootstrap)
        read_step = torch.full((len(steps),), window.obs.shape[1] - 1, dtype=torch.long, device=self.device)
        return window, read_step

    def acting_window(self):
        """The context of the pending step of every env, and the position to read: the same rule as training."""
        return self.windows(np.full(self.num_envs, self.t), np.arange(self.num_envs))

    def rollout_steps(self, num_steps):
        """Steps (num_steps,) of the rollout just collected, the last num_steps complete ones, and their ring slots."""
        steps = self.t - num_steps + np.arange(num_steps)
        return steps, steps % self.capacity

    def chunk_starts(self, num_steps):
        """(first step, env) of every chunk of the rollout just collected: each env's rollout cut into chunks of
        bptt_len steps."""
        firsts = self.rollout_steps(num_steps)[0][:: self.bptt_len]
        steps, env = np.meshgrid(firsts, np.arange(self.num_envs), indexing="ij")
        return steps.ravel(), env.ravel()

    def gather(self, steps, env):
        """The minibatch of the chunks that start at rollout steps (B,) of envs (B,): bptt_len steps each, from the GRU
        states the rollout had at their first step, and what the update needs of every step, in (B * bptt_len,) rows."""
        n, env = steps[:, None] + np.arange(self.bptt_len), env[:, None]
        slot = n % self.capacity

        def tensor(x):
            x = x[slot, env]
            return torch.as_tensor(x.reshape((-1,) + x.shape[2:]), dtype=torch.float32, device=self.device)

        return RolloutBatch(
            self._window(n, env),
            tensor(self.actions),
            tensor(self.logprobs),
            tensor(self.values),
            tensor(self.advantages),
            tensor(self.returns),
        )

    def state_dict(self):
        keys = sorted(self.final_obs)
        state = {name: torch.from_numpy(getattr(self, name)) for name in self.ARRAYS}
        state.update(
            {
                "final_keys": torch.tensor(keys, dtype=torch.int64).reshape(-1, 2),
                "final_obs": torch.from_numpy(np.stack([self.final_obs[k] for k in keys]) if keys else self.obs[:0, 0]),
                "t": self.t,
                "rng": self.rng.bit_generator.state,
            }
        )
        return state

    def load_state_dict(self, state):
        for name in self.ARRAYS:
            getattr(self, name)[...] = state[name].numpy()
        keys = [tuple(k) for k in state["final_keys"].tolist()]
        self.final_obs = {k: v for k, v in zip(keys, state["final_obs"].numpy())}
        self.t = state["t"]
        self.rng.bit_generator.state = state["rng"]


class RunningMeanStd:
    """Running mean and variance of batches (the parallel algorithm, as gymnasium's RunningMeanStd)."""

    def __init__(self, shape=()):
        self.mean = np.zeros(shape, dtype=np.float64)
        self.var = np.ones(shape, dtype=np.float64)
        self.count = 1e-4

    def update(self, x):
        batch_mean, batch_var, batch_count = x.mean(axis=0), x.var(axis=0), x.shape[0]
        delta = batch_mean - self.mean
        total = self.count + batch_count
        m2 = self.var * self.count + batch_var * batch_count + delta**2 * self.count * batch_count / total
        self.mean = self.mean + delta * batch_count / total
        self.var = m2 / total
        self.count = total


class Normalizer:
    """CleanRL's observation and reward normalisation (gymnasium's NormalizeObservation and NormalizeReward, each clipped to
    +-clip), with one set of statistics over all envs; update=False applies them frozen (evaluation)."""

    def __init__(self, obs_dim, num_envs, gamma, epsilon=1e-8, clip=10.0):
        self.obs_rms = RunningMeanStd((obs_dim,))
        self.return_rms = RunningMeanStd(())
        self.returns = np.zeros(num_envs)  # each env's discounted return so far
        self.gamma, self.epsilon, self.clip = gamma, epsilon, clip

    def observations(self, obs, final_obs=None, update=False):
        """The normalised observations and, where an episode ended, its final observation with the same statistics."""
        if update:
            self.obs_rms.update(np.asarray(obs, dtype=np.float64))

        def normalize(x):
            x = (np.asarray(x, dtype=np.float64) - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
            return np.clip(x, -self.clip, self.clip).astype(np.float32)

        finals = None if final_obs is None else [None if f is None else normalize(f) for f in final_obs]
        return normalize(obs), finals

    def rewards(self, rewards, terminations, truncations, update=False):
        """The rewards scaled by the running std of the discounted return."""
        if update:
            self.returns = self.returns * self.gamma + rewards
            self.return_rms.update(self.returns)
            self.returns[np.logical_or(terminations, truncations)] = 0.0
        scaled = np.asarray(rewards, dtype=np.float64) / np.sqrt(self.return_rms.var + self.epsilon)
        return np.clip(scaled, -self.clip, self.clip).astype(np.float32)

    def state_dict(self):
        return {
            f"{name}_{field}": torch.as_tensor(getattr(getattr(self, f"{name}_rms"), field), dtype=torch.float64)
            for name in ("obs", "return")
            for field in ("mean", "var", "count")
        }

    def load_state_dict(self, state):
        for name in ("obs", "return"):
            rms = getattr(self, f"{name}_rms")
            rms.mean, rms.var = state[f"{name}_mean"].numpy().copy(), state[f"{name}_var"].numpy().copy()
            rms.count = float(state[f"{name}_count"])


def compute_advantages(agent, rb, args):
    """GAE over the rollout just collected, written into the storage's advantages and returns.

    Step t bootstraps from the value of the window ending at o_{t+1}: the value recorded when the rollout acted
    on it, the pending window's value after the rollout's last step, and at a truncation the value of the window
    ending at the episode's final observation. A terminated episode does not bootstrap.
    """
    steps, slots = rb.rollout_steps(args.num_steps)
    values = rb.values[slots]
    with torch.no_grad():
        next_value = agent.get_value(*rb.acting_window()).cpu().numpy()
        k, env = np.nonzero(rb.truncations[slots])
        final_values = agent.get_value(*rb.windows(steps[k], env, bootstrap=True)).cpu().numpy() if len(k) else 0.0
    nextvalues = np.concatenate([values[1:], next_value[None]])
    nextvalues[k, env] = final_values
    nextnonterminal = 1.0 - rb.terminations[slots]
    nextnotdone = 1.0 - (rb.terminations[slots] | rb.truncations[slots])  # GAE does not run across episodes
    advantages = np.zeros_like(values)
    lastgaelam = 0.0
    for t in reversed(range(args.num_steps)):
        delta = rb.rewards[slots[t]] + args.gamma * nextvalues[t] * nextnonterminal[t] - values[t]
        advantages[t] = lastgaelam = delta + args.gamma * args.gae_lambda * nextnotdone[t] * lastgaelam
    rb.advantages[slots] = advantages
    rb.returns[slots] = advantages + values


def update(agent, optimizer, batch, args):
    """One PPO step on a minibatch, CleanRL's clipped objective and joint loss; returns what is logged (RQ2: the gradient
    norms, before clipping)."""
    _, newlogprob, entropy, newvalue, _ = agent.get_action_and_value(batch.window, None, batch.actions)  # every step
    logratio = newlogprob - batch.logprobs
    ratio = logratio.exp()

    with torch.no_grad():
        # calculate approx_kl http://joschu.net/blog/kl-approx.html
        old_approx_kl = (-logratio).mean()
        approx_kl = ((ratio - 1) - logratio).mean()
        clipfrac = ((ratio - 1.0).abs() > args.clip_coef).float().mean()

    mb_advantages = batch.advantages
    if args.norm_adv and len(mb_advantages) > 1:  # a minibatch of one chunk of --bptt-len 1 holds a single step
        mb_advantages = (mb_advantages - mb_advantages.mean()) / (mb_advantages.std() + 1e-8)

    # Policy loss
    pg_loss1 = -mb_advantages * ratio
    pg_loss2 = -mb_advantages * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)
    pg_loss = torch.max(pg_loss1, pg_loss2).mean()

    # Value loss
    if args.clip_vloss:
        v_loss_unclipped = (newvalue - batch.returns) ** 2
        v_clipped = batch.values + torch.clamp(newvalue - batch.values, -args.clip_coef, args.clip_coef)
        v_loss_clipped = (v_clipped - batch.returns) ** 2
        v_loss_max = torch.max(v_loss_unclipped, v_loss_clipped)
        v_loss = 0.5 * v_loss_max.mean()
    else:
        v_loss = 0.5 * ((newvalue - batch.returns) ** 2).mean()

    entropy_loss = entropy.mean()
    loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef

    # optimize the model; zero every grad so the norms below hold this loss's gradients only
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    stats = {
        "grad_norm/actor_backbone": run_utils.grad_norm(agent.actor_backbone.parameters()),
        "grad_norm/critic_backbone": run_utils.grad_norm(agent.critic_backbone.parameters()),
        "grad_norm/actor": run_utils.grad_norm(list(agent.actor_mean.parameters()) + [agent.actor_logstd]),
        "grad_norm/critic": run_utils.grad_norm(agent.critic.parameters()),
    }
    nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
    optimizer.step()
    stats.update(
        {
            "losses/value_loss": v_loss,
            "losses/policy_loss": pg_loss,
            "losses/entropy": entropy_loss,
            "losses/old_approx_kl": old_approx_kl,
            "losses/approx_kl": approx_kl,
            "losses/clipfrac": clipfrac,
        }
    )
    return {k: v.detach() for k, v in stats.items()}


def evaluate(agent, normalizer, envs, args, device, seed):
    """Deterministic policy on args.eval_episodes episodes of a fresh stream, normalised with the training statistics frozen;
    returns raw returns, lengths, early raw rewards."""
    obs_dim = int(np.prod(envs.single_observation_space.shape))
    act_dim = int(np.prod(envs.single_action_space.shape))
    # the evaluation's own stream: acting reads its windows by the code that builds training windows
    stream = RolloutStorage(
        1, envs.num_envs, obs_dim, act_dim, bptt_len=1, hidden_shape=(2, args.gru_layers, args.gru_hidden), device=device
    )
    returns, lengths, early = [], [], []
    rewards_so_far = [[] for _ in range(envs.num_envs)]
    obs, _ = envs.reset(seed=seed)
    stream.observe(normalizer.observations(obs)[0])
    was_training = agent.training
    agent.eval()
    while len(returns) < args.eval_episodes:
        window, read_step = stream.acting_window()
        with torch.no_grad():
            actions, hidden = agent.act(window, read_step)
        stream.carry(hidden.cpu().numpy())
        actions = actions.cpu().numpy()
        next_obs, rewards, terminations, truncations, infos = envs.step(
            actions.clip(envs.single_action_space.low, envs.single_action_space.high)
        )
        next_obs, final_obs = normalizer.observations(next_obs, infos.get("final_obs"))
        stream.add(actions, normalizer.rewards(rewards, terminations, truncations), terminations, truncations, final_obs)
        stream.observe(next_obs)
        for env in range(envs.num_envs):
            rewards_so_far[env].append(float(rewards[env]))
            if terminations[env] or truncations[env]:
                ep = rewards_so_far[env]
                returns.append(sum(ep))
                lengths.append(len(ep))
                early.append(ep[: args.early_steps] + [np.nan] * (args.early_steps - len(ep[: args.early_steps])))
                rewards_so_far[env] = []
    agent.train(was_training)
    n_episodes = args.eval_episodes
    return (
        np.array(returns[:n_episodes]),
        np.array(lengths[:n_episodes]),
        np.array(early[:n_episodes]).reshape(n_episodes, args.early_steps),
    )


def save_checkpoint(path, *, agent, optimizer, normalizer, rb, args, run_name, global_step):
    """Everything --resume needs to continue the run, written atomically (the previous checkpoint stays whole until the
    new one is complete)."""
    state = {
        "script": SCRIPT,
        "format": CHECKPOINT_FORMAT,
        "args": asdict(args),
        "run_name": run_name,
        "global_step": global_step,
        "agent": agent.state_dict(),
        "optimizer": optimizer.state_dict(),
        "normalizer": normalizer.state_dict(),
        **run_utils.rng_state(),  # torch_rng, and cuda_rng on a GPU
        "rollout": rb.state_dict(),
    }
    run_utils.save_atomically(state, path)


if __name__ == "__main__":
    args = tyro.cli(Args)
    try:
        check_args(args)
        checkpoint = None
        if args.resume or args.eval_checkpoint:  # the checkpoint's own arguments, so the networks match
            checkpoint = run_utils.load_checkpoint(args.resume or args.eval_checkpoint, SCRIPT, CHECKPOINT_FORMAT, Args)
            args = run_utils.resumed_args(
                args,
                checkpoint,
                machine=("resume", "eval_checkpoint", "threads", "compile", "tf32"),
                evaluation=("eval_episodes", "capture_video", "cuda"),
            )
        obs_dim, act_dim = check_env(args.env_id)
    except ValueError as e:
        raise SystemExit(f"{SCRIPT}: error: {e}")
    run_name = checkpoint["run_name"] if args.resume else f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"
    batch_size = args.num_envs * args.num_steps
    num_iterations = args.total_timesteps // batch_size

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic

    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    run_utils.set_up_process(args.threads)  # line-buffered output, this process's CPUs as torch threads, no denormals
    run_utils.set_precision(device, args.tf32)  # float32 unless --tf32; a GPU prints which

    # env setup
    envs = gym.vector.SyncVectorEnv(
        [
            make_env(args.env_id, args.seed + i, i, args.capture_video and not args.eval_checkpoint, run_name)
            for i in range(args.num_envs)
        ],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    eval_envs = gym.vector.SyncVectorEnv(
        [make_env(args.env_id, args.seed + 100_000, 0, args.capture_video and bool(args.eval_checkpoint), run_name)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    action_low, action_high = envs.single_action_space.low, envs.single_action_space.high

    agent = Agent(envs, args).to(device)
    normalizer = Normalizer(obs_dim, args.num_envs, args.gamma)
    if checkpoint is not None:
        agent.load_state_dict(checkpoint["agent"])
        normalizer.load_state_dict(checkpoint["normalizer"])

    if args.eval_checkpoint:  # evaluation only: the checkpoint's policy, then exit
        returns, lengths, early = evaluate(agent, normalizer, eval_envs, args, device, seed=args.seed + 100_000)
        print(
            f"{args.eval_checkpoint}: eval/episodic_return {returns.mean():.2f} +- {returns.std():.2f} "
            f"over {len(returns)} episodes (length {lengths.mean():.1f}); "
            f"early rewards {np.round(np.nanmean(early, axis=0), 3).tolist()}"
        )
        raise SystemExit(0)

    # Adam fused, traced under --compile on CUDA; a tensor lr, so a compiled update sees the annealed rate unrecompiled
    optimizer = optim.Adam(
        agent.parameters(),
        lr=torch.tensor(args.learning_rate, device=device),
        eps=1e-5,
        **run_utils.adam_options(args.compile, device),
    )
    update_step, act_and_value = update, agent.get_action_and_value
    if args.compile:  # the rollout's acting and the minibatch update; on CUDA each is replayed as a CUDA graph
        mode = "reduce-overhead" if device.type == "cuda" else None
        update_step, act_and_value = torch.compile(update, mode=mode), torch.compile(agent.get_action_and_value, mode=mode)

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

    # ALGO Logic: Storage setup
    rb = RolloutStorage(
        args.num_steps,
        args.num_envs,
        obs_dim,
        act_dim,
        bptt_len=args.bptt_len,
        hidden_shape=(2, args.gru_layers, args.gru_hidden),
        device=device,
        seed=args.seed,
    )
    start_iteration = 0
    if checkpoint is not None:
        optimizer.load_state_dict(checkpoint["optimizer"])
        run_utils.restore_rng(checkpoint)
        rb.load_state_dict(checkpoint["rollout"])
        rb.end_episodes()
        start_iteration = checkpoint["global_step"] // batch_size
        print(f"resumed {run_name} at step {checkpoint['global_step']}")

    save = partial(
        save_checkpoint,
        agent=agent,
        optimizer=optimizer,
        normalizer=normalizer,
        rb=rb,
        args=args,
        run_name=run_name,
    )
    # a non-finite value stops the run, SIGTERM after the iteration it is in (rollout and update)
    guard = run_utils.RunGuard(SCRIPT, last_checkpoint=args.resume)
    log_window = run_utils.LogWindow(1, guard)  # written at each iteration's end: the means over its minibatch updates
    progress = run_utils.Progress(start_iteration * batch_size, args.total_timesteps)
    last_return = float("nan")

    # TRY NOT TO MODIFY: start the game
    obs, _ = envs.reset(seed=args.seed + start_iteration)  # a resumed run does not replay the first episodes
    rb.observe(normalizer.observations(obs, update=True)[0])
    for iteration in range(start_iteration, num_iterations):
        # Annealing the rate if instructed to do so.
        if args.anneal_lr:
            frac = 1.0 - iteration / num_iterations
            optimizer.param_groups[0]["lr"].fill_(frac * args.learning_rate)

        for step in range(args.num_steps):
            global_step = iteration * batch_size + (step + 1) * args.num_envs
            # ALGO LOGIC: action logic
            if args.compile:  # one CUDA graph replayed per rollout step: the last step's outputs are consumed
                torch.compiler.cudagraph_mark_step_begin()
            with torch.no_grad():
                action, logprob, _, value, hidden = act_and_value(*rb.acting_window())
            rb.record(logprob.cpu().numpy(), value.cpu().numpy())
            rb.carry(hidden.cpu().numpy())  # the GRU states the next step starts from
            actions = action.cpu().numpy()

            # TRY NOT TO MODIFY: execute the game and log data (the env gets the action clipped to its bounds).
            next_obs, rewards, terminations, truncations, infos = envs.step(actions.clip(action_low, action_high))
            bad = run_utils.nonfinite_env_output(actions, next_obs, rewards, infos)
            if bad:  # the raw env output, before normalisation and the rollout storage
                guard.stop(global_step, bad)

            # TRY NOT TO MODIFY: record rewards for plotting purposes
            if "final_info" in infos:
                for i in np.flatnonzero(infos["final_info"]["_episode"]):
                    last_return = float(infos["final_info"]["episode"]["r"][i])
                    writer.add_scalar("charts/episodic_return", last_return, global_step)
                    writer.add_scalar("charts/episodic_length", infos["final_info"]["episode"]["l"][i], global_step)

            # normalise observations and rewards; the final observation of an ended episode goes with its step
            next_obs, final_obs = normalizer.observations(next_obs, infos.get("final_obs"), update=True)
            rewards = normalizer.rewards(rewards, terminations, truncations, update=True)
            rb.add(actions, rewards, terminations, truncations, final_obs)
            rb.observe(next_obs)

        # bootstrap value if not done
        compute_advantages(agent, rb, args)

        # Optimizing the policy and value network
        update_clock = time.time()
        b_steps, b_env = rb.chunk_starts(args.num_steps)  # minibatches of whole chunks
        b_inds = np.arange(len(b_steps))
        updates = []  # each minibatch update's statistics (tensors, not synced)
        for epoch in range(args.update_epochs):
            rb.rng.shuffle(b_inds)
            for mb_inds in np.array_split(b_inds, args.num_minibatches):
                if len(mb_inds) == 0:
                    continue
                if args.compile:
                    torch.compiler.cudagraph_mark_step_begin()  # the last update's (CUDA graph) outputs are consumed
                updates.append(update_step(agent, optimizer, rb.gather(b_steps[mb_inds], b_env[mb_inds]), args))

            if args.target_kl is not None and updates and updates[-1]["losses/approx_kl"] > args.target_kl:
                break
        log_window.add(updates, time.time() - update_clock, batch_size)  # each averaged over the iteration's updates

        slots = rb.rollout_steps(args.num_steps)[1]
        y_pred, y_true = rb.values[slots].ravel(), rb.returns[slots].ravel()
        var_y = np.var(y_true) if len(y_true) else 0.0
        explained_var = np.nan if var_y == 0 else 1 - np.var(y_true - y_pred) / var_y

        # log the iteration: learning rate, losses and gradient norms averaged over its updates, speed
        writer.add_scalar("charts/learning_rate", optimizer.param_groups[0]["lr"], global_step)
        writer.add_scalar("losses/explained_variance", explained_var, global_step)
        log_window.write_if_full(writer, global_step, int(progress.sps(global_step)))  # the iteration's one host sync

        last = iteration == num_iterations - 1  # the run's last iteration: its progress line and evaluation
        if progress.due() or last:
            progress.print(global_step, f"last return {last_return:.1f}")

        if run_utils.reached(global_step, args.eval_freq, batch_size) or last:
            evaluation = evaluate(agent, normalizer, eval_envs, args, device, seed=args.seed + 100_000)
            run_utils.write_evaluation(writer, global_step, *evaluation)

        if args.save_model and (run_utils.reached(global_step, args.checkpoint_freq, batch_size) or guard.stop_requested):
            guard.checkpoint(f"runs/{run_name}/checkpoint.pt", save, global_step, writer, agent)
        guard.exit_if_requested(f"step {global_step}", writer)  # SIGTERM: the iteration is whole, checkpointed if saving

    if args.save_model:
        model_path = f"runs/{run_name}/{args.exp_name}.cleanrl_model"
        guard.check_weights(num_iterations * batch_size, agent)
        save(model_path, global_step=num_iterations * batch_size)
        print(f"model saved to {model_path}")

    envs.close()
    eval_envs.close()
    writer.close()
