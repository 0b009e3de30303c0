"""The replay buffers on the device against REF's numpy buffers, in one run, one thread: the host time of a sample at
each agent's batch size, and of an env step's buffer work (acting window, add, observe). td3_gpt.py and sac_gpt.py on
HalfCheetah-v4's shapes (obs 17, action 6; episodes of 1000 steps, a 100k-step ring); sac_gpt_rgb.py on PushCube-v1's
with --include-state (64x64x3 frames, state 25, action 8; episodes of 50 steps, a 20k-step ring). Both buffers hold the
same stream and draw from the same seed, so each sample of one is checked to equal the other's, field by field. The
two alternate, repeat by repeat, so that a load on this shared machine falls on both; the ratio is what carries over,
not the milliseconds. On a CPU (what this measures) the device buffer's tensors are CPU tensors; on a GPU its gathers
run there with no batch copied.

    python bench/buffer_sample.py --ref 28229e4    # writes bench/results/buffer_sample.md
"""

import argparse
import importlib.util
import os
import shlex
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

BENCH = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, BENCH)
from benchlib import REPO, provenance, write_report  # noqa: E402

sys.path.insert(0, REPO)
# (agent, batch size, context): td3_gpt.py's, sac_gpt.py's and sac_gpt_rgb.py's defaults (their Args)
AGENTS = [("td3_gpt", 256, 10), ("sac_gpt", 1024, 10), ("sac_gpt_rgb", 1024, 10)]
OBS, ACT, CAPACITY, EPISODE = 17, 6, 100_000, 1000
FRAME, STATE, RGB_ACT, RGB_CAPACITY, RGB_EPISODE = (64, 64, 3), 25, 8, 20_000, 50


