# TD3 with a GPT backbone for online continuous control, in one file (CleanRL style).
# Paper: "A New Perspective on Transformers in Online Reinforcement Learning for Continuous Control".
"""TD3-GPT: CleanRL's TD3 (td3_continuous_action.py) with a small GPT over a context window.

Every design choice the paper studies is a flag:
  --conditioning  RQ1: obs_only (ObsOnly), interleaved, embed_concat (EmbedConcat), cross_attn (CrossAttn)
  --sharing       RQ2: separate backbones, one shared backbone, or shared with frozen critic gradients
                  (and shared_detach_q, an ablation not in the paper: docs/DESIGN.md)
  --slicing       RQ3: within_episode, cross_episode (cross-episode slicing), every_token
  --masking       RQ3: what replaces tokens of earlier episodes under cross-episode slicing

Choices the paper leaves open, made here:
  * Token inputs of step n are o_n, a_{n-1} and r_n (the reward that came with o_n); at an episode's
    first step a_{n-1} = 0 and r_n = 0.
  * embed_concat splits d_model as d/2 (observation) + d/4 (previous action) + rest (reward).
  * cross_attn runs --n-layer causal self-attention blocks on the query stream, then one causal
    cross-attention block (attention + feed-forward) over the other stream: with --n-layer 1 this
    is the paper's two-layer transformer.
  * The TD target of step t uses the window ending at o_{t+1}, built by the same rule; at the last
    step of an episode o_{t+1} is the episode's final observation. Truncation bootstraps from it,
    termination does not.
  * every_token: the next-step windows are the same windows shifted by one step.
  * One gradient update per vector-env step, as in CleanRL; --total-timesteps counts env steps.
  * The final transformer block computes only the token that is read (its query and feed-forward),
    except under every_token where every position is read.
  * Acting and training build a context by the same code (SequenceReplayBuffer); evaluation runs a
    fresh stream for each evaluation, so its first episode has no earlier one.
  * --resume continues a run with the checkpoint's own arguments; the envs start a fresh episode.
  * SIGTERM (a job's time limit, a preemption, `kill`) ends the run after the step it is in, with a checkpoint of
    that step under --save-model (exit status 143), so --resume loses no step.
  * --sharing shared: the one backbone is stepped by both optimisers (two Adam states), and the actor loss reaches it
    through pi(h) and through Q(h, pi(h)); frozen: the critics read it detached, so the actor loss alone trains it.
  * --dropout > 0: acting during training and the target networks run in train mode (dropout on); evaluation runs in
    eval mode.
  * The weights keep PyTorch's default initialisation, not nanoGPT's N(0, 0.02).
docs/DESIGN.md defines the notation, the buffer's windows and the sharing semantics, and lists the other choices.
"""

import copy
import os
import random
import time
from dataclasses import asdict, dataclass, replace
from functools import partial
from typing import Literal, NamedTuple, Optional

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import torch.optim as optim
import tyro
from torch.utils.tensorboard import SummaryWriter

import pomdp_wrappers  # noqa: F401  (registers the MuJoCo-POMDP ids, e.g. HalfCheetah-P-v4)
import run_utils

