"""Every agent prints the number of threads it chose (run_utils.cpu_threads, tested in tests/test_run_utils.py),
--compile runs end to end (PPO here; TD3 and SAC through bench/gpu_check.sh, the prepared GPU check, on its CPU path)."""

import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", MKL_NUM_THREADS="1", WANDB_MODE="offline")
ENV.pop("OMP_NUM_THREADS", None)


def run(argv, cwd, env=ENV, timeout=600):
    return subprocess.run([sys.executable, *argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("script", ["td3_gpt.py", "baselines/sac_mlp.py", "baselines/ppo_mlp.py"])
def test_agents_print_the_threads_they_chose(script, tmp_path):
    flags = ["--env-id", "Pendulum-v1", "--total-timesteps", "64", "--eval-episodes", "1", "--no-cuda"]
    if "ppo" in script:
        flags += ["--num-steps", "32", "--num-minibatches", "2"]
    else:
        flags += ["--learning-starts", "100", "--buffer-size", "1000"]
    proc = run([os.path.join(ROOT, script), *flags, "--threads", "1"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "torch threads: 1\n" in proc.stdout
    affinity = len(os.sched_getaffinity(0))
    proc = run([os.path.join(ROOT, script), *flags], tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    chosen = int(proc.stdout.split("torch threads: ")[1].split()[0])
    assert 1 <= chosen <= affinity and "--threads sets it" in proc.stdout


def test_ppo_compile_runs_end_to_end(tmp_path):
    flags = [
        "--env-id",
        "Pendulum-v1",
        "--total-timesteps",
        "64",
        "--num-steps",
        "32",
        "--num-minibatches",
        "2",
        "--update-epochs",
        "1",
        "--context-len",
        "3",
        "--d-model",
        "16",
        "--n-head",
        "2",
        "--d-ff",
        "16",
        "--head-hidden",
        "16",
        "--eval-episodes",
        "1",
        "--no-cuda",
        "--threads",
        "1",
        "--compile",
    ]
    proc = run([os.path.join(ROOT, "ppo_gpt.py"), *flags], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "eval at step 64" in proc.stdout


def test_gpu_check_script_runs_its_cpu_path(tmp_path):
    """bench/gpu_check.sh, the one GPU check, with tiny models on a CPU: every timed row has a rate, the PPO smoke run
    passes, the physx_cuda rows say why they were skipped, and the report says it is not a GPU result."""
    env = dict(ENV, OUT=str(tmp_path), STEPS="260", STARTS="200", TINY="1", ROW_LIMIT="900", PYTHON=sys.executable)
    proc = subprocess.run(
        ["bash", os.path.join(ROOT, "bench", "gpu_check.sh")], env=env, capture_output=True, text=True, timeout=3000
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    table = open(tmp_path / "gpu_check.md").read()
    assert table.startswith("# GPU check: CPU (no CUDA): not a GPU result"), table
    rows = [line.split(" | ") for line in table.splitlines() if line.startswith(("| calibration", "| paper size"))]
    assert [tuple(r[1:3]) for r in rows] == [
        ("bench/cleanrl_td3.py", "eager"),
        ("baselines/td3_mlp.py", "eager"),
        ("baselines/td3_mlp.py", "compile"),
        ("td3_gpt.py", "eager"),
        ("td3_gpt.py", "compile"),
        ("sac_gpt.py", "eager"),
        ("sac_gpt.py", "compile"),
    ], table
    assert all(r[-1] == "ok |" and float(r[3]) > 0 and float(r[4]) > 0 for r in rows), table
    assert "| ppo_gpt.py | --compile | ok |" in table
    assert table.count("| skipped: physx_cuda needs a CUDA device |") == 2, table
    assert "Command: `STEPS=260 STARTS=200 TINY=1 bash bench/gpu_check.sh`" in table
