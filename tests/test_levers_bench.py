"""bench/levers.py times variants of the update against the agents' code: the variants must compute the same thing."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "bench"))
import levers  # noqa: E402


@pytest.fixture(scope="module")
def mlp_buffer():
    rb = levers.td3_mlp.SequenceReplayBuffer(
        1000, 1, levers.OBS, levers.ACT, context_len=1, slicing="cross_episode", masking="none", device="cpu"
    )
    rng = np.random.default_rng(0)
    rb.observe(rng.normal(size=(1, levers.OBS)))
    for t in range(300):
        end = np.array([(t + 1) % 100 == 0])
        rb.add(
            rng.uniform(-1, 1, (1, levers.ACT)), rng.normal(size=1), np.zeros(1, bool), end, rng.normal(size=(1, levers.OBS))
        )
        rb.observe(rng.normal(size=(1, levers.OBS)))
    return rb


def test_twin_q_network_gives_qf1_and_qf2(mlp_buffer):
    args = levers.td3_mlp.Args()
    levers.check_twin(args, mlp_buffer)
    agent = levers.td3_mlp.ActorCritic(levers.FakeVecEnv, args)
    twin = levers.TwinQ(agent.qf1, agent.qf2)
    h, a = torch.randn(8, 1, levers.OBS), torch.rand(8, 1, levers.ACT)
    assert torch.allclose(twin(h, a, heads=1)[0], agent.qf1(h, a), atol=1e-6)
    with torch.no_grad():
        twin.weights[1][1] += 0.1  # qf2's second layer only
    q = twin(h, a)
    assert torch.allclose(q[0], agent.qf1(h, a), atol=1e-6) and not torch.allclose(q[1], agent.qf2(h, a), atol=1e-3)


def test_twin_q_update_is_td3_mlps_update(mlp_buffer):
    """Same seed, same batch, 6 updates (3 actor and target steps): the twin-Q variant ends at td3_mlp.py's parameters."""
    args = levers.td3_mlp.Args()
    ref, twin = levers.TD3Update(levers.td3_mlp, args, mlp_buffer), levers.TwinQUpdate(args, mlp_buffer)
    twin.batch = ref.batch
    for net in (ref, twin):
        torch.manual_seed(1)  # the target-policy noise
        for i in range(6):
            net(i)
    for model, tw in ((ref.agent, twin.agent), (ref.target, twin.target)):
        for head, qf in enumerate((model.qf1, model.qf2)):
            for k, layer in enumerate([*qf.fcs, qf.fc_q]):
                assert torch.allclose(tw.twin.weights[k][head], layer.weight.T, atol=1e-5)
                assert torch.allclose(tw.twin.biases[k][head, 0], layer.bias, atol=1e-5)
        for p, q in zip(model.actor.parameters(), tw.actor.parameters()):
            assert torch.allclose(p, q, atol=1e-5)
    torch.manual_seed(0)  # the initialisation both started from: the updates did move them
    start = levers.td3_mlp.ActorCritic(levers.FakeVecEnv, args)
    assert torch.allclose(start.qf1.fc_q.weight, levers.TD3Update(levers.td3_mlp, args, mlp_buffer).agent.qf1.fc_q.weight)
    assert not torch.allclose(start.qf1.fc_q.weight, ref.agent.qf1.fc_q.weight)
    assert not torch.allclose(start.actor.fc_mu.weight, ref.agent.actor.fc_mu.weight)


@pytest.mark.parametrize("n_keys", [10, 19])
def test_attention_variants_agree_and_step(n_keys):
    variants = levers.attention_variants(n_keys)  # raises if a variant's output differs from SDPA's
    assert len(variants) == 3
    for step in variants.values():
        step(0)


def test_one_command_writes_the_report(tmp_path):
    out = tmp_path / "levers"
    cmd = [sys.executable, os.path.join(ROOT, "bench", "levers.py"), "--studies", "twin_q", "attention_10"]
    cmd += ["--reps", "1", "--iters", "2", "--profile-steps", "2", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert done.returncode == 0, done.stderr
    report = (tmp_path / "levers.md").read_text()
    assert "| td3_mlp.py with one stacked twin-Q network |" in report and "--compile on a CPU" not in report
    assert "python bench/levers.py --reps 1 --iters 2 --studies twin_q attention_10 --profile-steps 2" in report
    assert "## Profile: td3_gpt.py" in report and "aten::addmm" in report
    assert (tmp_path / "levers.json").exists()
