"""ManiSkill3 state tasks in sac_gpt.py, sac_mlp.py and sac_lstm.py: the CPU Vulkan device set-up, ManiSkill3's
batched vector env against gymnasium's on the same simulator, bad flags, and short end-to-end runs on PushCube-v1
and PickCube-v1 that reach the update, logging, evaluation (success metrics), checkpoint and video code.

Everything that loads mani_skill runs in a subprocess: tests/test_sac_gpt.py checks that gymnasium ids never import
it. Where mani_skill is missing or SAPIEN finds no Vulkan device (scripts/install_maniskill.sh sets both up), those
tests skip and say why.
"""

import math
import os
import re
import subprocess
import sys
import time

import pytest
import torch

sys.dont_write_bytecode = True
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
import sac_gpt  # noqa: E402

SCRIPTS = {
    name: os.path.join(ROOT, path)
    for name, path in [("sac_gpt", "sac_gpt.py"), ("sac_mlp", "baselines/sac_mlp.py"), ("sac_lstm", "baselines/sac_lstm.py")]
}
RUN_TIMEOUT_S = 300
TINY = ["--d-model", "16", "--d-ff", "32", "--n-head", "2", "--head-hidden", "32", "--context-len", "4"]
ORIGINAL_VK_ICD = os.environ.get("VK_ICD_FILENAMES")
COMMON = ["--no-cuda", "--batch-size", "32", "--log-freq", "10", "--save-model", "--checkpoint-freq", "200"]


