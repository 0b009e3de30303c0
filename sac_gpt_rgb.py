# SAC with a GPT backbone over per-frame CNN embeddings for image-based ManiSkill3 tasks, in one file (CleanRL style).
# Paper: "A New Perspective on Transformers in Online Reinforcement Learning for Continuous Control".
"""SAC-GPT on RGB observations: sac_gpt.py with a light CNN that turns each camera frame into a token's observation.

The paper's "Image-based ManiSkill3 Environments" (PushCube-v1, PickCube-v1, PokeCube-v1): the transformer and
SAC settings are those of the vector-based tasks (ObsOnly, cross-episode slicing, first-observation masking), and a
lightweight convolutional encoder reads the images. Everything else is sac_gpt.py's, flag for flag:
  --conditioning  RQ1: obs_only (ObsOnly), interleaved, embed_concat (EmbedConcat), cross_attn (CrossAttn)
  --sharing       RQ2: separate backbones, one shared backbone, or shared with frozen critic gradients
  --slicing       RQ3: within_episode, cross_episode (cross-episode slicing), every_token
  --masking       RQ3: what replaces tokens of earlier episodes under cross-episode slicing

What differs from sac_gpt.py, and the choices the paper leaves open, made here:
  * Only ManiSkill3 ids (default PushCube-v1). Each task is made with obs_mode "rgb" at --image-size x --image-size
    pixels and flattened (ManiSkill's FlattenRGBDObservationWrapper) to {'rgb': (H, W, 3) uint8 frame, 'state'}; the
    state vector (proprioception and goal, what ManiSkill's own RGB SAC feeds beside the image) is kept with
    --include-state (the default) and dropped with --no-include-state (images alone).
  * The CNN (the paper: convolutions with ReLU, interleaved with max-pooling, reducing the resolution while the
    channels grow up to 64): 3x3 convolutions (padding 1) with 16, 32 and 64 channels, each followed by ReLU and a 2x2
    max-pool, then more 64-channel blocks until the side is at most 4 (64x64: four blocks, 4x4x64); flattened, then
    Linear to --cnn-features (256) and ReLU. Pixels are scaled to [0, 1].
  * The observation of step n, the vector the GPT's token embedding reads, is the CNN's features of frame n with the
    state vector beside them: the GPT (and its blocks, its attention) is sac_gpt.py's unchanged. Each backbone owns
    its CNN: --sharing shared and frozen share CNN and GPT (frozen: the critic's features are detached, so its
    gradients reach neither), exactly as sac_gpt.py shares its backbone; the target networks include the CNNs.
  * Replay: sac_gpt.py's store-once SequenceReplayBuffer with the observation split in two: each frame is stored
    once as uint8 (L, E, H, W, 3) beside its float32 state vector, and a window's frames are gathered by index at
    sample time (never C frames per transition): about H*W*3 + 4 * (state_dim + act_dim + 1) bytes per transition,
    plus a final frame per ended episode. At the default 1e6 steps of 64x64 frames that is about 12 GB of host memory
    once full; use --buffer-size to fit the machine.
  * Each network reads each frame of the windows it is given once, all B x M frames in one CNN call. SAC's update
    never hands one network both a window and its next-step window (the critic reads the windows ending at o_t, the
    actor and the target critic those ending at o_{t+1}), so the M - 1 frames the two share cannot be encoded once
    for both without changing sac_gpt.py's update.
  * Everything else as sac_gpt.py: the soft TD target from the next-step window (the final observation at an
    episode's last step; truncation bootstraps, termination does not), SAC as CleanRL with entropy autotuning,
    --utd updates per env step, the paper's SAC defaults (ManiSkill3's SAC baseline, its Appendix A: gamma 0.8, tau
    0.01, batch 1024, learning starts 4000, lr 3e-4; 1 layer, 2 heads, d_model 256, d_ff 512, context 10),
    normalized dense rewards, no reconfiguration on reset, terminations ignored (fixed-length episodes that end by
    truncation), eval/success_once and eval/success_at_end, acting and training through the same window code, and
    checkpoints with --resume and --eval-checkpoint (and one at the step where SIGTERM stops a run).
  * --sim-backend physx_cpu (the default) runs one CPU simulator per env behind gymnasium's SyncVectorEnv;
    physx_cuda runs all --num-envs in one GPU simulator behind ManiSkill3's vector env, converted to the same numpy
    dict observations and SyncVectorEnv infos. Without an NVIDIA driver SAPIEN renders on a CPU Vulkan device
    (scripts/install_maniskill.sh installs Mesa's lavapipe): about 25 env steps a second at 64x64 on one core.
  * --capture-video records env 0 (gymnasium's RecordVideo of ManiSkill's render camera) on physx_cpu, and
    ManiSkill's RecordEpisode (the batched envs tiled) on physx_cuda.
"""

