"""Tests of baselines/odt.py, the Online Decision Transformer baseline: hindsight return-to-go relabelling, segment
sampling at episode starts and ends (left padding and its mask), the trajectory replay's eviction order and
length-proportional sampling, the causality of the (R, o, a) token layout, the sign of the temperature step,
acting on the context that training builds, reading the ring buffer of a project checkpoint into trajectories
(ring wrap, several envs, episodes cut by the ring, episodes in progress), pretraining from a checkpoint that
baselines/td3_mlp.py wrote, end-to-end runs (subprocesses on Pendulum-v1 in temporary folders) with a resume and
an evaluation-only run, and one-line errors.
"""

import importlib.util
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace

sys.dont_write_bytecode = True  # the in-process imports below must not write __pycache__ into the repo

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PATHS = {name: os.path.join(ROOT, "baselines", f"{name}.py") for name in ("odt", "td3_mlp")}
RUN_TIMEOUT_S = 300
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def import_by_path(name):
    """baselines/ is not a package: a baseline is imported from its file (module level holds only definitions)."""
    spec = importlib.util.spec_from_file_location(name, PATHS[name])
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # tyro reads the Args docstrings through the module
    spec.loader.exec_module(module)
    return module


odt, td3_mlp = import_by_path("odt"), import_by_path("td3_mlp")


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def tiny_args(**kw):
    base = dict(
        env_id="Pendulum-v1", d_model=16, n_layer=2, n_head=2, dropout=0.0, context_len=6, eval_context_len=3, batch_size=8
    )
    base.update(kw)
    return odt.Args(**base)


def tiny_model(args, obs_dim=3, act_dim=1, low=-2.0, high=2.0, max_ep_len=200, seed=0):
    torch.manual_seed(seed)
    model = odt.DecisionTransformer(
        obs_dim, act_dim, np.full(act_dim, low, np.float32), np.full(act_dim, high, np.float32), max_ep_len, args
    )
    return model.eval()


def random_trajectory(T, obs_dim=3, act_dim=1, seed=0, timesteps=None):
    rng = np.random.default_rng(seed)
    return odt.make_trajectory(
        rng.normal(size=(T, obs_dim)), rng.uniform(-1.9, 1.9, size=(T, act_dim)), rng.normal(size=T), timesteps
    )


NO_NORM = dict(obs_mean=np.zeros(3, np.float32), obs_std=np.ones(3, np.float32))


# ------------------------------------------------------------------------- relabelling, segments, replay


def test_returns_to_go_are_relabelled_in_hindsight():
    traj = odt.make_trajectory(np.zeros((4, 3)), np.zeros((4, 1)), [1.0, 2.0, 3.0, -1.0])
    assert traj.rtg.tolist() == [5.0, 4.0, 2.0, -1.0]  # R_n = r_n + ... + r_{T-1}
    assert traj.timesteps.tolist() == [0, 1, 2, 3]
    # a segment of it carries the relabelled values divided by the scale, at the steps it holds
    rtg, _, _, timesteps, mask = odt.segment(traj, 1, 3, 3, rtg_scale=1000.0, max_ep_len=200, **NO_NORM)
    assert rtg.tolist() == pytest.approx([0.004, 0.002, -0.001]) and timesteps.tolist() == [1, 2, 3]
    assert mask.tolist() == [1, 1, 1]


def test_segments_at_episode_start_and_end_are_left_padded_and_masked():
    traj = random_trajectory(4, seed=1)
    K = 6
    # from the first step: the whole (short) episode, padding in front of it
    rtg, obs, actions, timesteps, mask = odt.segment(traj, 0, K, K, rtg_scale=1.0, max_ep_len=200, **NO_NORM)
    assert mask.tolist() == [0, 0, 1, 1, 1, 1]
    assert np.array_equal(obs[2:], traj.obs) and np.array_equal(actions[2:], traj.actions)
    assert np.array_equal(rtg[2:], traj.rtg) and timesteps.tolist() == [0, 0, 0, 1, 2, 3]
    assert not obs[:2].any() and not actions[:2].any() and not rtg[:2].any()
    # from the last step: one real step at the last position
    rtg, obs, actions, timesteps, mask = odt.segment(traj, 3, K, K, rtg_scale=1.0, max_ep_len=200, **NO_NORM)
    assert mask.tolist() == [0, 0, 0, 0, 0, 1] and timesteps[-1] == 3 and rtg[-1] == traj.rewards[-1]
    assert not obs[:-1].any()
    # sampling: starts are uniform over the trajectory's steps, every segment is padding then real steps
    replay = odt.TrajectoryReplay(10, seed=0)
    replay.add(traj)
    seg = replay.sample(400, K, rtg_scale=1.0, max_ep_len=200, device="cpu", **NO_NORM)
    real = seg.mask.numpy().astype(int)
    assert all(np.array_equal(row, np.sort(row)) for row in real)  # 0...0 1...1
    firsts = [int(seg.timesteps[b][real[b].argmax()]) for b in range(len(real))]
    assert set(firsts) == {0, 1, 2, 3}  # the episode's first and last steps both start segments
    for b in range(len(real)):  # each real part is the trajectory from its first step to the end
        n = real[b].sum()
        assert n == 4 - firsts[b]
        assert np.allclose(seg.obs[b, K - n :].numpy(), traj.obs[firsts[b] :])
    # the episode limit caps the timestep index
    long = random_trajectory(3, timesteps=[198, 199, 200])
    assert odt.segment(long, 0, 3, 3, rtg_scale=1.0, max_ep_len=200, **NO_NORM)[3].tolist() == [198, 199, 199]