def run(argv, cwd, timeout=RUN_TIMEOUT_S):
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", WANDB_MODE="offline")
    start = time.time()
    proc = subprocess.run([sys.executable, *argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    proc.seconds = time.time() - start
    proc.describe = lambda: (
        f"exit {proc.returncode} after {proc.seconds:.1f}s\n--- stdout\n{proc.stdout[-3000:]}"
        f"\n--- stderr\n{proc.stderr[-3000:]}"
    )
    return proc


@pytest.fixture(scope="session")
def maniskill():
    """Skip unless mani_skill imports and SAPIEN finds a Vulkan device (probed in a subprocess, once)."""
    probe = run(["-c", "import sac_gpt; sac_gpt.check_env('PushCube-v1')"], ROOT, timeout=180)
    if probe.returncode != 0:
        last = (probe.stderr.strip().splitlines() or ["no output"])[-1]
        pytest.skip(f"ManiSkill3 unavailable here (run scripts/install_maniskill.sh): {last}")


def scalars(run_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = [f for f in os.listdir(run_dir) if f.startswith("events.out.tfevents")]
    assert len(files) == 1, files
    acc = EventAccumulator(os.path.join(run_dir, files[0]), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def only_run_dir(cwd):
    dirs = os.listdir(os.path.join(cwd, "runs"))
    assert len(dirs) == 1, dirs
    return os.path.join(cwd, "runs", dirs[0])


# ----------------------------------------------------------------------------------------- the Vulkan device


@pytest.fixture
def failing_mani_skill(tmp_path, monkeypatch):
    """A `mani_skill` first on sys.path that fails to import, so setup_maniskill stops right after its set-up."""
    package = tmp_path / "sentinel" / "mani_skill"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("raise ImportError('no mani_skill here')\n")
    monkeypatch.syspath_prepend(str(package.parent))
    assert "mani_skill" not in sys.modules
    monkeypatch.setenv("VK_ICD_FILENAMES", "")  # recorded, so that what setup_maniskill sets is undone afterwards
    monkeypatch.delenv("VK_ICD_FILENAMES")
    monkeypatch.setattr(sac_gpt, "NVIDIA_DRIVER", str(tmp_path / "no-nvidia-driver"))  # a CPU machine, wherever this runs


def test_the_venvs_lavapipe_device_is_set_before_mani_skill_loads(tmp_path, monkeypatch, failing_mani_skill):
    icd = tmp_path / "lvp_icd.json"
    icd.write_text("{}")
    monkeypatch.setattr(sac_gpt, "LAVAPIPE_ICD", str(icd))
    with pytest.raises(ValueError, match="install_maniskill.sh"):
        sac_gpt.setup_maniskill("PickCube-v1")
    assert os.environ["VK_ICD_FILENAMES"] == str(icd)


def test_a_vulkan_device_chosen_by_the_user_is_kept(tmp_path, monkeypatch, failing_mani_skill):
    icd = tmp_path / "lvp_icd.json"
    icd.write_text("{}")
    monkeypatch.setattr(sac_gpt, "LAVAPIPE_ICD", str(icd))
    monkeypatch.setenv("VK_ICD_FILENAMES", "/usr/share/vulkan/icd.d/nvidia_icd.json")
    with pytest.raises(ValueError):
        sac_gpt.setup_maniskill("PickCube-v1")
    assert os.environ["VK_ICD_FILENAMES"] == "/usr/share/vulkan/icd.d/nvidia_icd.json"
    monkeypatch.delenv("VK_ICD_FILENAMES")
    monkeypatch.setattr(sac_gpt, "LAVAPIPE_ICD", str(tmp_path / "missing.json"))  # nothing installed: left unset
    with pytest.raises(ValueError):
        sac_gpt.setup_maniskill("PickCube-v1")
    assert "VK_ICD_FILENAMES" not in os.environ


def test_where_an_nvidia_driver_is_loaded_the_cpu_device_is_not_chosen(tmp_path, monkeypatch, failing_mani_skill):
    icd = tmp_path / "lvp_icd.json"
    icd.write_text("{}")
    driver = tmp_path / "version"
    driver.write_text("NVRM version: NVIDIA UNIX x86_64 Kernel Module\n")
    monkeypatch.setattr(sac_gpt, "LAVAPIPE_ICD", str(icd))
    monkeypatch.setattr(sac_gpt, "NVIDIA_DRIVER", str(driver))  # a venv built on a CPU machine, run on a GPU node
    with pytest.raises(ValueError):
        sac_gpt.setup_maniskill("PickCube-v1")
    assert "VK_ICD_FILENAMES" not in os.environ


def test_the_vulkan_device_tests_leave_the_environment_as_it_was():
    assert os.environ.get("VK_ICD_FILENAMES") == ORIGINAL_VK_ICD


def test_the_icd_path_is_the_one_the_install_script_writes():
    assert sac_gpt.LAVAPIPE_ICD == os.path.join(sys.prefix, "share", "vulkan", "icd.d", "lvp_icd.json")
    script = open(os.path.join(ROOT, "scripts", "install_maniskill.sh")).read()
    assert 'ICD="$(cd "$VENV" && pwd)/share/vulkan/icd.d/lvp_icd.json"' in script
    assert "-r requirements-maniskill.txt" in script
    pins = open(os.path.join(ROOT, "requirements-maniskill.txt")).read().split()
    assert "mani-skill==3.0.1" in pins and "torch==2.13.0" in pins  # torch pinned in the same install


# ----------------------------------------------------------------------------------------------- the env layer

BATCHED_VS_SYNC = """
import numpy as np, sac_gpt
sac_gpt.setup_maniskill("PushCube-v1")
assert sac_gpt.is_maniskill("PushCube-v1")
batched = sac_gpt.ManiSkillBatchedEnvs("PushCube-v1", 1, 0, "physx_cpu")
sync = sac_gpt.make_envs(sac_gpt.Args(env_id="PushCube-v1"), 1, 0, False, "x")
assert type(sync).__name__ == "SyncVectorEnv"
assert batched.single_observation_space == sync.single_observation_space
assert batched.single_action_space == sync.single_action_space and batched.num_envs == 1
a, _ = batched.reset(seed=5)
b, _ = sync.reset(seed=5)
assert a.dtype == np.float32 and a.shape == (1, 35) and np.array_equal(a, b)
rng = np.random.default_rng(0)
for t in range(1, 53):
    action = rng.uniform(-1, 1, (1, 8)).astype(np.float32)
    (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) = batched.step(action), sync.step(action)
    assert ra.shape == ta.shape == ua.shape == (1,) and not ta[0] and not tb[0]  # terminations ignored
    assert ua[0] == ub[0] == (t == 50), t  # 50-step episodes end by truncation
    assert np.array_equal(ia["success"], ib["success"]) and ia["_success"].all()
    if t <= 49:  # the same episode on the same simulator
        assert np.allclose(oa, ob, atol=1e-6) and np.allclose(ra, rb, atol=1e-6), t
    if t == 50:  # the ended episode's last observation and info come aside, as in gymnasium's SyncVectorEnv
        assert np.allclose(ia["final_obs"], np.stack(ib["final_obs"]), atol=1e-6)
        assert ia["_final_obs"].tolist() == [True] and ia["final_info"]["_episode"].tolist() == [True]
        assert np.allclose(ia["final_info"]["episode"]["r"], ib["final_info"]["episode"]["r"], atol=1e-4)
        assert ia["final_info"]["episode"]["l"].tolist() == ib["final_info"]["episode"]["l"].tolist() == [50]
        assert ia["final_info"]["success"].tolist() == ib["final_info"]["success"].tolist()
        assert ia["final_info"]["_success"].tolist() == [True]
        assert not np.allclose(oa, ia["final_obs"])  # and the returned observation starts a new episode
    else:
        assert "final_info" not in ia and "final_obs" not in ia
batched.close(); sync.close()
print("ok")
"""


def test_maniskills_batched_env_matches_gymnasiums_vector_env(maniskill):
    res = run(["-c", BATCHED_VS_SYNC], ROOT)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.describe()


@pytest.mark.parametrize("name", list(SCRIPTS))
def test_maniskill_only_flags_are_refused_on_gymnasium_ids(name, tmp_path):
    for flags in (["--control-mode", "pd_ee_delta_pos"], ["--sim-backend", "physx_cuda"]):
        res = run([SCRIPTS[name], "--env-id", "Pendulum-v1", *flags], tmp_path)
        assert res.returncode != 0
        assert re.search(
            r"error: --sim-backend and --control-mode are ManiSkill3 options; Pendulum-v1 is a gymnasium id", res.stderr
        ), res.describe()
        assert "Traceback" not in res.stderr
    assert not os.path.exists(tmp_path / "runs")


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message of a machine without CUDA")
def test_the_gpu_simulator_without_cuda_is_a_clear_error(maniskill, tmp_path):
    res = run([SCRIPTS["sac_gpt"], "--env-id", "PushCube-v1", "--sim-backend", "physx_cuda"], tmp_path)
    assert res.returncode != 0 and "Traceback" not in res.stderr, res.describe()
    assert "error: --sim-backend physx_cuda needs a CUDA GPU" in res.stderr, res.describe()


def test_an_unknown_control_mode_is_a_one_line_error(maniskill, tmp_path):
    res = run([SCRIPTS["sac_gpt"], "--env-id", "PushCube-v1", "--control-mode", "pd_nonsense"], tmp_path)
    assert res.returncode != 0 and "Traceback" not in res.stderr, res.describe()
    assert re.search(r"sac_gpt.py: error: cannot make env 'PushCube-v1' \(.*pd_nonsense", res.stderr), res.describe()


# ------------------------------------------------------------------------------------------ end-to-end runs


@pytest.fixture(scope="module")
def pushcube(tmp_path_factory, maniskill):
    """push(name): a 300-step PushCube-v1 run of that script (2 envs, 2 eval envs), made once per module."""
    cache = {}

    def get(name):
        if name not in cache:
            cwd = tmp_path_factory.mktemp(name)
            flags = TINY if name == "sac_gpt" else (["--lstm-hidden", "16"] + TINY[-2:] if name == "sac_lstm" else [])
            argv = [
                SCRIPTS[name],
                "--env-id",
                "PushCube-v1",
                "--total-timesteps",
                "300",
                "--num-envs",
                "2",
                "--learning-starts",
                "100",
                "--eval-freq",
                "150",
                "--eval-episodes",
                "2",
                "--num-eval-envs",
                "2",
                *COMMON,
                *flags,
            ]
            cache[name] = (run(argv, cwd), cwd)
        return cache[name]

    return get


@pytest.mark.parametrize("name", list(SCRIPTS))
def test_pushcube_state_run_reaches_update_eval_with_success_and_checkpoint(pushcube, name):
    res, cwd = pushcube(name)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    assert "step 300/300" in res.stdout
    run_dir = only_run_dir(cwd)
    assert os.path.basename(run_dir).startswith(f"PushCube-v1__{name}__1__")
    logged = scalars(run_dir)
    for tag in ("eval/episodic_return", "eval/episodic_length", "eval/success_once", "eval/success_at_end"):
        assert [s for s, _ in logged[tag]] == [150, 300], (tag, logged.get(tag))
    assert all(v == 50 for _, v in logged["eval/episodic_length"])  # fixed-length episodes: terminations ignored
    for tag in ("eval/success_once", "eval/success_at_end"):
        assert all(v in (0.0, 0.5, 1.0) for _, v in logged[tag]), logged[tag]  # 2 episodes each
    # both envs end an episode at steps 100, 200 and 300 (50 env steps x 2 envs)
    assert [s for s, _ in logged["charts/episodic_return"]] == [100, 100, 200, 200, 300, 300]
    assert all(v > 0 for _, v in logged["charts/episodic_return"])  # normalized dense rewards lie in [0, 1]
    # utd 0.5 with 2 envs: one update per vector-env step from step 102 on, logged every 10 updates
    steps = [s for s, _ in logged["losses/qf1_loss"]]
    assert steps == list(range(120, 301, 20)), steps
    assert all(math.isfinite(v) and v > 0 for _, v in logged["losses/qf1_loss"])
    model = torch.load(os.path.join(run_dir, f"{name}.cleanrl_model"), map_location="cpu", weights_only=True)
    checkpoint = torch.load(os.path.join(run_dir, "checkpoint.pt"), map_location="cpu", weights_only=True)
    assert (model["global_step"], checkpoint["global_step"]) == (300, 200)
    assert model["args"]["env_id"] == "PushCube-v1" and model["args"]["num_eval_envs"] == 2
    assert model["q_optimizer"]["state"][0]["step"] == 100


def test_eval_checkpoint_reports_success_on_this_machines_simulator(pushcube, tmp_path):
    res, cwd = pushcube("sac_gpt")
    assert res.returncode == 0, res.describe()
    model = torch.load(os.path.join(only_run_dir(cwd), "sac_gpt.cleanrl_model"), map_location="cpu", weights_only=True)
    model["args"]["sim_backend"] = "physx_cuda"  # as if trained on a GPU: evaluation runs where the command runs
    torch.save(model, tmp_path / "gpu_trained.pt")
    ev = run(
        [
            SCRIPTS["sac_gpt"],
            "--eval-checkpoint",
            str(tmp_path / "gpu_trained.pt"),
            "--eval-episodes",
            "3",
            "--num-eval-envs",
            "3",
            "--no-cuda",
        ],
        tmp_path,
    )
    assert ev.returncode == 0, ev.describe()
    assert re.search(r"over 3 episodes \(length 50\.0\).*eval/success_once [\d.]+, eval/success_at_end [\d.]+", ev.stdout), (
        ev.describe()
    )
    assert not os.path.exists(tmp_path / "runs")


def test_pickcube_with_an_end_effector_controller_and_video(maniskill, tmp_path):
    argv = [
        SCRIPTS["sac_gpt"],
        "--env-id",
        "PickCube-v1",
        "--control-mode",
        "pd_ee_delta_pos",
        "--total-timesteps",
        "100",
        "--learning-starts",
        "60",
        "--utd",
        "1",
        "--eval-freq",
        "0",
        "--eval-episodes",
        "1",
        "--capture-video",
        *COMMON,
        *TINY,
    ]
    res = run(argv, tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    run_dir = only_run_dir(tmp_path)
    model = torch.load(os.path.join(run_dir, "sac_gpt.cleanrl_model"), map_location="cpu", weights_only=True)
    assert model["args"]["control_mode"] == "pd_ee_delta_pos"
    # pd_ee_delta_pos moves the end effector in x, y, z plus the gripper: 4 action dims (the default joint control has 8)
    assert model["agent"]["actor.fc_mean.weight"].shape[0] == 4
    logged = scalars(run_dir)
    assert [s for s, _ in logged["eval/success_once"]] == [100]
    videos = os.listdir(os.path.join(tmp_path, "videos", os.path.basename(run_dir)))
    assert any(v.endswith(".mp4") for v in videos), videos  # training env 0's first episodes


@pytest.mark.parametrize(
    "script", ["sac_gpt.py", "baselines/sac_mlp.py", "baselines/sac_lstm.py", "sac_gpt_rgb.py", "baselines/sac_cnn.py"]
)
def test_a_physx_cuda_run_reads_its_spaces_from_a_gpu_simulator_never_a_cpu_one(script, monkeypatch):
    # SAPIEN cannot move PhysX to the GPU once the process used it on the CPU, so check_env, which runs before the
    # envs are made, must not make a physx_cpu env for a physx_cuda run. Both simulators are stood in for by recorders
    # (no GPU here); physx_cpu runs still read a gymnasium env.
    import importlib.util

    import gymnasium as gym
    import numpy as np

    spec = importlib.util.spec_from_file_location("agent_" + os.path.basename(script)[:-3], os.path.join(ROOT, script))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rgb = "rgb" in script or "cnn" in script
    obs = (
        gym.spaces.Dict({"rgb": gym.spaces.Box(0, 255, (8, 8, 3), np.uint8), "state": gym.spaces.Box(-1, 1, (5,))})
        if rgb
        else gym.spaces.Box(-1, 1, (5,))
    )
    made = []

    class Env:
        def __init__(self, kind, *args):
            made.append((kind, args))
            self.observation_space = self.single_observation_space = obs
            self.action_space = self.single_action_space = gym.spaces.Box(-1, 1, (2,))

        def close(self):
            pass

    monkeypatch.setattr(module, "ManiSkillBatchedEnvs", lambda *args: Env("batched", *args))
    monkeypatch.setattr(module, "gym_make", lambda *args, **kwargs: Env("gym_make", *args))
    if not rgb:
        monkeypatch.setattr(module, "is_maniskill", lambda env_id: True)
    extra = (8, True) if rgb else ()
    dims = module.check_env("PushCube-v1", None, *extra, "physx_cuda")
    assert [kind for kind, _ in made] == ["batched"] and made[0][1][1:4] == (1, 0, "physx_cuda")  # one GPU env, no CPU one
    assert dims == (((8, 8, 3), 5, 2) if rgb else (5, 2))
    made.clear()
    assert module.check_env("PushCube-v1", None, *extra, "physx_cpu") == dims and [k for k, _ in made] == ["gym_make"]