import copy
import math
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
import torch.nn.functional as F
import torch.optim as optim
import tyro
from torch.utils.tensorboard import SummaryWriter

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
    env_id: str = "PushCube-v1"
    """the id of the ManiSkill3 task, observed through its camera (e.g. PushCube-v1, PickCube-v1, PokeCube-v1)"""
    total_timesteps: int = 1000000
    """total env steps of the experiments (over all parallel envs)"""
    learning_rate: float = 3e-4
    """the learning rate of the optimizers (policy, Q networks and entropy coefficient)"""
    num_envs: int = 1
    """the number of parallel game environments (each env's stream is kept separate)"""
    num_eval_envs: int = 1
    """the number of parallel evaluation envs: each gives its first --eval-episodes / --num-eval-envs episodes"""
    sim_backend: Literal["physx_cpu", "physx_cuda"] = "physx_cpu"
    """physx_cpu: one CPU simulator per env (gymnasium's vector env); physx_cuda: one GPU simulator for all (ManiSkill3's)"""
    control_mode: Optional[str] = None
    """the robot's controller, e.g. pd_ee_delta_pos (None: the task's default, pd_joint_delta_pos)"""
    image_size: int = 64
    """the camera's resolution: frames are image_size x image_size RGB"""
    include_state: bool = True
    """feed the task's state vector (proprioception, goal) beside each frame's CNN features, as ManiSkill's RGB SAC does"""
    buffer_size: int = int(1e6)
    """the replay memory buffer size (env steps over all envs)"""
    gamma: float = 0.8
    """the discount factor gamma"""
    tau: float = 0.01
    """target smoothing coefficient (default: 0.01)"""
    batch_size: int = 1024
    """the batch size of sample from the reply memory"""
    learning_starts: int = 4000
    """timestep to start learning"""
    utd: float = 0.5
    """update-to-data ratio: gradient updates per env step (over all envs), made after each vector-env step"""
    policy_frequency: int = 2
    """the frequency of training policy (delayed), in updates"""
    target_network_frequency: int = 1
    """the frequency of updates for the target networks, in updates"""
    alpha: float = 0.2
    """entropy regularization coefficient (the starting value with --autotune)"""
    autotune: bool = True
    """automatic tuning of the entropy coefficient"""

    # CNN and GPT backbone
    cnn_features: int = 256
    """the width of the CNN's output, the features of one frame"""
    context_len: int = 10
    """M, the number of env steps in a context window"""
    n_layer: int = 1
    """the number of transformer blocks"""
    n_head: int = 2
    """the number of attention heads (must divide d_model)"""
    d_model: int = 256
    """the width of the transformer"""
    d_ff: int = 512
    """the hidden width of the transformer's feed-forward"""
    dropout: float = 0.0
    """the dropout rate inside the transformer"""
    head_hidden: int = 256
    """the hidden width of the actor and critic heads (MLPs on the backbone's output token)"""

    # The paper's research switches
    conditioning: Literal["obs_only", "interleaved", "embed_concat", "cross_attn"] = "obs_only"
    """RQ1: what the tokens hold: ObsOnly, Interleaved obs/action tokens, EmbedConcat of (o_n, a_{n-1}, r_n), CrossAttn"""
    cross_attn_order: Literal["actions_query", "obs_query"] = "actions_query"
    """RQ1, cross_attn only: which stream self-attends and queries the other"""
    sharing: Literal["separate", "shared", "frozen"] = "separate"
    """RQ2: separate backbones; one shared by actor and critic losses; shared but frozen for the critic (actor loss only)"""
    slicing: Literal["within_episode", "cross_episode", "every_token"] = "cross_episode"
    """RQ3: train steps with a full in-episode window; every step with windows crossing episodes; a loss at every token"""
    masking: Literal["none", "zeros", "first_obs"] = "first_obs"
    """RQ3, cross_episode only: what replaces tokens of earlier episodes (none keeps them)"""

    # Evaluation, logging and checkpoints
    eval_freq: int = 10000
    """evaluate the deterministic policy every this many env steps (0: only at the end)"""
    eval_episodes: int = 10
    """the number of evaluation episodes, a multiple of --num-eval-envs: as many from each eval env (the paper uses 100)"""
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


LAVAPIPE_ICD = os.path.join(sys.prefix, "share", "vulkan", "icd.d", "lvp_icd.json")
"""the CPU Vulkan device (Mesa's lavapipe) that scripts/install_maniskill.sh registers in the virtual environment"""
NVIDIA_DRIVER = "/proc/driver/nvidia/version"
"""present where an NVIDIA kernel driver is loaded: SAPIEN then renders on the GPU, never on the CPU device"""


def is_maniskill(env_id):
    """A ManiSkill3 id? Pure: it reads the registries and imports or sets nothing. Until setup_maniskill has loaded
    ManiSkill3's tasks, any id gymnasium does not know may be one (True); after, ManiSkill3's registry answers."""
    if "mani_skill.envs" not in sys.modules:
        return env_id not in gym.registry
    from mani_skill.utils.registration import REGISTERED_ENVS  # already loaded with mani_skill.envs

    return env_id in REGISTERED_ENVS


def setup_maniskill(env_id):
    """Make ManiSkill3's tasks available: a Vulkan device for SAPIEN (the venv's lavapipe, unless one is chosen or an NVIDIA
    driver is loaded), then
    import mani_skill so that its tasks register; where mani_skill is missing, a one-line ValueError naming env_id."""
    # the venv's CPU device only where no NVIDIA driver is loaded: a venv built on a CPU machine may run on a GPU node
    if "VK_ICD_FILENAMES" not in os.environ and os.path.isfile(LAVAPIPE_ICD) and not os.path.exists(NVIDIA_DRIVER):
        os.environ["VK_ICD_FILENAMES"] = LAVAPIPE_ICD  # SAPIEN needs a Vulkan device, even for state observations
    try:
        import mani_skill.envs  # noqa: F401  (registers ManiSkill3's tasks)
    except ImportError as e:
        raise ValueError(
            f"unknown env id {env_id!r}: not a gymnasium or MuJoCo-POMDP id (e.g. HalfCheetah-v4, Pendulum-P-v1), and "
            f"ManiSkill3 ids (e.g. PickCube-v1) need mani_skill ({e}): run scripts/install_maniskill.sh "
            f"(requirements-maniskill.txt and a Vulkan device)"
        ) from None


MANISKILL_KWARGS = dict(obs_mode="rgb", reward_mode="normalized_dense", reconfiguration_freq=0)
"""how every ManiSkill3 task is made: camera observations (with the state vector), normalized dense rewards, no reconfiguration
on reset"""


def maniskill_make(env_id, image_size, include_state, **kwargs):
    """gym.make of a ManiSkill3 task (after setup_maniskill: SAPIEN's Vulkan device, the tasks registered), its
    observation flattened to {'rgb': the camera frame, 'state': the state vector} ('rgb' alone without include_state)."""
    setup_maniskill(env_id)
    from mani_skill.utils.wrappers.flatten import FlattenRGBDObservationWrapper

    env = gym.make(env_id, sensor_configs=dict(width=image_size, height=image_size), **MANISKILL_KWARGS, **kwargs)
    return FlattenRGBDObservationWrapper(env, rgb=True, depth=False, state=include_state)


def gym_make(env_id, control_mode=None, image_size=64, include_state=True, **kwargs):
    """A ManiSkill3 task on the CPU simulator (one env per process) behind gymnasium's API: numpy dict observations."""
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

    env = maniskill_make(env_id, image_size, include_state, sim_backend="physx_cpu", control_mode=control_mode, **kwargs)
    return CPUGymWrapper(env, ignore_terminations=True)  # episodes end by truncation, as ManiSkill's SAC baseline


def make_env(env_id, seed, idx, capture_video, run_name, control_mode=None, image_size=64, include_state=True):
    def thunk():
        if capture_video and idx == 0:
            env = gym_make(env_id, control_mode, image_size, include_state, render_mode="rgb_array")
            env = gym.wrappers.RecordVideo(env, f"videos/{run_name}")
        else:
            env = gym_make(env_id, control_mode, image_size, include_state)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env.action_space.seed(seed)
        return env

    return thunk


