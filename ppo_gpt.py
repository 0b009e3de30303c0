# PPO with a GPT backbone for online continuous control, in one file (CleanRL style).
# Paper: "A New Perspective on Transformers in Online Reinforcement Learning for Continuous Control".
"""PPO-GPT: CleanRL's PPO (ppo_continuous_action.py) with a small GPT over a context window.

Every design choice the paper studies is a flag:
  --conditioning  RQ1: obs_only (ObsOnly), interleaved, embed_concat (EmbedConcat), cross_attn (CrossAttn)
  --sharing       RQ2: separate backbones for actor and critic, or one shared backbone trained by the joint loss
                  (shared), or by the policy loss alone, the value head reading it detached (frozen)
  --slicing       RQ3: within_episode, cross_episode (cross-episode slicing)
  --masking       RQ3: what replaces tokens of earlier episodes under cross-episode slicing

Choices the paper leaves open, made here:
  * Token inputs of step n are o_n, a_{n-1} and r_n (the reward that came with o_n); at an episode's
    first step a_{n-1} = 0 and r_n = 0. Observations and rewards are the normalised ones the agent trains on;
    an action token is the policy's action before the env clips it to its bounds (CleanRL's ClipAction).
  * embed_concat splits d_model as d/2 (observation) + d/4 (previous action) + rest (reward).
  * cross_attn runs --n-layer causal self-attention blocks on the query stream, then one causal
    cross-attention block (attention + feed-forward) over the other stream: with --n-layer 1 this
    is the paper's two-layer transformer.
  * The rollout storage keeps each env's stream in a ring of num_steps + context_len steps: the rollout, the
    last context_len - 1 steps of the previous rollout (so a rollout's first steps get their full context) and
    the pending observation. Acting and the update build a window by the same code, so the log-probabilities
    and values of the ratio are recomputed on exactly the windows the rollout acted on.
  * within_episode trains only the steps with context_len - 1 earlier steps in their episode (as in every
    agent here); the rest act on the shorter window of the steps seen so far and enter GAE with the value of
    that window. Minibatches split the trained steps of a rollout into --num-minibatches parts.
  * every_token is not offered: a window that starts anywhere in an episode is not the window the policy acted
    on, so PPO's ratio could not be recomputed exactly on it.
  * GAE bootstraps from the value of the window that ends at o_{t+1}; at a truncation o_{t+1} is the episode's
    final observation (unlike CleanRL's PPO, which treats truncation as termination); termination does not
    bootstrap.
  * Normalisation as CleanRL's (gymnasium's NormalizeObservation and NormalizeReward, each clipped to +-10),
    with one set of running statistics over all envs, updated by the observations the agent acts on; the final
    observation of an ended episode is normalised with the statistics of its step. The running return restarts
    at every episode end. Evaluation uses the training statistics frozen and reports raw rewards.
  * --dropout must be 0: with dropout the update's log-probabilities would differ from the rollout's.
  * Losses and gradient norms are averaged over the updates of an iteration (CleanRL logs the last minibatch's).
  * The final transformer block computes only the token that is read (its query and feed-forward).
  * Evaluation runs a fresh stream for each evaluation, so its first episode has no earlier one.
  * --resume continues a run with the checkpoint's own arguments; the envs start a fresh episode.
  * SIGTERM (a job's time limit, a preemption, `kill`) ends the run after the iteration (rollout and update) it is
    in, with a checkpoint of it under --save-model (exit status 143), so --resume loses no step.
"""

