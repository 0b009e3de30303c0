"""What flushing denormal floats to zero saves in td3_gpt.py's update, on the checkpoints of real runs.

Every agent calls torch.set_flush_denormal(True). The reason: study 2's `--sharing shared` run (HalfCheetah-v4) slowed
from 0.033 s of update per env step at 10k steps to 0.14 s at 80k, while its backbone collapsed. Floats below
1.2e-38 (denormals) take a slow path in CPU kernels. A collapsed shared backbone's attention scores grow to hundreds,
so its softmax weights, and the gradients through them, hold many.

For each td3_gpt.py checkpoint.pt given (one written with --save-buffer: its replay buffer is sampled), in one process:
rounds of `--iters` TD3 updates (a critic update every step, the actor and the targets every policy_frequency steps,
as td3_gpt.py does), flush off and on in turn, each round from the checkpoint's own weights and optimizer state; then,
with flush off, the share of denormal values in one critic update's attention weights, module outputs, output
gradients and parameter gradients, and its largest attention score. The ratio of the mean update times (off / on)
is the saving; the rounds alternate so that the machine's load hits both alike.

    python bench/denormal.py CHECKPOINT...   # writes bench/results/denormal.md
    python bench/denormal.py                 # the newest checkpoint.pt of each td3_gpt HalfCheetah-v4 campaign run
"""

import argparse
import glob
import math
import os
import shlex
import sys
import time
import types

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from benchlib import BENCH, REPO, provenance, write_report

sys.path.insert(0, REPO)
import run_utils  # noqa: E402
import td3_gpt  # noqa: E402

TINY = torch.finfo(torch.float32).tiny  # 1.1755e-38: the smallest normal float32


def load(path):
    """The checkpoint's agent, target, optimizers, buffer and args, as td3_gpt.py restores them."""
    ckpt = run_utils.load_checkpoint(path, "td3_gpt.py", td3_gpt.CHECKPOINT_FORMAT, td3_gpt.Args)
    if ckpt["buffer"] is None:
        raise SystemExit(f"{path}: no replay buffer in it (the run had no --save-buffer): nothing to sample")
    args = td3_gpt.Args(**ckpt["args"])
    env = gym.make(args.env_id)
    spaces = types.SimpleNamespace(single_observation_space=env.observation_space, single_action_space=env.action_space)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    rb = td3_gpt.SequenceReplayBuffer(
        args.buffer_size,
        args.num_envs,
        obs_dim,
        act_dim,
        context_len=args.context_len,
        slicing=args.slicing,
        masking=args.masking,
        device="cpu",
        seed=args.seed,
    )
    rb.load_state_dict(ckpt["buffer"])
    rb.end_episodes()
    agent, target = td3_gpt.ActorCritic(spaces, args), td3_gpt.ActorCritic(spaces, args)
    q_opt = torch.optim.Adam(agent.critic_parameters(), lr=args.learning_rate, fused=True)
    a_opt = torch.optim.Adam(agent.actor_parameters(), lr=args.learning_rate, fused=True)
    low = torch.tensor(env.action_space.low, dtype=torch.float32)
    high = torch.tensor(env.action_space.high, dtype=torch.float32)
    return dict(ckpt=ckpt, args=args, rb=rb, agent=agent, target=target, q_opt=q_opt, a_opt=a_opt, low=low, high=high)


def reset(m):
    """Back to the checkpoint's weights and optimizer state: every round updates from the same point."""
    c = m["ckpt"]
    m["agent"].load_state_dict(c["agent"])
    m["target"].load_state_dict(c["target"])
    m["q_opt"].load_state_dict(c["q_optimizer"])
    m["a_opt"].load_state_dict(c["actor_optimizer"])


def update(m, i):
    args, batch = m["args"], m["rb"].sample(m["args"].batch_size)
    td3_gpt.update_critic(m["agent"], m["target"], m["q_opt"], batch, args, m["low"], m["high"])
    if i % args.policy_frequency == 0:
        td3_gpt.update_actor(m["agent"], m["a_opt"], batch)
        td3_gpt.update_targets(list(m["agent"].parameters()), list(m["target"].parameters()), args.tau)


def time_round(m, flush, iters):
    """Mean seconds per env step's update (critic, and actor every policy_frequency steps) with flush on or off."""
    torch.set_flush_denormal(flush)
    reset(m)
    for i in range(3):  # warm-up
        update(m, i)
    start = time.perf_counter()
    for i in range(iters):
        update(m, i)
    return (time.perf_counter() - start) / iters