def test_replay_keeps_the_most_recent_trajectories_and_samples_by_length():
    replay = odt.TrajectoryReplay(3, seed=0)
    trajs = [random_trajectory(k + 1, seed=k) for k in range(5)]
    for traj in trajs:
        replay.add(traj)
    assert [len(tr.rewards) for tr in replay.trajectories] == [3, 4, 5]  # the two oldest were evicted, oldest first
    # offline data: the highest-return ones, lowest first, so the online phase evicts the weakest first
    offline = [odt.make_trajectory(np.zeros((2, 3)), np.zeros((2, 1)), [r, 0.0]) for r in (5.0, -1.0, 9.0, 2.0)]
    replay = odt.TrajectoryReplay(3, seed=0)
    replay.add_offline(offline)
    assert [tr.rewards[0] for tr in replay.trajectories] == [2.0, 5.0, 9.0]
    replay.add(random_trajectory(7))
    assert [tr.rewards[0] for tr in replay.trajectories[:2]] == [5.0, 9.0] and len(replay) == 3
    # a trajectory is drawn with probability proportional to its length
    replay = odt.TrajectoryReplay(5, seed=0)
    replay.add(odt.make_trajectory(np.zeros((1, 3)), np.zeros((1, 1)), [1.0]))
    replay.add(odt.make_trajectory(np.zeros((9, 3)), np.zeros((9, 1)), np.full(9, 2.0)))
    seg = replay.sample(4000, 2, rtg_scale=1.0, max_ep_len=200, device="cpu", **NO_NORM)
    from_short = (seg.rtg[:, -1] == 1.0).float().mean().item()
    assert from_short == pytest.approx(0.1, abs=0.02)
    # the state dict round-trips the trajectories, their order and the sampling stream
    other = odt.TrajectoryReplay(5, seed=1)
    other.load_state_dict(replay.state_dict())
    assert [len(tr.rewards) for tr in other.trajectories] == [1, 9]
    a = replay.sample(8, 2, rtg_scale=1.0, max_ep_len=200, device="cpu", **NO_NORM)
    b = other.sample(8, 2, rtg_scale=1.0, max_ep_len=200, device="cpu", **NO_NORM)
    assert torch.equal(a.rtg, b.rtg)


# ------------------------------------------------------------------------- the network


def segments_of(traj, starts, K, args):
    return odt.stack_segments(
        [
            odt.segment(
                traj,
                s,
                K,
                K,
                obs_mean=NO_NORM["obs_mean"],
                obs_std=NO_NORM["obs_std"],
                rtg_scale=args.rtg_scale,
                max_ep_len=200,
            )
            for s in starts
        ],
        "cpu",
    )