import os
import random
import time
from dataclasses import asdict, dataclass
from functools import partial
from typing import Literal, NamedTuple, Optional

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import torch.optim as optim
import tyro
from torch.distributions.normal import Normal
from torch.utils.tensorboard import SummaryWriter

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

    # GPT backbone
    context_len: int = 10
    """M, the number of env steps in a context window"""
    n_layer: int = 1
    """the number of transformer blocks"""
    n_head: int = 4
    """the number of attention heads (must divide d_model)"""
    d_model: int = 128
    """the width of the transformer"""
    d_ff: int = 128
    """the hidden width of the transformer's feed-forward"""
    dropout: float = 0.0
    """the dropout rate inside the transformer (must be 0: PPO's ratio needs the rollout's exact policy)"""
    head_hidden: int = 64
    """the hidden width of the actor and critic heads (MLPs on the backbone's output token)"""

    # The paper's research switches
    conditioning: Literal["obs_only", "interleaved", "embed_concat", "cross_attn"] = "obs_only"
    """RQ1: what the tokens hold: ObsOnly, Interleaved obs/action tokens, EmbedConcat of (o_n, a_{n-1}, r_n), CrossAttn"""
    cross_attn_order: Literal["actions_query", "obs_query"] = "actions_query"
    """RQ1, cross_attn only: which stream self-attends and queries the other"""
    sharing: Literal["separate", "shared", "frozen"] = "separate"
    """RQ2: separate backbones; one trained by the joint loss (shared), or by the policy loss alone (frozen)"""
    slicing: Literal["within_episode", "cross_episode", "every_token"] = "cross_episode"
    """RQ3: train steps with a full in-episode window; every step with windows crossing episodes (every_token: not for PPO)"""
    masking: Literal["none", "zeros", "first_obs"] = "first_obs"
    """RQ3, cross_episode only: what replaces tokens of earlier episodes (none keeps them)"""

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
    if args.context_len < 1:
        raise ValueError(f"--context-len must be >= 1 (got {args.context_len})")
    if args.n_layer < 1 or args.d_model < 1 or args.d_ff < 1 or args.n_head < 1:
        raise ValueError("--n-layer, --n-head, --d-model and --d-ff must be >= 1")
    if args.d_model % args.n_head != 0:
        raise ValueError(f"--n-head {args.n_head} does not divide --d-model {args.d_model}: pick heads that divide the width")
    if args.conditioning == "embed_concat" and args.d_model < 4:
        raise ValueError("embed_concat splits --d-model into obs/action/reward parts: use --d-model >= 4")
    if args.dropout != 0.0:
        raise ValueError(
            f"--dropout must be 0 for PPO (got {args.dropout}): with dropout the update's log-probabilities "
            "would differ from the rollout's"
        )
    if args.slicing == "every_token":
        raise ValueError(
            "--slicing every_token is not supported by PPO: its windows are not the ones the policy acted on, "
            "so the ratio could not be recomputed exactly; use cross_episode or within_episode"
        )
    if args.num_envs < 1 or args.num_steps < 1 or args.num_minibatches < 1 or args.update_epochs < 1 or args.eval_episodes < 1:
        raise ValueError("--num-envs, --num-steps, --num-minibatches, --update-epochs and --eval-episodes must be >= 1")
    if args.total_timesteps < args.num_envs * args.num_steps:
        raise ValueError(
            f"--total-timesteps {args.total_timesteps} is less than one rollout "
            f"(--num-envs x --num-steps = {args.num_envs * args.num_steps})"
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
    """Context windows, one per row: for each of the M steps n, o_n, a_{n-1} and r_n, the reward that came with o_n
    (docs/DESIGN.md's notation)."""

    obs: torch.Tensor  # (B, M, obs_dim)
    prev_actions: torch.Tensor  # (B, M, act_dim)
    prev_rewards: torch.Tensor  # (B, M)


# ALGO LOGIC: initialize agent here:
class Attention(nn.Module):
    """Multi-head causal attention: self-attention, or cross-attention when keys come from another stream."""

    def __init__(self, d_model, n_head, dropout):
        super().__init__()
        self.n_head = n_head
        self.dropout = dropout
        self.query = nn.Linear(d_model, d_model)
        self.key_value = nn.Linear(d_model, 2 * d_model)
        self.proj = nn.Linear(d_model, d_model)
        self.resid_dropout = nn.Dropout(dropout)

    def forward(self, x, context, mask):
        # mask None: x and context are the same length and token i sees tokens <= i
        B, Tq, C = x.shape
        Tk = context.shape[1]
        q = self.query(x).view(B, Tq, self.n_head, C // self.n_head).transpose(1, 2)
        k, v = self.key_value(context).split(C, dim=2)
        k = k.view(B, Tk, self.n_head, C // self.n_head).transpose(1, 2)
        v = v.view(B, Tk, self.n_head, C // self.n_head).transpose(1, 2)
        y = F.scaled_dot_product_attention(
            q, k, v, attn_mask=mask, dropout_p=self.dropout if self.training else 0.0, is_causal=mask is None
        )
        return self.resid_dropout(self.proj(y.transpose(1, 2).reshape(B, Tq, C)))


class Block(nn.Module):
    """Pre-LayerNorm block: causal (self- or cross-) attention, then a GELU feed-forward, each with a residual."""

    def __init__(self, d_model, n_head, d_ff, dropout, cross=False):
        super().__init__()
        self.ln_1 = nn.LayerNorm(d_model)
        self.ln_context = nn.LayerNorm(d_model) if cross else None
        self.attn = Attention(d_model, n_head, dropout)
        self.ln_2 = nn.LayerNorm(d_model)
        self.mlp = nn.Sequential(nn.Linear(d_model, d_ff), nn.GELU(), nn.Linear(d_ff, d_model), nn.Dropout(dropout))

    def forward(self, x, context=None, read_token=None):
        """read_token (B,): compute only that token of each row (its query and feed-forward), attending to tokens <= it;
        the output is then (B, 1, d) instead of (B, T, d). A cross block may get the query stream's read token alone
        as x (B, 1, d), its keys and values being the whole other stream."""
        q = self.ln_1(x)
        kv = q if context is None else self.ln_context(context)
        mask = None
        if read_token is not None:
            mask = (torch.arange(kv.shape[1], device=x.device) <= read_token[:, None])[:, None, None, :]
            if x.shape[1] == kv.shape[1]:  # the whole stream: keep its read token
                rows = torch.arange(x.shape[0], device=x.device)
                x, q = x[rows, read_token][:, None], q[rows, read_token][:, None]
        x = x + self.attn(q, kv, mask)
        return x + self.mlp(self.ln_2(x))


class GPT(nn.Module):
    """The backbone: tokens of a context window by --conditioning (RQ1), causal blocks, final LayerNorm -> h."""

    def __init__(self, obs_dim, act_dim, args):
        super().__init__()
        d, M = args.d_model, args.context_len
        self.conditioning = args.conditioning
        self.actions_query = args.cross_attn_order == "actions_query"
        if self.conditioning == "embed_concat":
            d_obs, d_act = d // 2, d // 4
            self.obs_embed = nn.Linear(obs_dim, d_obs)
            self.act_embed = nn.Linear(act_dim, d_act)
            self.rew_embed = nn.Linear(1, d - d_obs - d_act)
        else:
            self.obs_embed = nn.Linear(obs_dim, d)
            if self.conditioning != "obs_only":
                self.act_embed = nn.Linear(act_dim, d)
        if self.conditioning == "interleaved":
            self.type_embed = nn.Embedding(2, d)  # 0: observation token, 1: action token
        self.step_tokens = 2 if self.conditioning == "interleaved" else 1  # tokens per env step
        self.pos_embed = nn.Embedding(2 * M - 1 if self.conditioning == "interleaved" else M, d)
        self.drop = nn.Dropout(args.dropout)
        self.blocks = nn.ModuleList([Block(d, args.n_head, args.d_ff, args.dropout) for _ in range(args.n_layer)])
        if self.conditioning == "cross_attn":
            self.cross_block = Block(d, args.n_head, args.d_ff, args.dropout, cross=True)
        self.ln_f = nn.LayerNorm(d)

    def tokens(self, window):
        """The embedded tokens of each window by --conditioning (RQ1), positions added: (x, context), where context is
        cross_attn's second stream (None otherwise). A new conditioning mode adds its embeddings in __init__ and its
        tokens here."""
        obs, prev_actions = window.obs, window.prev_actions
        B, M = obs.shape[:2]
        pos = self.pos_embed.weight
        if self.conditioning == "obs_only":
            return self.obs_embed(obs) + pos[:M], None
        if self.conditioning == "interleaved":
            # [o_0, a_0, o_1, a_1, .., o_{M-1}]: a_k is the action taken at step k, i.e. a_{n-1} of step k+1
            o = self.obs_embed(obs) + self.type_embed.weight[0]
            a = self.act_embed(prev_actions[:, 1:]) + self.type_embed.weight[1]
            x = torch.cat([torch.stack([o[:, :-1], a], dim=2).reshape(B, 2 * M - 2, o.shape[-1]), o[:, -1:]], dim=1)
            return x + pos[: 2 * M - 1], None
        if self.conditioning == "embed_concat":
            parts = [self.obs_embed(obs), self.act_embed(prev_actions), self.rew_embed(window.prev_rewards[..., None])]
            return torch.cat(parts, dim=-1) + pos[:M], None
        # cross_attn: one stream self-attends, then queries the other
        o, a = self.obs_embed(obs) + pos[:M], self.act_embed(prev_actions) + pos[:M]
        return (a, o) if self.actions_query else (o, a)

    def forward(self, window, read_step=None):
        """h of the step read_step (B,) of each window, as (B, 1, d), or of every step, as (B, M, d), when read_step is
        None (every_token slicing): the K = 1 or M of SequenceBatch, so the update code is the same for both."""
        x, context = self.tokens(window)
        read_token = None if read_step is None else read_step * self.step_tokens  # env step -> token index
        x = self.drop(x)
        if context is not None:
            context = self.drop(context)
            for block in self.blocks[:-1]:
                x = block(x)
            # the cross block queries with the read token alone, so the last self-attention block computes only it
            x = self.cross_block(self.blocks[-1](x, read_token=read_token), context, read_token)
        else:
            for block in self.blocks[:-1]:
                x = block(x)
            x = self.blocks[-1](x, read_token=read_token)
        if read_token is None and self.step_tokens == 2:
            x = x[:, 0::2]  # the observation tokens
        return self.ln_f(x)


def layer_init(layer, std=np.sqrt(2), bias_const=0.0):
    torch.nn.init.orthogonal_(layer.weight, std)
    torch.nn.init.constant_(layer.bias, bias_const)
    return layer


class Agent(nn.Module):
    """CleanRL's PPO agent on GPT features: an actor mean head with a state-independent log-std, and a critic value head; the
    backbone(s) wired by --sharing (RQ2)."""

    def __init__(self, envs, args):
        super().__init__()
        obs_dim = int(np.prod(envs.single_observation_space.shape))
        act_dim = int(np.prod(envs.single_action_space.shape))
        self.sharing = args.sharing
        self.actor_backbone = GPT(obs_dim, act_dim, args)
        # shared: one module under two names, trained by the joint loss
        self.critic_backbone = GPT(obs_dim, act_dim, args) if args.sharing == "separate" else self.actor_backbone
        d, hidden = args.d_model, args.head_hidden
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

    def get_value(self, window, read_step):
        return self.critic(self.critic_backbone(window, read_step)[:, 0]).squeeze(-1)

    def get_action_and_value(self, window, read_step, action=None):
        h_actor = self.actor_backbone(window, read_step)[:, 0]
        if self.sharing == "separate":
            h_critic = self.critic_backbone(window, read_step)[:, 0]
        else:  # frozen: the value loss stops at the backbone's output, the policy loss alone trains it
            h_critic = h_actor.detach() if self.sharing == "frozen" else h_actor
        action_mean = self.actor_mean(h_actor)
        action_logstd = self.actor_logstd.expand_as(action_mean)
        action_std = torch.exp(action_logstd)
        # no argument check (a host sync per call): non-finite weights reach the run's own checks, which stop it in a line
        probs = Normal(action_mean, action_std, validate_args=False)
        if action is None:
            action = probs.sample()
        return action, probs.log_prob(action).sum(1), probs.entropy().sum(1), self.critic(h_critic).squeeze(-1)

    def act(self, window, read_step):
        """The deterministic policy (the action mean), for evaluation."""
        return self.actor_mean(self.actor_backbone(window, read_step)[:, 0])


class RolloutBatch(NamedTuple):
    window: Window  # the windows the rollout acted on, ending at the trained steps
    read_step: torch.Tensor  # (B,) the position of the trained step in each window
    actions: torch.Tensor  # (B, act_dim) the sampled actions
    logprobs: torch.Tensor  # (B,) their log-probabilities when the rollout acted
    values: torch.Tensor  # (B,) the values when the rollout acted
    advantages: torch.Tensor  # (B,)
    returns: torch.Tensor  # (B,)


class RolloutStorage:
    """Each env's stream stored once, in order, in a ring of num_steps + context_len steps; windows are gathered by
    index (RQ3).

    The ring holds the rollout's steps, the last context_len - 1 steps of the previous rollout (so the first steps
    of a rollout get their full context) and, in the slot at the write head, the pending observation, the one the
    agent is about to act on. Per step n of each env: o_n, a_n (the sampled action), r_n (the reward of a_n),
    terminated, truncated, the step's index within its episode, and the log-probability and value of a_n when the
    rollout acted; where an episode ended, its final observation is kept aside (one per episode). Acting and the
    update read a step's window with the same code.
    """

    ARRAYS = (
        "obs",
        "actions",
        "rewards",
        "terminations",
        "truncations",
        "episode_step",
        "logprobs",
        "values",
        "advantages",
        "returns",
        "pending_episode_step",
    )

    def __init__(self, num_steps, num_envs, obs_dim, act_dim, *, context_len, slicing, masking, device, seed=0):
        self.capacity = num_steps + context_len  # steps per env
        self.num_envs, self.context_len, self.slicing, self.masking = num_envs, context_len, slicing, masking
        self.device = device
        L, E = self.capacity, num_envs
        self.obs = np.zeros((L, E, obs_dim), dtype=np.float32)
        self.actions = np.zeros((L, E, act_dim), dtype=np.float32)
        self.rewards = np.zeros((L, E), dtype=np.float32)
        self.terminations = np.zeros((L, E), dtype=bool)
        self.truncations = np.zeros((L, E), dtype=bool)
        self.episode_step = np.zeros((L, E), dtype=np.int32)  # 0 at an episode's first step
        self.logprobs = np.zeros((L, E), dtype=np.float32)
        self.values = np.zeros((L, E), dtype=np.float32)
        self.advantages = np.zeros((L, E), dtype=np.float32)
        self.returns = np.zeros((L, E), dtype=np.float32)
        self.final_obs = {}  # (slot, env) -> final observation of the episode that ended at that step
        self.t = 0  # completed steps per env; step t is the pending one
        self.pending_episode_step = np.zeros(E, dtype=np.int32)
        self.rng = np.random.default_rng(seed)  # shuffles the minibatches

    def observe(self, obs):
        """Write the observations the envs are about to act on (step t) into the head slot."""
        slot = self.t % self.capacity
        self.obs[slot] = obs
        self.episode_step[slot] = self.pending_episode_step
        for env in range(self.num_envs):
            self.final_obs.pop((slot, env), None)

    def record(self, logprobs, values):
        """The log-probabilities and values of the pending step's actions, as the rollout acted."""
        slot = self.t % self.capacity
        self.logprobs[slot] = logprobs
        self.values[slot] = values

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

    def _first_steps(self, steps, episode_start):
        """First step of the window that acts at (and trains) each step of the episode that began at episode_start."""
        if self.slicing == "cross_episode":
            return steps - self.context_len + 1
        return np.maximum(episode_start, steps - self.context_len + 1)  # within the episode: the steps seen so far

    def windows(self, steps, env, bootstrap=False):
        """The windows that act at steps (B,) of envs (B,), and the position to read in each: one rule for acting
        and training. bootstrap: the window that would act at the final observation of the episode ending at each step.
        """
        steps, env = steps[:, None], env[:, None]
        episode_start = steps - self.episode_step[steps % self.capacity, env]
        at = steps + 1 if bootstrap else steps
        first = self._first_steps(at, episode_start)
        n = first + np.arange(self.context_len)
        read_step = torch.as_tensor((at - first)[:, 0], device=self.device)
        return self._tokens(n, env, episode_start, shifted=bootstrap), read_step

    def acting_window(self):
        """The context of the pending step of every env, and the position to read: the same rule as training."""
        return self.windows(np.full(self.num_envs, self.t), np.arange(self.num_envs))

    def rollout_steps(self, num_steps):
        """Steps (num_steps,) of the rollout just collected, the last num_steps complete ones, and their ring slots."""
        steps = self.t - num_steps + np.arange(num_steps)
        return steps, steps % self.capacity

    def trained_steps(self, num_steps):
        """(steps, env) of the rollout that the slicing trains: every step; within_episode only steps with
        context_len - 1 earlier steps in their episode."""
        steps, env = np.meshgrid(self.rollout_steps(num_steps)[0], np.arange(self.num_envs), indexing="ij")
        steps, env = steps.ravel(), env.ravel()
        if self.slicing == "within_episode":
            keep = self.episode_step[steps % self.capacity, env] >= self.context_len - 1
            steps, env = steps[keep], env[keep]
        return steps, env

    def gather(self, steps, env):
        """The minibatch of rollout steps (B,) of envs (B,): the windows they acted on and what the update needs."""
        window, read_step = self.windows(steps, env)
        slot = steps % self.capacity

        def tensor(x):
            return torch.as_tensor(x[slot, env], dtype=torch.float32, device=self.device)

        return RolloutBatch(
            window,
            read_step,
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
    _, newlogprob, entropy, newvalue = agent.get_action_and_value(batch.window, batch.read_step, batch.actions)
    logratio = newlogprob - batch.logprobs
    ratio = logratio.exp()

    with torch.no_grad():
        # calculate approx_kl http://joschu.net/blog/kl-approx.html
        old_approx_kl = (-logratio).mean()
        approx_kl = ((ratio - 1) - logratio).mean()
        clipfrac = ((ratio - 1.0).abs() > args.clip_coef).float().mean()

    mb_advantages = batch.advantages
    if args.norm_adv and len(mb_advantages) > 1:  # within_episode minibatches can hold a single step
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
        1,
        envs.num_envs,
        obs_dim,
        act_dim,
        context_len=args.context_len,
        slicing=args.slicing,
        masking=args.masking,
        device=device,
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
            actions = agent.act(window, read_step).cpu().numpy()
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
        context_len=args.context_len,
        slicing=args.slicing,
        masking=args.masking,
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
                action, logprob, _, value = act_and_value(*rb.acting_window())
            rb.record(logprob.cpu().numpy(), value.cpu().numpy())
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
        b_steps, b_env = rb.trained_steps(args.num_steps)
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

        y_pred, y_true = rb.values[b_steps % rb.capacity, b_env], rb.returns[b_steps % rb.capacity, b_env]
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