def denormal_share(m):
    """With flush off, one critic update: the share of nonzero values below 1.2e-38 in the attention weights
    (softmax(q k^T / sqrt(d)), as scaled_dot_product_attention computes them), the module outputs, the gradients
    of the module outputs and the critic's parameter gradients; and the largest |attention score|."""
    torch.set_flush_denormal(False)
    reset(m)
    counts = {k: [0, 0] for k in ("attention", "outputs", "output_grads", "param_grads")}
    score = [0.0]

    def count(key, t):
        if torch.is_tensor(t) and t.is_floating_point():
            counts[key][0] += int(((t != 0) & (t.abs() < TINY)).sum())
            counts[key][1] += t.numel()

    def attention(mod, inputs):  # inputs (x, context, mask) of td3_gpt.Attention.forward
        x, context, mask = inputs
        with torch.no_grad():
            B, Tq, C = x.shape
            H = mod.n_head
            q = F.linear(x, mod.query.weight, mod.query.bias).view(B, Tq, H, C // H).transpose(1, 2)
            k = F.linear(context, mod.key_value.weight, mod.key_value.bias)[..., :C]
            k = k.reshape(B, context.shape[1], H, C // H).transpose(1, 2)
            scores = q @ k.transpose(-1, -2) / math.sqrt(C // H)
            seen = torch.ones(Tq, context.shape[1], dtype=torch.bool).tril() if mask is None else mask
            scores = scores.masked_fill(~seen, float("-inf"))
            score[0] = max(score[0], float(scores[torch.isfinite(scores)].abs().max()))
            count("attention", torch.softmax(scores, dim=-1))

    def outputs(mod, inputs, out):
        for t in out if isinstance(out, tuple) else (out,):
            count("outputs", t)

    def output_grads(mod, grad_inputs, grad_outputs):
        for g in grad_outputs:
            count("output_grads", g)

    handles = []
    for mod in m["agent"].modules():
        handles += [mod.register_forward_hook(outputs), mod.register_full_backward_hook(output_grads)]
        if isinstance(mod, td3_gpt.Attention):
            handles.append(mod.register_forward_pre_hook(attention))
    m["agent"].zero_grad(set_to_none=True)
    batch = m["rb"].sample(m["args"].batch_size)
    td3_gpt.update_critic(m["agent"], m["target"], m["q_opt"], batch, m["args"], m["low"], m["high"])
    for p in m["agent"].critic_parameters():
        count("param_grads", p.grad)
    for h in handles:
        h.remove()
    share = {k: (n / total if total else 0.0) for k, (n, total) in counts.items()}
    return dict(share, max_score=score[0])


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="*", help="td3_gpt.py checkpoint.pt files (written with --save-buffer)")
    p.add_argument("--iters", type=int, default=40, help="updates timed per round")
    p.add_argument("--rounds", type=int, default=3, help="rounds of each setting (off, on, off, on, ...)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (the campaign's runs use 1)")
    p.add_argument("--out", default=os.path.join(BENCH, "results", "denormal.md"))
    opts = p.parse_args()
    command = shlex.join(["python", os.path.relpath(sys.argv[0], REPO)] + sys.argv[1:])
    paths = opts.checkpoints or sorted(
        glob.glob(os.path.join(BENCH, "work", "campaign", "runs", "HalfCheetah-v4__td3_gpt*", "checkpoint.pt"))
    )
    if not paths:
        p.error("no checkpoint given, and no td3_gpt HalfCheetah-v4 campaign run has a checkpoint.pt")
    torch.set_num_threads(opts.threads)
    rows = []
    for path in paths:
        m = load(path)
        times = {False: [], True: []}
        for _ in range(opts.rounds):
            for flush in (False, True):
                times[flush].append(time_round(m, flush, opts.iters))
        share = denormal_share(m)
        off, on = float(np.mean(times[False])), float(np.mean(times[True]))
        run = os.path.basename(os.path.dirname(os.path.abspath(path)))
        rows.append((run, m["ckpt"]["global_step"], m["args"].sharing, off, on, share))
        print(
            f"{run} step {m['ckpt']['global_step']}: {1000 * off:.1f} ms off, {1000 * on:.1f} ms on ({off / on:.2f}x); "
            f"denormal attention weights {100 * share['attention']:.2f}%, max |score| {share['max_score']:.1f}"
        )
    lines = [
        "# Flushing denormal floats: td3_gpt.py's update on real checkpoints",
        "",
        f"Seconds of update per env step (a critic update, an actor update and a target update every "
        f"policy_frequency steps), mean of {opts.rounds} rounds of {opts.iters} updates each, flush off and on in turn "
        f"in one process, each round from the checkpoint's weights, {opts.threads} torch thread(s). Denormal shares, "
        "with flush off, in one critic update: the nonzero values below 1.2e-38 among the attention weights (softmax of "
        "the scaled scores q k^T / sqrt(d)), all module outputs, the gradients of the module outputs and the critic's "
        "parameter gradients; max |score|: the largest scaled attention score.",
        "",
        "| run | step | sharing | update, flush off | flush on | off / on | denormal: attention weights | outputs "
        "| output grads | parameter grads | max score |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run, step, sharing, off, on, share in rows:
        shares = " | ".join(f"{100 * share[k]:.2f}%" for k in ("attention", "outputs", "output_grads", "param_grads"))
        lines.append(
            f"| {run} | {step} | {sharing} | {1000 * off:.1f} ms | {1000 * on:.1f} ms | {off / on:.2f}x | {shares} "
            f"| {share['max_score']:.1f} |"
        )
    lines += ["", "Where the campaign runs beside it, both settings share that load alike (the rounds alternate).", ""]
    lines += provenance(command, opts.threads)
    write_report(opts.out, lines, command)


if __name__ == "__main__":
    main()
