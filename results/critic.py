"""The critic's value estimate along deterministic episodes, beside the discounted return that actually followed.

At every step t of a checkpoint's deterministic eval episodes (the agent script's own `evaluate`, with its
acting context), Q_t = Q1(s_t, pi(s_t)) from the critic's first head, and the discounted return-to-go
G_t = r_t + gamma r_{t+1} + ... of the rest of the episode. Q_t far above G_t where the episode terminates
is value overestimation: the critic rates states it has seen little of (a falling hopper) as good, so the actor
steers into them. That is the usual cause of TD3's sudden collapses, and what tells it apart from an acting
bug (a policy that acts on another context than it was trained on would fail while Q_t and G_t agree on the
training data). A truncated episode's G_t lacks the return after the truncation, which Q_t includes: compare
terminated episodes, or steps far from the truncation.

Supported: this project's TD3 agents (td3_gpt.py, td3_gpt_pomdp.py, baselines/td3_mlp.py, td3_lstm.py,
td3_gtrxl.py): `ActorCritic` with `act(window, read_step)`, `critic_backbone(window, read_step)` and
`qf1(h, a)`. Not supported: SAC's soft values and stochastic actor, PPO's state values.
"""

import numpy as np

from .tsne import Unsupported, load_agent

TAIL = 10  # the last steps of a terminated episode: where the fall is


def return_to_go(rewards, gamma):
    """G_t = sum_k gamma^k r_{t+k} over the rest of the episode, for every t."""
    out = np.zeros(len(rewards))
    acc = 0.0
    for t in reversed(range(len(rewards))):
        acc = rewards[t] + gamma * acc
        out[t] = acc
    return out


def collect(checkpoint_path, agent=None, episodes=3, seed=None):
    """Deterministic eval episodes of a checkpoint; returns one dict per episode (q, g, rewards, terminated) and info."""
    import torch

    module, net, envs, args, seed, path = load_agent(checkpoint_path, agent, episodes, seed, tool="results critic")
    if not all(hasattr(net, a) for a in ("act", "critic_backbone", "qf1")):
        envs.close()
        raise Unsupported(f"{module.__file__}: ActorCritic has no act/critic_backbone/qf1: not one of the TD3 agents")
    q, steps = [], []
    act = net.act

    def act_and_value(window, read_step):  # the script's own act, and the critic's value of what it does
        action = act(window, read_step)
        q.append(net.qf1(net.critic_backbone(window, read_step), action[:, None])[:, 0])
        return action

    env_step = envs.step

    def step_and_record(actions):
        out = env_step(actions)
        steps.append((float(out[1][0]), bool(out[2][0]), bool(out[3][0])))  # reward, terminated, truncated
        return out

    net.act, envs.step = act_and_value, step_and_record
    try:
        returns, lengths, _ = module.evaluate(net, envs, args, torch.device("cpu"), seed=seed)
    finally:
        envs.close()
    q = torch.cat(q).detach().numpy()
    if len(q) != len(steps):
        raise Unsupported(f"{module.__file__}: evaluate called act and envs.step unequally: not a TD3 agent's evaluate")
    out, start = [], 0
    for length in lengths:  # evaluate counts episodes in the order they end; with one env, that is step order
        rewards = np.array([r for r, _, _ in steps[start : start + length]])
        g = return_to_go(rewards, args.gamma)
        out.append({"q": q[start : start + length], "g": g, "rewards": rewards, "terminated": steps[start + length - 1][1]})
        start += length
    info = {"path": path, "env_id": args.env_id, "exp_name": args.exp_name, "seed": args.seed, "gamma": args.gamma}
    return out, info


def summarize(episodes):
    """Per episode: length, return, Q and G at the first step, their means, and over the last TAIL steps."""
    rows = []
    for i, ep in enumerate(episodes):
        q, g = ep["q"], ep["g"]
        tail = slice(-TAIL, None) if ep["terminated"] else slice(0, 0)
        rows.append(
            {
                "episode": i,
                "length": len(q),
                "return": float(ep["rewards"].sum()),
                "ended": "terminated" if ep["terminated"] else "truncated",
                "q_first": float(q[0]),
                "g_first": float(g[0]),
                "q_mean": float(q.mean()),
                "g_mean": float(g.mean()),
                "q_tail": float(q[tail].mean()) if ep["terminated"] else None,
                "g_tail": float(g[tail].mean()) if ep["terminated"] else None,
            }
        )
    return rows


def markdown(rows, info):
    def num(x):
        return "-" if x is None else f"{x:.1f}"

    lines = [
        f"{info['env_id']}: {info['exp_name']} seed {info['seed']} ({info['path']}), gamma {info['gamma']}",
        "",
        f"| episode | length | return | ended | Q_0 | G_0 | mean Q_t | mean G_t | last {TAIL} steps: Q_t | G_t |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['episode']} | {r['length']} | {r['return']:.1f} | {r['ended']} | {num(r['q_first'])} | {num(r['g_first'])} "
            f"| {num(r['q_mean'])} | {num(r['g_mean'])} | {num(r['q_tail'])} | {num(r['g_tail'])} |"
        )
    return "\n".join(lines) + "\n"
