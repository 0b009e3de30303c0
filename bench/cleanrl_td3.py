"""The yardstick for baselines/td3_mlp.py's speed: TD3 with MLPs written the way CleanRL's td3_continuous_action.py
writes it (two Q modules, a per-parameter Polyak loop, Adam's default implementation, a replay buffer of
(obs, next_obs, action, reward, done) rows), written here from that description. Not an agent of this project:
bench/flop_bound.py --cleanrl times it beside td3_mlp.py with the same charts/update_time measure (seconds of update
per env step, averaged over --log-freq updates), so the two are compared like with like. It logs its training
episodes' returns (charts/episodic_return) and, with --eval-freq, evaluates its deterministic policy as td3_mlp.py does
(eval/episodic_return: --eval-episodes episodes of an env seeded seed + 100000, every --eval-freq steps and at the
end), so that it is also an independent check of td3_mlp.py's learning.

    python bench/cleanrl_td3.py --env-id HalfCheetah-v4 --total-timesteps 2000 --learning-starts 1000
    python bench/cleanrl_td3.py --env-id HalfCheetah-v4 --total-timesteps 100000 --learning-starts 10000 \
        --eval-freq 5000 --eval-episodes 10 --no-cuda   # REPRODUCTION.md study 1's check against published TD3
"""

import random
import time
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import tyro
from torch.utils.tensorboard import SummaryWriter


@dataclass
class Args:
    env_id: str = "HalfCheetah-v4"
    """the gymnasium id"""
    seed: int = 1
    """seed of the run"""
    total_timesteps: int = 2000
    """env steps"""
    learning_starts: int = 1000
    """random actions before this step, updates after it"""
    buffer_size: int = 100000
    """replay rows"""
    batch_size: int = 256
    """the minibatch"""
    learning_rate: float = 3e-4
    """Adam's step size"""
    gamma: float = 0.99
    """the discount"""
    tau: float = 0.005
    """Polyak coefficient"""
    policy_noise: float = 0.2
    """target policy smoothing noise"""
    noise_clip: float = 0.5
    """its clip"""
    exploration_noise: float = 0.1
    """acting noise"""
    policy_frequency: int = 2
    """delayed policy updates"""
    log_freq: int = 100
    """log charts/update_time every this many updates"""
    eval_freq: int = 0
    """evaluate the deterministic policy every this many env steps and at the end (0: never, as flop_bound.py runs it)"""
    eval_episodes: int = 1
    """the number of evaluation episodes"""
    cuda: bool = True
    """use CUDA when it is there"""


class QNetwork(nn.Module):
    def __init__(self, obs_dim, act_dim):
        super().__init__()
        self.fc1, self.fc2, self.fc3 = nn.Linear(obs_dim + act_dim, 256), nn.Linear(256, 256), nn.Linear(256, 1)

    def forward(self, x, a):
        return self.fc3(F.relu(self.fc2(F.relu(self.fc1(torch.cat([x, a], 1))))))


class Actor(nn.Module):
    def __init__(self, obs_dim, act_dim, low, high):
        super().__init__()
        self.fc1, self.fc2, self.fc_mu = nn.Linear(obs_dim, 256), nn.Linear(256, 256), nn.Linear(256, act_dim)
        self.register_buffer("scale", torch.tensor((high - low) / 2.0, dtype=torch.float32))
        self.register_buffer("bias", torch.tensor((high + low) / 2.0, dtype=torch.float32))

    def forward(self, x):
        return torch.tanh(self.fc_mu(F.relu(self.fc2(F.relu(self.fc1(x)))))) * self.scale + self.bias


def evaluate(actor, env, episodes, seed, device):
    """The deterministic policy's returns and lengths on `episodes` episodes of `env`, its first reset seeded."""
    returns, lengths = [], []
    obs, _ = env.reset(seed=seed)
    while len(returns) < episodes:
        episode_return, episode_length, done = 0.0, 0, False
        while not done:
            with torch.no_grad():
                action = actor(torch.as_tensor(obs, dtype=torch.float32, device=device)[None])[0].cpu().numpy()
            obs, reward, terminated, truncated, _ = env.step(action)
            episode_return, episode_length, done = episode_return + float(reward), episode_length + 1, terminated or truncated
        returns.append(episode_return)
        lengths.append(episode_length)
        obs, _ = env.reset()
    return np.array(returns), np.array(lengths)


