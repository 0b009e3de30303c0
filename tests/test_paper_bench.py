"""Test of bench/paper.py (the campaign's reports and summaries) on a fake campaign with known numbers.

A campaign folder in tmp_path: benchmark.sh records (cmd, cwd, name, exit_code, seconds, run_dir) of three sweeps,
pointing at run folders whose tensorboard logs are written here with torch's SummaryWriter (a hyperparameters text
as the agents write it, eval returns, backbone grad norms, early rewards, update times, and per-update losses and SPS
that no report reads, which the copies drop), so every number of the
summaries is known in advance. Among them: an unfinished run, a failed run, runs of study mujoco that are not
rq2's `separate` runs, and checkpoints (checkpoint.pt, the final model) beside the event files. Offline; everything
is written under tmp_path.
"""

import glob
import json
import math
import os
import pathlib
import shutil
import statistics
import subprocess
import sys
import zlib

import numpy as np
import pytest
from torch.utils.tensorboard import SummaryWriter

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
from results import logs  # noqa: E402

PAPER = os.path.join(REPO, "bench", "paper.py")
ENV = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1")
EVAL_STEPS = (5000, 10000)
DROPPED = ("losses/actor_loss", "charts/SPS")  # per-update tags that no report reads: a study's copy leaves them out

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def values(seed, scale, n=7):
    """n float32-exact values (quarters) of a run, different per seed and scale."""
    rng = np.random.default_rng(seed * 1000 + int(scale * 8))
    return [float(v) for v in rng.integers(1, 400, size=n) / 4.0 * scale]


def write_run(campaign, env, exp, seed, args, returns, grad=None, early=None, update=None):
    """A run folder as an agent writes it; returns its path."""
    run = os.path.join(campaign, "runs", f"{env}__{exp}__{seed}__{1700000000 + seed}")
    writer = SummaryWriter(run)
    args = dict(exp_name=exp, seed=seed, env_id=env, context_len=10, cuda=False, **args)
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n%s" % "\n".join(f"|{k}|{v}|" for k, v in args.items()))
    for step, value in zip(EVAL_STEPS, returns):
        writer.add_scalar("eval/episodic_return", value, step)
    for tag, series in (grad or {}).items():
        for i, value in enumerate(series):
            writer.add_scalar(tag, value, 1000 + 100 * i)
            for dropped in DROPPED:  # logged beside the grad norms, as the agents do
                writer.add_scalar(dropped, -value, 1000 + 100 * i)
    if early is not None:  # the last evaluation's values count; the one before differs
        for k, value in enumerate(early):
            writer.add_scalar(f"eval/early_reward_{k:02d}", -100.0, EVAL_STEPS[0])
            writer.add_scalar(f"eval/early_reward_{k:02d}", value, EVAL_STEPS[1])
    for i, value in enumerate(update or []):
        writer.add_scalar("charts/update_time", value, 1000 + 1000 * i)
    writer.close()
    return run


def write_record(campaign, sweep, env, exp, seed, run, exit_code, seconds):
    rec = os.path.join(campaign, "runs", "sweeps", sweep, f"{env}__{exp}__{seed}__{zlib.crc32(exp.encode()):08x}")
    os.makedirs(rec)
    files = {
        "cmd": f"python x.py --exp-name {exp} --env-id {env} --seed {seed}",
        "cwd": campaign,
        "name": f"{env}\n{exp}\n{seed}",
        "run_dir": run,
    }
    if exit_code is not None:
        files.update(exit_code=str(exit_code), seconds=str(seconds))
    for name, text in files.items():
        with open(os.path.join(rec, name), "w") as f:
            f.write(text + "\n")


HC = "HalfCheetah-v4"
SHARING = {"separate": 1.0, "shared": 2.0, "frozen": 0.5}  # scale of the grad norms
SLICING = {"within_episode": 1.0, "cross_episode+first_obs": 1.5, "every_token": 3.0}  # scale of the update time


def grad_series(sharing, seed):
    return {
        "grad_norm/critic_backbone": values(seed, SHARING[sharing]),
        "grad_norm/actor_backbone": values(seed + 50, SHARING[sharing] * 2),
    }


def mean_se(xs):
    return statistics.mean(xs), (statistics.stdev(xs) / math.sqrt(len(xs)) if len(xs) > 1 else None)