class ManiSkillBatchedEnvs:
    """ManiSkill3's own vector env (all envs in one batched simulator, physx_cuda on a GPU) behind the numpy API and the
    same-step autoreset infos of gymnasium's SyncVectorEnv that the rest of this file reads."""

    def __init__(
        self, env_id, num_envs, seed, sim_backend, control_mode=None, image_size=64, include_state=True, video_dir=None
    ):
        from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

        env = maniskill_make(
            env_id,
            image_size,
            include_state,
            num_envs=num_envs,
            sim_backend=sim_backend,
            control_mode=control_mode,
            render_mode="rgb_array" if video_dir else None,
        )
        if video_dir:  # ManiSkill's recorder tiles the batched envs' frames into one video per episode
            from mani_skill.utils.wrappers.record import RecordEpisode

            env = RecordEpisode(
                env, output_dir=video_dir, save_trajectory=False, video_fps=30, max_steps_per_video=env.spec.max_episode_steps
            )
        self.envs = ManiSkillVectorEnv(env, num_envs, ignore_terminations=True, record_metrics=True)
        self.num_envs = num_envs
        self.single_observation_space = self.envs.single_observation_space
        self.single_action_space = self.envs.single_action_space
        self.single_action_space.seed(seed)

    @staticmethod
    def numpy(x):
        return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)

    def numpy_obs(self, obs):
        """{'rgb': (E, H, W, C) uint8, 'state': (E, state_dim) float32}, as numpy arrays."""
        return {key: self.numpy(value) for key, value in obs.items()}

    def reset(self, seed=None):
        obs, _ = self.envs.reset(seed=seed)
        return self.numpy_obs(obs), {}

    def step(self, actions):
        obs, rewards, terminations, truncations, infos = self.envs.step(
            torch.as_tensor(actions, dtype=torch.float32, device=self.envs.device)
        )
        done = self.numpy(terminations | truncations).reshape(self.num_envs)
        out = {}
        if "success" in infos:
            out["success"], out["_success"] = self.numpy(infos["success"]), np.ones(self.num_envs, bool)
        if "final_info" in infos:  # the ended envs were reset: their last observation and info come aside
            final, episode = infos["final_info"], infos["final_info"]["episode"]
            final_obs = self.numpy_obs(infos["final_observation"])
            out["final_obs"] = np.full(self.num_envs, None, dtype=object)  # one dict per env, as SyncVectorEnv's
            for env in np.flatnonzero(done):
                out["final_obs"][env] = {key: value[env] for key, value in final_obs.items()}
            out["_final_obs"] = done
            returns, lengths = self.numpy(episode["return"]), self.numpy(episode["episode_len"])
            out["final_info"] = {"episode": {"r": returns, "l": lengths}, "_episode": done}
            if "success" in final:
                out["final_info"]["success"], out["final_info"]["_success"] = self.numpy(final["success"]), done
        return (
            self.numpy_obs(obs),
            self.numpy(rewards).astype(np.float32),
            self.numpy(terminations),
            self.numpy(truncations),
            out,
        )

    def close(self):
        self.envs.close()


def make_envs(args, num_envs, seed, capture_video, run_name):
    """The vector env: gymnasium's SyncVectorEnv (physx_cpu, one simulator per env) or, for --sim-backend physx_cuda,
    ManiSkill3's batched one."""
    if args.sim_backend != "physx_cpu":
        return ManiSkillBatchedEnvs(
            args.env_id,
            num_envs,
            seed,
            args.sim_backend,
            args.control_mode,
            args.image_size,
            args.include_state,
            f"videos/{run_name}" if capture_video else None,
        )
    return gym.vector.SyncVectorEnv(
        [
            make_env(args.env_id, seed + i, i, capture_video, run_name, args.control_mode, args.image_size, args.include_state)
            for i in range(num_envs)
        ],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )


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
    if args.image_size < 8 or args.cnn_features < 1:
        raise ValueError(f"--image-size must be >= 8 (the CNN pools 3 times; got {args.image_size}), --cnn-features >= 1")
    if args.num_envs < 1 or args.num_eval_envs < 1 or args.batch_size < 1 or args.eval_episodes < 1:
        raise ValueError("--num-envs, --num-eval-envs, --batch-size and --eval-episodes must be >= 1")
    if args.eval_episodes % args.num_eval_envs != 0:  # each eval env gives as many episodes
        below = args.eval_episodes // args.num_eval_envs * args.num_eval_envs
        nearest = " or ".join(str(k) for k in (below, below + args.num_eval_envs) if k > 0)
        raise ValueError(
            f"--eval-episodes {args.eval_episodes} is not a multiple of --num-eval-envs {args.num_eval_envs} (each eval "
            f"env gives as many episodes): use --eval-episodes {nearest}"
        )
    if args.policy_frequency < 1 or args.target_network_frequency < 1:
        raise ValueError("--policy-frequency and --target-network-frequency must be >= 1")
    if not args.utd > 0 or not args.alpha > 0:
        raise ValueError(f"--utd and --alpha must be > 0 (got {args.utd} and {args.alpha})")
    if args.buffer_size // args.num_envs < args.context_len + 2:
        raise ValueError(f"--buffer-size must hold at least context_len + 2 = {args.context_len + 2} steps per env")
    if args.eval_freq < 0 or args.early_steps < 0 or args.log_freq < 1 or args.checkpoint_freq < 1:
        raise ValueError("--eval-freq and --early-steps must be >= 0, --log-freq and --checkpoint-freq >= 1")
    for flag, path in (("--resume", args.resume), ("--eval-checkpoint", args.eval_checkpoint)):
        if path is not None and not os.path.isfile(path):
            raise ValueError(f"{flag} {path}: no such checkpoint file")
    if is_maniskill(args.env_id):  # not a gymnasium id: load ManiSkill3's tasks, whose registry then answers
        setup_maniskill(args.env_id)
    if not is_maniskill(args.env_id):
        raise ValueError(
            f"{args.env_id!r} is not a ManiSkill3 task: this agent observes ManiSkill3 tasks through their camera "
            f"(e.g. PushCube-v1, PickCube-v1, PokeCube-v1); gymnasium and MuJoCo-POMDP ids run with sac_gpt.py"
        )
    if args.sim_backend == "physx_cuda" and not (args.cuda and torch.cuda.is_available()):
        raise ValueError("--sim-backend physx_cuda needs a CUDA GPU (and --cuda): on a CPU-only machine use physx_cpu")


