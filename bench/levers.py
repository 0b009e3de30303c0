"""Benchmark (not a test): the update-speed levers the agents do not use on a CPU, timed against what they do use.

Each lever is timed against the agents' own code in the same run, in interleaved repetitions on one thread (the
median of --reps, each of --iters updates on one fixed batch, so that sampling does not enter), at the paper's
sizes with HalfCheetah's shapes (obs 17, action 6, batch 256):
  compile    td3_gpt.py's update (critic step every env step, actor and target step every second one), eager as the
             agent runs it by default against torch.compile of the same two functions (what --compile does on a CPU);
             the first row's start-up is the compile time.
  twin_q     baselines/td3_mlp.py's update with its two QNetwork modules, against one twin-Q network with stacked
             weights (one batched matmul per layer for both heads, as LeanRL builds it; written here, with the same
             outputs as the two modules on copied weights, checked before timing), and against the CleanRL-style eager
             update of bench/cleanrl_td3.py (two Q modules, per-parameter target loop, default Adam).
  attention  the attention of the block that computes only the read token (1 query over the context's 10 keys, 19
             under interleaved conditioning; 4 heads of 32), forward and backward: torch's scaled_dot_product_attention
             (what Attention uses) against the matmul-softmax-matmul it computes and a broadcast-and-sum form.
Then a torch.profiler table of td3_gpt.py's eager update (--profile-steps env steps; 0 skips it): where its time goes.
Writes bench/results/levers.{md,json}.

    python bench/levers.py                                   # about 2 minutes
    python bench/levers.py --studies twin_q --reps 3         # one lever
"""

import argparse
import copy
import json
import math
import os
import statistics
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

BENCH = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, BENCH)
from benchlib import REPO, provenance  # noqa: E402

sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "baselines"))
import cleanrl_td3  # noqa: E402
import td3_mlp  # noqa: E402
from update_time import FakeVecEnv, filled_buffer  # noqa: E402

import run_utils  # noqa: E402
import td3_gpt  # noqa: E402

OBS, ACT, BATCH = 17, 6, 256
STUDIES = ["compile", "twin_q", "attention_10", "attention_19"]


def timed(fn, iters):
    """Seconds per call of fn(i), over iters calls."""
    start = time.perf_counter()
    for i in range(iters):
        fn(i)
    return (time.perf_counter() - start) / iters


class TD3Update:
    """One agent module's TD3 update (update_critic every call, update_actor and update_targets every second one) on
    one fixed batch."""

    def __init__(self, module, args, rb, compile=False):
        torch.manual_seed(0)
        self.module, self.args = module, args
        self.agent = module.ActorCritic(FakeVecEnv, args)
        self.target = copy.deepcopy(self.agent)
        self.q_opt = torch.optim.Adam(self.agent.critic_parameters(), lr=args.learning_rate, fused=True)
        self.a_opt = torch.optim.Adam(self.agent.actor_parameters(), lr=args.learning_rate, fused=True)
        self.params, self.target_params = list(self.agent.parameters()), list(self.target.parameters())
        self.low, self.high = torch.full((ACT,), -1.0), torch.full((ACT,), 1.0)
        self.batch = rb.sample(BATCH)
        self.critic_step, self.actor_step = module.update_critic, module.update_actor
        if compile:
            self.critic_step, self.actor_step = torch.compile(self.critic_step), torch.compile(self.actor_step)

    def __call__(self, i):
        self.critic_step(self.agent, self.target, self.q_opt, self.batch, self.args, self.low, self.high)
        if i % self.args.policy_frequency == 0:
            self.actor_step(self.agent, self.a_opt, self.batch)
            self.module.update_targets(self.params, self.target_params, self.args.tau)


class TwinQ(nn.Module):
    """Both Q heads of td3_mlp.py as one network: layer k's weights stacked to (2, in, out), one baddbmm per layer."""

    def __init__(self, qf1, qf2):
        super().__init__()
        layers = [*zip(qf1.fcs, qf2.fcs), (qf1.fc_q, qf2.fc_q)]
        self.weights = nn.ParameterList([nn.Parameter(torch.stack([a.weight.T, b.weight.T]).detach()) for a, b in layers])
        self.biases = nn.ParameterList([nn.Parameter(torch.stack([a.bias, b.bias])[:, None].detach()) for a, b in layers])

    def forward(self, h, a, heads=2):
        """(heads, B, K): Q1 and Q2 (heads 2), or Q1 alone (heads 1) as the actor loss needs."""
        x = torch.cat([h, a], -1)
        lead = x.shape[:-1]
        x = x.reshape(1, -1, x.shape[-1]).expand(heads, -1, -1)
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b[:heads], x, w[:heads])
            x = F.relu(x) if k < len(self.weights) - 1 else x
        return x.reshape(heads, *lead)