def approx_stat(xs):
    m, se = mean_se(xs)
    return {"mean": pytest.approx(m, rel=1e-6), "se": None if se is None else pytest.approx(se, rel=1e-6), "n": len(xs)}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """The fake campaign and what was written into it: {study: {group name: {seed: (returns, extra)}}}."""
    root = str(tmp_path_factory.mktemp("campaign"))
    known = {"rq2_sharing": {}, "rq3_slicing": {}, "seconds": {"rq2_sharing": [], "rq3_slicing": []}}
    # study mujoco: td3_gpt HalfCheetah (rq2's separate), and runs that are not rq2's
    for seed in (1, 2):
        returns = [100.0 * seed, 250.0 + seed]
        run = write_run(
            root, "HalfCheetah-v4", "td3_gpt", seed, {"sharing": "separate"}, returns, grad_series("separate", seed)
        )
        write_record(root, "cpu_compare_mujoco", "HalfCheetah-v4", "td3_gpt", seed, run, 0, 1000 + seed)
        known["rq2_sharing"].setdefault("separate", {})[seed] = (returns, grad_series("separate", seed))
        known["seconds"]["rq2_sharing"].append(1000 + seed)
    ckpt_run = run
    for name in ("checkpoint.pt", "td3_gpt.cleanrl_model"):
        with open(os.path.join(ckpt_run, name), "wb") as f:
            f.write(b"not a log" * 100)
    sub = SummaryWriter(os.path.join(ckpt_run, "pretrain"))  # a subfolder's log (odt.py's pretrain/) is copied too
    sub.add_scalar("pretrain/loss", 1.0, 1)
    sub.close()
    with open(os.path.join(ckpt_run, "pretrain", "checkpoint.pt"), "wb") as f:
        f.write(b"x" * 100)
    for env, exp in (("HalfCheetah-v4", "td3_mlp"), ("Hopper-v4", "td3_gpt")):
        run = write_run(root, env, exp, 1, {"sharing": "separate"}, [9999.0, 9999.0], grad_series("shared", 9))
        write_record(root, "cpu_compare_mujoco", env, exp, 1, run, 0, 77777)
    # study rq2: shared and frozen, seeds 1 2; frozen seed 3 has not finished (its numbers would change every mean)
    for sharing in ("shared", "frozen"):
        exp = f"td3_gpt+sharing={sharing}"
        for seed in (1, 2):
            returns = [10.0 * seed + SHARING[sharing], 300.0 * SHARING[sharing] - seed]
            grads = grad_series(sharing, seed)
            run = write_run(root, "HalfCheetah-v4", exp, seed, {"sharing": sharing}, returns, grads)
            write_record(root, "cpu_rq2_sharing", "HalfCheetah-v4", exp, seed, run, 0, 2000 + 10 * seed + len(sharing))
            known["rq2_sharing"].setdefault(sharing, {})[seed] = (returns, grads)
            known["seconds"]["rq2_sharing"].append(2000 + 10 * seed + len(sharing))
    exp = "td3_gpt+sharing=frozen"
    run = write_run(root, "HalfCheetah-v4", exp, 3, {"sharing": "frozen"}, [-5000.0, 5000.0], grad_series("frozen", 99))
    with open(os.path.join(run, "checkpoint.pt"), "wb") as f:
        f.write(b"y" * 1000)
    write_record(root, "cpu_rq2_sharing", "HalfCheetah-v4", exp, 3, run, None, None)
    # study rq3: within_episode and cross_episode+first_obs seeds 1 2, every_token seed 1; a failed zeros run
    labels = {"within_episode": "slicing=within_episode", "cross_episode+first_obs": "slicing=cross_episode+masking=first_obs"}
    labels["every_token"] = "slicing=every_token"
    for name, label in labels.items():
        exp = "td3_gpt+" + label
        args = dict(kv.split("=") for kv in label.split("+"))
        for seed in (1,) if name == "every_token" else (1, 2):
            returns = [1.0 * seed, 2.0 * seed + SLICING[name]]
            early = values(seed + 7, SLICING[name], n=14)
            update = values(seed + 3, SLICING[name] / 1024, n=5) + [600.0]  # a log window with a 10-minute pause in it
            run = write_run(root, "Hopper-v4", exp, seed, args, returns, early=early, update=update)
            write_record(root, "cpu_rq3_slicing", "Hopper-v4", exp, seed, run, 0, 500 * seed + len(name))
            known["rq3_slicing"].setdefault(name, {})[seed] = (returns, {"early": early, "update": update})
            known["seconds"]["rq3_slicing"].append(500 * seed + len(name))
    exp = "td3_gpt+slicing=cross_episode+masking=zeros"
    args = {"slicing": "cross_episode", "masking": "zeros"}
    run = write_run(root, "Hopper-v4", exp, 1, args, [7.0, 8.0], early=[50.0] * 14, update=[9.0])
    write_record(root, "cpu_rq3_slicing", "Hopper-v4", exp, 1, run, 1, 300)
    # study rq1_hopper_p: one run started, none finished
    run = write_run(root, "Hopper-P-v4", "td3_gpt_pomdp+conditioning=obs_only", 1, {}, [1.0, 2.0])
    write_record(root, "cpu_rq1_hopper_p", "Hopper-P-v4", "td3_gpt_pomdp+conditioning=obs_only", 1, run, None, None)
    return root, known, ckpt_run


def paper(*args, rc=0):
    out = subprocess.run([sys.executable, PAPER, *args], cwd=REPO, env=ENV, capture_output=True, text=True, timeout=900)
    assert out.returncode == rc, out.stdout + out.stderr
    return out.stdout


@pytest.fixture(scope="module")
def made(campaign, tmp_path_factory):
    root, known, ckpt_run = campaign
    out = str(tmp_path_factory.mktemp("paper") / "out")
    stdout = paper("--campaign", root, "--out", out, "--study", "rq2_sharing", "rq3_slicing", "rq1_hopper_p")
    return out, stdout


def summary(out, study):
    with open(os.path.join(out, study, "summary.json")) as f:
        return json.load(f)


def test_copies_finished_runs_only_and_no_checkpoints(campaign, made):
    root, known, ckpt_run = campaign
    out, stdout = made
    copied = {study: sorted(os.listdir(os.path.join(out, "runs", study))) for study in ("rq2_sharing", "rq3_slicing")}
    expected = {
        "rq2_sharing": sorted(
            f"HalfCheetah-v4__{exp}__{s}__{1700000000 + s}"
            for exp in ("td3_gpt", "td3_gpt+sharing=shared", "td3_gpt+sharing=frozen")
            for s in (1, 2)
        )
        + ["records.json"],
        "rq3_slicing": sorted(
            f"Hopper-v4__td3_gpt+{label}__{s}__{1700000000 + s}"
            for label, seeds in (
                ("slicing=within_episode", (1, 2)),
                ("slicing=cross_episode+masking=first_obs", (1, 2)),
                ("slicing=every_token", (1,)),
            )
            for s in seeds
        )
        + ["records.json"],
    }
    assert copied == expected
    files = [f for f in glob.glob(os.path.join(out, "runs", "**", "*"), recursive=True) if os.path.isfile(f)]
    kept = {os.path.basename(f) for f in files if not os.path.basename(f).startswith("events.out.tfevents.")}
    assert kept == {"record.json", "records.json"}  # no checkpoint.pt, no *.cleanrl_model
    copy = os.path.join(out, "runs", "rq2_sharing", os.path.basename(ckpt_run))
    assert len(glob.glob(os.path.join(copy, "pretrain", "events.out.tfevents.*"))) == 1  # a subfolder's log
    original, copied = logs.load_run(ckpt_run), logs.load_run(copy)
    assert set(DROPPED) <= set(original.scalars) and copied.args == original.args  # the hyperparameters text stays
    assert set(copied.scalars) == set(original.scalars) - set(DROPPED)  # the tags the reports read, and no other
    for tag, (steps, values) in copied.scalars.items():
        assert steps.tolist() == original.scalars[tag][0].tolist() and values.tolist() == original.scalars[tag][1].tolist()
    for f in glob.glob(os.path.join(ckpt_run, "**", "events.out.tfevents.*"), recursive=True):
        assert os.path.getsize(os.path.join(copy, os.path.relpath(f, ckpt_run))) < os.path.getsize(f)
    with open(os.path.join(copy, "record.json")) as f:
        record = json.load(f)
    assert record["seconds"] == 1002 and record["cmd"].startswith("python x.py --exp-name td3_gpt ")
    assert record["sweep"] == "cpu_compare_mujoco" and record["exit_code"] == "0"
    assert os.path.isfile(os.path.join(out, "rq2_sharing", "table.json"))
    assert os.path.isfile(os.path.join(out, "rq3_slicing", "early_rewards.png"))
    assert "command: python bench/paper.py --campaign" in stdout
    assert os.path.join(out, "rq2_sharing", "summary.md") in stdout  # the list of files written