def check_env(env_id, control_mode=None, image_size=64, include_state=True, sim_backend="physx_cpu"):
    """The agent needs a Box action space and an 'rgb' camera frame (H, W, C) of uint8 (and a flat 'state' vector). On
    the GPU simulator the spaces come from a one-env GPU simulator, never a CPU one: SAPIEN cannot move PhysX to the GPU
    once this process used it on the CPU."""
    gpu = sim_backend != "physx_cpu"
    try:
        if gpu:
            env = ManiSkillBatchedEnvs(env_id, 1, 0, sim_backend, control_mode, image_size, include_state)
        else:
            env = gym_make(env_id, control_mode, image_size, include_state)
    except Exception as e:  # e.g. an unknown --control-mode, or no Vulkan device for SAPIEN
        raise ValueError(f"cannot make env {env_id!r} ({type(e).__name__}: {e})".replace("\n", " ")) from None
    obs_space, act_space = (
        (env.single_observation_space, env.single_action_space) if gpu else (env.observation_space, env.action_space)
    )
    env.close()
    if not isinstance(act_space, gym.spaces.Box):
        raise ValueError(f"{env_id} has a {type(act_space).__name__} action space: SAC needs continuous (Box) actions")
    spaces = obs_space.spaces if isinstance(obs_space, gym.spaces.Dict) else {}
    frame, state = spaces.get("rgb"), spaces.get("state")
    no_state = include_state and (state is None or len(state.shape) != 1)
    if frame is None or len(frame.shape) != 3 or frame.dtype != np.uint8 or no_state:
        raise ValueError(
            f"{env_id} has a {obs_space} observation: this agent needs an 'rgb' frame (H, W, C) of uint8"
            + (" and a flat 'state' vector" if include_state else "")
        )
    return (*obs_shapes(obs_space), int(np.prod(act_space.shape)))


def obs_shapes(space):
    """The frame shape (H, W, C) and the length of the state vector (0 without --include-state) of an observation."""
    return space["rgb"].shape, (space["state"].shape[0] if "state" in space.spaces else 0)


class Window(NamedTuple):
    """Context windows, one per row: for each of the M steps n, o_n, a_{n-1} and r_n, the reward that came with o_n
    (docs/DESIGN.md's notation)."""

    obs: torch.Tensor  # (B, M, obs_dim)
    prev_actions: torch.Tensor  # (B, M, act_dim)
    prev_rewards: torch.Tensor  # (B, M)


class FrameWindow(NamedTuple):
    """Context windows as the replay buffer stores them, one per row: for each of the M steps n, o_n (a camera frame and a
    state vector, for the backbone to encode), a_{n-1} and r_n."""

    frames: torch.Tensor  # (B, M, H, W, C) uint8
    state: torch.Tensor  # (B, M, state_dim), state_dim 0 without --include-state
    prev_actions: torch.Tensor  # (B, M, act_dim)
    prev_rewards: torch.Tensor  # (B, M)


