"""Tests of the results toolkit (python -m results): reading logs, grouping over seeds, numbers, figures, t-SNE.

Two sources of logs: event files with known values written here by torch's SummaryWriter (so every
number of the table is known in advance), and a real sweep of tiny td3_gpt.py runs made by benchmark.sh,
whose expected numbers are computed independently, straight from the event files' records. Everything
is written under tmp_path; the toolkit runs as `python -m results` from outside the repository.
"""

import glob
import json
import math
import os
import statistics
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch.utils.tensorboard import SummaryWriter

sys.dont_write_bytecode = True  # the in-process imports below must not write __pycache__ into the repository

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from results import critic, figures, logs, tsne  # noqa: E402

ENV = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", PYTHONPATH=REPO)
TD3_GPT = os.path.join(REPO, "td3_gpt.py")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TINY = [
    "--total-timesteps",
    "200",
    "--learning-starts",
    "100",
    "--batch-size",
    "16",
    "--buffer-size",
    "1000",
    "--eval-freq",
    "100",
    "--eval-episodes",
    "1",
    "--d-model",
    "16",
    "--n-head",
    "2",
    "--d-ff",
    "32",
    "--head-hidden",
    "32",
    "--context-len",
    "4",
    "--log-freq",
    "10",
    "--no-cuda",
    "--save-model",
]

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def toolkit(*args, cwd, check=True):
    out = subprocess.run(
        [sys.executable, "-m", "results", *args], cwd=cwd, env=ENV, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0 or not check, out.stdout + out.stderr
    return out


def assert_png(path):
    with open(path, "rb") as f:
        head = f.read(8)
    assert head == PNG_SIGNATURE, path
    assert os.path.getsize(path) > 1000, path


# ---- logs with known values ---------------------------------------------------------------------------

EVAL = {  # (exp_name, seed) -> eval/episodic_return at steps 100, 200, 300
    ("agent_a", 1): [-300.0, -120.0, -150.0],
    ("agent_a", 2): [-250.0, -200.0, -100.0],
    ("agent_a", 3): [-280.0, -90.0, -110.0],
    ("agent_b", 1): [-500.0, -400.0, -450.0],
    ("agent_b", 5): [-480.0, -420.0, -300.0],
}
SUCCESS = {("agent_b", 1): [0.0, 0.5, 0.25], ("agent_b", 5): [0.0, 0.0, 1.0]}
SHARING = {"agent_a": "frozen", "agent_b": "shared"}


def write_run(root, env, exp, seed, eval_returns, success=None):
    run = os.path.join(root, f"{env}__{exp}__{seed}__{1700000000 + seed}")
    writer = SummaryWriter(run)
    args = {"exp_name": exp, "seed": seed, "env_id": env, "sharing": SHARING[exp], "context_len": 4, "cuda": False}
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n%s" % "\n".join(f"|{k}|{v}|" for k, v in args.items()))
    for i, value in enumerate(eval_returns):
        step = 100 * (i + 1)
        writer.add_scalar("eval/episodic_return", value, step)
        if success is not None:
            writer.add_scalar("eval/success_once", success[i], step)
        for k in range(3):  # RQ3: early rewards; only the last evaluation's count
            writer.add_scalar(f"eval/early_reward_{k:02d}", (-10.0 * (k + 1) if i < 2 else seed + k), step)
    for step in range(10 + seed, 300, 37):  # training episodes end at steps that differ between seeds
        writer.add_scalar("charts/episodic_return", -step + seed, step)
    for step in range(10, 310, 10):
        writer.add_scalar("grad_norm/actor_backbone", (1.0 if SHARING[exp] == "frozen" else 1.1 ** (step / 10)) * seed, step)
        writer.add_scalar("grad_norm/critic", 2.0 * seed, step)
    writer.close()
    return run


@pytest.fixture(scope="module")
def known(tmp_path_factory):
    root = tmp_path_factory.mktemp("known")
    runs = root / "runs"
    for (exp, seed), returns in EVAL.items():
        write_run(str(runs), "Toy-v1", exp, seed, returns, SUCCESS.get((exp, seed)))
    write_run(str(runs), "Other-v1", "agent_a", 1, [1.0, 2.0, 3.0])
    return root


def expected(values):
    mean = statistics.mean(values)
    se = statistics.stdev(values) / math.sqrt(len(values)) if len(values) > 1 else 0.0
    return mean, se


def test_load_and_group_known_runs(known):
    runs, notes = logs.load_runs([str(known / "runs")])
    assert notes == [] and len(runs) == 6
    groups = logs.group_runs(runs)
    assert list(groups) == [("Other-v1", "agent_a"), ("Toy-v1", "agent_a"), ("Toy-v1", "agent_b")]
    assert [r.seed for r in groups[("Toy-v1", "agent_a")]] == [1, 2, 3]
    run = groups[("Toy-v1", "agent_b")][1]
    assert run.args["sharing"] == "shared" and run.seed == 5 and run.env == "Toy-v1"
    steps, values = run.scalars["eval/episodic_return"]
    assert steps.tolist() == [100, 200, 300] and values.tolist() == EVAL[("agent_b", 5)]
    # by named arguments, and by every argument that differs (here: the agent and sharing)
    assert list(logs.group_runs(runs, "sharing")) == [
        ("Other-v1", "sharing=frozen"),
        ("Toy-v1", "sharing=frozen"),
        ("Toy-v1", "sharing=shared"),
    ]
    assert ("Toy-v1", "agent=agent_b,sharing=shared") in logs.group_runs(runs, "args")
    assert [r.env for r in logs.load_runs([str(known / "runs")], envs=["Other-v1"])[0]] == ["Other-v1"]


def test_aggregate_mean_and_standard_error():
    a, b = (np.array([0, 10, 20]), np.array([1.0, 2.0, 3.0])), (np.array([0, 10, 20]), np.array([3.0, 2.0, 7.0]))
    steps, mean, se, n = logs.aggregate([a, b])
    assert steps.tolist() == [0, 10, 20] and mean.tolist() == [2.0, 2.0, 5.0] and n == 2
    assert np.allclose(se, [statistics.stdev([1, 3]) / math.sqrt(2), 0.0, statistics.stdev([3, 7]) / math.sqrt(2)])
    # different steps: interpolated on the range both runs cover
    c = (np.array([5, 15, 30]), np.array([0.0, 10.0, 25.0]))
    steps, mean, se, n = logs.aggregate([a, c])
    assert steps[0] == 5 and steps[-1] == 20
    assert np.allclose(mean, (np.interp(steps, *a) + np.interp(steps, *c)) / 2)
    assert logs.aggregate([(np.array([0, 1]), np.ones(2)), (np.array([5, 6]), np.ones(2))]) is None
    assert logs.smooth(np.array([1.0, 3.0, 5.0, 7.0]), 2).tolist() == [1.0, 2.0, 4.0, 6.0]


def test_a_run_named_without_grid_labels_is_labelled_by_its_own_values_of_them():
    # study 2: td3_gpt (sharing separate) beside benchmark.sh's td3_gpt+sharing=shared; a run with labels of its own
    # (slicing=within_episode beside slicing=cross_episode+masking=zeros) keeps them, and another agent is left alone
    runs = [
        logs.Run("a", "E-v1", "td3_gpt", 1, {"sharing": "separate"}),
        logs.Run("b", "E-v1", "td3_gpt+sharing=shared", 1, {"sharing": "shared"}),
        logs.Run("c", "E-v1", "td3_mlp", 1, {}),
        logs.Run("d", "E-v1", "x+slicing=within_episode", 1, {"slicing": "within_episode", "masking": "zeros"}),
        logs.Run("e", "E-v1", "x+slicing=cross_episode+masking=zeros", 1, {"slicing": "cross_episode", "masking": "zeros"}),
        # study 11a: td3_gpt with no --model-size (None in its hyperparameters text) beside td3_gpt+model_size=51k
        logs.Run("f", "F-v1", "td3_gpt", 1, {"model_size": "None"}),
        logs.Run("g", "F-v1", "td3_gpt+model_size=51k", 1, {"model_size": "51k"}),
    ]
    assert sorted(label for _, label in logs.group_runs(runs)) == [
        "td3_gpt",
        "td3_gpt+model_size=51k",
        "td3_gpt+sharing=separate",
        "td3_gpt+sharing=shared",
        "td3_mlp",
        "x+slicing=cross_episode+masking=zeros",
        "x+slicing=within_episode",
    ]


def test_best_counts_only_the_evaluations_after_learning_starts():
    # evaluations at 5k and 10k score the untrained policy of a run with --learning-starts 10000: its best is -10.0
    # (at 15k), not -3.0; a run whose hyperparameters do not name it counts every evaluation
    from results import table

    steps = np.array([5000, 10000, 15000, 20000])
    runs = [
        logs.Run(
            "a",
            "Toy-v1",
            "x",
            1,
            {"learning_starts": "10000"},
            {table.RETURN_TAG: (steps, np.array([-3.0, -4.0, -10.0, -20.0]))},
        ),
        logs.Run(
            "b",
            "Toy-v1",
            "x",
            2,
            {"learning_starts": "10000"},
            {table.RETURN_TAG: (steps, np.array([-5.0, -2.0, -6.0, -8.0]))},
        ),
        logs.Run("c", "Toy-v1", "y", 1, {}, {table.RETURN_TAG: (steps, np.array([-3.0, -4.0, -10.0, -20.0]))}),
    ]
    rows = {r["group"]: r[table.RETURN_TAG] for r in table.summarize({("Toy-v1", "x"): runs[:2], ("Toy-v1", "y"): runs[2:]})}
    assert rows["x"]["best"] == -8.0 and rows["x"]["final"] == -14.0  # bests -10 and -6; finals -20 and -8
    assert rows["y"]["best"] == -3.0


def test_report_on_known_logs(known):
    out = known / "report"
    printed = toolkit("report", "runs", "--out", str(out), cwd=known).stdout
    rows = {(r["env"], r["group"]): r for r in json.loads((out / "table.json").read_text())}
    for exp, seeds in (("agent_a", [1, 2, 3]), ("agent_b", [1, 5])):
        row = rows[("Toy-v1", exp)]
        assert row["seeds"] == seeds and row["n"] == len(seeds)
        got = row["eval/episodic_return"]
        final, final_se = expected([EVAL[(exp, s)][-1] for s in seeds])
        best, best_se = expected([max(EVAL[(exp, s)]) for s in seeds])
        assert got["final"] == pytest.approx(final) and got["final_se"] == pytest.approx(final_se)
        assert got["best"] == pytest.approx(best) and got["best_se"] == pytest.approx(best_se)
        assert got["steps"] == 300
        assert (
            f"| Toy-v1 | {exp} | {len(seeds)} ({','.join(map(str, seeds))}) | 300 | {final:.2f} ± {final_se:.2f} | "
            f"{best:.2f} ± {best_se:.2f} |" in printed
        )
    success = rows[("Toy-v1", "agent_b")]["eval/success_once"]
    assert success["final"] == pytest.approx(0.625) and success["final_se"] == pytest.approx(0.375)
    assert success["best"] == pytest.approx(0.75) and success["best_se"] == pytest.approx(0.25)
    assert "eval/success_once" not in rows[("Toy-v1", "agent_a")]
    assert rows[("Other-v1", "agent_a")]["eval/episodic_return"]["final_se"] == 0.0  # one seed
    md = (out / "table.md").read_text()
    assert "final eval/success_once" in md and md.count("\n| ") == 4  # the header and three groups
    for name in (
        "curves_eval_episodic_return",
        "curves_charts_episodic_return",
        "curves_eval_success_once",
        "grad_norms",
        "early_rewards",
    ):
        assert_png(out / f"{name}.png")


def test_report_reads_every_run_up_to_max_step(known):
    """--max-step reads the runs as if they had stopped there: evaluations 100 and 200 of 100, 200, 300."""
    out = known / "report_200"
    toolkit("report", "runs", "--out", str(out), "--max-step", "200", cwd=known)
    rows = {(r["env"], r["group"]): r for r in json.loads((out / "table.json").read_text())}
    got = rows[("Toy-v1", "agent_a")]["eval/episodic_return"]
    final, _ = expected([EVAL[("agent_a", s)][1] for s in (1, 2, 3)])
    best, _ = expected([max(EVAL[("agent_a", s)][:2]) for s in (1, 2, 3)])
    assert got["steps"] == 200 and got["final"] == pytest.approx(final) and got["best"] == pytest.approx(best)
    runs, _ = logs.load_runs([str(known / "runs")], max_step=200)
    assert all(r.scalars[tag][0].max() <= 200 for r in runs for tag in r.scalars)
    assert max(s.max() for r in logs.load_runs([str(known / "runs")])[0] for s, _ in r.scalars.values()) == 300


def test_early_rewards_come_from_the_last_evaluation(known):
    runs, _ = logs.load_runs([str(known / "runs")], envs=["Toy-v1"])
    ks, values = figures.early_rewards([r for r in runs if r.exp_name == "agent_a"])
    assert ks == [0, 1, 2]
    assert values.tolist() == [[s + k for k in range(3)] for s in (1, 2, 3)]


def test_figure_commands(known, tmp_path):
    toolkit(
        "curves",
        str(known / "runs"),
        "--tag",
        "charts/episodic_return",
        "--smooth",
        "3",
        "--out",
        str(tmp_path / "c.png"),
        cwd=tmp_path,
    )
    toolkit("gradnorm", str(known / "runs"), "--group-by", "sharing", "--out", str(tmp_path / "g.png"), cwd=tmp_path)
    toolkit("early", str(known / "runs"), "--env", "Toy-v1", "--out", str(tmp_path / "e.png"), cwd=tmp_path)
    toolkit("table", str(known / "runs"), "--out", str(tmp_path / "t.md"), cwd=tmp_path)
    for name in ("c.png", "g.png", "e.png"):
        assert_png(tmp_path / name)
    assert "| Toy-v1 | agent_b |" in (tmp_path / "t.md").read_text()
    assert json.loads((tmp_path / "t.json").read_text())


def test_works_without_wandb(known, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # any `import wandb` now fails
    from results.__main__ import main

    main(["report", str(known / "runs"), "--out", str(tmp_path / "r")])
    assert (tmp_path / "r" / "table.md").exists()


# ---- a real sweep of tiny td3_gpt.py runs -------------------------------------------------------------


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    out = subprocess.run(
        [
            "bash",
            os.path.join(REPO, "benchmark.sh"),
            "--env-ids",
            "Pendulum-v1",
            "--seeds",
            "1",
            "2",
            "--workers",
            "2",
            "--grid",
            "sharing=separate,frozen",
            "--sweep-dir",
            "sweep",
            "--",
            sys.executable,
            TD3_GPT,
            *TINY,
        ],
        cwd=root,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    return root


def event_values(run_dir, tag):
    """(step, value) records of a tag, read straight from the event file (not through the toolkit's reader)."""
    from tensorboard.backend.event_processing.event_file_loader import LegacyEventFileLoader

    (path,) = glob.glob(os.path.join(run_dir, "events.out.tfevents.*"))
    return [(e.step, v.simple_value) for e in LegacyEventFileLoader(path).Load() for v in e.summary.value if v.tag == tag]


def test_report_on_a_real_sweep(sweep):
    printed = toolkit("report", "sweep", cwd=sweep).stdout
    out = sweep / "sweep" / "report"  # the default: PATH/report
    rows = json.loads((out / "table.json").read_text())
    assert [(r["env"], r["group"], r["seeds"]) for r in rows] == [
        ("Pendulum-v1", "td3_gpt+sharing=frozen", [1, 2]),
        ("Pendulum-v1", "td3_gpt+sharing=separate", [1, 2]),
    ]
    for row in rows:
        assert len(row["runs"]) == 2
        evals = [event_values(run, "eval/episodic_return") for run in row["runs"]]
        assert all([step for step, _ in e] == [100, 200] for e in evals)
        final, final_se = expected([e[-1][1] for e in evals])
        # best counts the evaluations after --learning-starts 100 only: the one at step 100 scores the untrained policy
        best, best_se = expected([max(v for step, v in e if step > 100) for e in evals])
        got = row["eval/episodic_return"]
        assert got["final"] == pytest.approx(final, rel=1e-6) and got["final_se"] == pytest.approx(final_se, rel=1e-6)
        assert got["best"] == pytest.approx(best, rel=1e-6) and got["best_se"] == pytest.approx(best_se, rel=1e-6)
        assert f"| {final:.2f} ± {final_se:.2f} | {best:.2f} ± {best_se:.2f} |" in printed
    for name in ("curves_eval_episodic_return", "curves_charts_episodic_return", "grad_norms", "early_rewards"):
        assert_png(out / f"{name}.png")
    assert not (out / "curves_eval_success_once.png").exists()  # td3_gpt on Pendulum logs no success rate


def test_grad_norm_groups_by_sharing(sweep):
    runs, _ = logs.load_runs([str(sweep / "sweep")])
    groups = logs.group_runs(runs, "sharing")
    assert list(groups) == [("Pendulum-v1", "sharing=frozen"), ("Pendulum-v1", "sharing=separate")]
    for run in groups[("Pendulum-v1", "sharing=frozen")]:  # frozen: no critic gradient reaches the backbone
        assert np.all(run.scalars["grad_norm/critic_backbone"][1] == 0.0)
    for run in groups[("Pendulum-v1", "sharing=separate")]:
        assert np.all(run.scalars["grad_norm/critic_backbone"][1] > 0.0)


def test_tsne_from_checkpoints(sweep):
    run_dirs = sorted(glob.glob(str(sweep / "runs" / "Pendulum-v1__td3_gpt+sharing=*__1__*")))
    assert len(run_dirs) == 2
    printed = toolkit("tsne", *run_dirs, "--episodes", "1", "--out", "tsne.png", cwd=sweep).stdout
    assert_png(sweep / "tsne.png")
    assert printed.count("200 steps of 1 episodes") == 2
    path, (info,) = tsne.plot_tsne([run_dirs[0]], str(sweep / "tsne_a.png"), agent=TD3_GPT, episodes=1, color="action")
    assert_png(path)
    assert info["steps"] == 200
    hidden, actions, info = tsne.collect(run_dirs[0], episodes=2)
    assert hidden.shape == (400, 16) and actions.shape == (400, 1)  # h_t is d_model wide; Pendulum has one action
    assert np.all(np.abs(actions) <= 2.0) and info["episodes"] == 2


def test_latent_structure_measures_on_made_up_points():
    # two tight blobs far apart, labelled by blob: every neighbour agrees, the silhouette is near 1, k-means on h
    # recovers the labels (AMI 1); the same points with labels drawn at random: agreement near chance, AMI near 0
    rng = np.random.default_rng(0)
    h = np.concatenate([rng.normal(0, 0.01, (100, 4)), rng.normal(5, 0.01, (100, 4))])
    labels = np.repeat([0, 1], 100)
    s = tsne.structure(h, labels, neighbours=5)
    assert s["knn_agreement"] == 1.0 and s["knn_chance"] == 0.5 and s["silhouette"] > 0.99 and s["ami"] == 1.0
    s = tsne.structure(h, rng.integers(0, 2, 200), neighbours=5)
    assert abs(s["knn_agreement"] - 0.5) < 0.1 and abs(s["ami"]) < 0.05 and abs(s["silhouette"]) < 0.05
    assert tsne.structure(h, labels, max_points=50)["points"] == 50
    assert list(tsne.action_clusters(np.array([[0.0], [0.0], [1.0], [1.0]]), clusters=6)) in ([0, 0, 1, 1], [1, 1, 0, 0])


def test_latent_from_a_checkpoint_with_its_untrained_contrast(sweep):
    run_dir = sorted(glob.glob(str(sweep / "runs" / "Pendulum-v1__td3_gpt+sharing=separate__1__*")))[0]
    printed = toolkit(
        "latent", run_dir, "--episodes", "1", "--clusters", "3", "--out", "latent.md", "--json", "latent.json", cwd=sweep
    ).stdout
    rows = [line.split(" | ") for line in (sweep / "latent.md").read_text().splitlines() if line.startswith("| `")]
    exact = json.loads((sweep / "latent.json").read_text())  # the same rows, unrounded
    assert [(r["view"], f"{r['knn_agreement']:.3f}", f"{r['ami']:.3f}") for r in exact] == [
        (r[1], r[6].split()[0], r[8].rstrip(" |")) for r in rows
    ]
    assert [(("untrained" in r[0]), r[1]) for r in rows] == [
        (False, "same contexts"),
        (True, "same contexts"),
        (False, "own episodes"),
        (True, "own episodes"),
    ]
    assert all(r[2] == "Pendulum-v1" and r[4] == "200 of 200" for r in rows) and "wrote latent.md" in printed
    # same contexts: the trained and the untrained backbone read one set of windows, scored against one set of labels
    # (the trained model's 3 action clusters), so the chance level is the same; their h differ
    assert rows[0][5] == rows[1][5] == "3" and rows[0][6].split()[1] == rows[1][6].split()[1]
    trained, untrained = tsne.collect(run_dir, episodes=1, keep_inputs=True), tsne.collect(run_dir, episodes=1, untrained=True)
    assert trained[0].shape == untrained[0].shape and not np.allclose(trained[0], untrained[0])
    assert np.array_equal(untrained[0], tsne.collect(run_dir, episodes=1, untrained=True)[0])  # fresh weights, seeded
    # replaying the recorded windows through the same weights gives the h the episodes produced: the windows are whole
    _, net, envs, _, _, _ = tsne.load_agent(run_dir, episodes=1)
    envs.close()
    inputs = trained[2]["inputs"]
    assert len(inputs) == 200 and np.allclose(tsne.backbone_hidden(net, inputs), trained[0], atol=1e-6)


def test_tsne_says_what_it_does_not_support(tmp_path):
    bad = tmp_path / "bad.cleanrl_model"
    torch.save({"weights": torch.zeros(1)}, bad)
    with pytest.raises(tsne.Unsupported, match="not a checkpoint with 'args' and 'agent'"):
        tsne.collect(str(bad))
    (tmp_path / "mlp_agent.py").write_text("class Args:\n    pass\n")
    torch.save({"args": {"exp_name": "mlp_agent"}, "agent": {}}, bad)
    with pytest.raises(tsne.Unsupported, match="supports agents shaped like td3_gpt.py only"):
        tsne.collect(str(bad), agent=str(tmp_path / "mlp_agent.py"))
    with pytest.raises(tsne.Unsupported, match="--agent"):
        tsne.collect(str(bad))
    (tmp_path / "run").mkdir()
    with pytest.raises(FileNotFoundError, match="--save-model"):
        tsne.find_checkpoint(str(tmp_path / "run"))


def test_return_to_go_by_hand():
    assert np.allclose(critic.return_to_go(np.array([1.0, 2.0, 3.0]), 0.5), [1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3])
    assert critic.return_to_go(np.array([]), 0.99).shape == (0,)


def test_critic_values_along_episodes(sweep):
    run_dir = sorted(glob.glob(str(sweep / "runs" / "Pendulum-v1__td3_gpt+sharing=separate__1__*")))[0]
    printed = toolkit("critic", run_dir, "--episodes", "2", "--out", "critic.md", cwd=sweep).stdout
    written = (sweep / "critic.md").read_text()
    assert written.count("| truncated |") == 2 and "wrote critic.md" in printed
    assert f"command: `python -m results critic {run_dir} --episodes 2`" in written
    episodes, info = critic.collect(run_dir, episodes=2)
    assert [len(ep["q"]) for ep in episodes] == [200, 200] and not any(ep["terminated"] for ep in episodes)
    # the rewards are the script's own evaluation's: the same returns from a fresh evaluate on the same seed
    module, net, envs, args, seed, _ = tsne.load_agent(run_dir, episodes=2)
    returns, _, _ = module.evaluate(net, envs, args, torch.device("cpu"), seed=seed)
    assert np.allclose([ep["rewards"].sum() for ep in episodes], returns, rtol=1e-5)
    assert np.allclose(episodes[0]["g"], critic.return_to_go(episodes[0]["rewards"], info["gamma"]))
    # Q_0 is the critic's value of the policy's action at the reset observation, computed here directly
    context = module.SequenceReplayBuffer(
        20, 1, 3, 1, context_len=args.context_len, slicing=args.slicing, masking=args.masking, device="cpu"
    )
    obs, _ = envs.reset(seed=seed)
    context.observe(obs)
    window, read_step = context.acting_window()
    with torch.no_grad():
        h = net.critic_backbone(window, read_step)
        q0 = net.qf1(h, net.actor(net.actor_backbone(window, read_step)))
    assert float(episodes[0]["q"][0]) == pytest.approx(float(q0[0, 0]), rel=1e-5)
    row = critic.summarize(episodes)[0]
    assert row["q_tail"] is None and row["q_first"] == pytest.approx(float(q0[0, 0]), rel=1e-5)
    envs.close()


def test_critic_finds_baselines_and_refuses_other_agents(tmp_path):
    assert tsne.agent_script({"exp_name": "td3_mlp+grid=1"}) == os.path.join(REPO, "baselines", "td3_mlp.py")
    (tmp_path / "ppo_like.py").write_text(  # the script shape load_agent needs, an ActorCritic without TD3's parts
        "import dataclasses\nimport gymnasium as gym\nimport torch\n\n"
        "@dataclasses.dataclass\nclass Args:\n    env_id: str = 'Pendulum-v1'\n    seed: int = 1\n"
        "    exp_name: str = 'ppo_like'\n    eval_episodes: int = 1\n"
        "    capture_video: bool = False\n    cuda: bool = False\n\n"
        "def make_env(env_id, seed, idx, capture_video, run_name):\n    return lambda: gym.make(env_id)\n\n"
        "class ActorCritic(torch.nn.Module):\n    def __init__(self, envs, args):\n        super().__init__()\n\n"
        "def evaluate(agent, envs, args, device, seed):\n    raise AssertionError('not reached')\n"
    )
    bad = tmp_path / "ppo_like.cleanrl_model"
    torch.save({"args": {"exp_name": "ppo_like"}, "agent": {}}, bad)
    with pytest.raises(tsne.Unsupported, match="not one of the TD3 agents"):
        critic.collect(str(bad), agent=str(tmp_path / "ppo_like.py"))
    (tmp_path / "no_evaluate.py").write_text("class Args:\n    pass\n")
    with pytest.raises(tsne.Unsupported, match="results critic supports"):
        critic.collect(str(bad), agent=str(tmp_path / "no_evaluate.py"))


def write_custom_run(root, exp, seed, args, steps, start=1700000000, tags=("eval/episodic_return",)):
    run = os.path.join(root, f"Toy-v1__{exp}__{seed}__{start + seed}")
    writer = SummaryWriter(run)
    args = dict(exp_name=exp, seed=seed, env_id="Toy-v1", **args)
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n%s" % "\n".join(f"|{k}|{v}|" for k, v in args.items()))
    for step in steps:
        for tag in tags:
            writer.add_scalar(tag, float(step), step)
    writer.close()
    return run


def test_runs_with_different_arguments_never_share_a_group_by_default(tmp_path):
    """The new user's case: td3_gpt separate 100k and td3_gpt shared 40k, both seed 1 under one exp name, and td3_mlp."""
    root = str(tmp_path / "runs")
    write_custom_run(root, "td3_gpt", 1, {"sharing": "separate", "total_timesteps": 100}, range(10, 101, 10))
    write_custom_run(root, "td3_gpt", 1, {"sharing": "shared", "total_timesteps": 40}, range(10, 41, 10), start=1800000000)
    write_custom_run(root, "td3_mlp", 1, {"total_timesteps": 100}, range(10, 101, 10))
    runs, _ = logs.load_runs([root])
    groups = logs.group_runs(runs)
    assert sorted(label for _, label in groups) == [
        "td3_gpt,sharing=separate,total_timesteps=100",
        "td3_gpt,sharing=shared,total_timesteps=40",
        "td3_mlp",
    ]
    assert all(len(members) == 1 for members in groups.values())
    with pytest.raises(ValueError, match=r"seed 1 2 times: .*td3_gpt__1__1700000001, .*td3_gpt__1__1800000001"):
        logs.group_runs(runs, "name")  # the old default put them together
    printed = toolkit("report", root, "--group-by", "name", cwd=tmp_path, check=False)
    assert printed.returncode != 0 and "has seed 1 2 times" in printed.stderr and "Traceback" not in printed.stderr


def test_a_curve_over_runs_of_unequal_length_says_where_it_stops():
    long, short = (np.array([10, 20, 30, 40]), np.array([1.0, 2.0, 3.0, 4.0])), (np.array([10, 20]), np.array([3.0, 4.0]))
    steps, mean, se, n = logs.aggregate([long, short])
    assert steps.tolist() == [10, 20] and mean.tolist() == [2.0, 3.0] and n == 2  # only where every run has data
    assert logs.cut_note([long, short]) == ", to step 20: the shortest run"
    assert logs.cut_note([long, long]) == ""


GRAD_TAGS = tuple(f"grad_norm/{name}" for name in ("actor", "actor_backbone", "critic", "critic_backbone"))


def drawn_figures(monkeypatch, draw):
    """The figures `draw` makes, kept open (the toolkit closes each one after saving it)."""
    import matplotlib.pyplot as plt

    kept = []
    monkeypatch.setattr(plt, "close", kept.append)
    draw()
    for fig in kept:
        fig.canvas.draw()
    return kept


@pytest.mark.parametrize("total", [15_000, 1_000_000])
@pytest.mark.parametrize("tags", [GRAD_TAGS[:1], GRAD_TAGS])
def test_env_step_tick_labels_are_compact_and_never_overlap(tmp_path, monkeypatch, total, tags):
    """The Pendulum-P report's grad-norm panels printed 10000 12000 14000 into each other: any run length, any
    number of panels, every figure with env steps on x."""
    root = str(tmp_path / "runs")
    for seed in (1, 2):
        write_custom_run(
            root, "td3_gpt", seed, {}, np.linspace(total / 15, total, 60).astype(int), tags=("eval/episodic_return",) + tags
        )
    groups = logs.group_runs(logs.load_runs([root])[0])
    figs = drawn_figures(
        monkeypatch,
        lambda: (
            figures.plot_grad_norms(groups, str(tmp_path / "g.png")),
            figures.plot_curves(groups, "eval/episodic_return", str(tmp_path / "c.png")),
        ),
    )
    assert len(figs) == 2 and len(figs[0].axes) == len(tags)
    for fig in figs:
        for ax in fig.axes:
            left, right = ax.get_window_extent().x0 - 1, ax.get_window_extent().x1 + 1
            boxes = sorted(
                (
                    (label.get_window_extent(), label.get_text())
                    for label in ax.get_xticklabels()
                    if label.get_visible() and label.get_text()
                ),
                key=lambda box_text: box_text[0].x0,
            )
            boxes = [(box, text) for box, text in boxes if left <= (box.x0 + box.x1) / 2 <= right]  # drawn ones
            texts = [text for _, text in boxes]
            assert len(boxes) >= 3, texts
            # half an em between labels: bare non-overlap still reads as one number (the report's "1000012000")
            space = 0.5 * ax.get_xticklabels()[0].get_fontsize() * fig.dpi / 72
            for (a, text_a), (b, text_b) in zip(boxes, boxes[1:]):
                assert b.x0 - a.x1 >= space, f"{text_a!r} runs into {text_b!r}: {texts}"
            assert ax.xaxis.get_offset_text().get_text() == "", texts  # steps read off the labels, no "1e6" aside
            assert all(len(text) <= 5 for text in texts), texts  # 15k, 250k, 1.25M
            assert any(text[-1] in "kM" for text in texts), texts