if __name__ == "__main__":
    args = tyro.cli(Args)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    env, eval_env = gym.make(args.env_id), gym.make(args.env_id)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    low, high = env.action_space.low, env.action_space.high
    actor, qf1, qf2 = (
        Actor(obs_dim, act_dim, low, high).to(device),
        QNetwork(obs_dim, act_dim).to(device),
        QNetwork(obs_dim, act_dim).to(device),
    )
    target_actor, qf1_target, qf2_target = (
        Actor(obs_dim, act_dim, low, high).to(device),
        QNetwork(obs_dim, act_dim).to(device),
        QNetwork(obs_dim, act_dim).to(device),
    )
    target_actor.load_state_dict(actor.state_dict())
    qf1_target.load_state_dict(qf1.state_dict())
    qf2_target.load_state_dict(qf2.state_dict())
    q_optimizer = torch.optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=args.learning_rate)
    actor_optimizer = torch.optim.Adam(list(actor.parameters()), lr=args.learning_rate)
    rows = np.zeros(
        args.buffer_size,
        dtype=[
            ("obs", np.float32, obs_dim),
            ("next_obs", np.float32, obs_dim),
            ("action", np.float32, act_dim),
            ("reward", np.float32),
            ("done", np.float32),
        ],
    )
    writer = SummaryWriter(f"runs/{args.env_id}__cleanrl_td3__{args.seed}__{int(time.time())}")
    env.action_space.seed(args.seed)
    obs, _ = env.reset(seed=args.seed)
    size, update_seconds, updates = 0, 0.0, 0
    episode_return, episode_length = 0.0, 0
    for global_step in range(1, args.total_timesteps + 1):
        if global_step <= args.learning_starts:
            action = env.action_space.sample()
        else:
            with torch.no_grad():
                action = actor(torch.as_tensor(obs, dtype=torch.float32, device=device)[None])[0]
                action = (action + torch.randn_like(action) * actor.scale * args.exploration_noise).cpu().numpy()
            action = action.clip(low, high)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        rows[size % args.buffer_size] = (obs, next_obs, action, reward, float(terminated))
        size += 1
        episode_return, episode_length = episode_return + float(reward), episode_length + 1
        if terminated or truncated:  # the training episodes' returns: a learning yardstick for td3_mlp.py as well
            writer.add_scalar("charts/episodic_return", episode_return, global_step)
            writer.add_scalar("charts/episodic_length", episode_length, global_step)
            episode_return, episode_length = 0.0, 0
        obs = env.reset()[0] if terminated or truncated else next_obs
        if global_step > args.learning_starts:
            start = time.time()
            idx = np.random.randint(0, min(size, args.buffer_size), args.batch_size)
            b = {k: torch.as_tensor(rows[k][idx], device=device) for k in rows.dtype.names}
            with torch.no_grad():
                noise = (torch.randn_like(b["action"]) * args.policy_noise).clamp(-args.noise_clip, args.noise_clip)
                next_actions = (target_actor(b["next_obs"]) + noise * target_actor.scale).clamp(
                    torch.as_tensor(low, device=device), torch.as_tensor(high, device=device)
                )
                q_next = torch.min(qf1_target(b["next_obs"], next_actions), qf2_target(b["next_obs"], next_actions))
                y = b["reward"] + (1 - b["done"]) * args.gamma * q_next.view(-1)
            qf1_loss = F.mse_loss(qf1(b["obs"], b["action"]).view(-1), y)
            qf2_loss = F.mse_loss(qf2(b["obs"], b["action"]).view(-1), y)
            q_optimizer.zero_grad()
            (qf1_loss + qf2_loss).backward()
            q_optimizer.step()
            if global_step % args.policy_frequency == 0:
                actor_loss = -qf1(b["obs"], actor(b["obs"])).mean()
                actor_optimizer.zero_grad()
                actor_loss.backward()
                actor_optimizer.step()
                for net, target_net in ((actor, target_actor), (qf1, qf1_target), (qf2, qf2_target)):
                    for param, target_param in zip(net.parameters(), target_net.parameters()):
                        target_param.data.copy_(args.tau * param.data + (1 - args.tau) * target_param.data)
            update_seconds += time.time() - start
            updates += 1
            if updates % args.log_freq == 0:
                writer.add_scalar("charts/update_time", update_seconds / args.log_freq, global_step)
                writer.add_scalar("losses/qf1_loss", qf1_loss.item(), global_step)
                update_seconds = 0.0
        if args.eval_freq > 0 and (global_step % args.eval_freq == 0 or global_step == args.total_timesteps):
            returns, lengths = evaluate(actor, eval_env, args.eval_episodes, args.seed + 100_000, device)
            writer.add_scalar("eval/episodic_return", returns.mean(), global_step)
            writer.add_scalar("eval/episodic_length", lengths.mean(), global_step)
            print(f"eval at step {global_step}: eval/episodic_return {returns.mean():.2f} +- {returns.std():.2f}", flush=True)
    writer.close()
    env.close()
    eval_env.close()