class TwinQUpdate(TD3Update):
    """td3_mlp.py's update, at its default --encoder none, with the twin-Q network in place of qf1 and qf2: the same
    losses and gradient norms."""

    def __init__(self, args, rb):
        super().__init__(td3_mlp, args, rb)
        for net in (self.agent, self.target):
            net.twin = TwinQ(net.qf1, net.qf2)
            del net.qf1, net.qf2
        self.q_opt = torch.optim.Adam(self.agent.twin.parameters(), lr=args.learning_rate, fused=True)
        self.params, self.target_params = list(self.agent.parameters()), list(self.target.parameters())

    def __call__(self, i):
        agent, target, batch, args = self.agent, self.target, self.batch, self.args
        with torch.no_grad():
            h_next = target.actor_backbone(batch.next_window, batch.read_step)
            noise = (torch.randn_like(batch.actions) * args.policy_noise).clamp(-args.noise_clip, args.noise_clip)
            next_actions = (target.actor(h_next) + noise * target.actor.action_scale).clamp(self.low, self.high)
            next_q = batch.rewards + (1 - batch.terminations) * args.gamma * target.twin(h_next, next_actions).amin(0)
        q = agent.twin(agent.critic_features(batch.window, batch.read_step), batch.actions)
        denom = batch.loss_mask.sum().clamp(min=1.0)
        losses = (((q - next_q) ** 2) * batch.loss_mask).flatten(1).sum(1) / denom
        agent.zero_grad(set_to_none=True)
        losses.sum().backward()
        stats = [run_utils.grad_norm(agent.critic_backbone.parameters()), run_utils.grad_norm(agent.twin.parameters())]
        self.q_opt.step()
        stats += [((q * batch.loss_mask).flatten(1).sum(1) / denom).detach(), losses.detach()]
        if i % args.policy_frequency == 0:
            h = agent.actor_backbone(batch.window, batch.read_step)
            actor_loss = -(agent.twin(h, agent.actor(h), heads=1)[0] * batch.loss_mask).sum() / denom
            agent.zero_grad(set_to_none=True)
            actor_loss.backward()
            stats += [run_utils.grad_norm(agent.actor_backbone.parameters()), run_utils.grad_norm(agent.actor.parameters())]
            self.a_opt.step()
            td3_mlp.update_targets(self.params, self.target_params, args.tau)
        return stats


class CleanRLUpdate:
    """bench/cleanrl_td3.py's update, as CleanRL writes it, on one fixed batch of (obs, next_obs, action, reward, done)."""

    def __init__(self, args):
        torch.manual_seed(0)
        self.args = args
        low, high = -np.ones(ACT, np.float32), np.ones(ACT, np.float32)
        self.actor, self.qf1, self.qf2 = (
            cleanrl_td3.Actor(OBS, ACT, low, high),
            *(cleanrl_td3.QNetwork(OBS, ACT) for _ in "12"),
        )
        self.targets = [copy.deepcopy(n) for n in (self.actor, self.qf1, self.qf2)]
        self.q_opt = torch.optim.Adam(list(self.qf1.parameters()) + list(self.qf2.parameters()), lr=args.learning_rate)
        self.a_opt = torch.optim.Adam(self.actor.parameters(), lr=args.learning_rate)
        g = torch.Generator().manual_seed(0)
        self.b = dict(
            obs=torch.randn(BATCH, OBS, generator=g),
            next_obs=torch.randn(BATCH, OBS, generator=g),
            action=torch.rand(BATCH, ACT, generator=g) * 2 - 1,
            reward=torch.randn(BATCH, generator=g),
            done=torch.zeros(BATCH),
        )
        self.low, self.high = torch.as_tensor(low), torch.as_tensor(high)

    def __call__(self, i):
        b, args, (target_actor, qf1_target, qf2_target) = self.b, self.args, self.targets
        with torch.no_grad():
            noise = (torch.randn_like(b["action"]) * args.policy_noise).clamp(-args.noise_clip, args.noise_clip)
            next_actions = (target_actor(b["next_obs"]) + noise * target_actor.scale).clamp(self.low, self.high)
            q_next = torch.min(qf1_target(b["next_obs"], next_actions), qf2_target(b["next_obs"], next_actions))
            y = b["reward"] + (1 - b["done"]) * args.gamma * q_next.view(-1)
        qf1_loss = F.mse_loss(self.qf1(b["obs"], b["action"]).view(-1), y)
        qf2_loss = F.mse_loss(self.qf2(b["obs"], b["action"]).view(-1), y)
        self.q_opt.zero_grad()
        (qf1_loss + qf2_loss).backward()
        self.q_opt.step()
        if i % args.policy_frequency == 0:
            actor_loss = -self.qf1(b["obs"], self.actor(b["obs"])).mean()
            self.a_opt.zero_grad()
            actor_loss.backward()
            self.a_opt.step()
            for net, target_net in zip((self.actor, self.qf1, self.qf2), self.targets):
                for param, target_param in zip(net.parameters(), target_net.parameters()):
                    target_param.data.copy_(args.tau * param.data + (1 - args.tau) * target_param.data)