def test_no_token_sees_a_later_action_or_step():
    args = tiny_args()
    model = tiny_model(args)
    K = args.context_len
    seg = segments_of(random_trajectory(K, seed=2), [0], K, args)
    with torch.no_grad():
        mu, log_std = model(seg)
        for n in range(K):
            for field in ("actions", "obs", "rtg"):
                changed = seg._replace(**{field: getattr(seg, field).clone()})
                # the action of step n, or the observation / return-to-go of step n + 1, is changed
                k = n if field == "actions" else n + 1
                if k >= K:
                    continue
                getattr(changed, field)[:, k] += 3.0
                mu2, log_std2 = model(changed)
                assert torch.allclose(mu2[:, : n + 1], mu[:, : n + 1], atol=1e-6), (field, n)
                assert torch.allclose(log_std2[:, : n + 1], log_std[:, : n + 1], atol=1e-6), (field, n)
                assert (
                    not torch.allclose(mu2[:, k + (field == "actions") :], mu[:, k + (field == "actions") :])
                    or k + (field == "actions") >= K
                ), (field, n)  # later steps do see it
    # the observation token of step n sees a_{n-1}, and R_n and o_n themselves
    changed = seg._replace(actions=seg.actions.clone())
    changed.actions[:, 0] += 3.0
    assert not torch.allclose(model(changed)[0][:, 1], mu[:, 1])
    # padding is invisible to the real steps
    padded = segments_of(random_trajectory(3, seed=3), [0], K, args)
    noisy = padded._replace(
        obs=padded.obs.clone(), actions=padded.actions.clone(), rtg=padded.rtg.clone(), timesteps=padded.timesteps.clone()
    )
    noisy.obs[:, : K - 3] = 5.0
    noisy.actions[:, : K - 3] = 1.0
    noisy.rtg[:, : K - 3] = 7.0
    noisy.timesteps[:, : K - 3] = 17
    with torch.no_grad():
        assert torch.allclose(model(noisy)[0][:, K - 3 :], model(padded)[0][:, K - 3 :], atol=1e-6)


def test_the_attention_mask_is_causal_and_hides_padding():
    mask = odt.DecisionTransformer.attention_mask(torch.tensor([[0.0, 1.0, 1.0]]))[0, 0]
    assert mask.shape == (9, 9)
    assert not mask[3:, :3].any()  # real tokens never see the padded step's three tokens
    assert mask[:3, :3].equal(torch.eye(3, dtype=torch.bool))  # padded tokens see only themselves
    assert mask[3:, 3:].equal(torch.ones(6, 6, dtype=torch.bool).tril())
    # the token layout: R_n (3n), o_n (3n + 1), a_n (3n + 2); o_n sees R_n and a_{n-1}, not a_n
    full = odt.DecisionTransformer.attention_mask(torch.ones(1, 2))[0, 0]
    assert full[4, 3] and full[4, 2] and not full[4, 5]


def test_temperature_step_sign():
    args = tiny_args(temperature_lr=0.01)
    for entropy, direction in ((5.0, -1), (-5.0, +1)):  # target entropy -act_dim = -1
        model = tiny_model(args)
        _, _, temperature_optimizer = odt.make_optimizers(model, args)
        before = model.temperature().item()
        loss = odt.temperature_step(model, temperature_optimizer, torch.tensor(entropy))
        after = model.temperature().item()
        assert math.copysign(1, after - before) == direction, (entropy, before, after)
        assert loss.item() == pytest.approx(before * (entropy + 1.0))
    assert model.target_entropy == -1.0 and before == pytest.approx(0.1)  # the reference's init temperature


def test_update_trains_the_policy_toward_the_replayed_actions():
    args = tiny_args(learning_rate=1e-2, warmup_steps=1, batch_size=16)
    model = tiny_model(args).train()
    optimizer, scheduler, temperature_optimizer = odt.make_optimizers(model, args)
    replay = odt.TrajectoryReplay(10, seed=0)
    for k in range(3):
        replay.add(random_trajectory(20, seed=k))
    sample = lambda: replay.sample(16, args.context_len, rtg_scale=1000.0, max_ep_len=200, device="cpu", **NO_NORM)  # noqa: E731
    first = [
        odt.update(model, optimizer, scheduler, temperature_optimizer, sample(), args)["losses/nll"].item() for _ in range(3)
    ]
    for _ in range(60):
        out = odt.update(model, optimizer, scheduler, temperature_optimizer, sample(), args)
    assert out["losses/nll"].item() < np.mean(first)
    assert set(out) >= {"losses/loss", "losses/entropy", "losses/temperature", "grad_norm/actor"}
    assert all(math.isfinite(v.item()) for v in out.values())


def test_log_likelihood_is_the_squashed_gaussians():
    args = tiny_args()
    model = tiny_model(args, act_dim=2, low=-1.0, high=1.0)
    mu, log_std = torch.tensor([[[0.3, -0.2]]]), torch.tensor([[[-0.5, 0.1]]])
    a = torch.tensor([[[0.5, -0.9]]])
    base = torch.distributions.Normal(mu, log_std.exp())
    squashed = torch.distributions.TransformedDistribution(base, [torch.distributions.TanhTransform()])
    assert model.log_prob(mu, log_std, a).item() == pytest.approx(squashed.log_prob(a).sum().item(), rel=1e-5)
    action, logp = model.sample(mu, log_std)
    assert logp.item() == pytest.approx(squashed.log_prob(action).sum().item(), rel=1e-4, abs=1e-4)


# ------------------------------------------------------------------------- acting