def check_returns(s, study, known):
    names = {g["name"]: g for g in s["groups"]}
    assert sorted(names) == sorted(known[study])
    for name, runs in known[study].items():
        g = names[name]
        assert g["seeds"] == sorted(runs) and g["n"] == len(runs)
        assert g["steps"] == EVAL_STEPS[-1] == g["steps_max"]
        assert g["final"] == approx_stat([r[-1] for r, _ in runs.values()])
        assert g["best"] == approx_stat([max(r) for r, _ in runs.values()])


def test_rq2_summary_numbers(campaign, made):
    root, known, _ = campaign
    out, _ = made
    s = summary(out, "rq2_sharing")
    assert s["status"] == "6 of 7 runs finished (the sweep plans 12); the report covers the finished ones"
    assert s["records"]["unfinished"] == [
        next(
            os.path.join("cpu_rq2_sharing", d)
            for d in os.listdir(os.path.join(root, "runs/sweeps/cpu_rq2_sharing"))
            if "__3__" in d
        )
    ]
    check_returns(s, "rq2_sharing", known)
    # the separate runs are named td3_gpt; the report labels them by their sharing, as the other groups are labelled
    assert {g["name"]: g["group"] for g in s["groups"]}["separate"] == "td3_gpt+sharing=separate"
    assert s["wall_time"]["seconds_total"] == sum(known["seconds"]["rq2_sharing"])
    assert s["wall_time"]["longest_seconds"] == max(known["seconds"]["rq2_sharing"]) == 2026
    means = {}
    for e in s["grad_norms"]:
        runs = known["rq2_sharing"][e["name"]]
        medians = [statistics.median(g[e["tag"]]) for _, g in runs.values()]
        maxes = [max(g[e["tag"]]) for _, g in runs.values()]
        assert e["n"] == len(runs)
        assert e["median"] == approx_stat(medians) and e["max"] == approx_stat(maxes)
        means[(e["name"], e["tag"])] = (statistics.mean(medians), statistics.mean(maxes))
    assert len(means) == 6
    ratios = s["grad_norm_ratios"]["HalfCheetah-v4"]
    assert sorted(ratios) == ["frozen/separate", "shared/separate"]
    for pair, by_tag in ratios.items():
        name = pair.split("/")[0]
        assert sorted(by_tag) == sorted(["grad_norm/critic_backbone", "grad_norm/actor_backbone"])
        for tag, r in by_tag.items():
            assert r["median"] == pytest.approx(means[(name, tag)][0] / means[("separate", tag)][0], rel=1e-6)
            assert r["max"] == pytest.approx(means[(name, tag)][1] / means[("separate", tag)][1], rel=1e-6)
    # the grad norms are logged at steps 1000-1600: one 10k-step window, whose medians are the whole run's
    windows = {(w["name"], tuple(w["steps"])): w for w in s["windows"]}
    assert sorted(windows) == [(n, (0, 10000)) for n in ("frozen", "separate", "shared")]
    for name, runs in known["rq2_sharing"].items():
        for tag in ("grad_norm/critic_backbone", "grad_norm/actor_backbone"):
            assert windows[(name, (0, 10000))][tag] == approx_stat([statistics.median(g[tag]) for _, g in runs.values()])
        assert windows[(name, (0, 10000))]["losses/qf1_values"] is None  # not logged by these runs
    with open(os.path.join(out, "rq2_sharing", "summary.md")) as f:
        md = f.read()
    assert "| HalfCheetah-v4 | separate | td3_gpt+sharing=separate | 2 (1,2) |" in md and "## Provenance" in md
    assert "## RQ2: gradient norms and the Q scale, per 10k-step window" in md
    assert md.rstrip().splitlines()[-1].startswith("- date: ")


def test_rq2_verdicts_follow_the_rule_on_the_known_values(campaign, made):
    # separate's finals are 251 and 252, shared's 599 and 598, frozen's 149 and 148 (no run names --learning-starts,
    # so best is the highest of all evaluations): d and its Welch s.e. by hand, and bench/verdict.py's rule on them
    _, known, _ = campaign
    out, _ = made
    s = summary(out, "rq2_sharing")
    rows = {(v["claim"], v["measure"]): v for v in s["verdicts"]}
    assert len(rows) == 8
    assert [v["verdict"] for v in s["verdicts"] if v["a"] == "shared_detach_q"] == ["not measured"] * 2  # no such run
    k = known["rq2_sharing"]

    def final(name):
        return [k[name][seed][0][-1] for seed in sorted(k[name])]

    v = rows[("a shared backbone collapses: separate above shared", "final")]
    assert (v["values_a"], v["values_b"], v["seeds_a"], v["seeds_b"]) == (final("separate"), final("shared"), [1, 2], [1, 2])
    assert v["d"] == pytest.approx(251.5 - 598.5) and v["se"] == pytest.approx(math.sqrt(0.5 / 2 + 0.5 / 2))
    assert v["verdict"] == "does not hold" and v["kind"] == "greater" and v["pairs_with_sign"] == 1.0
    v = rows[("frozen on par with separate", "best")]
    assert v["values_a"] == [max(k["frozen"][seed][0]) for seed in (1, 2)] and v["verdict"] == "does not hold"
    tag = "grad_norm/critic_backbone"
    v = rows[("a shared backbone's gradient norms grow to extreme values: shared's above separate's", f"median:{tag}")]
    medians = {name: [statistics.median(k[name][seed][1][tag]) for seed in (1, 2)] for name in ("shared", "separate")}
    assert v["values_a"] == pytest.approx(medians["shared"]) and v["values_b"] == pytest.approx(medians["separate"])
    sys.path.insert(0, os.path.join(REPO, "bench"))
    import verdict

    expected = verdict.verdict(medians["shared"], medians["separate"], "greater")
    assert v["verdict"] == expected["verdict"] and v["d"] == pytest.approx(expected["d"], rel=1e-6)
    with open(os.path.join(out, "rq2_sharing", "summary.md")) as f:
        md = f.read()
    assert "## Verdicts" in md and "| frozen on par with separate | HalfCheetah-v4 | final eval return |" in md
    assert "d = -347.0 ± 0.7 (490.7 s.e., Welch df 2.0; 4/4 seed pairs with d's sign) | **does not hold** |" in md