def attention_variants(n_keys):
    """Attention of one query per row over n_keys keys (positions <= each row's read token), forward and backward."""
    g = torch.Generator().manual_seed(0)
    shape = (BATCH, 4, 1, 32)
    q, k, v = (torch.randn(*shape[:2], n, 32, generator=g, requires_grad=True) for n in (1, n_keys, n_keys))
    read = torch.randint(0, n_keys, (BATCH,), generator=g)
    mask = (torch.arange(n_keys) <= read[:, None])[:, None, None, :]
    scale = 1.0 / math.sqrt(32)

    def sdpa():
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)

    def matmul_softmax():
        return (q @ k.transpose(-2, -1) * scale).masked_fill(~mask, float("-inf")).softmax(-1) @ v

    def broadcast_sum():
        scores = ((q * k).sum(-1, keepdim=True) * scale).masked_fill(~mask.transpose(-2, -1), float("-inf"))
        return (scores.softmax(-2) * v).sum(-2, keepdim=True)

    variants = {"scaled_dot_product_attention (Attention's)": sdpa, "matmul, softmax, matmul": matmul_softmax}
    variants["broadcast and sum"] = broadcast_sum
    for name, f in variants.items():
        if not torch.allclose(f(), sdpa(), atol=1e-5):
            raise AssertionError(f"attention variant {name!r} differs from scaled_dot_product_attention")

    def step(f):
        return lambda i: f().sum().backward()

    return {name: step(f) for name, f in variants.items()}


def check_twin(args, rb):
    """The twin-Q network built from two QNetworks gives their Q1 and Q2."""
    torch.manual_seed(0)
    ref = td3_mlp.ActorCritic(FakeVecEnv, args)
    twin = TwinQ(ref.qf1, ref.qf2)
    batch = rb.sample(BATCH)
    h = ref.critic_features(batch.window, batch.read_step)
    expected = torch.stack([ref.qf1(h, batch.actions), ref.qf2(h, batch.actions)])
    if not torch.allclose(twin(h, batch.actions), expected, atol=1e-5):
        raise AssertionError("the twin-Q network does not reproduce qf1 and qf2")


def profile_table(update, steps):
    """torch.profiler's table of update's ops over steps calls, by self time, with the total per call in ms."""
    from torch.profiler import ProfilerActivity, profile

    for i in range(5):
        update(i)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(steps):
            update(i)
    events = prof.key_averages()
    per_step = sum(e.self_cpu_time_total for e in events) / 1e3 / steps
    return per_step, events.table(sort_by="self_cpu_time_total", row_limit=20, max_name_column_width=60)