def test_acting_builds_its_context_like_training():
    args = tiny_args(eval_context_len=3)
    model = tiny_model(args)
    stats = odt.Stats(np.array([0.1, -0.2, 0.3], np.float32), np.array([0.9, 1.1, 2.0], np.float32))
    env = gym.make("Pendulum-v1", max_episode_steps=12)
    target = -50.0
    traj = odt.run_episode(model, env, target, True, args, stats, 200, "cpu", seed=3)
    env.close()
    assert len(traj.rewards) == 12 and traj.rtg[0] == pytest.approx(traj.rewards.sum(), rel=1e-5)
    # the same episode as a training trajectory whose returns-to-go are the running targets the policy saw
    achieved = np.concatenate([[0.0], np.cumsum(traj.rewards.astype(np.float64))[:-1]])
    seen = traj._replace(rtg=(target - achieved).astype(np.float32))
    K, c, T = args.context_len, args.eval_context_len, len(seen.rewards)
    for n in range(T):
        start = max(0, n - c + 1)  # acting sees the last c steps
        m = n - start + 1
        acting = odt.acting_segment(seen.obs[: n + 1], seen.actions[:n], seen.rewards[:n], target, 1, args, stats, 200)
        training = odt.segment(seen, start, K, K, stats.obs_mean, stats.obs_std, args.rtg_scale, 200)
        pos = K - min(K, T - start) + (n - start)  # where step n sits in the (left-padded) training segment
        for name, a, b in zip(odt.Segments._fields, acting, training):
            real_a, real_b = a[K - m :], b[pos - m + 1 : pos + 1]
            assert not np.any(a[: K - m]), (name, n)  # padding in front
            if name == "actions":  # the pending action slot is zero while acting (step n's action is not taken yet)
                assert not real_a[-1].any()
                real_a, real_b = real_a[:-1], real_b[:-1]
            assert np.allclose(real_a, real_b), (name, n)
        # the action taken is the one training predicts at step n of the segment that starts at `start`
        with torch.no_grad():
            mu, _ = model(odt.stack_segments([training], "cpu"))
        expected = torch.tanh(mu[0, pos]) * model.action_scale + model.action_bias
        assert np.allclose(traj.actions[n], expected.numpy(), atol=1e-5), n


# ------------------------------------------------------------------------- reading checkpoints' buffers


def feed_stream(rb, steps, seed):
    """A random stream with random episode ends into a td3_mlp SequenceReplayBuffer; returns, per env, the finished
    and the unfinished episodes as lists of (obs, action, reward, episode step) rows."""
    rng = np.random.default_rng(seed)
    E = rb.num_envs
    episodes = [[[]] for _ in range(E)]
    obs = rng.normal(size=(E, 3))
    rb.observe(obs)
    for _ in range(steps):
        action, reward = rng.uniform(-2, 2, size=(E, 1)), rng.normal(size=E)
        end = rng.random(E) < 0.08
        term = end & (rng.random(E) < 0.5)
        rb.add(action, reward, term, end & ~term, rng.normal(size=(E, 3)))
        for e in range(E):
            episodes[e][-1].append((obs[e].copy(), action[e].copy(), reward[e], len(episodes[e][-1])))
            if end[e]:
                episodes[e].append([])
        obs = rng.normal(size=(E, 3))
        rb.observe(obs)
    return episodes


def test_buffer_trajectories_read_the_ring_of_every_env():
    for steps, capacity, seed in ((60, 400, 0), (300, 2 * 70, 1), (517, 2 * 133, 2)):
        rb = td3_mlp.SequenceReplayBuffer(
            capacity, 2, 3, 1, context_len=1, slicing="cross_episode", masking="none", device="cpu"
        )
        episodes = feed_stream(rb, steps, seed)
        oldest = rb.oldest()
        expected = []
        for e in range(2):
            first_step = 0
            for ep in episodes[e][:-1]:  # finished episodes; the last list is the one in progress
                kept = [row for k, row in enumerate(ep) if first_step + k >= oldest]
                if kept:
                    expected.append(kept)
                first_step += len(ep)
        state = {k: v for k, v in rb.state_dict().items()}
        trajs, dropped = odt.buffer_trajectories(state)
        assert len(trajs) == len(expected), (steps, capacity)
        assert dropped == sum(len(episodes[e][-1]) for e in range(2))
        cut = 0
        for traj, rows in zip(trajs, expected):
            assert np.allclose(traj.obs, np.stack([r[0] for r in rows]))
            assert np.allclose(traj.actions, np.stack([r[1] for r in rows]))
            assert np.allclose(traj.rewards, [r[2] for r in rows])
            assert traj.timesteps.tolist() == [r[3] for r in rows]
            assert np.allclose(traj.rtg, np.cumsum(traj.rewards[::-1])[::-1], atol=1e-5)
            cut += traj.timesteps[0] > 0
        if steps > capacity // 2:
            assert cut >= 1, "the ring should have cut some episode's start"