def test_rq3_summary_numbers(campaign, made):
    _, known, _ = campaign
    out, _ = made
    s = summary(out, "rq3_slicing")
    assert s["status"] == "5 of 6 runs finished (the sweep plans 10); the report covers the finished ones"
    assert len(s["records"]["unfinished"]) == 1 and s["records"]["unfinished"][0].endswith("(exit 1)")
    check_returns(s, "rq3_slicing", known)
    assert s["wall_time"]["seconds_total"] == sum(known["seconds"]["rq3_slicing"])
    update = {u["name"]: u for u in s["update_time"]}
    within = statistics.mean(statistics.median(x["update"]) for _, x in known["rq3_slicing"]["within_episode"].values())
    for e in s["early_rewards"]:
        runs = known["rq3_slicing"][e["name"]]
        assert e["first_steps"] == [0, 8] and e["later_steps"] == [9, 13] and e["eval_steps"] == [EVAL_STEPS[-1]] * len(runs)
        assert e["first"] == approx_stat([statistics.mean(x["early"][:9]) for _, x in runs.values()])
        assert e["later"] == approx_stat([statistics.mean(x["early"][9:]) for _, x in runs.values()])
        u = update[e["name"]]
        median_update = [statistics.median(x["update"]) for _, x in runs.values()]  # the paused window does not count
        assert u["update_time"] == approx_stat(median_update) and u["update_time"]["mean"] < 100
        assert u["ratio_to_within_episode"] == pytest.approx(statistics.mean(median_update) / within, rel=1e-6)
    assert update["within_episode"]["ratio_to_within_episode"] == pytest.approx(1.0)
    assert update["every_token"]["ratio_to_within_episode"] > 2


def test_study_with_no_finished_run(made):
    out, _ = made
    s = summary(out, "rq1_hopper_p")
    assert s["status"] == "no finished run yet: 0 of 1 runs finished (the sweep plans 6)"
    assert "groups" not in s and not os.path.exists(os.path.join(out, "rq1_hopper_p", "table.json"))
    assert sorted(os.listdir(os.path.join(out, "runs", "rq1_hopper_p"))) == ["records.json"]
    with open(os.path.join(out, "rq1_hopper_p", "summary.md")) as f:
        assert "Runs: no finished run yet: 0 of 1 runs finished" in f.read()


def test_report_only_rebuilds_from_the_copies(campaign, made, tmp_path):
    out, _ = made
    studies = ("rq2_sharing", "rq3_slicing", "rq1_hopper_p")
    before = {study: summary(out, study) for study in studies}
    elsewhere = str(tmp_path / "out")  # another machine: the copies alone, no campaign
    shutil.copytree(os.path.join(out, "runs"), os.path.join(elsewhere, "runs"))
    stdout = paper("--report-only", "--campaign", str(tmp_path / "nothing"), "--out", elsewhere, "--study", *studies)
    assert "--report-only" in stdout
    for study in studies:
        after = summary(elsewhere, study)
        for s in (before[study], after):
            s.pop("runs")  # the copies' folder
            s.pop("report", None)  # the report's folder
        assert after == before[study], study
    assert os.path.isfile(os.path.join(elsewhere, "rq2_sharing", "grad_norms.png"))


def test_latent_keeps_an_existing_tsne(campaign, tmp_path):
    root, _, ckpt_run = campaign
    out = str(tmp_path / "out")
    os.makedirs(os.path.join(out, "latent"))
    png, info = os.path.join(out, "latent", "tsne.png"), os.path.join(out, "latent", "tsne.json")
    with open(png, "wb") as f:
        f.write(b"\x89PNG an earlier t-SNE")
    made = dict(run="HalfCheetah-v4__td3_gpt__1__1", record="r", record_cmd="c", record_seconds=1, model="m", agent="a")
    made.update(command="t", steps=5000, episodes=5, eval_return=1.5, seconds=9.0, date="2026-01-01T00:00:00+00:00")
    with open(info, "w") as f:
        json.dump(made, f)
    paper("--report-only", "--out", out, "--study", "latent")
    s = summary(out, "latent")
    assert (
        s["tsne"]
        == "--report-only: kept the existing tsne.png, made from HalfCheetah-v4__td3_gpt__1__1 (2026-01-01T00:00:00+00:00)"
    )
    assert s["made"] == made and s["status"] == (
        "0 of study mujoco's td3_gpt HalfCheetah-v4 runs finished (its copied runs; --report-only: the campaign's "
        "models were not read)"
    )
    # from the campaign: the one finished run with a final model is seed 2's, whose model is no checkpoint: the t-SNE
    # fails (exit status 1), and the earlier tsne.png and its record stay
    stdout = paper("--campaign", root, "--out", out, "--study", "latent", rc=1)
    s = summary(out, "latent")
    assert s["status"].startswith("2 of 2 runs finished, 1 with the final model td3_gpt.cleanrl_model")
    assert s["error"].startswith("python -m results tsne failed") and "latent: python -m results tsne failed" in stdout
    assert os.path.join(ckpt_run, "td3_gpt.cleanrl_model") in stdout  # the t-SNE's command
    assert (
        s["tsne"]
        == "the t-SNE failed: kept the existing tsne.png, made from HalfCheetah-v4__td3_gpt__1__1 (2026-01-01T00:00:00+00:00)"
    )
    with open(png, "rb") as f:
        assert f.read() == b"\x89PNG an earlier t-SNE"
    assert s["made"] == made


