"""How saturated the tanh of td3_mlp.py's final actors is (REPRODUCTION.md study 11a's bug check): for each finished run
folder given, the run's saved model (`<exp-name>.cleanrl_model`, written by --save-model with --save-buffer) is loaded
into baselines/td3_mlp.py's own ActorCritic, its actor reads observations drawn from the run's own replay buffer, and
the report gives the fraction of action components with |tanh(pre-activation)| > 0.99 (an action at its bound) and the
median |pre-activation|, beside the run's last evaluation return. An actor whose every action sits at a bound plays one
constant action whatever it sees, and the tanh passes it next to no gradient to leave that state.

The models live in the run folders, which are not committed: run it where the runs finished.

    python bench/actor_saturation.py 'bench/work/c8/runs/*td3_mlp+model_size=*'   # bench/results/actor_saturation.md
"""

import argparse
import dataclasses
import glob
import os
import shlex
import sys
import types

BENCH = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, BENCH)
from benchlib import REPO, curve, load_scalars, provenance, write_report  # noqa: E402

sys.path.insert(0, os.path.join(REPO, "baselines"))


def saturation(run_dir, samples, seed):
    """(env_id, model_size, fraction of |tanh| > 0.99, median |pre-tanh|) of one run's final actor."""
    import gymnasium as gym
    import td3_mlp
    import torch

    (path,) = glob.glob(os.path.join(run_dir, "*.cleanrl_model"))
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    fields = {f.name for f in dataclasses.fields(td3_mlp.Args)}
    args = td3_mlp.Args(**{k: v for k, v in ckpt["args"].items() if k in fields})
    env = gym.make(args.env_id)
    spaces = types.SimpleNamespace(single_observation_space=env.observation_space, single_action_space=env.action_space)
    env.close()
    agent = td3_mlp.ActorCritic(spaces, args)
    agent.load_state_dict(ckpt["agent"])
    obs = ckpt["buffer"]["obs"][: ckpt["global_step"], 0]  # (steps, obs_dim): what the run saw
    picked = obs[torch.randperm(len(obs), generator=torch.Generator().manual_seed(seed))[:samples]]
    pre = []
    hook = agent.actor.fc_mu.register_forward_hook(lambda module, inputs, output: pre.append(output))
    with torch.no_grad():
        agent.actor(agent.actor_backbone(types.SimpleNamespace(obs=picked)))
    hook.remove()
    pre = pre[0]
    at_bound = (pre.tanh().abs() > 0.99).float().mean().item()
    return args.env_id, args.model_size, at_bound, pre.abs().median().item()


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dirs", nargs="+", help="td3_mlp.py run folders (runs/<env>__<exp-name>__<seed>__<t>) or glob patterns")
    p.add_argument("--samples", type=int, default=5000, help="replay-buffer observations read per run")
    p.add_argument("--seed", type=int, default=0, help="seed of the observations' draw")
    p.add_argument("--out", default=os.path.join(BENCH, "results", "actor_saturation.md"))
    a = p.parse_args()
    command = shlex.join(["python", "bench/actor_saturation.py", *sys.argv[1:]])
    lines = [
        "# td3_mlp.py's final actors: how many actions sit at their bound",
        "",
        "Each run's saved final model in baselines/td3_mlp.py's ActorCritic, its actor on observations drawn from the "
        f"run's own replay buffer ({a.samples} a run, draw seed {a.seed}): the fraction of action components with "
        "|tanh(pre-activation)| > 0.99, the median |pre-activation| and the run's last evaluation return.",
        "",
        "| run | env | preset | last eval return | actions at a bound | median pre-tanh |",
        "|---|---|---|---|---|---|",
    ]
    run_dirs = sorted({d for pattern in a.run_dirs for d in (glob.glob(pattern) or [pattern])})
    for run_dir in run_dirs:
        if not glob.glob(os.path.join(run_dir, "*.cleanrl_model")):
            print(f"skipped {run_dir}: no saved model (unfinished, or run without --save-model)", flush=True)
            continue
        env_id, size, at_bound, median = saturation(run_dir, a.samples, a.seed)
        evals = curve(load_scalars(run_dir), "eval/episodic_return")
        last = f"{evals[-1][1]:.1f} (step {evals[-1][0]})" if evals else "-"
        row = f"| `{os.path.basename(run_dir.rstrip('/'))}` | {env_id} | {size} | {last} | {at_bound:.3f} | {median:.1f} |"
        print(row, flush=True)
        lines.append(row)
    lines += [""] + provenance(command, os.environ.get("OMP_NUM_THREADS", "unset"))
    write_report(a.out, lines, command)


if __name__ == "__main__":
    main()