# ------------------------------------------------------------------------- runs


class Result:
    def __init__(self, proc, cwd, seconds):
        self.returncode, self.stdout, self.stderr, self.cwd, self.seconds = (
            proc.returncode,
            proc.stdout,
            proc.stderr,
            str(cwd),
            seconds,
        )

    def describe(self):
        return (
            f"exit {self.returncode} after {self.seconds:.1f}s\n--- stdout\n{self.stdout[-3000:]}\n--- "
            f"stderr\n{self.stderr[-3000:]}"
        )

    def run_dir(self, prefix=""):
        runs = os.path.join(self.cwd, "runs")
        dirs = sorted(d for d in os.listdir(runs) if d.startswith(prefix)) if os.path.isdir(runs) else []
        assert len(dirs) == 1, f"expected exactly one run folder, got {dirs}"
        return os.path.join(runs, dirs[0])


def run(script, argv, cwd):
    env = dict(
        os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", WANDB_MODE="offline", COLUMNS="200"
    )
    start = time.time()
    proc = subprocess.run(
        [sys.executable, PATHS[script], *argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S
    )
    return Result(proc, cwd, time.time() - start)


def scalars(run_dir):
    """{tag: [(step, value), ...]} of a run's event files (all of them, oldest first)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(run_dir, size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def load(path):
    return torch.load(path, map_location="cpu", weights_only=True)


TINY = [
    "--env-id",
    "Pendulum-v1",
    "--d-model",
    "16",
    "--n-layer",
    "1",
    "--n-head",
    "2",
    "--batch-size",
    "8",
    "--context-len",
    "6",
    "--eval-context-len",
    "3",
    "--updates-per-rollout",
    "4",
    "--eval-episodes",
    "1",
    "--no-cuda",
]


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    """A td3_mlp.py run that saved its replay buffer: 2 envs x 650 steps into a ring of 450 steps per env, so the
    ring cut the first stored episode and the episode at the head is unfinished (no updates: learning starts later)."""
    cwd = tmp_path_factory.mktemp("td3_mlp_source")
    res = run(
        "td3_mlp",
        [
            "--env-id",
            "Pendulum-v1",
            "--total-timesteps",
            "1300",
            "--num-envs",
            "2",
            "--buffer-size",
            "900",
            "--learning-starts",
            "5000",
            "--eval-freq",
            "0",
            "--eval-episodes",
            "1",
            "--save-model",
            "--save-buffer",
            "--no-cuda",
            "--exp-name",
            "src",
        ],
        cwd,
    )
    assert res.returncode == 0, res.describe()
    return res


def test_pretrain_trajectories_from_a_td3_mlp_checkpoint(source):
    run_dir = source.run_dir()
    trajs, dropped = odt.load_pretrain_trajectories(os.path.join(run_dir, "src.cleanrl_model"), "Pendulum-v1", 3, 1)
    # per env: steps 201..649 stored; episode 1 (200..399) lost its first step to the ring, episode 2 (400..599)
    # is whole, episode 3 (600..649) is still running
    assert dropped == 2 * 50
    assert sorted((int(tr.timesteps[0]), len(tr.rewards)) for tr in trajs) == [(0, 200), (0, 200), (1, 199), (1, 199)]
    logged = sorted(v for _, v in scalars(run_dir)["charts/episodic_return"])
    whole = sorted(float(tr.rewards.sum()) for tr in trajs if tr.timesteps[0] == 0)
    assert all(any(abs(w - v) < 1e-2 for v in logged) for w in whole), (whole, logged)  # the returns td3_mlp logged
    with pytest.raises(ValueError, match="HalfCheetah-v4"):
        odt.load_pretrain_trajectories(os.path.join(run_dir, "src.cleanrl_model"), "HalfCheetah-v4", 17, 6)


def test_pretrained_run_reaches_pretraining_eval_and_checkpoint(source, tmp_path):
    model = os.path.join(source.run_dir(), "src.cleanrl_model")
    res = run(
        "odt",
        [
            *TINY,
            "--pretrain-buffer",
            model,
            "--pretrain-updates",
            "6",
            "--total-timesteps",
            "400",
            "--save-model",
            "--save-buffer",
            "--pretrain-checkpoint-freq",
            "4",
        ],
        tmp_path,
    )
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    assert (
        "pretraining data" in res.stdout
        and "4 trajectories, 798 steps (100 steps of unfinished episodes left out)" in res.stdout
    )
    assert "pretraining update 6/6" in res.stdout
    run_dir = res.run_dir()
    logged = scalars(run_dir)
    assert "pretrain/nll" not in logged  # pretraining is logged by update, in its own log
    assert [s for s, _ in scalars(os.path.join(run_dir, "pretrain"))["pretrain/nll"]] == [6]
    assert [s for s, _ in logged["eval/episodic_return"]] == [0, 400]  # after pretraining, then at the end
    assert [s for s, _ in logged["losses/nll"]] == [200, 400]
    final = load(os.path.join(run_dir, "odt.cleanrl_model"))
    assert final["pretrain_step"] == 6 and final["global_step"] == 400 and final["iteration"] == 2
    assert final["buffer"]["lengths"].tolist() == [199, 199, 200, 200, 200, 200]  # offline (by return) + 2 rollouts
    # a run killed during pretraining resumes it from its checkpoint (written at update 4), re-reading the data
    periodic = load(os.path.join(run_dir, "checkpoint.pt"))
    assert (periodic["pretrain_step"], periodic["global_step"]) == (4, 0)
    time.sleep(1.0)
    again = run("odt", ["--resume", os.path.join("runs", os.path.basename(run_dir), "checkpoint.pt")], tmp_path)
    assert again.returncode == 0 and "Traceback" not in again.stderr, again.describe()
    assert "at step 0 (pretraining update 4, replay restored)" in again.stdout and "pretraining update 6/6" in again.stdout
    resumed = load(os.path.join(run_dir, "odt.cleanrl_model"))
    assert (resumed["pretrain_step"], resumed["global_step"]) == (6, 400)
    assert resumed["scheduler"]["last_epoch"] == 6 + 2 * 4  # pretraining and online updates, none twice


def test_sigterm_during_pretraining_checkpoints_the_update_it_ends(source, tmp_path):
    """SIGTERM in pretraining: the update in progress ends and is checkpointed, wherever --pretrain-checkpoint-freq
    would put the next checkpoint, and the run exits 143 naming it (the online loop's stop: test_robustness.py)."""
    model = os.path.join(source.run_dir(), "src.cleanrl_model")
    flags = [*TINY, "--pretrain-buffer", model, "--pretrain-updates", "100000", "--pretrain-checkpoint-freq", "150"]
    flags += ["--total-timesteps", "400", "--save-model", "--save-buffer"]
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", WANDB_MODE="offline")
    proc = subprocess.Popen(
        [sys.executable, PATHS["odt"], *flags],
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + RUN_TIMEOUT_S
        while not list(tmp_path.glob("runs/*/checkpoint.pt")):  # pretraining runs (its first checkpoint, update 150)
            assert proc.poll() is None and time.time() < deadline, "the run ended or stalled before its first checkpoint"
            time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err[-3000:]
    (run_dir,) = (tmp_path / "runs").iterdir()
    match = re.fullmatch(
        rf"odt\.py: stopped by SIGTERM at pretraining update (\d+): continue with --resume runs/{run_dir.name}/checkpoint\.pt",
        err.strip().splitlines()[-1],
    )
    assert match, err[-3000:]
    saved = load(run_dir / "checkpoint.pt")
    assert saved["pretrain_step"] == int(match.group(1)) >= 150 and saved["global_step"] == 0
    logged = [s for s, _ in scalars(str(run_dir / "pretrain"))["pretrain/nll"]]  # every 100 updates
    assert logged and max(logged) <= saved["pretrain_step"]  # the log ends at the checkpointed update


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("odt_e2e")
    return run(
        "odt",
        [
            *TINY,
            "--total-timesteps",
            "1000",
            "--prefill-episodes",
            "2",
            "--eval-freq",
            "400",
            "--save-model",
            "--save-buffer",
            "--checkpoint-freq",
            "600",
        ],
        cwd,
    )


def test_end_to_end_run(e2e):
    res = e2e
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    assert re.search(r"step 1000/1000 \| SPS \d+ \| ETA [\d.]+ min", res.stdout), res.describe()
    assert "started online from 2 random-policy episodes (400 env steps), not ODT's published setting" in res.stdout
    run_dir = res.run_dir()
    assert os.path.basename(run_dir).startswith("Pendulum-v1__odt__1__")
    logged = scalars(run_dir)
    assert [s for s, _ in logged["charts/episodic_return"]] == [200, 400, 600, 800, 1000]
    assert [s for s, _ in logged["eval/episodic_return"]] == [800, 1000]  # past 800 (a multiple of 400), at the end
    assert [s for s, _ in logged["eval/episodic_length"]] == [800, 1000]
    assert "eval/early_reward_00" in logged
    for tag in (
        "losses/loss",
        "losses/nll",
        "losses/entropy",
        "losses/temperature",
        "losses/temperature_loss",
        "grad_norm/actor",
        "charts/SPS",
        "charts/update_time",
        "charts/learning_rate",
    ):
        assert [s for s, _ in logged[tag]] == [600, 800, 1000], tag
        assert all(math.isfinite(v) for _, v in logged[tag]), tag
    assert logged["charts/learning_rate"][0][1] == pytest.approx(
        1e-4 * 5 / 10000
    )  # warm-up: (k + 1) / 10000 after k = 4 updates
    assert all(-3300 < v <= 0 for _, v in logged["eval/episodic_return"] + logged["charts/episodic_return"])
    # checkpoints: loadable as --resume loads them (weights_only=True, run_utils' check of odt.py's script name, format
    # and arguments), the network rebuilt strictly from the saved arguments
    model, checkpoint = (
        odt.run_utils.load_checkpoint(os.path.join(run_dir, name), odt.SCRIPT, odt.CHECKPOINT_FORMAT, odt.Args)
        for name in ("odt.cleanrl_model", "checkpoint.pt")
    )
    assert model["script"] == checkpoint["script"] == "odt.py"
    assert f"model saved to runs/{os.path.basename(run_dir)}/odt.cleanrl_model" in res.stdout
    assert (model["global_step"], checkpoint["global_step"]) == (1000, 600)
    args = odt.Args(**model["args"])
    net = odt.DecisionTransformer(3, 1, np.full(1, -2.0, np.float32), np.full(1, 2.0, np.float32), 200, args)
    net.load_state_dict(model["agent"])
    assert model["buffer"]["lengths"].tolist() == [200] * 5 and checkpoint["buffer"]["lengths"].tolist() == [200] * 3
    assert {"optimizer", "scheduler", "temperature_optimizer", "obs_mean", "obs_std"} <= set(model)


def test_resume_continues_the_run(e2e, tmp_path):
    assert e2e.returncode == 0, e2e.describe()
    shutil.copytree(os.path.join(e2e.cwd, "runs"), tmp_path / "runs")
    run_dir = os.path.join(tmp_path, "runs", os.path.basename(e2e.run_dir()))
    time.sleep(1.0)  # a new event file name
    res = run("odt", ["--resume", os.path.join("runs", os.path.basename(run_dir), "checkpoint.pt")], tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    assert re.search(r"resumed \S+ at step 600 \(pretraining update 0, replay restored\)", res.stdout), res.describe()
    assert res.run_dir() == run_dir
    model = load(os.path.join(run_dir, "odt.cleanrl_model"))
    assert model["global_step"] == 1000 and model["buffer"]["lengths"].tolist() == [200] * 5
    files = sorted(f for f in os.listdir(run_dir) if f.startswith("events"))
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(os.path.join(run_dir, files[-1]), size_guidance={"scalars": 0})
    acc.Reload()
    assert [e.step for e in acc.Scalars("losses/nll")] == [800, 1000]  # only the steps after the checkpoint
    assert model["scheduler"]["last_epoch"] == 12  # 4 updates x 3 online rollouts: the warm-up went on


def test_eval_checkpoint_mode(e2e, tmp_path):
    assert e2e.returncode == 0, e2e.describe()
    model = os.path.join(e2e.run_dir(), "odt.cleanrl_model")
    res = run("odt", ["--eval-checkpoint", model, "--eval-episodes", "1", "--no-cuda"], tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    lines = [line for line in res.stdout.splitlines() if "eval/episodic_return" in line]
    assert len(lines) == 1 and "over 1 episodes" in lines[0] and "length 200.0" in lines[0], res.describe()
    value = float(re.search(r"eval/episodic_return (-?[\d.]+)", lines[0]).group(1))
    assert value == pytest.approx(scalars(e2e.run_dir())["eval/episodic_return"][-1][1], abs=0.02)
    assert not os.path.exists(tmp_path / "runs")


# ------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "changes, names",
    [
        ({"n_head": 3}, ["--n-head", "--d-model"]),
        ({"eval_context_len": 30}, ["--eval-context-len"]),
        ({"replay_size": 0}, ["--replay-size"]),
        ({"prefill_episodes": 0}, ["--prefill-episodes", "--pretrain-buffer"]),
        ({"dropout": 1.0}, ["--dropout"]),
        ({"env_id": "Humanoid-v4"}, ["--eval-rtg", "--online-rtg"]),
        ({"env_id": "NoSuchEnv-v0"}, ["unknown env id"]),
        ({"pretrain_buffer": "missing.pt"}, ["--pretrain-buffer"]),
    ],
    ids=["heads", "eval_context", "replay", "prefill", "dropout", "no_targets", "env", "pretrain_path"],
)
def test_check_args_names_the_flag(changes, names):
    with pytest.raises(ValueError) as error:
        odt.check_args(replace(odt.Args(env_id="Pendulum-v1"), **changes))
    assert all(name in str(error.value) for name in names) and "\n" not in str(error.value)


def test_return_targets_are_the_odt_papers():
    for env_id, targets in (
        ("Hopper-v4", (3600, 7200)),
        ("HalfCheetah-v4", (6000, 12000)),
        ("Walker2d-v5", (5000, 10000)),
        ("Ant-v4", (6000, 12000)),
        ("HalfCheetah-P-v4", (6000, 12000)),
        ("Pendulum-v1", (0, 0)),
    ):
        assert odt.rtg_targets(odt.Args(env_id=env_id)) == targets
    assert odt.rtg_targets(odt.Args(env_id="Hopper-v4", eval_rtg=1.0)) == (1.0, 7200)
    assert odt.rtg_targets(odt.Args(env_id="Humanoid-v4")) == (None, None)


def test_bad_flags_and_a_pretrain_file_without_a_buffer_give_one_line_errors(tmp_path):
    res = run("odt", ["--env-id", "Pendulum-v1", "--n-head", "3", "--d-model", "16"], tmp_path)
    assert res.returncode != 0 and res.stderr.strip().splitlines() == [
        "odt.py: error: --n-head 3 does not divide --d-model 16: pick heads that divide the width"
    ], res.describe()
    # a real td3_mlp checkpoint written without --save-buffer
    src = run(
        "td3_mlp",
        [
            "--env-id",
            "Pendulum-v1",
            "--total-timesteps",
            "200",
            "--learning-starts",
            "1000",
            "--eval-freq",
            "0",
            "--eval-episodes",
            "1",
            "--save-model",
            "--no-cuda",
        ],
        tmp_path,
    )
    assert src.returncode == 0, src.describe()
    model = os.path.join(src.run_dir(), "td3_mlp.cleanrl_model")
    res = run("odt", [*TINY, "--pretrain-buffer", model], tmp_path)
    assert res.returncode != 0 and len(res.stderr.strip().splitlines()) == 1, res.describe()
    assert res.stderr.startswith(
        f"odt.py: error: --pretrain-buffer {model} holds no replay buffer: write it with --save-model --save-buffer"
    ), res.describe()
    # not a checkpoint at all
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    res = run("odt", [*TINY, "--pretrain-buffer", "junk.pt"], tmp_path)
    assert res.returncode != 0 and res.stderr.strip().splitlines() == [
        "odt.py: error: --pretrain-buffer junk.pt: not a readable checkpoint (UnpicklingError)"
    ], res.describe()
    assert sorted(os.listdir(tmp_path / "runs")) == [os.path.basename(src.run_dir())]  # the failed runs wrote nothing


def test_a_nan_stops_the_run_in_one_line_and_foreign_files_are_refused(tmp_path):
    """The project's run guards in ODT: a huge learning rate ends the run at its first log with exit status 1 and
    one line, writing no checkpoint from non-finite weights; a file that is not ODT's checkpoint fails in one line."""
    res = run(
        "odt",
        [
            *TINY,
            "--total-timesteps",
            "1000",
            "--prefill-episodes",
            "2",
            "--eval-freq",
            "0",
            "--save-model",
            "--learning-rate",
            "1e9",
            "--warmup-steps",
            "1",
        ],
        tmp_path,
    )
    assert res.returncode == 1, res.stdout[-2000:]
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("odt.py: error: step 600: non-finite losses/") and "stopped without writing" in line, line
    assert not list(tmp_path.glob("runs/*/checkpoint.pt")) and not list(tmp_path.glob("runs/*/*.cleanrl_model"))
    (tmp_path / "junk.pt").write_text("junk")
    torch.save({"script": "td3_gpt.py", "format": 1, "args": {}}, tmp_path / "td3.pt")
    for name, words in (("junk.pt", "is not a readable checkpoint"), ("td3.pt", "was written by td3_gpt.py, not odt.py")):
        res = run("odt", ["--eval-checkpoint", str(tmp_path / name)], tmp_path)
        (line,) = res.stderr.strip().splitlines()
        assert res.returncode != 0 and words in line and "Traceback" not in res.stderr, line