# ALGO LOGIC: initialize agent here:
class CNN(nn.Module):
    """The paper's light encoder of one frame: 3x3 convolutions with ReLU, each followed by a 2x2 max-pool, channels 16, 32, 64
    and then 64 again until the side is at most 4; flattened, Linear to `features` and ReLU."""

    def __init__(self, frame_shape, features):
        super().__init__()
        height, width, channels = frame_shape
        layers, side = [], max(height, width)
        for out in (16, 32, 64):
            layers += [nn.Conv2d(channels, out, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2)]
            channels, side = out, side // 2
        while side > 4:
            layers += [nn.Conv2d(64, 64, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2)]
            side //= 2
        self.convs = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            flat = self.convs(torch.zeros(1, frame_shape[2], height, width)).shape[1]
        self.fc = nn.Linear(flat, features)

    def forward(self, frames):
        """(..., H, W, C) uint8 frames -> (..., features), all frames in one batch."""
        lead = frames.shape[:-3]
        x = frames.reshape(-1, *frames.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0  # pixels in [0, 1]
        return F.relu(self.fc(self.convs(x))).reshape(*lead, -1)


class Encoder(nn.Module):
    """o_n as one vector per step: the CNN's features of frame n, with the state vector beside them."""

    def __init__(self, frame_shape, state_dim, args):
        super().__init__()
        self.cnn = CNN(frame_shape, args.cnn_features)
        self.out_dim = args.cnn_features + state_dim

    def forward(self, window, read_step=None):
        """(B, M, out_dim): every step's observation vector (each step is encoded alone, so read_step changes nothing)."""
        return torch.cat([self.cnn(window.frames), window.state], dim=-1)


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


class CNNGPT(nn.Module):
    """The backbone: the GPT reads, as the observation of each step, the Encoder's vector of its frame and state."""

    def __init__(self, frame_shape, state_dim, act_dim, args):
        super().__init__()
        self.encoder = Encoder(frame_shape, state_dim, args)
        self.gpt = GPT(self.encoder.out_dim, act_dim, args)

    def forward(self, window, read_step=None):
        """h of a FrameWindow, as GPT.forward gives it."""
        obs = self.encoder(window)
        return self.gpt(Window(obs, window.prev_actions, window.prev_rewards), read_step)


LOG_STD_MAX = 2
LOG_STD_MIN = -5


class Actor(nn.Module):
    """The tanh-squashed Gaussian policy pi(a | h_t)."""

    def __init__(self, env, d_model, hidden):
        super().__init__()
        self.fc1 = nn.Linear(d_model, hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.fc_mean = nn.Linear(hidden, np.prod(env.single_action_space.shape))
        self.fc_logstd = nn.Linear(hidden, np.prod(env.single_action_space.shape))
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
        mean = self.fc_mean(x)
        log_std = torch.tanh(self.fc_logstd(x))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1)  # squashed into [min, max]
        return mean, log_std

    def get_action(self, h):
        """A reparameterised sample, its log-probability (summed over action dims) and the deterministic action."""
        mean, log_std = self(h)
        # no argument check (a host sync per call): non-finite weights reach the run's own checks, which stop it in a line
        normal = torch.distributions.Normal(mean, log_std.exp(), validate_args=False)
        x_t = normal.rsample()  # mean + std * eps, differentiable
        y_t = torch.tanh(x_t)
        action = y_t * self.action_scale + self.action_bias
        # change of variables through tanh and the rescaling
        log_prob = normal.log_prob(x_t) - torch.log(self.action_scale * (1 - y_t.pow(2)) + 1e-6)
        return action, log_prob.sum(-1), torch.tanh(mean) * self.action_scale + self.action_bias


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
    """The actor, the twin critics and their CNN + GPT backbone(s), wired by --sharing (RQ2)."""

    def __init__(self, env, args):
        super().__init__()
        frame_shape, state_dim = obs_shapes(env.single_observation_space)
        act_dim = int(np.prod(env.single_action_space.shape))
        self.sharing = args.sharing
        self.actor_backbone = CNNGPT(frame_shape, state_dim, act_dim, args)
        # shared and frozen: one module (CNN and GPT) under two names, so the target copy shares it too
        separate = args.sharing == "separate"
        self.critic_backbone = CNNGPT(frame_shape, state_dim, act_dim, args) if separate else self.actor_backbone
        self.actor = Actor(env, args.d_model, args.head_hidden)
        self.qf1 = QNetwork(env, args.d_model, args.head_hidden)
        self.qf2 = QNetwork(env, args.d_model, args.head_hidden)

    def act(self, window, read_step, sample=False):
        """The action at the read step: tanh(mean) rescaled (evaluation), or a sample of the policy (training)."""
        action, _, mean = self.actor.get_action(self.actor_backbone(window, read_step))
        return (action if sample else mean)[:, 0]

    def critic_features(self, window, read_step):
        h = self.critic_backbone(window, read_step)
        return h.detach() if self.sharing == "frozen" else h  # frozen: critic gradients stop here

    def actor_loss_features(self, window, read_step):
        """(h for pi, h for Q) in the actor loss, wired by --sharing: separate reads the critic's own backbone without
        gradient (the actor loss does not train it); frozen reads the actor's h detached, so the actor loss reaches the
        backbone through pi(h) only; shared reads the actor's h, so it reaches it through Q(h, pi(h)) too."""
        h_actor = self.actor_backbone(window, read_step)
        if self.sharing == "separate":
            with torch.no_grad():
                return h_actor, self.critic_backbone(window, read_step)
        return h_actor, h_actor.detach() if self.sharing == "frozen" else h_actor

    def actor_parameters(self):
        return list(self.actor_backbone.parameters()) + list(self.actor.parameters())

    def critic_parameters(self):
        heads = list(self.qf1.parameters()) + list(self.qf2.parameters())
        return heads if self.sharing == "frozen" else list(self.critic_backbone.parameters()) + heads


class SequenceBatch(NamedTuple):
    window: FrameWindow  # windows ending at o_t (every_token: windows starting anywhere in an episode)
    next_window: FrameWindow  # the same windows one step later: they end at o_{t+1} or the final observation
    read_step: Optional[torch.Tensor]  # (B,) the trained step of each window; None: every step (every_token)
    actions: torch.Tensor  # (B, K, act_dim), K = 1 or M (every_token)
    rewards: torch.Tensor  # (B, K)
    terminations: torch.Tensor  # (B, K) 1.0 where the episode terminated (no bootstrap); truncation bootstraps
    loss_mask: torch.Tensor  # (B, K) 1.0 where a loss is taken


class SequenceReplayBuffer:
    """Each env's stream stored once, in order; windows are gathered by index at sample time (RQ3).

    Per step n of each env: o_n (its camera frame as uint8, once, and its state vector), a_n, the reward of a_n
    (the token r_{n+1}), terminated, truncated, and the step's index within its episode; where an episode ended, its final
    observation (frame and state) is kept aside (one per episode).
    The slot at the write head holds the pending observation, the one the agent is about to act on, so
    acting reads its context with the same code that builds training windows.

    The stream lives in torch tensors on the training device and a window's index arithmetic is torch ops there,
    so a batch is a few gathers on the device, not a copy from the host. Each token is one row of the stored
    frames, states, actions and rewards, row slot * num_envs + env; their last row is zeros, read by a token outside
    the stream or masked, so a window is one gather per field, and a window and its next window share one gather of
    their M + 1 frames (and one final frame where the next window holds one). frames_on_host keeps the frames (and
    the final frames) in the host's pinned memory, for a GPU too small for them: a batch's frames are then gathered on
    the host and copied in one non-blocking transfer. The sampled steps come from a numpy generator (a CPU run draws
    the batches the earlier numpy buffer drew); within_episode's rejection reads a host copy of the episode steps. The
    final observations sit in stores of their own, a row per ended episode, found through final_row (slot, env) ->
    row; the stores double when every row holds a step still stored.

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
        self,
        buffer_size,
        num_envs,
        frame_shape,
        state_dim,
        act_dim,
        *,
        context_len,
        slicing,
        masking,
        device,
        seed=0,
        frames_on_host=False,
    ):
        self.capacity = buffer_size // num_envs  # steps per env
        self.num_envs, self.context_len, self.slicing, self.masking = num_envs, context_len, slicing, masking
        self.device = torch.device(device)
        # on a GPU too small for the frames: the host's pinned memory, for non-blocking copies of a batch's frames
        self.frame_device = torch.device("cpu") if frames_on_host else self.device
        self.pin = frames_on_host and self.device.type == "cuda"
        L, E = self.capacity, num_envs
        self.zero_row = L * E  # the last row of each token store: zeros
        self.frame_rows = self._frame_store((L * E + 1, *frame_shape))
        self.state_rows = self._zeros((L * E + 1, state_dim))
        self.action_rows = self._zeros((L * E + 1, act_dim))
        self.reward_rows = self._zeros(L * E + 1)
        self.frames = self.frame_rows[:-1].view(L, E, *frame_shape)  # the same stores by (slot, env)
        self.state = self.state_rows[:-1].view(L, E, state_dim)
        self.actions = self.action_rows[:-1].view(L, E, act_dim)
        self.rewards = self.reward_rows[:-1].view(L, E)
        self.terminations = self._zeros((L, E), torch.bool)
        self.truncations = self._zeros((L, E), torch.bool)
        self.episode_step = self._zeros((L, E), torch.int32)  # 0 at an episode's first step
        self.host_episode_step = np.zeros((L, E), dtype=np.int32)  # its copy, for sampling on the host
        self.final_row = torch.full((L, E), -1, dtype=torch.int32, device=self.device)  # -1: no episode ended there
        self.final_frames = self._frame_store((E, *frame_shape))  # the stores of final observations
        self.final_state = torch.zeros((E, state_dim), device=self.device)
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

    def _frame_store(self, shape):
        """Zeros of uint8 frames where the frames live: pinned host memory where they stay beside a GPU."""
        return torch.zeros(shape, dtype=torch.uint8, pin_memory=True) if self.pin else self._zeros(shape, torch.uint8)

    def observe(self, obs):
        """Write the observations the envs are about to act on (step t) into the head slot."""
        slot = self.t % self.capacity
        self.frames[slot] = torch.as_tensor(obs["rgb"], dtype=torch.uint8).to(self.frame_device)
        if "state" in obs:  # no 'state' without --include-state
            self.state[slot] = torch.as_tensor(obs["state"], dtype=torch.float32)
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
            frames = np.stack([np.asarray(final_obs[env]["rgb"], dtype=np.uint8) for env in ended])
            self.final_frames[rows.to(self.frame_device)] = torch.from_numpy(frames).to(self.frame_device)
            if self.final_state.shape[1]:
                state = np.stack([final_obs[env]["state"] for env in ended])
                self.final_state[rows] = torch.as_tensor(state, dtype=torch.float32)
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
        self.final_frames = torch.cat([self.final_frames, torch.zeros_like(self.final_frames)])
        self.final_frames = self.final_frames.pin_memory() if self.pin else self.final_frames
        self.final_state = torch.cat([self.final_state, torch.zeros_like(self.final_state)])

    def end_episodes(self):
        """End every env's episode at the last complete step, as truncated, with the pending observation as its
        final one: for a resumed run, whose envs start new episodes outside the stored stream."""
        last, head = (self.t - 1) % self.capacity, self.t % self.capacity
        if self.t > 0:
            running = np.flatnonzero(~(self.terminations[last] | self.truncations[last]).cpu().numpy())
            if len(running):
                rows, envs = self._final_rows(running, self.t - 1), torch.as_tensor(running, device=self.device)
                self.truncations[last, envs] = True
                self.final_frames[rows.to(self.frame_device)] = self.frames[head, envs.to(self.frame_device)]
                self.final_state[rows] = self.state[head, envs]
                self.final_row[last, envs] = rows

    def oldest(self):
        """The first step still stored (the head slot overwrote the one before it)."""
        return max(0, self.t - self.capacity + 1)

    def nbytes(self, frames=True):
        """Bytes of the stored arrays (the frames where frames is true), the final observations' row index included."""
        stored = [self.state, self.actions, self.rewards, self.terminations, self.truncations, self.episode_step]
        stored += [self.final_row] + ([self.frames] if frames else [])
        return sum(a.element_size() * a.nelement() for a in stored)

    def bytes_per_transition(self):
        row = self.nbytes() / (self.capacity * self.num_envs)
        final = self.final_frames[0].nelement() + self.final_state[0].nelement() * self.final_state.element_size()
        stored = max(1, (self.t - self.oldest()) * self.num_envs)
        return row + int((self.final_row >= 0).sum()) * final / stored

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

    def _take_frames(self, rows, index):
        """_take of a frame store; where the frames stay on the host beside a GPU, gathered there into pinned memory,
        then one non-blocking copy to the GPU."""
        if rows.device == self.device:
            return self._take(rows, index)
        frames = torch.empty((index.numel(), *rows.shape[1:]), dtype=rows.dtype, pin_memory=self.pin)
        torch.index_select(rows, 0, index.reshape(-1).cpu(), out=frames)
        return frames.view(*index.shape, *rows.shape[1:]).to(self.device, non_blocking=True)

    def _windows(self, n, env, episode_start):
        """The windows of stream steps n (B, M) of envs env (B, 1) in the episodes that began at episode_start (B, 1),
        and the next-step windows (steps n + 1), from one gather of their M + 1 frames (_token_rows)."""
        take = self._take
        obs, prev, next_prev, is_final, final = self._token_rows(n, env, episode_start)
        frames, state = self._take_frames(self.frame_rows, obs), take(self.state_rows, obs)  # uint8: the CNN scales them
        next_frames = torch.where(is_final[..., None, None, None], self._take_frames(self.final_frames, final), frames[:, 1:])
        next_state = torch.where(is_final[..., None], take(self.final_state, final), state[:, 1:])
        window = FrameWindow(frames[:, :-1], state[:, :-1], take(self.action_rows, prev), take(self.reward_rows, prev))
        prev_actions, prev_rewards = take(self.action_rows, next_prev), take(self.reward_rows, next_prev)
        return window, FrameWindow(next_frames, next_state, prev_actions, prev_rewards)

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
        rows = self.final_row[held]

        def cpu(x):  # a copy: a view would save its whole storage, and a CPU buffer's slots go on changing
            return x.to("cpu", copy=True)

        return {
            "frames": cpu(self.frames[:n]),
            "state": cpu(self.state[:n]),
            "actions": cpu(self.actions[:n]),
            "rewards": cpu(self.rewards[:n]),
            "terminations": cpu(self.terminations[:n]),
            "truncations": cpu(self.truncations[:n]),
            "episode_step": cpu(self.episode_step[:n]),
            "final_keys": cpu(held.nonzero()),  # (slot, env) in order, one row per final observation
            "final_frames": cpu(self.final_frames[rows.to(self.frame_device)]),
            "final_state": cpu(self.final_state[rows]),
            "t": self.t,
            "pending_episode_step": torch.from_numpy(self.pending_episode_step.copy()),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state):
        for name in ("frames", "state", "actions", "rewards", "terminations", "truncations", "episode_step"):
            store = getattr(self, name)  # the rest stay unwritten (zeros)
            store[: len(state[name])] = state[name].to(store.device)
        order = self._restore_final_rows(state)
        self.final_frames = self._frame_store((len(self.final_step), *self.final_frames.shape[1:]))
        self.final_frames[: len(order)] = state["final_frames"][order].to(self.frame_device)
        self.final_state = torch.zeros((len(self.final_step), self.final_state.shape[1]), device=self.device)
        self.final_state[: len(order)] = state["final_state"][order].to(self.device)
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


def update_critic(agent, target, q_optimizer, batch, args, alpha):
    """One soft Q step on a batch; returns what is logged (RQ2: the critic's gradient norms)."""
    with torch.no_grad():
        # the next action comes from the current policy, its value from the target critic
        h_next_actor = agent.actor_backbone(batch.next_window, batch.read_step)
        next_state_actions, next_state_log_pi, _ = agent.actor.get_action(h_next_actor)
        h_next_critic = target.critic_backbone(batch.next_window, batch.read_step)
        qf1_next_target = target.qf1(h_next_critic, next_state_actions)
        qf2_next_target = target.qf2(h_next_critic, next_state_actions)
        min_qf_next_target = torch.min(qf1_next_target, qf2_next_target) - alpha * next_state_log_pi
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


def update_actor(agent, actor_optimizer, batch, alpha):
    """One policy step: minimise alpha log pi - min(Q1, Q2)(h, pi(h)); returns what is logged (RQ2: the actor's gradient norms)
    and the log-probabilities of its sampled actions, for the alpha step."""
    h_actor, h_critic = agent.actor_loss_features(batch.window, batch.read_step)  # by --sharing (RQ2)
    pi, log_pi, _ = agent.actor.get_action(h_actor)
    min_qf_pi = torch.min(agent.qf1(h_critic, pi), agent.qf2(h_critic, pi))
    actor_loss = ((alpha * log_pi - min_qf_pi) * batch.loss_mask).sum() / batch.loss_mask.sum().clamp(min=1.0)
    agent.zero_grad(set_to_none=True)
    actor_loss.backward()
    stats = {
        "grad_norm/actor_backbone": run_utils.grad_norm(agent.actor_backbone.parameters()),
        "grad_norm/actor": run_utils.grad_norm(agent.actor.parameters()),
    }
    actor_optimizer.step()
    stats["losses/actor_loss"] = actor_loss
    return {k: v.detach() for k, v in stats.items()}, log_pi.detach()


def update_alpha(log_alpha, a_optimizer, log_pi, loss_mask, target_entropy):
    """One entropy-coefficient step: alpha falls while the policy's entropy (-log pi) is above the target, rises below."""
    alpha_loss = (-log_alpha.exp() * (log_pi + target_entropy) * loss_mask).sum() / loss_mask.sum().clamp(min=1.0)
    a_optimizer.zero_grad(set_to_none=True)
    alpha_loss.backward()
    a_optimizer.step()
    return {"losses/alpha_loss": alpha_loss.detach()}


def update_policy(agent, actor_optimizer, log_alpha, a_optimizer, batch, args, target_entropy, *, actor_step):
    """The delayed policy phase of an update: --policy-frequency policy steps at once (making up for the updates that had
    none), each followed with --autotune by an alpha step on its log-probabilities, so each policy step's alpha =
    exp(log_alpha) is as the last alpha step left it. actor_step is update_actor, compiled under --compile. Returns each
    step's logged stats, in order."""
    logged = []
    for _ in range(args.policy_frequency):
        actor_stats, log_pi = actor_step(agent, actor_optimizer, batch, log_alpha.detach().exp())
        logged.append(actor_stats)
        if args.autotune:
            logged.append(update_alpha(log_alpha, a_optimizer, log_pi, batch.loss_mask, target_entropy))
    return logged


def evaluate(agent, envs, args, device, seed):
    """Deterministic policy on args.eval_episodes episodes of a fresh stream, the first args.eval_episodes / envs.num_envs
    of each env (one that has its quota keeps stepping, its later episodes unused, until every env has its own: episodes
    that end early, e.g. falls, are not favoured); returns, lengths, early rewards and (success_once, success_at_end) per
    episode, env by env (env 0's episodes in the order they ended, then env 1's, ...), NaN where the env reports no
    info["success"]."""
    frame_shape, state_dim = obs_shapes(envs.single_observation_space)
    act_dim = int(np.prod(envs.single_action_space.shape))
    # the evaluation's own stream: acting reads its windows by the code that builds training windows
    stream = SequenceReplayBuffer(
        (args.context_len + 1) * envs.num_envs,
        envs.num_envs,
        frame_shape,
        state_dim,
        act_dim,
        context_len=args.context_len,
        slicing=args.slicing,
        masking=args.masking,
        device=device,
    )
    quota = args.eval_episodes // envs.num_envs  # check_args: --eval-episodes is a multiple of --num-eval-envs
    episodes = [[] for _ in range(envs.num_envs)]  # each env's first quota episodes: (return, length, early, success)
    rewards_so_far = [[] for _ in range(envs.num_envs)]
    success_once = [False] * envs.num_envs
    obs, _ = envs.reset(seed=seed)
    stream.observe(obs)
    was_training = agent.training
    agent.eval()
    while any(len(ended) < quota for ended in episodes):
        window, read_step = stream.acting_window()
        with torch.no_grad():
            actions = agent.act(window, read_step).cpu().numpy()
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        stream.add(actions, rewards, terminations, truncations, infos.get("final_obs"))
        stream.observe(next_obs)
        for env in range(envs.num_envs):
            rewards_so_far[env].append(float(rewards[env]))
            done = terminations[env] or truncations[env]
            info = infos["final_info"] if done else infos  # an ended episode's last info (the env was reset)
            reports = "success" in info and bool(info["_success"][env])
            success_once[env] = success_once[env] or (reports and bool(info["success"][env]))
            if done and len(episodes[env]) < quota:
                ep = rewards_so_far[env]
                early_rewards = ep[: args.early_steps] + [np.nan] * (args.early_steps - len(ep[: args.early_steps]))
                succeeded = (success_once[env], bool(info["success"][env])) if reports else (np.nan, np.nan)
                episodes[env].append((sum(ep), len(ep), early_rewards, succeeded))
            if done:
                rewards_so_far[env] = []
                success_once[env] = False
    agent.train(was_training)
    returns, lengths, early, success = zip(*(episode for ended in episodes for episode in ended))  # env by env
    n_episodes = quota * envs.num_envs
    return (
        np.array(returns),
        np.array(lengths),
        np.array(early).reshape(n_episodes, args.early_steps),
        np.array(success, dtype=np.float64),
    )


def nonfinite_env_output(actions, next_obs, rewards, infos):
    """ "env E's FIELD" for the first non-finite action taken, or observation, reward or final observation returned, of
    a vector-env step (a policy with non-finite weights shows first in its actions); of an observation, its state
    vector (its uint8 frame is always finite)."""
    final_obs = infos.get("final_obs")
    fields_ = [("action", actions), ("observation", next_obs.get("state", np.zeros((len(rewards), 0)))), ("reward", rewards)]
    if final_obs is not None:
        fields_.append(
            ("final observation", [np.zeros(1) if o is None else np.asarray(o.get("state", ())) for o in final_obs])
        )
    for field, values in fields_:
        for env, value in enumerate(values):
            if not np.isfinite(value).all():
                return f"env {env}'s {field} {np.asarray(value).reshape(-1)[:8].tolist()}"
    return None


def save_checkpoint(
    path, *, agent, target, actor_optimizer, q_optimizer, log_alpha, a_optimizer, args, run_name, global_step, rb=None
):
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
        "log_alpha": log_alpha.detach().cpu(),
        "a_optimizer": a_optimizer.state_dict(),
        **run_utils.rng_state(),  # torch_rng, and cuda_rng on a GPU
        "buffer": rb.state_dict() if rb is not None else None,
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
                # evaluate where this command runs: its episodes, envs, simulator, video and device
                evaluation=("eval_episodes", "num_eval_envs", "sim_backend", "capture_video", "cuda"),
            )
        frame_shape, state_dim, act_dim = check_env(
            args.env_id, args.control_mode, args.image_size, args.include_state, args.sim_backend
        )
        if not args.eval_checkpoint:  # the whole replay buffer must fit where it lives (a GPU with --cuda), before any work
            one_step = SequenceReplayBuffer(
                args.num_envs,
                args.num_envs,
                frame_shape,
                state_dim,
                act_dim,
                context_len=args.context_len,
                slicing=args.slicing,
                masking=args.masking,
                device="cpu",
            )  # a slot of every env
            needed = one_step.nbytes() * (args.buffer_size // args.num_envs)
            frames = one_step.frames.nelement() * (args.buffer_size // args.num_envs)  # uint8: a byte each
            # a GPU too small for the whole buffer keeps the frames in the host's pinned memory
            frames_on_host = run_utils.check_memory(needed, args.buffer_size, args.num_envs, cuda=args.cuda, to_host=frames)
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
    envs = make_envs(args, args.num_envs, args.seed, args.capture_video and not args.eval_checkpoint, run_name)
    eval_envs = make_envs(
        args, args.num_eval_envs, args.seed + 100_000, args.capture_video and bool(args.eval_checkpoint), run_name
    )

    agent = ActorCritic(envs, args).to(device)
    target = copy.deepcopy(agent)
    if checkpoint is not None:
        agent.load_state_dict(checkpoint["agent"])
        target.load_state_dict(checkpoint["target"])
    compile_mode = "reduce-overhead" if device.type == "cuda" else None  # on CUDA each compiled step is a CUDA graph
    if args.compile:  # acting, evaluate() included
        agent.act = torch.compile(agent.act, mode=compile_mode)

    if args.eval_checkpoint:  # evaluation only: the checkpoint's policy, then exit
        returns, lengths, early, success = evaluate(agent, eval_envs, args, device, seed=args.seed + 100_000)
        print(
            f"{args.eval_checkpoint}: eval/episodic_return {returns.mean():.2f} +- {returns.std():.2f} "
            f"over {len(returns)} episodes (length {lengths.mean():.1f}); "
            f"early rewards {np.round(np.nanmean(early, axis=0), 3).tolist()}"
            + (
                ""
                if np.isnan(success).all()
                else f"; eval/success_once {np.nanmean(success[:, 0]):.3f}, eval/success_at_end "
                f"{np.nanmean(success[:, 1]):.3f}"
            )
        )
        raise SystemExit(0)

    adam = dict(lr=args.learning_rate, **run_utils.adam_options(args.compile, device))  # traced under --compile on CUDA
    q_optimizer = optim.Adam(agent.critic_parameters(), **adam)
    actor_optimizer = optim.Adam(agent.actor_parameters(), **adam)
    # the entropy coefficient alpha = exp(log_alpha), tuned toward the target entropy -act_dim with --autotune
    target_entropy = -float(np.prod(envs.single_action_space.shape))
    log_alpha = torch.full((1,), math.log(args.alpha), device=device, requires_grad=True)
    a_optimizer = optim.Adam([log_alpha], **adam)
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
        frame_shape,
        state_dim,
        act_dim,
        context_len=args.context_len,
        slicing=args.slicing,
        masking=args.masking,
        device=device,
        seed=args.seed,
        frames_on_host=frames_on_host,
    )
    start_iteration, learning_starts = 0, args.learning_starts  # random actions up to this env step, updates after it
    if checkpoint is not None:
        actor_optimizer.load_state_dict(checkpoint["actor_optimizer"])
        q_optimizer.load_state_dict(checkpoint["q_optimizer"])
        with torch.no_grad():
            log_alpha.copy_(checkpoint["log_alpha"])
        a_optimizer.load_state_dict(checkpoint["a_optimizer"])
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
    print(f"replay buffer: {rb.bytes_per_transition():.0f} bytes per stored transition (each frame stored once, as uint8)")

    save = partial(
        save_checkpoint,
        agent=agent,
        target=target,
        actor_optimizer=actor_optimizer,
        q_optimizer=q_optimizer,
        log_alpha=log_alpha,
        a_optimizer=a_optimizer,
        args=args,
        run_name=run_name,
        rb=rb if args.save_buffer else None,
    )
    guard = run_utils.RunGuard(SCRIPT, last_checkpoint=args.resume)  # a non-finite value stops the run, SIGTERM after its step
    progress = run_utils.Progress(start_iteration * args.num_envs, args.total_timesteps)
    last_return = float("nan")
    log_window = run_utils.LogWindow(args.log_freq, guard)
    global_update, update_credit = 0, 0.0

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
                actions = agent.act(*rb.acting_window(), sample=True).cpu().numpy()

        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        bad = nonfinite_env_output(actions, next_obs, rewards, infos)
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

        # ALGO LOGIC: training: the --utd updates this vector-env step earned (fractions carry over)
        if global_step > learning_starts:
            update_clock = time.time()
            update_credit += args.num_envs * args.utd
            logged, n_updates = [], int(update_credit)  # what each update returns, in order
            for _ in range(n_updates):
                update_credit -= 1
                data = rb.sample(args.batch_size)
                if args.compile:
                    torch.compiler.cudagraph_mark_step_begin()  # the last update's (CUDA graph) outputs are consumed
                alpha = log_alpha.detach().exp()  # the entropy coefficient, as the last alpha step left it
                logged.append(critic_step(agent, target, q_optimizer, data, args, alpha))
                if global_update % args.policy_frequency == 0:  # delayed, then made up for by as many steps
                    logged += update_policy(
                        agent, actor_optimizer, log_alpha, a_optimizer, data, args, target_entropy, actor_step=actor_step
                    )
                if global_update % args.target_network_frequency == 0:
                    # update the target networks (backbones, CNNs included)
                    update_targets(agent_params, target_params, args.tau)
                logged.append({"losses/alpha": log_alpha.detach().exp()[0]})  # as this update's alpha steps left it
                global_update += 1
            # each averaged over the log window's updates and policy steps that logged it (--utd: several updates per env
            # step can fill the window)
            log_window.add(logged, time.time() - update_clock, args.num_envs, updates=n_updates)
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