def load(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def observation(rng, rgb):
    """One env's observation: a state vector, or (rgb) a dict of a uint8 frame and a state vector."""
    if not rgb:
        return rng.normal(size=(1, OBS))
    return {"rgb": rng.integers(0, 256, size=(1, *FRAME), dtype=np.uint8), "state": rng.normal(size=(1, STATE))}


def fill(rbs, steps, rgb, seed=0):
    """The same stream into every buffer: random observations, actions and rewards, an episode end every EPISODE
    (RGB_EPISODE) steps, every tenth one terminated."""
    rng = np.random.default_rng(seed)
    act, episode = (RGB_ACT, RGB_EPISODE) if rgb else (ACT, EPISODE)
    obs = observation(rng, rgb)
    for rb in rbs:
        rb.observe(obs)
    for n in range(steps):
        actions, rewards = rng.uniform(-1, 1, size=(1, act)).astype(np.float32), rng.normal(size=1)
        end = (n + 1) % episode == 0
        terminated = np.array([end and (n + 1) % (10 * episode) == 0])
        final, obs = observation(rng, rgb), observation(rng, rgb)
        final = np.array([{k: v[0] for k, v in final.items()}], dtype=object) if rgb else final
        for rb in rbs:
            rb.add(actions, rewards, terminated, np.array([end]) & ~terminated, final)
            rb.observe(obs)


def flat(batch):
    return [x for f in batch for x in (f if isinstance(f, tuple) else [f]) if x is not None]


def env_step(rb, rng, rgb):
    """An env step's buffer work: the acting window, then the step's add and the next observation."""
    rb.acting_window()
    actions = rng.uniform(-1, 1, size=(1, RGB_ACT if rgb else ACT)).astype(np.float32)
    rb.add(actions, rng.normal(size=1), np.zeros(1, bool), np.zeros(1, bool), None)
    rb.observe(observation(rng, rgb))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ref", default="28229e4", help="the revision whose numpy buffers are the reference")
    p.add_argument("--repeats", type=int, default=200, help="samples (and env steps) timed per buffer (RGB: a tenth)")
    p.add_argument("--steps", type=int, default=50_000, help="stream steps stored before timing (RGB: a fifth)")
    p.add_argument("--out", default=os.path.join(BENCH, "results", "buffer_sample.md"))
    options = p.parse_args()
    torch.set_num_threads(1)
    git = ["git", "-C", REPO]
    ref_commit = subprocess.run([*git, "rev-parse", "--short", options.ref], capture_output=True, text=True, check=True)
    here = subprocess.run([*git, "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    ref_commit = ref_commit.stdout.strip()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for agent, batch, context in AGENTS:
            rgb = agent.endswith("_rgb")
            source = subprocess.run([*git, "show", f"{options.ref}:{agent}.py"], capture_output=True, text=True, check=True)
            with open(os.path.join(tmp, f"ref_{agent}.py"), "w") as f:
                f.write(source.stdout)
            ours_cls = load(os.path.join(REPO, f"{agent}.py"), f"bench_{agent}").SequenceReplayBuffer
            ref_cls = load(os.path.join(tmp, f"ref_{agent}.py"), f"ref_{agent}").SequenceReplayBuffer
            shapes = (RGB_CAPACITY, 1, FRAME, STATE, RGB_ACT) if rgb else (CAPACITY, 1, OBS, ACT)
            repeats, steps = (max(3, options.repeats // 10), options.steps // 5) if rgb else (options.repeats, options.steps)
            for slicing in ("cross_episode", "within_episode", "every_token"):
                kw = dict(context_len=context, slicing=slicing, masking="first_obs", device="cpu", seed=1)
                ours, ref = ours_cls(*shapes, **kw), ref_cls(*shapes, **kw)
                fill([ours, ref], steps, rgb)
                times = {"ours": [], "ref": []}
                for _ in range(repeats):
                    batches = {}
                    for name, rb in (("ours", ours), ("ref", ref)):
                        start = time.perf_counter()
                        batches[name] = rb.sample(batch)
                        times[name].append(time.perf_counter() - start)
                    pairs = zip(flat(batches["ours"]), flat(batches["ref"]))
                    bad = [k for k, (x, y) in enumerate(pairs) if not torch.equal(x, y)]
                    assert not bad, f"{agent} {slicing}: the batches differ in fields {bad}"
                env_steps = {"ours": [], "ref": []}
                rngs = {"ours": np.random.default_rng(2), "ref": np.random.default_rng(2)}  # the same steps for both
                for _ in range(repeats):
                    for name, rb in (("ours", ours), ("ref", ref)):
                        start = time.perf_counter()
                        env_step(rb, rngs[name], rgb)
                        env_steps[name].append(time.perf_counter() - start)
                med = {k: 1000 * float(np.median(v)) for k, v in times.items()}
                step = {k: 1000 * float(np.median(v)) for k, v in env_steps.items()}
                rows.append(
                    f"| {agent} | {batch} | {slicing} | {med['ref']:.3f} | {med['ours']:.3f} | "
                    f"{med['ours'] / med['ref']:.2f} | {step['ref']:.3f} | {step['ours']:.3f} | "
                    f"{step['ours'] / step['ref']:.2f} |"
                )
                print(rows[-1], flush=True)
                del ours, ref
    command = "python bench/buffer_sample.py " + shlex.join(sys.argv[1:])
    lines = [
        "# The replay buffers on the device against the numpy buffers, host time on a CPU",
        "",
        f"This checkout ({here}) against {ref_commit}'s numpy buffers, in one run on one thread, first_obs masking; "
        f"td3_gpt and sac_gpt on HalfCheetah-v4's shapes (obs {OBS}, action {ACT}), {options.steps} stream steps in a "
        f"ring of {CAPACITY}, medians over {options.repeats} repeats; sac_gpt_rgb on PushCube-v1's with --include-state "
        f"(frames {'x'.join(map(str, FRAME))}, state {STATE}, action {RGB_ACT}), {options.steps // 5} steps in a ring "
        f"of {RGB_CAPACITY}, medians over {max(3, options.repeats // 10)} repeats. The two buffers alternate, repeat by "
        "repeat. Every sample of the device buffer equalled the numpy buffer's, field by field (the same seed draws "
        'the same steps). "env step" is one step\'s buffer work while acting: the acting window, add and observe.',
        "",
        f"| agent | batch | slicing | sample {ref_commit} (ms) | sample now (ms) | ratio | env step {ref_commit} (ms) "
        "| env step now (ms) | ratio |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        *provenance(command, 1),
    ]
    write_report(options.out, lines, command)


if __name__ == "__main__":
    main()
