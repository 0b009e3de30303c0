"""bench/denormal.py times td3_gpt.py's update with denormal flushing off and on, from a real checkpoint, and counts
the denormal values of one update: on a checkpoint whose critic layer was made to output denormals it must find them."""

import os
import re
import subprocess
import sys

import pytest
import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", WANDB_MODE="offline")


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A td3_gpt.py checkpoint with its replay buffer, from a short Pendulum-v1 run."""
    work = tmp_path_factory.mktemp("run")
    flags = ["--env-id", "Pendulum-v1", "--total-timesteps", "400", "--learning-starts", "200", "--buffer-size", "500"]
    flags += ["--checkpoint-freq", "300", "--save-model", "--save-buffer", "--eval-freq", "0", "--no-cuda"]
    proc = subprocess.run(
        [sys.executable, os.path.join(ROOT, "td3_gpt.py"), *flags], cwd=work, env=ENV, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    (run,) = os.listdir(work / "runs")
    return work / "runs" / run / "checkpoint.pt"


def bench(checkpoint, out):
    argv = [sys.executable, os.path.join(ROOT, "bench", "denormal.py"), str(checkpoint), "--iters", "2", "--rounds", "1"]
    proc = subprocess.run([*argv, "--out", str(out)], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (row,) = [line for line in out.read_text().splitlines() if line.startswith("| Pendulum-v1__td3_gpt__1__")]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "300" and cells[2] == "separate" and re.fullmatch(r"\d+\.\d+x", cells[5])
    assert "command: `python bench/denormal.py " in out.read_text()
    shares = dict(zip(("attention", "outputs", "output_grads", "param_grads"), (float(c.rstrip("%")) for c in cells[6:10])))
    return shares, float(cells[10])


def test_counts_the_denormals_of_an_update(checkpoint, tmp_path):
    shares, max_score = bench(checkpoint, tmp_path / "d.md")
    assert set(shares.values()) == {0.0}  # a young run: no value near 1e-38...
    assert 0.0 < max_score < 20.0  # ...and attention scores far from saturating the softmax
    state = torch.load(checkpoint, weights_only=True)
    w = state["agent"]["qf1.fc1.weight"]
    state["agent"]["qf1.fc1.weight"] = torch.full_like(w, 1e-39) * torch.sign(w)  # fc1's products underflow...
    state["agent"]["qf1.fc1.bias"] = torch.full_like(state["agent"]["qf1.fc1.bias"], 1e-39)  # ...and it outputs ~1e-39
    tiny = tmp_path / checkpoint.parent.name / "checkpoint.pt"  # the run folder's name is the table's run
    tiny.parent.mkdir()
    torch.save(state, tiny)
    shares, _ = bench(tiny, tmp_path / "tiny.md")
    assert shares["outputs"] > 0.0 and shares["attention"] == 0.0  # the critic head's, not the backbone's
    state = torch.load(checkpoint, weights_only=True)
    for name in [n for n in state["agent"] if n.startswith("critic_backbone.") and ".attn.query." in n]:
        state["agent"][name] = state["agent"][name] * 300.0  # scores 300x: a saturated softmax, as a collapsed backbone's
    torch.save(state, tiny)
    shares, max_score = bench(tiny, tmp_path / "saturated.md")
    assert shares["attention"] > 0.0 and max_score > 100.0