SCRIPT = os.path.basename(__file__)
"""this script's name: checkpoints record it, and --resume refuses another script's"""
CHECKPOINT_FORMAT = 1
"""the layout of this script's checkpoints: --resume and --eval-checkpoint refuse any other"""
MODEL_SIZES = {
    "51k": dict(n_layer=1, n_head=4, d_model=32, d_ff=256),
    "320k": dict(n_layer=1, n_head=4, d_model=128, d_ff=256),
    "1m": dict(n_layer=1, n_head=4, d_model=256, d_ff=256),
    "5m": dict(n_layer=6, n_head=4, d_model=256, d_ff=256),
}
"""App. B scaling presets: the paper's scaling table, TD3-GPT column (its "Dim Backbone" 256 is d_ff)"""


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
    buffer_size: int = int(1.5e6)
    """the replay memory buffer size (env steps over all envs)"""
    gamma: float = 0.99
    """the discount factor gamma"""
    tau: float = 0.005
    """target smoothing coefficient (default: 0.005)"""
    batch_size: int = 256
    """the batch size of sample from the reply memory"""
    policy_noise: float = 0.2
    """the scale of policy noise"""
    exploration_noise: float = 0.1
    """the scale of exploration noise"""
    learning_starts: int = 25000
    """timestep to start learning"""
    policy_frequency: int = 2
    """the frequency of training policy (delayed)"""
    noise_clip: float = 0.5
    """noise clip parameter of the Target Policy Smoothing Regularization"""

    # GPT backbone
    context_len: int = 10
    """M, the number of env steps in a context window"""
    n_layer: int = 1
    """the number of transformer blocks"""
    n_head: int = 4
    """the number of attention heads (must divide d_model)"""
    d_model: int = 128
    """the width of the transformer"""
    d_ff: int = 256
    """the hidden width of the transformer's feed-forward"""
    dropout: float = 0.0
    """the dropout rate inside the transformer"""
    head_hidden: int = 256
    """the hidden width of the actor and critic heads (MLPs on the backbone's output token)"""
    # a size counts the actor's and the critic's GPT backbones, not the heads (separate, obs_only, HalfCheetah-v4 obs 17,
    # act 6: 44k, 273k, 807k, 4.76M)
    model_size: Optional[Literal["51k", "320k", "1m", "5m"]] = None
    """App. B scaling: set --n-layer --n-head --d-model --d-ff from MODEL_SIZES (None: no preset)"""

    # The paper's research switches
    conditioning: Literal["obs_only", "interleaved", "embed_concat", "cross_attn"] = "obs_only"
    """RQ1: what the tokens hold: ObsOnly, Interleaved obs/action tokens, EmbedConcat of (o_n, a_{n-1}, r_n), CrossAttn"""
    cross_attn_order: Literal["actions_query", "obs_query"] = "actions_query"
    """RQ1, cross_attn only: which stream self-attends and queries the other"""
    sharing: Literal["separate", "shared", "frozen", "shared_detach_q"] = "separate"
    """RQ2: separate backbones; one shared by actor and critic losses; shared but frozen for the critic (actor loss only);
    shared_detach_q, an ablation the paper does not have: shared, the actor loss reaching the backbone through pi(h) only"""
    slicing: Literal["within_episode", "cross_episode", "every_token"] = "cross_episode"
    """RQ3: train steps with a full in-episode window; every step with windows crossing episodes; a loss at every token"""
    masking: Literal["none", "zeros", "first_obs"] = "first_obs"
    """RQ3, cross_episode only: what replaces tokens of earlier episodes (none keeps them)"""

    # Evaluation, logging and checkpoints
    eval_freq: int = 10000
    """evaluate the deterministic policy every this many env steps (0: only at the end)"""
    eval_episodes: int = 10
    """the number of evaluation episodes (the paper uses 100)"""
    early_steps: int = 14
    """log the mean eval reward of each of the first this many steps of an episode (RQ3)"""
    log_freq: int = 100
    """log losses, gradient norms and SPS every this many updates"""
    checkpoint_freq: int = 50000
    """with --save-model, write `checkpoint.pt` every this many env steps"""
    save_buffer: bool = False
    """with --save-model, also store the replay buffer in checkpoints (so --resume continues without refilling)"""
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
    if not 0.0 <= args.dropout < 1.0:
        raise ValueError(f"--dropout must lie in [0, 1) (got {args.dropout})")
    if args.num_envs < 1 or args.batch_size < 1 or args.policy_frequency < 1 or args.eval_episodes < 1:
        raise ValueError("--num-envs, --batch-size, --policy-frequency and --eval-episodes must be >= 1")
    if args.buffer_size // args.num_envs < args.context_len + 2:
        raise ValueError(f"--buffer-size must hold at least context_len + 2 = {args.context_len + 2} steps per env")
    if args.eval_freq < 0 or args.early_steps < 0 or args.log_freq < 1 or args.checkpoint_freq < 1:
        raise ValueError("--eval-freq and --early-steps must be >= 0, --log-freq and --checkpoint-freq >= 1")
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
        raise ValueError(f"{env_id} has a {type(act_space).__name__} action space: TD3 needs continuous (Box) actions")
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