def median_times(variants, reps, iters, warmup):
    """{name: (start-up seconds, [seconds per call of each rep])}, the variants interleaved within each rep."""
    out = {}
    for name, f in variants.items():
        start = time.perf_counter()
        for i in range(warmup):
            f(i)
        out[name] = (time.perf_counter() - start, [])
    for _ in range(reps):
        for name, f in variants.items():
            out[name][1].append(timed(f, iters))
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--reps", type=int, default=7, help="interleaved repetitions (the median is reported)")
    p.add_argument("--iters", type=int, default=50, help="updates (or attention steps) per repetition")
    p.add_argument("--studies", nargs="+", choices=STUDIES, default=STUDIES, help="which levers (default: all)")
    p.add_argument("--profile-steps", type=int, default=20, help="env steps of td3_gpt.py's profiled update (0: none)")
    p.add_argument("--out", default=os.path.join(BENCH, "results", "levers"))
    opts = p.parse_args()
    torch.set_num_threads(1)
    gpt_args = td3_gpt.Args()
    mlp_args = td3_mlp.Args()
    gpt_rb = filled_buffer(gpt_args, 3000)
    mlp_rb = td3_mlp.SequenceReplayBuffer(
        10_000, 1, OBS, ACT, context_len=1, slicing="cross_episode", masking="none", device="cpu"
    )
    rng = np.random.default_rng(0)
    mlp_rb.observe(rng.normal(size=(1, OBS)))
    for t in range(3000):
        end = np.array([(t + 1) % 1000 == 0])
        mlp_rb.add(rng.uniform(-1, 1, (1, ACT)), rng.normal(size=1), np.zeros(1, bool), end, rng.normal(size=(1, OBS)))
        mlp_rb.observe(rng.normal(size=(1, OBS)))
    check_twin(mlp_args, mlp_rb)

    studies = {
        "compile": (
            "td3_gpt.py update per env step, paper size (ms)",
            {
                "eager (the default)": TD3Update(td3_gpt, gpt_args, gpt_rb),
                "torch.compile (--compile on a CPU)": TD3Update(td3_gpt, gpt_args, gpt_rb, compile=True),
            },
        ),
        "twin_q": (
            "TD3-MLP update per env step, paper size (ms)",
            {
                "baselines/td3_mlp.py (two QNetwork modules)": TD3Update(td3_mlp, mlp_args, mlp_rb),
                "td3_mlp.py with one stacked twin-Q network": TwinQUpdate(mlp_args, mlp_rb),
                "CleanRL-style eager TD3 (bench/cleanrl_td3.py)": CleanRLUpdate(mlp_args),
            },
        ),
        "attention_10": ("read-token attention over 10 keys, forward + backward (ms)", attention_variants(10)),
        "attention_19": ("read-token attention over 19 keys (interleaved), forward + backward (ms)", attention_variants(19)),
    }
    results = {}
    for key, (title, variants) in studies.items():
        if key not in opts.studies:
            continue
        print(f"[{key}] {title}", flush=True)
        times = median_times(variants, opts.reps, opts.iters, warmup=10)
        first = statistics.median(next(iter(times.values()))[1])
        results[key] = {"title": title, "rows": []}
        for name, (startup, per_rep) in times.items():
            row = dict(name=name, startup_s=startup, ms=1e3 * statistics.median(per_rep), ms_reps=[1e3 * t for t in per_rep])
            row["vs_first"] = first / statistics.median(per_rep)
            results[key]["rows"].append(row)
            print(f"  {name}: {row['ms']:.2f} ms (speed-up vs the first row {row['vs_first']:.2f}x)", flush=True)

    profiled = None
    if opts.profile_steps > 0:
        print(f"[profile] td3_gpt.py's eager update, {opts.profile_steps} env steps", flush=True)
        profiled = profile_table(TD3Update(td3_gpt, gpt_args, gpt_rb), opts.profile_steps)

    command = "python bench/levers.py" + (f" --reps {opts.reps}" if opts.reps != 7 else "")
    command += f" --iters {opts.iters}" if opts.iters != 50 else ""
    command += f" --studies {' '.join(opts.studies)}" if opts.studies != STUDIES else ""
    command += f" --profile-steps {opts.profile_steps}" if opts.profile_steps != 20 else ""
    lines = [
        "# Update-speed levers on this CPU, each against the agents' own code in the same run",
        "",
        f"One thread; the median of {opts.reps} interleaved repetitions of {opts.iters} calls on one fixed batch "
        "(batch 256, HalfCheetah shapes, paper sizes); start-up = the first 10 calls (compilation, for torch.compile). "
        "Speed-up = the first row's time / the row's time (above 1: faster than the first row).",
        "",
    ]
    for key, study in results.items():
        lines += [f"## {study['title']}", "", "| variant | ms | speed-up vs first row | start-up (s) |", "|---|---|---|---|"]
        for row in study["rows"]:
            lines.append(f"| {row['name']} | {row['ms']:.2f} | {row['vs_first']:.2f} | {row['startup_s']:.1f} |")
        lines.append("")
    if profiled is not None:
        lines += [
            f"## Profile: td3_gpt.py's eager update, {opts.profile_steps} env steps, {profiled[0]:.1f} ms per env step "
            "(profiler self times; the profiler adds a little to each op)",
            "",
            "```",
            profiled[1],
            "```",
            "",
        ]
    lines += provenance(command, 1)
    os.makedirs(os.path.dirname(opts.out), exist_ok=True)
    with open(opts.out + ".md", "w") as f:
        f.write("\n".join(lines))
    if profiled is not None:
        results["profile"] = {"ms_per_step": profiled[0], "table": profiled[1]}
    with open(opts.out + ".json", "w") as f:
        json.dump(results, f, indent=1)
    print(f"wrote {opts.out}.md and .json\nmade by: {command}")


if __name__ == "__main__":
    main()