def test_restore_on_a_new_machine_skips_the_finished_runs(campaign, made, tmp_path):
    """--restore rebuilds the records of the copied finished runs in an empty campaign (a new machine's worktree):
    benchmark.sh then skips them, and the reports made from that campaign equal those of the original."""
    import hashlib

    out, _ = made
    studies = ("rq2_sharing", "rq3_slicing", "rq1_hopper_p")
    before = {study: summary(out, study) for study in studies}
    elsewhere, new = str(tmp_path / "out"), str(tmp_path / "campaign")
    shutil.copytree(os.path.join(out, "runs"), os.path.join(elsewhere, "runs"))
    root, _, _ = campaign
    paper("--campaign", root, "--out", elsewhere, "--study", "mujoco")  # its td3_gpt runs are rq2's too
    os.makedirs(new)
    python = "/nowhere/bin/python"  # the new machine's: it would fail if benchmark.sh ran a restored run
    commit = "0123456789abcdef0123456789abcdef01234567"  # the code the finished runs ran: kept through the restore
    for path in glob.glob(os.path.join(elsewhere, "runs", "*", "*", "record.json")):
        with open(path) as f:
            r = json.load(f)
        assert r["commit"] is None  # the fake campaign is no git checkout
        with open(path, "w") as f:
            json.dump(dict(r, commit=commit), f)
    stdout = paper("--restore", "--campaign", new, "--out", elsewhere, "--python", python)
    copies = [r for r in glob.glob(os.path.join(elsewhere, "runs", "*", "*", "record.json"))]
    assert len(copies) == 15  # 4 of study mujoco, 6 of rq2 (2 of them mujoco's, copied twice) and 5 of rq3
    assert "restored 13 finished runs' records" in stdout
    for copy in copies:
        with open(copy) as f:
            r = json.load(f)
        cmd = python + " " + r["cmd"].split(" ", 1)[1]
        prefix = r["record"].rsplit("__", 1)[0]
        rec = os.path.join(new, "runs", "sweeps", r["sweep"], f"{prefix}__{hashlib.md5(cmd.encode()).hexdigest()[:8]}")
        for name, expected in (("cmd", cmd), ("exit_code", "0"), ("seconds", str(r["seconds"])), ("cwd", new)):
            with open(os.path.join(rec, name)) as f:
                assert f.read().strip() == expected, (rec, name)
        with open(os.path.join(rec, "run_dir")) as f:
            run_dir = f.read().strip()
        assert run_dir == os.path.join(new, "runs", os.path.basename(os.path.dirname(copy)))
        event_files = glob.glob(os.path.join(os.path.dirname(copy), "**", "events.out.tfevents.*"), recursive=True)
        assert event_files
        for log in event_files:
            assert os.path.getsize(log) == os.path.getsize(os.path.join(run_dir, os.path.relpath(log, os.path.dirname(copy))))
    # the sweep that planned two of them, as the new machine's campaign runs it: both skipped, nothing run
    sweep = os.path.join(new, "runs", "sweeps", "cpu_compare_mujoco")
    argv = [os.path.join(REPO, "benchmark.sh"), "--sweep-dir", sweep, "--seeds", "1", "2", "--env-ids", "HalfCheetah-v4"]
    argv += ["--no-check", "--", python, "x.py", "--exp-name", "td3_gpt"]
    proc = subprocess.run(argv, cwd=new, env=ENV, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "2 of 2 runs finished earlier: skipped" in proc.stderr
    # the campaign's reports: the same numbers as the original campaign's, from copies that collecting leaves as they
    # are (the restored event files are thinned copies already: thinning them again changes no byte)
    stdout = paper("--campaign", new, "--out", elsewhere, "--study", *studies)
    assert "events.out.tfevents." not in stdout.split("\nwrote ")[-1]
    for study in studies:
        after = summary(elsewhere, study)
        assert after["records"]["finished"] == before[study]["records"]["finished"], study  # unfinished ones stayed
        for s in (before[study], after):
            for key in ("runs", "report", "status", "records"):
                s.pop(key, None)
            (s.get("wall_time") or {}).pop("commits", None)  # the restored runs' commit (below)
        assert after == before[study], study
    for path in glob.glob(os.path.join(elsewhere, "runs", "*", "*", "record.json")):
        with open(path) as f:
            assert json.load(f)["commit"] == commit
    assert summary(elsewhere, "rq2_sharing")["wall_time"]["commits"] == {"0123456": 6}
    # a second restore leaves the finished records alone
    assert "restored 0 finished runs' records" in paper("--restore", "--campaign", new, "--out", elsewhere, "--python", python)


def contrast_file(folder, contrast, seed, models, knn, ami):
    """A results-latent contrast file as bench/paper.py writes it: rows of each model, then the untrained one."""
    rows = [
        dict(view="same contexts", exp_name=m, path=f"{m}.cleanrl_model", env_id="HalfCheetah-v4", seed=seed)
        for m in models + ["td3_gpt (untrained)"]
    ]
    for row, k, a in zip(rows, knn, ami):
        row.update({"return": 10.0 * seed, "knn_agreement": k, "knn_chance": 0.2, "silhouette": 0.1, "ami": a})
    rows.append(dict(rows[0], view="own episodes", knn_agreement=0.99))  # another view: never a claim's value
    made = dict(contrast=contrast, seed=seed, key=[], records=[], commits=["abc1234def"] * len(models), command="c")
    made.update(seconds=1.0, date="2026-01-01T00:00:00+00:00", rows=rows)
    with open(os.path.join(folder, f"contrast_{contrast}_{seed}.json"), "w") as f:
        json.dump(made, f)


def test_latent_contrasts_get_the_rules_verdicts(tmp_path):
    out = str(tmp_path / "out")
    folder = os.path.join(out, "latent")
    os.makedirs(folder)
    knn = {1: (0.90, 0.50, 0.85), 2: (0.92, 0.52, 0.86), 3: (0.91, 0.60, 0.80)}  # trained, shared, untrained
    for seed, k in knn.items():
        contrast_file(folder, "training", seed, ["td3_gpt", "td3_gpt+sharing=shared"], k, (0.7, 0.1, 0.72 + seed / 100))
    contrast_file(
        folder,
        "conditioning",
        1,
        ["td3_gpt+conditioning=embed_concat", "td3_gpt+conditioning=obs_only"],
        (0.6, 0.4, 0.5),
        (0.3, 0.2, 0.1),
    )
    paper("--report-only", "--out", out, "--study", "latent")
    s = summary(out, "latent")
    assert [(c["contrast"], c["seed"]) for c in s["contrasts"]] == [
        ("training", 1),
        ("training", 2),
        ("training", 3),
        ("conditioning", 1),
    ]
    got = {(v["claim"].split(":")[0], v["measure"]): v for v in s["verdicts"]}
    trained = got[("training orders h_t by action", "knn_agreement")]
    assert trained["values_a"] == [0.90, 0.92, 0.91] and trained["values_b"] == [0.85, 0.86, 0.80]
    assert trained["d"] == pytest.approx(statistics.mean([0.90, 0.92, 0.91]) - statistics.mean([0.85, 0.86, 0.80]))
    assert trained["verdict"] == "holds" and (trained["a"], trained["b"]) == ("td3_gpt", "untrained")
    ami = got[("training orders h_t by action", "ami")]  # 0.7 against 0.73, 0.74, 0.75: resolved, the other way
    assert ami["verdict"] == "does not hold"
    shared = got[("a collapsed shared backbone orders h_t by action less", "knn_agreement")]
    assert (
        shared["values_b"] == [0.50, 0.52, 0.60] and shared["verdict"] == "holds" and shared["b"] == "td3_gpt+sharing=shared"
    )
    embed = got[("h_t more structured with EmbedConcat", "knn_agreement")]
    assert embed["verdict"] == "not measured" and embed["values_a"] == [0.6] and embed["values_b"] == [0.4]
    with open(os.path.join(folder, "summary.md")) as f:
        md = f.read()
    assert "| training | 3 | `td3_gpt+sharing=shared` | 30.0 | 0.600 (0.200) | 0.100 | 0.100 | abc1234 |" in md
    assert "| conditioning | 1 | untrained (fresh weights) | 10.0 | 0.500 (0.200) | 0.100 | 0.100 | - |" in md
    assert md.count("**not measured**") == 2 and md.count("**holds**") == 3


def write_eval_run(root, sweep, env, exp, seed, folder_time, args, evals):
    """A finished run of the sweep with only a hyperparameters text and its eval returns ({step: value})."""
    run = os.path.join(root, "runs", f"{env}__{exp}__{seed}__{folder_time}")
    writer = SummaryWriter(run)
    args = dict(exp_name=exp, seed=seed, env_id=env, **args)
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n%s" % "\n".join(f"|{k}|{v}|" for k, v in args.items()))
    for step, value in evals.items():
        writer.add_scalar("eval/episodic_return", value, step)
    writer.close()
    write_record(root, sweep, env, exp, seed, run, 0, 100)


def test_a_study_reads_another_studys_longer_runs_up_to_its_budget(tmp_path):
    """Study mujoco_rest (75k) reads study mujoco's 100k td3_gpt runs up to 75k: their evaluations after 75k never
    count, in the report's table or in the verdicts."""
    root = str(tmp_path / "campaign")
    evals = {("td3_gpt", 75000): 40.0, ("td3_gpt", 100000): 9000.0, ("ppo_gpt", 73728): 30.0}
    for seed in (1, 2):
        for exp, sweep, steps in (
            ("td3_gpt", "cpu_compare_mujoco", (75000, 100000)),
            ("ppo_gpt", "cpu_compare_mujoco_rest", (73728,)),
        ):
            returns = {5000: 1.0, **{step: evals[(exp, step)] + seed for step in steps}}
            write_eval_run(root, sweep, HC, exp, seed, 1700000000 + seed, dict(learning_starts=10000), returns)
    out = str(tmp_path / "out")
    paper("--campaign", root, "--out", out, "--study", "mujoco_rest")
    s = summary(out, "mujoco_rest")
    groups = {g["name"]: g for g in s["groups"]}
    assert set(groups) == {"td3_gpt", "ppo_gpt"}
    assert groups["td3_gpt"]["steps"] == 75000 and groups["td3_gpt"]["final"]["mean"] == pytest.approx(41.5)
    assert groups["td3_gpt"]["best"]["mean"] == pytest.approx(41.5)  # not 9001.5, at 100k
    with open(os.path.join(out, "mujoco_rest", "table.json")) as f:
        assert {r["group"]: r["eval/episodic_return"]["final"] for r in json.load(f)}["td3_gpt"] == pytest.approx(41.5)
    (v,) = [v for v in s["verdicts"] if v["b"] == "ppo_gpt" and v["measure"] == "final" and v["env"] == HC]
    assert v["values_a"] == [41.0, 42.0] and v["values_b"] == [31.0, 32.0] and v["verdict"] == "holds"


def test_the_gtrxl_rows_read_study_6s_td3_runs_at_50k_and_never_its_75k_ppo_runs(tmp_path):
    """Study gtrxl (50k) takes study 6's td3_gpt_pomdp runs up to 50k, and its own ppo_gru runs at 50k: study 6's
    75k ppo_gru runs (their learning rate annealed over 75k) are never one of its groups."""
    root = str(tmp_path / "campaign")
    hc_p = "HalfCheetah-P-v4"
    evals = {("td3_gpt_pomdp", 50000): 60.0, ("td3_gpt_pomdp", 75000): 7000.0, ("td3_gtrxl", 50000): 20.0}
    evals.update({("ppo_gru", 49152): 10.0, ("ppo_gru", 73728): 5000.0})
    for seed in (1, 2):
        for exp, sweep, steps in (
            ("td3_gpt_pomdp", "cpu_compare_pomdp", (50000, 75000)),
            ("ppo_gru", "cpu_compare_pomdp", (73728,)),
            ("td3_gtrxl", "cpu_compare_gtrxl", (50000,)),
            ("ppo_gru", "cpu_compare_gtrxl", (49152,)),
        ):
            returns = {step: evals[(exp, step)] + seed for step in steps}
            write_eval_run(root, sweep, hc_p, exp, seed, sum(steps) + seed, dict(total_timesteps=max(steps)), returns)
    out = str(tmp_path / "out")
    paper("--campaign", root, "--out", out, "--study", "gtrxl")
    s = summary(out, "gtrxl")
    groups = {g["name"]: g for g in s["groups"]}
    assert set(groups) == {"td3_gpt_pomdp", "td3_gtrxl", "ppo_gru"}
    assert groups["td3_gpt_pomdp"]["steps"] == 50000 and groups["td3_gpt_pomdp"]["best"]["mean"] == pytest.approx(61.5)
    assert groups["ppo_gru"]["n"] == 2 and groups["ppo_gru"]["final"]["mean"] == pytest.approx(11.5)  # the 50k runs
    assert s["records"]["finished"] == 6  # study 6's ppo_gru runs are not among its records
    (v,) = [v for v in s["verdicts"] if v["env"] == hc_p and v["b"] == "td3_gtrxl" and v["measure"] == "final"]
    assert v["a"] == "td3_gpt_pomdp" and v["values_a"] == [61.0, 62.0] and v["values_b"] == [21.0, 22.0]
    (v,) = [v for v in s["verdicts"] if v["a"] == "td3_gtrxl" and v["b"] == "ppo_gru" and v["measure"] == "final"]
    assert v["values_b"] == [11.0, 12.0] and v["verdict"] == "holds"


def test_app_b_scaling_reads_study_1s_runs_at_50k(tmp_path):
    """Study appb_scaling (50k: the 1m MLP's 100k run does not fit in 2.5 h here) takes study 1's 100k td3_gpt runs
    (the 320k preset, no --model-size) up to 50k, so the 1m MLP meets them at its own budget; beside td3_gpt at the 51k
    preset they keep their name, td3_gpt, which the claims use."""
    root, mlp_1m, gpt_51k = str(tmp_path / "campaign"), "td3_mlp+model_size=1m", "td3_gpt+model_size=51k"
    evals = {("td3_gpt", 50000): 300.0, ("td3_gpt", 100000): 9000.0, (mlp_1m, 50000): 100.0, (gpt_51k, 50000): 200.0}
    for seed in (1, 2):
        for exp, sweep, steps, size in (
            ("td3_gpt", "cpu_compare_mujoco", (50000, 100000), None),
            (mlp_1m, "cpu_appb_scaling", (50000,), "1m"),
            (gpt_51k, "cpu_appb_scaling", (50000,), "51k"),
        ):
            returns = {5000: 1.0, **{step: evals[(exp, step)] + seed for step in steps}}
            args = dict(learning_starts=10000, model_size=size)
            write_eval_run(root, sweep, HC, exp, seed, sum(steps) + seed, args, returns)
    out = str(tmp_path / "out")
    paper("--campaign", root, "--out", out, "--study", "appb_scaling")
    s = summary(out, "appb_scaling")
    groups = {g["name"]: g for g in s["groups"]}
    assert set(groups) == {"td3_gpt", mlp_1m, gpt_51k}
    assert groups["td3_gpt"]["steps"] == 50000 and groups["td3_gpt"]["best"]["mean"] == pytest.approx(301.5)
    (v,) = [v for v in s["verdicts"] if (v["a"], v["b"], v["env"], v["measure"]) == ("td3_gpt", mlp_1m, HC, "final")]
    assert v["values_a"] == [301.0, 302.0] and v["values_b"] == [101.0, 102.0]


TINY_TD3_GPT = ["--total-timesteps", "300", "--learning-starts", "100", "--batch-size", "16", "--buffer-size", "1000"]
TINY_TD3_GPT += ["--eval-freq", "0", "--eval-episodes", "1", "--d-model", "16", "--n-head", "2", "--d-ff", "32"]
TINY_TD3_GPT += ["--head-hidden", "32", "--context-len", "4", "--no-cuda", "--save-model", "--env-id", HC, "--seed", "1"]


def test_latent_contrast_from_a_campaigns_models(tmp_path):
    """From real (tiny) td3_gpt and shared runs of the campaign: the training contrast of seed 1 is measured with python
    -m results latent (three rows on the first model's contexts), and both runs' event files are kept beside it."""
    root = str(tmp_path / "campaign")
    for exp, sweep, extra in (
        ("td3_gpt", "cpu_compare_mujoco", []),
        ("td3_gpt+sharing=shared", "cpu_rq2_sharing", ["--sharing", "shared", "--exp-name", "td3_gpt+sharing=shared"]),
    ):
        cwd = os.path.join(root, "work_" + sweep)
        os.makedirs(cwd)
        proc = subprocess.run(
            [sys.executable, os.path.join(REPO, "td3_gpt.py"), *TINY_TD3_GPT, *extra],
            cwd=cwd,
            env=ENV,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        (run,) = glob.glob(os.path.join(cwd, "runs", "*"))
        write_record(root, sweep, HC, exp, 1, run, 0, 10)
    out = str(tmp_path / "out")
    paper("--campaign", root, "--out", out, "--study", "latent")
    s = summary(out, "latent")
    (c,) = s["contrasts"]
    assert (c["contrast"], c["seed"]) == ("training", 1) and c["command"].startswith("python -m results latent ")
    with open(os.path.join(out, "latent", "contrast_training_1.json")) as f:
        rows = [r for r in json.load(f)["rows"] if r["view"] == "same contexts"]
    assert [r["exp_name"] for r in rows] == ["td3_gpt", "td3_gpt+sharing=shared", "td3_gpt"]
    assert "untrained" in rows[2]["path"] and len({r["knn_chance"] for r in rows}) == 1  # one set of labels
    kept = sorted(os.listdir(os.path.join(out, "runs", "latent")))
    assert len(kept) == 2 and all(glob.glob(os.path.join(out, "runs", "latent", k, "events.out.tfevents.*")) for k in kept)
    assert not glob.glob(os.path.join(out, "runs", "latent", "*", "*.cleanrl_model"))
    v = [v for v in s["verdicts"] if v["measure"] == "knn_agreement" and v["b"] == "untrained"]
    assert v[0]["values_a"] == [rows[0]["knn_agreement"]] and v[0]["verdict"] == "not measured"  # one seed


def write_copy(out, study, folder, log):
    """A study's committed copy of study 1's td3_gpt HalfCheetah-v4 seed-1 run: one event file (log's bytes), its record."""
    copy = out / "runs" / study / folder
    copy.mkdir(parents=True)
    (copy / "events.out.tfevents.1.vm.1.0").write_bytes(log)
    cmd = "/old/python td3_gpt.py --total-timesteps 100000 --env-id HalfCheetah-v4 --seed 1"
    record = dict(sweep="cpu_compare_mujoco", record="HalfCheetah-v4__td3_gpt__1__abcd1234", cmd=cmd, seconds=10,
                  exit_code="0", host="vm", run_dir=f"/old/runs/{folder}", commit="0" * 40)  # fmt: skip
    (copy / "record.json").write_text(json.dumps(record))


def restore_one(out, new):
    """--restore into the empty campaign new: the copies are of one run, so one record is restored."""
    new.mkdir()
    assert "restored 1 finished runs' records" in paper(
        "--restore", "--campaign", str(new), "--out", str(out), "--python", "/nowhere/bin/python"
    )


def test_restore_gives_a_study_its_own_run_not_the_latent_studys_rerun(tmp_path):
    """Study 5's contrast reruns a study run under its sweep and record name (bench/paper.py latent): --restore
    rebuilds the record from the study's own copy, never from the rerun's, whichever sorts first."""
    out, new = tmp_path / "out", tmp_path / "campaign"
    for study, folder, log in (
        ("mujoco", "HalfCheetah-v4__td3_gpt__1__100", b"own"),
        ("latent", "HalfCheetah-v4__td3_gpt__1__200", b"rerun"),
    ):
        write_copy(out, study, folder, log)
    restore_one(out, new)
    (rec,) = glob.glob(str(new / "runs" / "sweeps" / "cpu_compare_mujoco" / "*"))
    run_dir = (pathlib.Path(rec) / "run_dir").read_text().strip()
    assert run_dir == str(new / "runs" / "HalfCheetah-v4__td3_gpt__1__100")
    assert (pathlib.Path(run_dir) / "events.out.tfevents.1.vm.1.0").read_bytes() == b"own"
    assert not (new / "runs" / "HalfCheetah-v4__td3_gpt__1__200").exists()


def tags_of(run):
    return set(logs.load_run(run).scalars)


def test_a_studys_copies_keep_only_the_tags_its_reports_read(campaign, made, tmp_path):
    """Study mujoco keeps the grad norms (its grad_norms.png), study rq2_sharing them too (its verdicts), study
    mujoco_rest, which reads the same td3_gpt run, only the eval returns; --report-only thins copies made with more
    tags to its study's, and the report from them is the same."""
    root, _, ckpt_run = campaign
    out, _ = made
    folder = os.path.basename(ckpt_run)
    assert tags_of(ckpt_run) == {"eval/episodic_return", *grad_series("separate", 2), *DROPPED}
    assert tags_of(os.path.join(out, "runs", "rq2_sharing", folder)) == {"eval/episodic_return", *grad_series("separate", 2)}
    elsewhere = str(tmp_path / "out")
    paper("--campaign", root, "--out", elsewhere, "--study", "mujoco", "mujoco_rest")
    rq2 = tags_of(os.path.join(out, "runs", "rq2_sharing", folder))
    assert tags_of(os.path.join(elsewhere, "runs", "mujoco", folder)) == rq2
    rest = os.path.join(elsewhere, "runs", "mujoco_rest", folder)
    assert tags_of(rest) == {"eval/episodic_return"} and logs.load_run(rest).args == logs.load_run(ckpt_run).args
    before = summary(elsewhere, "mujoco_rest")
    # copies with more tags than the study reads (made before a study kept fewer): --report-only thins them
    shutil.rmtree(os.path.join(elsewhere, "runs", "mujoco_rest", folder))
    shutil.copytree(os.path.join(elsewhere, "runs", "mujoco", folder), rest)
    (log,) = glob.glob(os.path.join(rest, "events.out.tfevents.*"))
    stdout = paper("--report-only", "--out", elsewhere, "--study", "mujoco_rest")
    assert tags_of(rest) == {"eval/episodic_return"} and rel_in(log, stdout)
    after = summary(elsewhere, "mujoco_rest")
    assert after["groups"] == before["groups"] and after["verdicts"] == before["verdicts"]
    assert not rel_in(log, paper("--report-only", "--out", elsewhere, "--study", "mujoco_rest"))  # thinned: left alone


def rel_in(path, stdout):
    """Whether bench/paper.py's list of the files it wrote names path."""
    return os.path.relpath(path, REPO) in stdout.split("\nwrote ")[-1] or path in stdout.split("\nwrote ")[-1]


def test_the_kept_tags_of_a_shared_run_nest():
    """Two studies that read one sweep share its runs, and --restore brings a shared run back from the copy with the
    most bytes: that is the copy with every tag either study reads only if one study's keeps contain the other's."""
    sys.path.insert(0, os.path.join(REPO, "bench"))
    import paper as bench_paper

    studies = bench_paper.STUDIES
    for a in studies:
        for b in studies:
            if {s for s, _ in studies[a]["sweeps"]} & {s for s, _ in studies[b]["sweeps"]}:
                ka, kb = set(studies[a].get("keeps", ())), set(studies[b].get("keeps", ()))
                assert ka <= kb or kb <= ka, (a, b)


def test_restore_takes_a_shared_run_from_the_copy_that_keeps_more(tmp_path):
    """Study 1's td3_gpt run is copied by study mujoco (with its grad norms) and by study appb_scaling (its returns
    alone, and its folder sorts first): --restore rebuilds the run from mujoco's copy, so that both studies collect
    their tags from it on the new machine."""
    out, new = tmp_path / "out", tmp_path / "campaign"
    folder = "HalfCheetah-v4__td3_gpt__1__100"
    for study, log in (("appb_scaling", b"returns"), ("mujoco", b"returns and grad norms")):
        write_copy(out, study, folder, log)
    restore_one(out, new)
    assert (new / "runs" / folder / "events.out.tfevents.1.vm.1.0").read_bytes() == b"returns and grad norms"