class Actor(nn.Module):
    def __init__(self, env, d_model, hidden):
        super().__init__()
        self.fc1 = nn.Linear(d_model, hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.fc_mu = nn.Linear(hidden, np.prod(env.single_action_space.shape))
        # action rescaling
        self.register_buffer(
            "action_scale",
            torch.tensor((env.single_action_space.high - env.single_action_space.low) / 2.0, dtype=torch.float32),
        )
        self.register_buffer(
            "action_bias",
            torch.tensor((env.single_action_space.high + env.single_action_space.low) / 2.0, dtype=torch.float32),
        )

    def forward(self, h):
        x = F.relu(self.fc1(h))
        x = F.relu(self.fc2(x))
        return torch.tanh(self.fc_mu(x)) * self.action_scale + self.action_bias


class QNetwork(nn.Module):
    """Q(h_t, a_t): the candidate action enters only here, never a token."""

    def __init__(self, env, d_model, hidden):
        super().__init__()
        self.fc1 = nn.Linear(d_model + np.prod(env.single_action_space.shape), hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.fc3 = nn.Linear(hidden, 1)

    def forward(self, h, a):
        x = torch.cat([h, a], -1)
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        return self.fc3(x).squeeze(-1)


class ActorCritic(nn.Module):
    """The actor, the twin critics and their GPT backbone(s), wired by --sharing (RQ2)."""

    def __init__(self, env, args):
        super().__init__()
        obs_dim = int(np.prod(env.single_observation_space.shape))
        act_dim = int(np.prod(env.single_action_space.shape))
        self.sharing = args.sharing
        self.actor_backbone = GPT(obs_dim, act_dim, args)
        # shared and frozen: one module under two names, so the target copy shares it too
        self.critic_backbone = GPT(obs_dim, act_dim, args) if args.sharing == "separate" else self.actor_backbone
        self.actor = Actor(env, args.d_model, args.head_hidden)
        self.qf1 = QNetwork(env, args.d_model, args.head_hidden)
        self.qf2 = QNetwork(env, args.d_model, args.head_hidden)

    def act(self, window, read_step):
        return self.actor(self.actor_backbone(window, read_step))[:, 0]

    def critic_features(self, window, read_step):
        h = self.critic_backbone(window, read_step)
        return h.detach() if self.sharing == "frozen" else h  # frozen: critic gradients stop here

    def actor_loss_features(self, window, read_step):
        """(h for pi, h for Q) in the actor loss Q1(h, pi(h)), wired by --sharing: separate reads the critic's own
        backbone without gradient (the actor loss does not train it); frozen and the shared_detach_q ablation read the
        actor's h detached, so the actor loss reaches the backbone through pi(h) only (shared_detach_q keeps the critic
        loss on the backbone, frozen does not); shared reads the actor's h, so it reaches it through Q(h, pi(h)) too."""
        h_actor = self.actor_backbone(window, read_step)
        if self.sharing == "separate":
            with torch.no_grad():
                return h_actor, self.critic_backbone(window, read_step)
        return h_actor, h_actor.detach() if self.sharing in ("frozen", "shared_detach_q") else h_actor

    def actor_parameters(self):
        return list(self.actor_backbone.parameters()) + list(self.actor.parameters())

    def critic_parameters(self):
        heads = list(self.qf1.parameters()) + list(self.qf2.parameters())
        return heads if self.sharing == "frozen" else list(self.critic_backbone.parameters()) + heads


class SequenceBatch(NamedTuple):
    window: Window  # windows ending at o_t (every_token: windows starting anywhere in an episode)
    next_window: Window  # the same windows one step later: they end at o_{t+1} or the final observation
    read_step: Optional[torch.Tensor]  # (B,) the trained step of each window; None: every step (every_token)
    actions: torch.Tensor  # (B, K, act_dim), K = 1 or M (every_token)
    rewards: torch.Tensor  # (B, K)
    terminations: torch.Tensor  # (B, K) 1.0 where the episode terminated (no bootstrap); truncation bootstraps
    loss_mask: torch.Tensor  # (B, K) 1.0 where a loss is taken


class SequenceReplayBuffer:
    """Each env's stream stored once, in order; windows are gathered by index at sample time (RQ3).

    Per step n of each env: o_n, a_n, the reward of a_n (the token r_{n+1}), terminated, truncated, and the
    step's index within its episode; where an episode ended, its final observation is kept aside (one per episode).
    The slot at the write head holds the pending observation, the one the agent is about to act on, so
    acting reads its context with the same code that builds training windows.

    The stream lives in torch tensors on the training device and a window's index arithmetic is torch ops there,
    so a batch is a few gathers on the device, not a copy from the host. Each token is one row of the stored
    observations, actions and rewards, row slot * num_envs + env; their last row is zeros, read by a token outside
    the stream or masked, so a window is one gather per field. The sampled steps come from a numpy generator (a CPU
    run draws the batches the earlier numpy buffer drew); within_episode's rejection reads a host copy of the episode
    steps. The final observations sit in a store of their own, a row per ended episode, found through final_row
    (slot, env) -> row; the store doubles when every row holds a step still stored.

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
        self.device = torch.device(device)
        L, E = self.capacity, num_envs
        self.zero_row = L * E  # the last row of each token store: zeros
        self.obs_rows = self._zeros((L * E + 1, obs_dim))
        self.action_rows = self._zeros((L * E + 1, act_dim))
        self.reward_rows = self._zeros(L * E + 1)
        self.obs = self.obs_rows[:-1].view(L, E, obs_dim)  # the same stores by (slot, env)
        self.actions = self.action_rows[:-1].view(L, E, act_dim)
        self.rewards = self.reward_rows[:-1].view(L, E)
        self.terminations = self._zeros((L, E), torch.bool)
        self.truncations = self._zeros((L, E), torch.bool)
        self.episode_step = self._zeros((L, E), torch.int32)  # 0 at an episode's first step
        self.host_episode_step = np.zeros((L, E), dtype=np.int32)  # its copy, for sampling on the host
        self.final_row = torch.full((L, E), -1, dtype=torch.int32, device=self.device)  # -1: no episode ended there
        self.final_obs = torch.zeros((E, obs_dim), device=self.device)  # the store of final observations
        self.final_step = np.full(E, -1)  # the step each row's episode ended at (-1: never written)
        self.next_final = 0  # the row to write next: rows are written in turn, the oldest first
        self.t = 0  # completed steps per env; step t is the pending one
        self.pending_episode_step = np.zeros(E, dtype=np.int32)
        self.rng = np.random.default_rng(seed)
        self.positions = torch.arange(context_len, device=self.device)
        self.envs = torch.arange(E, device=self.device)[:, None]

    def _zeros(self, shape, dtype=torch.float32):
        """A store of zeros on the training device; on a CPU numpy's, whose pages the system maps as they are first
        written, so that a buffer sized for 1M steps takes the memory of the steps a run stores."""
        if self.device.type == "cpu":
            return torch.from_numpy(np.zeros(shape, dtype=torch.empty(0, dtype=dtype).numpy().dtype))
        return torch.zeros(shape, dtype=dtype, device=self.device)

    def observe(self, obs):
        """Write the observations the envs are about to act on (step t) into the head slot."""
        slot = self.t % self.capacity
        self.obs[slot] = torch.as_tensor(obs, dtype=torch.float32)
        self.episode_step[slot] = torch.from_numpy(self.pending_episode_step)
        self.host_episode_step[slot] = self.pending_episode_step
        self.final_row[slot] = -1  # the final observations of the step overwritten leave with it

    def add(self, actions, rewards, terminations, truncations, final_obs):
        """Complete step t; final_obs[env] is read only where that env's episode ended."""
        slot = self.t % self.capacity
        self.actions[slot] = torch.as_tensor(np.asarray(actions), dtype=torch.float32)
        self.rewards[slot] = torch.as_tensor(np.asarray(rewards), dtype=torch.float32)
        self.terminations[slot] = torch.as_tensor(np.asarray(terminations))
        self.truncations[slot] = torch.as_tensor(np.asarray(truncations))
        done = np.logical_or(terminations, truncations)
        ended = np.flatnonzero(done)
        if len(ended):
            rows = self._final_rows(ended, self.t)
            self.final_obs[rows] = torch.as_tensor(np.stack([final_obs[env] for env in ended]), dtype=torch.float32)
            self.final_row[slot, torch.as_tensor(ended, device=self.device)] = rows
        self.pending_episode_step = np.where(done, 0, self.pending_episode_step + 1).astype(np.int32)
        self.t += 1

    def _final_rows(self, envs, step):
        """Rows of the store of final observations for the episodes of envs (numpy) that ended at step. Rows are written
        in turn, the oldest first; where the next one still holds a stored step's, the store doubles (_grow_finals)."""
        rows = []
        for _ in envs:
            written = self.final_step[self.next_final]
            if written >= 0 and written > step - self.capacity:
                self.next_final = len(self.final_step)
                self.final_step = np.concatenate([self.final_step, np.full(len(self.final_step), -1)])
                self._grow_finals()
            rows.append(self.next_final)
            self.final_step[self.next_final] = step
            self.next_final = (self.next_final + 1) % len(self.final_step)
        return torch.tensor(rows, dtype=torch.int32, device=self.device)

    def _grow_finals(self):
        self.final_obs = torch.cat([self.final_obs, torch.zeros_like(self.final_obs)])

    def end_episodes(self):
        """End every env's episode at the last complete step, as truncated, with the pending observation as its
        final one: for a resumed run, whose envs start new episodes outside the stored stream."""
        last, head = (self.t - 1) % self.capacity, self.t % self.capacity
        if self.t > 0:
            running = np.flatnonzero(~(self.terminations[last] | self.truncations[last]).cpu().numpy())
            if len(running):
                rows, envs = self._final_rows(running, self.t - 1), torch.as_tensor(running, device=self.device)
                self.truncations[last, envs] = True
                self.final_obs[rows] = self.obs[head, envs]
                self.final_row[last, envs] = rows
        self.pending_episode_step[:] = 0

    def oldest(self):
        """The first step still stored (the head slot overwrote the one before it)."""
        return max(0, self.t - self.capacity + 1)

    def nbytes(self):
        """Bytes of the stored arrays (on the training device), the final observations' row index included."""
        stored = (self.obs, self.actions, self.rewards, self.terminations, self.truncations, self.episode_step, self.final_row)
        return sum(a.element_size() * a.nelement() for a in stored)

    def bytes_per_transition(self):
        row = self.nbytes() / (self.capacity * self.num_envs)
        finals = int((self.final_row >= 0).sum()) * self.final_obs.shape[1] * self.final_obs.element_size()
        stored = max(1, (self.t - self.oldest()) * self.num_envs)
        return row + finals / stored

    @staticmethod
    def _take(rows, index):
        """rows[index]: the rows (along dim 0) of a store at an index of any shape, as one index_select, a few times
        faster on a CPU than indexing."""
        return rows.index_select(0, index.reshape(-1)).view(*index.shape, *rows.shape[1:])

    def _token_rows(self, n, env, episode_start):
        """Which rows of the stores the tokens (o_n, a_{n-1}, r_n) of stream steps n (B, M) of envs env (B, 1) read, in
        windows of the episodes that began at episode_start (B, 1), and those of the next-step windows (steps n + 1).
        A step outside the stored stream, or masked, reads the zero row. Returns
        obs (B, M + 1): the observation rows of steps n and of the step after them (the windows share M steps);
        prev, next_prev (B, M): the rows of a_{n-1} and r_n in the window and in the next window;
        is_final (B, M): where a next window's step holds the final observation of the window's episode (step n - 1 is a
        complete step of that episode and ended it); a window holds at most one, its episode's;
        final (B, 1): that final observation's row in its store (any row where the window holds none)."""
        L, E, take = self.capacity, self.num_envs, self._take
        m = torch.cat([n, n[:, -1:] + 1], dim=1)  # (B, M + 1)
        row, prev_row = (m % L) * E + env, ((m - 1) % L) * E + env
        stored = (m >= 0) & (m <= self.t)  # step t is the pending observation
        episode_step = self.episode_step.view(-1)
        obs = torch.where(stored, row, self.zero_row)
        prev = torch.where(stored & (take(episode_step, row) > 0), prev_row, self.zero_row)  # a_{n-1}, r_n in n's episode
        if self.masking != "none":  # tokens of earlier episodes (cross-episode slicing only)
            earlier = m < episode_start
            fill = self.zero_row if self.masking == "zeros" else (episode_start % L) * E + env  # first_obs
            obs = torch.where(earlier, fill, obs)
            prev = torch.where(earlier, self.zero_row, prev)
        step, prev_row = m[:, 1:], prev_row[:, 1:]  # the next window's steps, and the rows of the steps before them
        prev_complete = (step - 1 >= 0) & (step - 1 < self.t)
        prev_in_episode = prev_complete & (step - 1 - take(episode_step, prev_row) == episode_start)
        is_final = prev_in_episode & (take(self.terminations.view(-1), prev_row) | take(self.truncations.view(-1), prev_row))
        final = take(self.final_row.view(-1), prev_row) % len(self.final_step)  # -1 (none) reads the last row, unused
        final = final.gather(1, is_final.to(torch.uint8).argmax(1, keepdim=True))
        return obs, prev[:, :-1], torch.where(is_final, prev_row, prev[:, 1:]), is_final, final

    def _windows(self, n, env, episode_start):
        """The windows of stream steps n (B, M) of envs env (B, 1) in the episodes that began at episode_start (B, 1),
        and the next-step windows (steps n + 1), from one gather of their M + 1 observations (_token_rows)."""
        take = self._take
        obs, prev, next_prev, is_final, final = self._token_rows(n, env, episode_start)
        obs = take(self.obs_rows, obs)
        next_obs = torch.where(is_final[..., None], take(self.final_obs, final), obs[:, 1:])
        window = Window(obs[:, :-1], take(self.action_rows, prev), take(self.reward_rows, prev))
        return window, Window(next_obs, take(self.action_rows, next_prev), take(self.reward_rows, next_prev))

    def _window_starts(self, steps, env):
        """For steps (B, 1) of envs (B, 1): the first stream step of the window that trains (or acts at) each step, and
        the first step of its episode."""
        episode_start = steps - self._take(self.episode_step.view(-1), (steps % self.capacity) * self.num_envs + env)
        if self.slicing == "cross_episode":
            first = steps - self.context_len + 1
        else:  # within the episode: the policy acts on the steps seen so far
            first = torch.maximum(episode_start, steps - self.context_len + 1)
        return first, episode_start

    def acting_window(self):
        """The context of the pending step of every env, and the position to read: the same rule as training."""
        steps = torch.full((self.num_envs, 1), self.t, device=self.device)
        first, episode_start = self._window_starts(steps, self.envs)
        window, _ = self._windows(first + self.positions, self.envs, episode_start)
        return window, (steps - first)[:, 0]

    def gather(self, steps, env):
        """The training batch of steps (B,) of envs (B,): windows, next-step windows, targets and loss mask."""
        steps, env = (torch.as_tensor(x, device=self.device)[:, None] for x in (steps, env))  # (B, 1)
        L, E, take = self.capacity, self.num_envs, self._take
        episode_step = self.episode_step.view(-1)
        if self.slicing == "every_token":  # the window starting at each step: a loss at each of its steps
            episode_start = steps - take(episode_step, (steps % L) * E + env)
            n = steps + self.positions  # (B, M) stream steps of the windows
            trained = n  # (B, K = M)
            loss_mask = (n < self.t) & (n - take(episode_step, (n % L) * E + env) == episode_start)  # none past the end
            read_step = None
        else:  # the window ending at each step: a loss at that step only
            first, episode_start = self._window_starts(steps, env)
            n = first + self.positions  # (B, M)
            trained = steps  # (B, K = 1)
            loss_mask = torch.ones_like(steps, dtype=torch.bool)
            read_step = (steps - first)[:, 0]
        # the trained steps' rows, the zero row where no loss is taken: no stale ring slot reaches a batch
        row = torch.where(loss_mask, (trained % L) * E + env, self.zero_row)
        window, next_window = self._windows(n, env, episode_start)
        return SequenceBatch(
            window=window,
            next_window=next_window,
            read_step=read_step,
            actions=take(self.action_rows, row),
            rewards=take(self.reward_rows, row),
            terminations=(take(self.terminations.view(-1), row.clamp(max=L * E - 1)) & loss_mask).float(),
            loss_mask=loss_mask.float(),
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
                keep = self.host_episode_step[s % self.capacity, e] >= self.context_len - 1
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
        # not the zeros of a capacity that is sized for 1M-step runs; on the CPU, whatever device the buffer is on
        n = min(self.t + 1, self.capacity)
        held = self.final_row >= 0

        def cpu(x):  # a copy: a view would save its whole storage, and a CPU buffer's slots go on changing
            return x.to("cpu", copy=True)

        return {
            "obs": cpu(self.obs[:n]),
            "actions": cpu(self.actions[:n]),
            "rewards": cpu(self.rewards[:n]),
            "terminations": cpu(self.terminations[:n]),
            "truncations": cpu(self.truncations[:n]),
            "episode_step": cpu(self.episode_step[:n]),
            "final_keys": cpu(held.nonzero()),  # (slot, env) in order, one row per final observation
            "final_obs": cpu(self.final_obs[self.final_row[held]]),
            "t": self.t,
            "pending_episode_step": torch.from_numpy(self.pending_episode_step.copy()),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state):
        for name in ("obs", "actions", "rewards", "terminations", "truncations", "episode_step"):
            getattr(self, name)[: len(state[name])] = state[name].to(self.device)  # the rest stay unwritten (zeros)
        order = self._restore_final_rows(state)
        self.final_obs = torch.zeros((len(self.final_step), self.final_obs.shape[1]), device=self.device)
        self.final_obs[: len(order)] = state["final_obs"][order].to(self.device)
        self.rng.bit_generator.state = state["rng"]

    def _restore_final_rows(self, state):
        """The host state and the final-observation rows of a checkpoint; returns the order of its final observations
        in the new store: the order the episodes ended, the oldest first, as rows are written in turn."""
        self.host_episode_step[: len(state["episode_step"])] = state["episode_step"].numpy()
        self.pending_episode_step[:] = state["pending_episode_step"].numpy()
        self.t = state["t"]
        slots, envs = state["final_keys"].numpy().T
        steps = self.t - 1 - (self.t - 1 - slots) % self.capacity  # the last step stored in each slot
        order = np.argsort(steps, kind="stable")
        self.final_step = np.full(max(len(order), self.num_envs), -1)
        self.final_step[: len(order)] = steps[order]
        self.next_final = len(order) % len(self.final_step)
        self.final_row.fill_(-1)
        slots, envs = (torch.as_tensor(x[order], device=self.device) for x in (slots, envs))
        self.final_row[slots, envs] = torch.arange(len(order), dtype=torch.int32, device=self.device)
        return torch.from_numpy(order)


@torch.no_grad()
def update_targets(agent_params, target_params, tau):
    """Polyak averaging of every target parameter (backbones included) in one foreach lerp: t += tau * (p - t)."""
    torch._foreach_lerp_(target_params, agent_params, tau)


def update_critic(agent, target, q_optimizer, batch, args, action_low, action_high):
    """One TD3 critic step on a batch; returns what is logged (RQ2: the critic's gradient norms)."""
    with torch.no_grad():
        h_next_actor = target.actor_backbone(batch.next_window, batch.read_step)
        h_next_critic = (
            h_next_actor if args.sharing != "separate" else target.critic_backbone(batch.next_window, batch.read_step)
        )
        clipped_noise = (torch.randn_like(batch.actions) * args.policy_noise).clamp(
            -args.noise_clip, args.noise_clip
        ) * target.actor.action_scale
        next_state_actions = (target.actor(h_next_actor) + clipped_noise).clamp(action_low, action_high)
        qf1_next_target = target.qf1(h_next_critic, next_state_actions)
        qf2_next_target = target.qf2(h_next_critic, next_state_actions)
        min_qf_next_target = torch.min(qf1_next_target, qf2_next_target)
        next_q_value = batch.rewards + (1 - batch.terminations) * args.gamma * min_qf_next_target

    h = agent.critic_features(batch.window, batch.read_step)
    qf1_a_values = agent.qf1(h, batch.actions)
    qf2_a_values = agent.qf2(h, batch.actions)
    denom = batch.loss_mask.sum().clamp(min=1.0)
    qf1_loss = (((qf1_a_values - next_q_value) ** 2) * batch.loss_mask).sum() / denom
    qf2_loss = (((qf2_a_values - next_q_value) ** 2) * batch.loss_mask).sum() / denom
    qf_loss = qf1_loss + qf2_loss

    # optimize the model; zero every grad so the norms below hold this loss's gradients only
    agent.zero_grad(set_to_none=True)
    qf_loss.backward()
    stats = {
        "grad_norm/critic_backbone": run_utils.grad_norm(agent.critic_backbone.parameters()),
        "grad_norm/critic": run_utils.grad_norm(list(agent.qf1.parameters()) + list(agent.qf2.parameters())),
    }
    q_optimizer.step()
    qf1_values = (qf1_a_values * batch.loss_mask).sum() / denom
    qf2_values = (qf2_a_values * batch.loss_mask).sum() / denom
    stats.update(
        {
            "losses/qf1_values": qf1_values,
            "losses/qf2_values": qf2_values,
            "losses/qf1_loss": qf1_loss,
            "losses/qf2_loss": qf2_loss,
            "losses/qf_loss": qf_loss / 2.0,
        }
    )
    return {k: v.detach() for k, v in stats.items()}


def update_actor(agent, actor_optimizer, batch):
    """One delayed policy step: maximise Q1(h, pi(h)); returns what is logged (RQ2: the actor's gradient norms)."""
    h_actor, h_critic = agent.actor_loss_features(batch.window, batch.read_step)  # by --sharing (RQ2)
    q = agent.qf1(h_critic, agent.actor(h_actor))
    actor_loss = -(q * batch.loss_mask).sum() / batch.loss_mask.sum().clamp(min=1.0)
    agent.zero_grad(set_to_none=True)
    actor_loss.backward()
    stats = {
        "grad_norm/actor_backbone": run_utils.grad_norm(agent.actor_backbone.parameters()),
        "grad_norm/actor": run_utils.grad_norm(agent.actor.parameters()),
    }
    actor_optimizer.step()
    stats["losses/actor_loss"] = actor_loss
    return {k: v.detach() for k, v in stats.items()}


def evaluate(agent, envs, args, device, seed):
    """Deterministic policy on args.eval_episodes episodes of a fresh stream; returns, lengths, early rewards."""
    obs_dim = int(np.prod(envs.single_observation_space.shape))
    act_dim = int(np.prod(envs.single_action_space.shape))
    # the evaluation's own stream: acting reads its windows by the code that builds training windows
    stream = SequenceReplayBuffer(
        (args.context_len + 1) * envs.num_envs,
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
    stream.observe(obs)
    was_training = agent.training
    agent.eval()
    while len(returns) < args.eval_episodes:
        window, read_step = stream.acting_window()
        with torch.no_grad():
            actions = agent.act(window, read_step).cpu().numpy()
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        stream.add(actions, rewards, terminations, truncations, infos.get("final_obs"))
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


def save_checkpoint(path, *, agent, target, actor_optimizer, q_optimizer, args, run_name, global_step, rb=None):
    """Everything --resume needs to continue the run, written atomically (the previous checkpoint stays whole until the
    new one is complete)."""
    state = {
        "script": SCRIPT,
        "format": CHECKPOINT_FORMAT,
        "args": asdict(args),
        "run_name": run_name,
        "global_step": global_step,
        "agent": agent.state_dict(),
        "target": target.state_dict(),
        "actor_optimizer": actor_optimizer.state_dict(),
        "q_optimizer": q_optimizer.state_dict(),
        **run_utils.rng_state(),  # torch_rng, and cuda_rng on a GPU
        "buffer": rb.state_dict() if rb is not None else None,
    }
    run_utils.save_atomically(state, path)


if __name__ == "__main__":
    args = tyro.cli(Args)
    if args.model_size is not None:  # App. B scaling: the preset's layers and widths, so the run's args record them
        args = replace(args, **MODEL_SIZES[args.model_size])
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
        if not args.eval_checkpoint:  # the whole replay buffer must fit where it lives (a GPU with --cuda), before any work
            one_step = SequenceReplayBuffer(
                args.num_envs,
                args.num_envs,
                obs_dim,
                act_dim,
                context_len=args.context_len,
                slicing=args.slicing,
                masking=args.masking,
                device="cpu",
            ).nbytes()  # a slot of every env
            needed = one_step * (args.buffer_size // args.num_envs)
            run_utils.check_memory(needed, args.buffer_size, args.num_envs, cuda=args.cuda)
    except ValueError as e:
        raise SystemExit(f"{SCRIPT}: error: {e}")
    run_name = checkpoint["run_name"] if args.resume else f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"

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
    action_low = torch.tensor(envs.single_action_space.low, dtype=torch.float32, device=device)
    action_high = torch.tensor(envs.single_action_space.high, dtype=torch.float32, device=device)

    agent = ActorCritic(envs, args).to(device)
    target = copy.deepcopy(agent)
    if checkpoint is not None:
        agent.load_state_dict(checkpoint["agent"])
        target.load_state_dict(checkpoint["target"])
    compile_mode = "reduce-overhead" if device.type == "cuda" else None  # on CUDA each compiled step is a CUDA graph
    if args.compile:  # acting, evaluate() included
        agent.act = torch.compile(agent.act, mode=compile_mode)

    if args.eval_checkpoint:  # evaluation only: the checkpoint's policy, then exit
        returns, lengths, early = evaluate(agent, eval_envs, args, device, seed=args.seed + 100_000)
        print(
            f"{args.eval_checkpoint}: eval/episodic_return {returns.mean():.2f} +- {returns.std():.2f} "
            f"over {len(returns)} episodes (length {lengths.mean():.1f}); "
            f"early rewards {np.round(np.nanmean(early, axis=0), 3).tolist()}"
        )
        raise SystemExit(0)

    adam = dict(lr=args.learning_rate, **run_utils.adam_options(args.compile, device))  # traced under --compile on CUDA
    q_optimizer = optim.Adam(agent.critic_parameters(), **adam)
    actor_optimizer = optim.Adam(agent.actor_parameters(), **adam)
    critic_step, actor_step = update_critic, update_actor
    if args.compile:  # both update steps
        critic_step = torch.compile(update_critic, mode=compile_mode)
        actor_step = torch.compile(update_actor, mode=compile_mode)
    agent_params, target_params = list(agent.parameters()), list(target.parameters())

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

    rb = SequenceReplayBuffer(
        args.buffer_size,
        args.num_envs,
        obs_dim,
        act_dim,
        context_len=args.context_len,
        slicing=args.slicing,
        masking=args.masking,
        device=device,
        seed=args.seed,
    )
    start_iteration, learning_starts = 0, args.learning_starts  # random actions up to this env step, updates after it
    if checkpoint is not None:
        actor_optimizer.load_state_dict(checkpoint["actor_optimizer"])
        q_optimizer.load_state_dict(checkpoint["q_optimizer"])
        run_utils.restore_rng(checkpoint)
        if checkpoint["buffer"] is not None:
            rb.load_state_dict(checkpoint["buffer"])
            rb.end_episodes()
        else:  # an empty buffer: refilled as a fresh run fills it, learning_starts random steps before updating again
            learning_starts = checkpoint["global_step"] + args.learning_starts
        start_iteration = checkpoint["global_step"] // args.num_envs
        print(
            f"resumed {run_name} at step {checkpoint['global_step']} (replay buffer "
            f"{'restored' if checkpoint['buffer'] is not None else 'empty'})"
        )
    print(f"replay buffer: {rb.bytes_per_transition():.0f} bytes per stored transition (each observation stored once)")
    save = partial(
        save_checkpoint,
        agent=agent,
        target=target,
        actor_optimizer=actor_optimizer,
        q_optimizer=q_optimizer,
        args=args,
        run_name=run_name,
        rb=rb if args.save_buffer else None,
    )

    guard = run_utils.RunGuard(SCRIPT, last_checkpoint=args.resume)  # a non-finite value stops the run, SIGTERM after its step
    log_window = run_utils.LogWindow(args.log_freq, guard)
    progress = run_utils.Progress(start_iteration * args.num_envs, args.total_timesteps)
    last_return = float("nan")

    # TRY NOT TO MODIFY: start the game
    obs, _ = envs.reset(seed=args.seed + start_iteration)  # a resumed run does not replay the first episodes
    rb.observe(obs)
    num_iterations = args.total_timesteps // args.num_envs
    for iteration in range(start_iteration, num_iterations):
        global_step, last = (iteration + 1) * args.num_envs, iteration == num_iterations - 1
        # ALGO LOGIC: put action logic here
        if global_step <= learning_starts:
            actions = np.array([envs.single_action_space.sample() for _ in range(envs.num_envs)])
        else:
            with torch.no_grad():
                actions = agent.act(*rb.acting_window())
                actions = actions + torch.randn_like(actions) * agent.actor.action_scale * args.exploration_noise  # per env
                actions = actions.cpu().numpy().clip(envs.single_action_space.low, envs.single_action_space.high)

        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        bad = run_utils.nonfinite_env_output(actions, next_obs, rewards, infos)
        if bad:  # before it reaches the replay buffer
            guard.stop(global_step, bad)

        # TRY NOT TO MODIFY: record rewards for plotting purposes
        if "final_info" in infos:
            for i in np.flatnonzero(infos["final_info"]["_episode"]):
                last_return = float(infos["final_info"]["episode"]["r"][i])
                writer.add_scalar("charts/episodic_return", last_return, global_step)
                writer.add_scalar("charts/episodic_length", infos["final_info"]["episode"]["l"][i], global_step)

        # TRY NOT TO MODIFY: save data to reply buffer; the final observation of an ended episode goes with it
        rb.add(actions, rewards, terminations, truncations, infos.get("final_obs"))
        obs = next_obs
        rb.observe(obs)

        # ALGO LOGIC: training.
        if global_step > learning_starts:
            update_clock = time.time()
            data = rb.sample(args.batch_size)
            if args.compile:
                torch.compiler.cudagraph_mark_step_begin()  # the last update's (CUDA graph) outputs are consumed
            stats = critic_step(agent, target, q_optimizer, data, args, action_low, action_high)
            if iteration % args.policy_frequency == 0:
                stats.update(actor_step(agent, actor_optimizer, data))
                # update the target networks (backbones included)
                update_targets(agent_params, target_params, args.tau)
            log_window.add(stats, time.time() - update_clock, args.num_envs)  # each averaged over its window's updates
            log_window.write_if_full(writer, global_step, int(progress.sps(global_step)))

        if progress.due() or last:
            progress.print(
                global_step,
                f"last return {last_return:.1f} | replay buffer {rb.nbytes() * min(1.0, rb.t / rb.capacity) / 2**30:.2f} "
                f"of {rb.nbytes() / 2**30:.2f} GiB",
            )

        if run_utils.reached(global_step, args.eval_freq, args.num_envs) or last:
            evaluation = evaluate(agent, eval_envs, args, device, seed=args.seed + 100_000)
            run_utils.write_evaluation(writer, global_step, *evaluation)

        if args.save_model and (run_utils.reached(global_step, args.checkpoint_freq, args.num_envs) or guard.stop_requested):
            guard.checkpoint(f"runs/{run_name}/checkpoint.pt", save, global_step, writer, agent, target)
        guard.exit_if_requested(f"step {global_step}", writer)  # SIGTERM: the step is whole, checkpointed with --save-model

    if args.save_model:
        model_path = f"runs/{run_name}/{args.exp_name}.cleanrl_model"
        guard.check_weights(num_iterations * args.num_envs, agent, target)
        save(model_path, global_step=num_iterations * args.num_envs)
        print(f"model saved to {model_path}")

    envs.close()
    eval_envs.close()
    writer.close()
