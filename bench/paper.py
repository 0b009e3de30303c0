"""The paper's findings at CPU scale: reports and summaries of the REPRODUCTION.md campaign's studies.

The campaign (bench/campaign.sh) runs the sweeps/cpu_*.sh sweeps through benchmark.sh in a worktree
at a fixed commit (--campaign). For each study this script

1. collects the finished runs (records whose exit_code is 0) of the study's sweep folder(s): each run's tensorboard
   event files (never checkpoint.pt or *.cleanrl_model), thinned to the tags the study's reports read (KEPT: the eval
   tags, the episodic returns, the hyperparameters; and the study's "keeps": grad norms, Q values, update time where
   its report reads them; a run's other per-update diagnostics stay in the campaign's run folder; --report-only thins
   the copies it finds the same way), go to <out>/runs/<study>/<run folder>/,
   with the record's cmd, seconds, host and code commit in record.json beside them, and the sweep's counts in
   <out>/runs/<study>/records.json (small files, committed: the reports can then be rebuilt from the repository on
   another machine; .gitignore re-includes bench/results/paper/runs/);
2. runs the results report (python -m results report, --group-by auto) on <out>/runs/<study> into <out>/<study>/;
3. writes <out>/<study>/summary.json and summary.md: per group the final and best eval return (mean +- s.e. over
   seeds), the seeds and the steps reached, the study's wall time (sum of the runs' seconds, the longest run), and
   what REPRODUCTION.md quotes per study: RQ2's backbone gradient norms (median and max over each run) and their
   ratios to the separate backbones; RQ3's early-episode rewards (eval/early_reward_00..08, the first context-1
   steps that within-episode slicing never trains, against 09..13) and update time relative to within-episode.
   The latent study is the t-SNE of h_t (python -m results tsne) of one finished study-mujoco td3_gpt
   HalfCheetah-v4 run's final model, into <out>/latent/tsne.png.
4. gives each of the study's claims (STUDIES[...]["claims"]: the paper says arm A is higher than arm B, or alike, on a
   measure) its verdict by REPRODUCTION.md's rule (bench/verdict.py) on the per-seed values, with the difference, its
   Welch standard error, t, the degrees of freedom and the seed pairs, in the summary's "Verdicts".

Studies (sweep folders under <campaign>/runs/sweeps/):
  mujoco          cpu_compare_mujoco: td3_gpt, td3_mlp, td3_lstm on HalfCheetah-v4; td3_gpt, td3_mlp on Hopper-v4
  mujoco_rest     cpu_compare_mujoco_rest: ppo_gpt, ppo_mlp on HalfCheetah-v4 and Hopper-v4 at 75k, + cpu_compare_mujoco's
                  td3_gpt and td3_mlp runs read up to 75k (study 8)
  rq2_sharing     cpu_rq2_sharing (shared, frozen, the ablation shared_detach_q) + cpu_compare_mujoco's td3_gpt
                  HalfCheetah-v4 runs (separate)
  rq3_slicing     cpu_rq3_slicing: td3_gpt on Hopper-v4, within_episode / cross_episode x first_obs, zeros / every_token
  rq3_masking     cpu_rq3_masking (cross_episode without masking) + cpu_rq3_slicing's within_episode, first_obs, zeros
  rq1_pendulum_p  cpu_rq1_pendulum_p: td3_gpt_pomdp on Pendulum-P-v1, four conditionings at context 10, obs_only at 1
  rq1_hopper_p    cpu_rq1_hopper_p: td3_gpt_pomdp on Hopper-P-v4, obs_only vs embed_concat
  rq1_hopper_p_all cpu_rq1_hopper_p_all + cpu_rq1_hopper_p: td3_gpt_pomdp on Hopper-P-v4, every conditioning (study 7)
  rq1_mdp         cpu_rq1_mdp: td3_gpt on HalfCheetah-v4, obs_only, embed_concat, interleaved, cross_attn (study 9)
  appb_scaling    cpu_appb_scaling: td3_mlp at 51k, 320k, 1m and td3_gpt at 51k, HalfCheetah-v4 and Hopper-v4 at 50k, +
                  cpu_compare_mujoco's td3_gpt and td3_mlp runs read up to 50k (study 11a)
  appb_mlp_sharing cpu_appb_mlp_sharing: td3_mlp --encoder on HalfCheetah-v4, Pusher-v5, Reacher-v5 (study 11b)
  pomdp           cpu_compare_pomdp: td3_gpt_pomdp against td3_mlp, td3_lstm, ppo_gru on HalfCheetah-P-v4 at 75k (study 6;
                  its runs may sit in another worktree: --campaign)
  gtrxl           cpu_compare_gtrxl: td3_gtrxl and ppo_gru on HalfCheetah-P-v4, td3_gtrxl and ppo_gtrxl on HalfCheetah-v4
                  and Hopper-v4 at 50k, + cpu_compare_pomdp's TD3 runs and cpu_compare_mujoco's td3_gpt runs read up to
                  50k (studies 6 and 8's GTrXL rows)
  latent          t-SNE of h_t from cpu_compare_mujoco's td3_gpt HalfCheetah-v4 final model

    python bench/paper.py                              # collect, report and summarize every study
    python bench/paper.py --study rq2_sharing latent   # only these studies
    python bench/paper.py --report-only                # rebuild reports and summaries from <out>/runs/ alone
    python bench/paper.py --restore                    # a new machine: rebuild the finished runs' records (campaign.sh does)
"""

import argparse
import collections
import contextlib
import datetime
import glob
import hashlib
import io
import json
import math
import os
import pathlib
import re
import shlex
import shutil
import subprocess
import sys
import time

import numpy as np
import verdict
from benchlib import BENCH, REPO, mean_se, provenance
from tensorboard.backend.event_processing.event_file_loader import RawEventFileLoader
from tensorboard.compat.proto import event_pb2
from tensorboard.summary.writer.record_writer import RecordWriter

sys.path.insert(0, REPO)
from results import figures, logs, table  # noqa: E402
from results.__main__ import main as results_main  # noqa: E402

RETURN_TAG = "eval/episodic_return"
GRAD_TAGS = ("grad_norm/critic_backbone", "grad_norm/actor_backbone")
UPDATE_TAG = "charts/update_time"
Q_TAG = "losses/qf1_values"
# what every study's copy of a run keeps (see thinned): the tags every report reads (a name ending in / keeps the tags
# it starts); a study's "keeps" adds the per-update tags its own report reads (grad norms, Q values, update time)
KEPT = ("eval/", "hyperparameters/", "charts/episodic_return")
SEPARATE = ("HalfCheetah-v4", "td3_gpt")  # study mujoco's runs that are study rq2's `separate` and latent's input
MODEL = "td3_gpt.cleanrl_model"
THREADS = 1  # every campaign run's OMP_NUM_THREADS (bench/campaign.sh)


def claim(text, env, a, b, kind, *measures):
    """One of the paper's claims as bench/verdict.py tests it: arm a against arm b (group names) on env, "greater" (the
    paper says a is higher) or "parity", on each measure (see measure_values)."""
    return [dict(claim=text, env=env, a=a, b=b, kind=kind, measure=m) for m in measures]


HC, HOP, HOP_P, PEN_P, HC_P = "HalfCheetah-v4", "Hopper-v4", "Hopper-P-v4", "Pendulum-P-v1", "HalfCheetah-P-v4"
POMDP_BASELINES = ("td3_mlp", "td3_lstm", "ppo_gru")  # study 6's arms beside td3_gpt_pomdp (and td3_gtrxl)
EMBED, OBS = "conditioning=embed_concat", "conditioning=obs_only"
MLP_51K, MLP_320K, MLP_1M = (f"model_size={m}" for m in ("51k", "320k", "1m"))  # study 11a's presets
HOP_P_OTHERS = tuple(  # study 7's conditionings beside study 4b's two
    ["conditioning=interleaved"] + [f"conditioning=cross_attn+cross_attn_order={o}" for o in ("actions_query", "obs_query")]
)
# name -> its sweep folders (each with the (env, exp_name) of the records it takes, None: all), the runs its sweep
# file(s) plan (sweeps/cpu_*.sh), what it is, the claims its verdicts test and, where it reads another study's longer
# runs, the env step up to which every run is read (max_step: its budget), and the tags its copies keep beside KEPT
# (keeps; a run two studies share is restored from the copy that keeps more: test_the_kept_tags_of_a_shared_run_nest)
STUDIES = {
    "mujoco": dict(
        sweeps=[("cpu_compare_mujoco", None)],
        planned=15,
        keeps=("grad_norm/",),  # the report's grad_norms.png (REPRODUCTION.md links it)
        what="Study 1, the MuJoCo comparison (the paper's TD3 MuJoCo figure on two envs): td3_gpt, td3_mlp and "
        "td3_lstm on HalfCheetah-v4, td3_gpt and td3_mlp on Hopper-v4, seeds 1 2 3, 100k steps (sweeps/cpu_compare_mujoco.sh)",
        claims=claim("TD3-GPT on par with TD3-MLP", HC, "td3_gpt", "td3_mlp", "parity", "final", "best")
        + claim("TD3-GPT on par with TD3-MLP", HOP, "td3_gpt", "td3_mlp", "parity", "final", "best")
        + claim("TD3-GPT on par with TD3-LSTM", HC, "td3_gpt", "td3_lstm", "parity", "final", "best"),
    ),
    "mujoco_rest": dict(
        sweeps=[("cpu_compare_mujoco_rest", None)]
        + [("cpu_compare_mujoco", (env, agent)) for env in (HC, HOP) for agent in ("td3_gpt", "td3_mlp")],
        planned=24,
        max_step=75000,
        what="Study 8, the MuJoCo comparison's PPO rows (the paper's TD3 MuJoCo figure: PPO with GPT and MLP): ppo_gpt "
        "and ppo_mlp on HalfCheetah-v4 and Hopper-v4, seeds 1 2 3, 75k steps (PPO: 36 rollouts of 2048, 73728) "
        "(sweeps/cpu_compare_mujoco_rest.sh), against study mujoco's td3_gpt and td3_mlp runs read up to 75k; its "
        "GTrXL rows are study gtrxl's",
        claims=[
            c
            for env in (HC, HOP)
            for a, b, text in (
                ("td3_gpt", "ppo_gpt", "PPO fails to train GPT: td3_gpt above ppo_gpt"),
                ("td3_mlp", "ppo_mlp", "PPO fails to train an MLP: td3_mlp above ppo_mlp"),
            )
            for c in claim(text, env, a, b, "greater", "final", "best")
        ],
    ),
    "rq2_sharing": dict(
        sweeps=[("cpu_rq2_sharing", None), ("cpu_compare_mujoco", SEPARATE)],
        planned=12,
        keeps=("grad_norm/", Q_TAG),  # rq2_grad_norms, rq2_windows
        what="Study 2, RQ2 actor-critic sharing (the paper's fig:exp_3, fig:grad_norm on one env): td3_gpt on HalfCheetah-v4 "
        "with --sharing shared and frozen, and the ablation shared_detach_q (sweeps/cpu_rq2_sharing.sh); the separate "
        "runs are study mujoco's td3_gpt "
        "HalfCheetah-v4 runs; seeds 1 2 3, 100k steps",
        claims=claim(
            "a shared backbone collapses: separate above shared", HC, "separate", "shared", "greater", "final", "best"
        )
        + claim(
            "a shared backbone's gradient norms grow to extreme values: shared's above separate's",
            HC,
            "shared",
            "separate",
            "greater",
            "median:grad_norm/actor_backbone",
            "median:grad_norm/critic_backbone",
        )
        + claim("frozen on par with separate", HC, "frozen", "separate", "parity", "final", "best")
        + claim(
            "ablation, not a claim of the paper: cutting the actor loss's path through Q's input keeps a shared backbone "
            "from collapsing (shared_detach_q above shared)",
            HC,
            "shared_detach_q",
            "shared",
            "greater",
            "final",
            "best",
        ),
    ),
    "rq3_slicing": dict(
        sweeps=[("cpu_rq3_slicing", None)],
        planned=10,
        keeps=("grad_norm/", UPDATE_TAG),  # the report's grad_norms.png (linked), rq3_slicing's update time
        what="Study 3, RQ3 slicing (the paper's fig:data_proc, fig:all3_horizontal on one env): td3_gpt on Hopper-v4 at "
        "context 10, within_episode, cross_episode with first_obs and zeros masking (seeds 1 2 3), every_token (seed 1), "
        "50k steps (sweeps/cpu_rq3_slicing.sh)",
        claims=[
            c
            for arm in ("cross_episode+first_obs", "cross_episode+zeros", "every_token")
            for c in claim(
                f"{arm} earns more than within_episode in the first context-1 steps",
                HOP,
                arm,
                "within_episode",
                "greater",
                "early_first:last",
                "early_first:all",
            )
            + claim(f"{arm} returns above within_episode's", HOP, arm, "within_episode", "greater", "final", "best")
        ]
        + claim(
            "every_token costs more update time than within_episode",
            HOP,
            "every_token",
            "within_episode",
            "greater",
            f"median:{UPDATE_TAG}",
        ),
    ),
    "rq3_masking": dict(
        sweeps=[("cpu_rq3_masking", None)]
        + [("cpu_rq3_slicing", (HOP, f"td3_gpt+slicing={arm}")) for arm in ("within_episode",)]
        + [("cpu_rq3_slicing", (HOP, f"td3_gpt+slicing=cross_episode+masking={m}")) for m in ("first_obs", "zeros")],
        planned=12,
        keeps=(UPDATE_TAG,),  # rq3_slicing's update time
        what="Study 10, RQ3 masking (the paper's App. C, fig:2in1, on one env): td3_gpt on Hopper-v4 at study 3's setting, "
        "cross-episode slicing without masking (sweeps/cpu_rq3_masking.sh); within_episode and cross_episode with "
        "first_obs and zeros masking are study rq3_slicing's runs; seeds 1 2 3, 50k steps",
        claims=[
            c
            for m in ("first_obs", "zeros")
            for c in claim(
                f"masking helps cross-episode slicing: cross_episode+{m} returns above cross_episode+none",
                HOP,
                f"cross_episode+{m}",
                "cross_episode+none",
                "greater",
                "final",
                "best",
            )
        ]
        + claim(
            "cross-episode slicing without masking earns more than within_episode in the first context-1 steps",
            HOP,
            "cross_episode+none",
            "within_episode",
            "greater",
            "early_first:last",
            "early_first:all",
        ),
    ),
    "rq1_pendulum_p": dict(
        sweeps=[("cpu_rq1_pendulum_p", None)],
        planned=15,
        what="Study 4a, RQ1 conditioning under partial observability (the paper's fig:exp_conditioning on Pendulum-P-v1): "
        "td3_gpt_pomdp, the four conditionings at context 10 and obs_only at context 1, seeds 1 2 3, 15k steps "
        "(sweeps/cpu_rq1_pendulum_p.sh)",
        claims=[
            c
            for other in ("obs_only", "interleaved", "cross_attn")
            for c in claim(
                f"EmbedConcat above {other} (context 10)",
                PEN_P,
                f"{EMBED}+context_len=10",
                f"conditioning={other}+context_len=10",
                "greater",
                "final",
                "best",
            )
        ]
        + claim(
            "control, not a claim of the paper: a 10-step context above a memoryless one (obs_only)",
            PEN_P,
            f"{OBS}+context_len=10",
            f"{OBS}+context_len=1",
            "greater",
            "final",
        ),
    ),
    "rq1_hopper_p": dict(
        sweeps=[("cpu_rq1_hopper_p", None)],
        planned=6,
        what="Study 4b, RQ1 conditioning on a MuJoCo-POMDP (the paper's fig:exp_conditioning on Hopper-P-v4): td3_gpt_pomdp, "
        "obs_only against embed_concat at context 10, seeds 1 2 3, 50k steps (sweeps/cpu_rq1_hopper_p.sh)",
        claims=claim("EmbedConcat above ObsOnly", HOP_P, EMBED, OBS, "greater", "final", "best"),
    ),
    "rq1_hopper_p_all": dict(
        sweeps=[("cpu_rq1_hopper_p_all", None), ("cpu_rq1_hopper_p", None)],
        planned=15,
        what="Study 7, RQ1 with every conditioning on a MuJoCo-POMDP (the paper's fig:exp_conditioning on Hopper-P-v4): "
        "td3_gpt_pomdp at study 4b's setting, interleaved and cross_attn in both orders (sweeps/cpu_rq1_hopper_p_all.sh) "
        "beside study 4b's obs_only and embed_concat runs, context 10, seeds 1 2 3, 50k steps",
        claims=[
            c
            for other in HOP_P_OTHERS
            for c in claim(f"EmbedConcat the best: above {other}", HOP_P, EMBED, other, "greater", "final", "best")
        ]
        + [
            c
            for other in HOP_P_OTHERS
            for c in claim(
                f"adding actions and rewards helps: {other} above ObsOnly", HOP_P, other, OBS, "greater", "final", "best"
            )
        ],
    ),
    "rq1_mdp": dict(
        sweeps=[("cpu_rq1_mdp", None)],
        planned=12,
        what="Study 9, RQ1 conditioning on an MDP (the paper's fig:rq1_mdp on HalfCheetah-v4): td3_gpt with obs_only, "
        "embed_concat, interleaved and cross_attn (actions query) at context 10, seeds 1 2 3, 60k steps "
        "(sweeps/cpu_rq1_mdp.sh)",
        claims=claim(
            "ObsOnly suffices in an MDP, and EmbedConcat is strong there too: ObsOnly on par with EmbedConcat",
            HC,
            OBS,
            EMBED,
            "parity",
            "final",
            "best",
        )
        + [
            c
            for other in ("conditioning=interleaved", "conditioning=cross_attn")
            for c in claim(f"ObsOnly suffices in an MDP: on par with {other}", HC, OBS, other, "parity", "final", "best")
        ],
    ),
    "appb_scaling": dict(
        sweeps=[("cpu_appb_scaling", None)]
        + [("cpu_compare_mujoco", (env, agent)) for env in (HC, HOP) for agent in ("td3_gpt", "td3_mlp")],
        planned=36,
        max_step=50000,
        what="Study 11a, App. B scaling (the paper's fig:exp_2): td3_mlp at the --model-size presets 51k, 320k and 1m and "
        "td3_gpt at 51k on HalfCheetah-v4 and Hopper-v4, seeds 1 2 3, 50k steps (sweeps/cpu_appb_scaling.sh), with "
        "study mujoco's td3_gpt (the 320k preset) and td3_mlp (2 x 256) runs read up to 50k",
        claims=[
            c
            for env in (HC, HOP)
            for a, b, text in (
                (f"td3_mlp+{MLP_51K}", f"td3_mlp+{MLP_1M}", "MLPs degrade when scaled up: td3_mlp 51k above 1m"),
                (f"td3_mlp+{MLP_320K}", f"td3_mlp+{MLP_1M}", "MLPs degrade when scaled up: td3_mlp 320k above 1m"),
                ("td3_gpt", f"td3_mlp+{MLP_320K}", "transformers scale better: td3_gpt above td3_mlp at 320k"),
                ("td3_gpt", f"td3_mlp+{MLP_1M}", "transformers scale better: td3_gpt 320k above td3_mlp 1m"),
            )
            for c in claim(text, env, a, b, "greater", "final", "best")
        ],
    ),
    "appb_mlp_sharing": dict(
        sweeps=[("cpu_appb_mlp_sharing", None), ("cpu_compare_mujoco", (HC, "td3_mlp"))],
        planned=36,
        what="Study 11b, App. B sharing with an MLP encoder (the paper's fig:exp_4): td3_mlp with --encoder shared, "
        "separate and frozen on HalfCheetah-v4, Pusher-v5 and Reacher-v5, and without an encoder on Pusher-v5 and "
        "Reacher-v5 (HalfCheetah-v4's: study mujoco's td3_mlp runs), seeds 1 2 3, 100k steps "
        "(sweeps/cpu_appb_mlp_sharing.sh)",
        claims=[
            c
            for env in (HC, "Pusher-v5", "Reacher-v5")
            for b in ("separate", "frozen")
            for c in claim(
                f"sharing an MLP encoder without freezing degrades learning: {b} above shared",
                env,
                f"encoder={b}",
                "encoder=shared",
                "greater",
                "final",
                "best",
            )
        ],
    ),
    "pomdp": dict(
        sweeps=[("cpu_compare_pomdp", None)],
        planned=12,
        what="Study 6, the POMDP comparison (the paper's fig:pomdp_bars on one env): td3_gpt_pomdp (EmbedConcat, separate "
        "backbones) against td3_mlp, td3_lstm (with the (o, a, r) inputs) and ppo_gru on HalfCheetah-P-v4, seeds 1 2 3, "
        "75k steps (ppo_gru: 36 rollouts of 2048, 73728) (sweeps/cpu_compare_pomdp.sh); its GTrXL rows are study gtrxl's",
        claims=[
            c
            for b in POMDP_BASELINES
            for c in claim(f"TD3-GPT above {b}", HC_P, "td3_gpt_pomdp", b, "greater", "final", "best")
        ],
    ),
    "gtrxl": dict(
        sweeps=[("cpu_compare_gtrxl", None)]
        + [("cpu_compare_pomdp", (HC_P, agent)) for agent in ("td3_gpt_pomdp", "td3_mlp", "td3_lstm")]
        + [("cpu_compare_mujoco", (env, "td3_gpt")) for env in (HC, HOP)],
        planned=33,
        max_step=50000,
        what="Studies 6 and 8, their GTrXL rows (the paper's fig:pomdp_bars and TD3 MuJoCo figure): td3_gtrxl (with the "
        "(o, a, r) inputs) and ppo_gru on HalfCheetah-P-v4, td3_gtrxl and ppo_gtrxl on HalfCheetah-v4 and Hopper-v4, "
        "seeds 1 2 3, 50k steps (PPO: 24 rollouts of 2048, 49152) (sweeps/cpu_compare_gtrxl.sh), against study pomdp's "
        "TD3 runs and study mujoco's td3_gpt runs read up to 50k",
        claims=claim("TD3-GPT above td3_gtrxl", HC_P, "td3_gpt_pomdp", "td3_gtrxl", "greater", "final", "best")
        + [
            c
            for b in POMDP_BASELINES
            for c in claim(
                f"GTrXL the strongest baseline: td3_gtrxl above {b}", HC_P, "td3_gtrxl", b, "greater", "final", "best"
            )
        ]
        + [
            c
            for env in (HC, HOP)
            for a, b, text in (
                ("td3_gpt", "td3_gtrxl", "GTrXL performs poorly with TD3: td3_gpt above td3_gtrxl"),
                ("td3_gpt", "ppo_gtrxl", "GTrXL performs poorly with PPO: td3_gpt above ppo_gtrxl"),
            )
            for c in claim(text, env, a, b, "greater", "final", "best")
        ],
    ),
    "latent": dict(
        sweeps=[("cpu_compare_mujoco", SEPARATE)],
        planned=3,
        what="Study 5, the latent space (the paper's fig:latent_space): t-SNE of the final hidden states h_t, coloured by "
        "action, of the final model of one finished study-mujoco td3_gpt HalfCheetah-v4 run (python -m results tsne); "
        "measured in h-space against contrasts read on the same contexts (python -m results latent), per seed",
        # each contrast: its models, as (sweep, (env, exp_name)); per seed, the finished run of each with a final model.
        # python -m results latent reads the first model's contexts with every model's backbone and with the first's
        # agent with fresh weights ("untrained"), each scored against the first model's action clusters
        contrasts={
            "training": [("cpu_compare_mujoco", SEPARATE), ("cpu_rq2_sharing", (HC, "td3_gpt+sharing=shared"))],
            "conditioning": [("cpu_rq1_mdp", (HC, f"td3_gpt+{EMBED}")), ("cpu_rq1_mdp", (HC, f"td3_gpt+{OBS}"))],
        },
        # (claim, contrast, arm A, arm B, kind, measures): an arm is a model's index in its contrast or "untrained"
        latent_claims=[
            (
                "training orders h_t by action: the trained td3_gpt (ObsOnly, separate) above its fresh weights",
                "training",
                0,
                "untrained",
                "greater",
                ("knn_agreement", "ami"),
            ),
            (
                "a collapsed shared backbone orders h_t by action less: separate above shared",
                "training",
                0,
                1,
                "greater",
                ("knn_agreement", "ami"),
            ),
            (
                "h_t more structured with EmbedConcat: embed_concat above obs_only",
                "conditioning",
                0,
                1,
                "greater",
                ("knn_agreement", "ami"),
            ),
        ],
    ),
}
LATENT_MEASURES = {"knn_agreement": "10-NN agreement with the action clusters", "ami": "AMI of k-means clusters of h"}


def rel(path):
    """A path relative to the repository where it lies inside it (what the committed files name), else as it is."""
    r = os.path.relpath(os.path.abspath(path), REPO)
    return path if r.startswith("..") else r


def read(path):
    try:
        with open(path) as f:
            return f.read().strip()
    except OSError:
        return None


def write_json(path, data, written, only_if_changed=False):
    text = json.dumps(data, indent=1) + "\n"
    if only_if_changed and read(path) == text.strip():
        return
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write(text)
    written.append(path)


def write_text(path, text, written):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        f.write(text)
    written.append(path)


def stat(values):
    """{"mean", "se", "n"} over runs (se None for one run); None where there is no value."""
    values = [float(v) for v in values if v is not None and not math.isnan(v)]
    if not values:
        return None
    m, se = mean_se(values)
    return {"mean": m, "se": None if math.isnan(se) else se, "n": len(values)}


def ratio(a, b):
    return a["mean"] / b["mean"] if a and b and b["mean"] != 0 else None


def fmt(s, digits=None):
    """mean ± se in markdown (4 significant digits unless digits is given)."""
    if s is None:
        return "-"
    f = (lambda v: f"{v:.{digits}f}") if digits is not None else (lambda v: f"{v:.4g}")
    return f"{f(s['mean'])} ± {'-' if s['se'] is None else f(s['se'])}"


def fmt_ratio(r):
    return "-" if r is None else f"{r:.3g}"


def hours(seconds):
    return f"{seconds / 3600:.2f} h ({seconds} s)"


# ---- 1. collect ------------------------------------------------------------------------------------------------


def commit_of(rec):
    """The code a record's run ran: its `commit` file (a restored record's), else the commit of the worktree it ran in
    (bench/campaign.sh never moves its worktree to another commit); None outside a git checkout."""
    known = read(os.path.join(rec, "commit"))
    if known:
        return known
    cwd = read(os.path.join(rec, "cwd"))
    if not cwd or not os.path.isdir(cwd):
        return None
    proc = subprocess.run(["git", "-C", cwd, "rev-parse", "HEAD"], capture_output=True, text=True)
    return proc.stdout.strip() if proc.returncode == 0 else None


def records(campaign, sweeps):
    """The benchmark.sh records of the sweeps (only those of the given (env, exp_name) where one is given)."""
    found = []
    for sweep, only in sweeps:
        for cmd in sorted(glob.glob(os.path.join(campaign, "runs", "sweeps", sweep, "*", "cmd"))):
            rec = os.path.dirname(cmd)
            name = (read(os.path.join(rec, "name")) or "").splitlines()
            if len(name) < 3:  # {env}__{exp_name}__{seed}__{hash}
                name = os.path.basename(rec).rsplit("__", 1)[0].split("__")
            env, exp, seed = (name + ["", "", ""])[:3]
            if only and (env, exp) != only:
                continue
            run_dir = read(os.path.join(rec, "run_dir"))
            if run_dir and not os.path.isdir(run_dir):  # the campaign moved: its runs/ folder, by the run's name
                moved = os.path.join(campaign, "runs", os.path.basename(os.path.normpath(run_dir)))
                run_dir = moved if os.path.isdir(moved) else run_dir
            seconds = read(os.path.join(rec, "seconds"))
            found.append(
                dict(
                    sweep=sweep,
                    record=os.path.basename(rec),
                    env=env,
                    exp_name=exp,
                    seed=int(seed) if seed.isdigit() else None,
                    cmd=read(cmd),
                    exit_code=read(os.path.join(rec, "exit_code")),
                    seconds=int(seconds) if seconds and seconds.isdigit() else None,
                    host=read(os.path.join(rec, "host")),
                    run_dir=run_dir,
                    commit=commit_of(rec),
                )
            )
    return found


def event_files(run_dir):
    """The run's tensorboard event files, relative to run_dir (its subfolders' too, e.g. odt.py's pretrain/)."""
    found = []
    for root, dirs, files in os.walk(run_dir):
        dirs.sort()
        found += [
            os.path.relpath(os.path.join(root, f), run_dir) for f in sorted(files) if f.startswith("events.out.tfevents.")
        ]
    return found


def kept(tag, keeps):
    """Whether a study's copy keeps the tag: KEPT and the study's keeps (a name ending in / keeps the tags it starts)."""
    return any(tag.startswith(k) if k.endswith("/") else tag == k for k in KEPT + tuple(keeps))


def thinned(path, keeps=()):
    """The event file's bytes with its summaries cut to the kept tags (KEPT and keeps), so that the copies committed
    for a study stay small; every other record as it is, and an event whose values all go goes. Thinning a thinned
    file with the same keeps, or fewer, gives the bytes that thinning the original with them gives."""
    out = io.BytesIO()
    writer = RecordWriter(out)
    for raw in RawEventFileLoader(path).Load():
        event = event_pb2.Event.FromString(raw)
        if event.HasField("summary"):
            values = [v for v in event.summary.value if kept(v.tag, keeps)]
            if not values:
                continue
            if len(values) < len(event.summary.value):
                del event.summary.value[:]
                event.summary.value.extend(values)
                raw = event.SerializeToString()
        writer.write(raw)
    return out.getvalue()


def thin_copies(study, out, written):
    """--report-only: every event file under <out>/runs/<study>/ thinned in place to the study's kept tags (those that
    collect would have copied: no number a report reads changes), written only where its bytes change."""
    keeps = STUDIES[study].get("keeps", ())
    for path in sorted(glob.glob(os.path.join(out, "runs", study, "*", "**", "events.out.tfevents.*"), recursive=True)):
        data = thinned(path, keeps)
        if pathlib.Path(path).read_bytes() != data:
            pathlib.Path(path).write_bytes(data)
            written.append(path)


def collect(study, campaign, out, written, notes):
    """Copy the study's finished runs' event files and records into <out>/runs/<study>/; returns the records."""
    spec = STUDIES[study]
    recs = records(campaign, spec["sweeps"])
    dest_root = os.path.join(out, "runs", study)
    finished = [r for r in recs if r["exit_code"] == "0"]
    copied = []
    for r in finished:
        files = event_files(r["run_dir"]) if r["run_dir"] and os.path.isdir(r["run_dir"]) else []
        if not files:
            notes.append(f"{r['sweep']}/{r['record']}: finished, but no run folder with event files ({r['run_dir']})")
            continue
        folder = os.path.basename(os.path.normpath(r["run_dir"]))
        dest = os.path.join(dest_root, folder)
        for f in files:
            dst, data = os.path.join(dest, f), thinned(os.path.join(r["run_dir"], f), spec.get("keeps", ()))
            if os.path.isfile(dst) and pathlib.Path(dst).read_bytes() == data:
                continue
            os.makedirs(os.path.dirname(dst), exist_ok=True)
            pathlib.Path(dst).write_bytes(data)
            written.append(dst)
        for f in event_files(dest):  # mirror the run: an event file the run no longer has goes
            if f not in files:
                os.remove(os.path.join(dest, f))
                notes.append(f"removed {rel(os.path.join(dest, f))}: no longer in {r['run_dir']}")
        record = {k: r[k] for k in ("sweep", "record", "cmd", "seconds", "exit_code", "host", "run_dir", "commit")}
        write_json(os.path.join(dest, "record.json"), record, written, only_if_changed=True)
        copied.append(folder)
    if os.path.isdir(dest_root):  # a copy of a run that is no longer finished (or no longer this study's) goes
        for folder in sorted(os.listdir(dest_root)):
            if os.path.isdir(os.path.join(dest_root, folder)) and folder not in copied:
                shutil.rmtree(os.path.join(dest_root, folder))
                notes.append(f"removed {rel(os.path.join(dest_root, folder))}: not a finished run of the sweep now")
    meta = {
        "sweeps": [s for s, _ in spec["sweeps"]],
        "records": len(recs),
        "finished": len(finished),
        "copied": len(copied),
        "planned": spec["planned"],
        "unfinished": [
            f"{r['sweep']}/{r['record']}" + ("" if r["exit_code"] is None else f" (exit {r['exit_code']})")
            for r in recs
            if r["exit_code"] != "0"
        ],
    }
    write_json(os.path.join(dest_root, "records.json"), meta, written, only_if_changed=True)
    return meta


# ---- 2, 3. report and summary ----------------------------------------------------------------------------------


def status_line(meta, copied):
    """What the summary says about how far the study's sweep is."""
    if meta is None:  # --report-only without a records.json: only the copies are known
        return f"{copied} finished runs in the copied runs (no records.json: the sweep's counts are unknown)"
    k, n, p = meta["finished"], meta["records"], meta["planned"]
    plans = f"the sweep plans {p}" + ("" if n else "; it has not started: no records yet")
    if k == 0:
        return f"no finished run yet: {k} of {n} runs finished ({plans})"
    if k < max(n, p):
        return f"{k} of {n} runs finished ({plans}); the report covers the finished ones"
    return f"all {k} runs finished"


def group_name(study, label, runs):
    """The name a summary gives a group: rq2 by its sharing, rq3 by its grid values, others by their grid labels."""
    run = runs[0]
    suffix = label[len(run.exp_name) :] if label.startswith(run.exp_name) else ""
    suffix = suffix[suffix.index(",") :] if "," in suffix else ""  # group-by auto's ",key=value", not its "+key=value"
    if study == "rq2_sharing":
        return (run.args.get("sharing") or dict(logs.grid_labels(run.exp_name)).get("sharing", "separate")) + suffix
    if study in ("rq3_slicing", "rq3_masking") and logs.grid_labels(run.exp_name):
        return "+".join(v for _, v in logs.grid_labels(run.exp_name)) + suffix
    if study == "appb_scaling":  # two agents at one preset: the agent stays in the name
        return label
    return label.split("+", 1)[1] if "+" in run.exp_name else label


def run_record(run):
    return json.loads(read(os.path.join(run.path, "record.json")) or "{}")


def return_rows(study, rows, groups):
    out = []
    for row in rows:
        runs = groups[(row["env"], row["group"])]
        s = row.get(RETURN_TAG)
        out.append(
            {
                "name": group_name(study, row["group"], runs),
                "env": row["env"],
                "group": row["group"],
                "n": row["n"],
                "seeds": row["seeds"],
                "runs": [os.path.basename(r.path) for r in runs],
                "steps": s and s["steps"],
                "steps_max": s and s["steps_max"],
                "final": s and {"mean": s["final"], "se": s["final_se"] if s["n"] > 1 else None, "n": s["n"]},
                "best": s and {"mean": s["best"], "se": s["best_se"] if s["n"] > 1 else None, "n": s["n"]},
            }
        )
    return out


def wall_time(runs):
    recs = [(os.path.basename(r.path), run_record(r).get("seconds")) for r in runs]
    timed = [(name, s) for name, s in recs if s is not None]
    longest = max(timed, key=lambda t: t[1]) if timed else (None, None)
    hosts = sorted({h for r in runs for h in [run_record(r).get("host")] if h})
    commits = collections.Counter((run_record(r).get("commit") or "unknown")[:7] for r in runs)
    return {
        "runs": len(runs),
        "runs_timed": len(timed),
        "seconds_total": sum(s for _, s in timed),
        "longest_seconds": longest[1],
        "longest_run": longest[0],
        "hosts": hosts,
        "commits": dict(sorted(commits.items())),
    }


def by_env(named, reference):
    """{env: the entry named `reference`} of a list of entries with env and name."""
    return {e["env"]: e for e in named if e["name"] == reference}


def rq2_grad_norms(study, groups):
    """Per group and backbone tag: the median and the max over each run's logged grad norm, mean +- s.e. over seeds;
    and the ratios of those means to the separate group's (same env)."""
    entries = []
    for (env, label), runs in groups.items():
        name = group_name(study, label, runs)
        for tag in GRAD_TAGS:
            logged = [r.scalars[tag][1] for r in runs if tag in r.scalars and len(r.scalars[tag][1])]
            entries.append(
                {
                    "env": env,
                    "name": name,
                    "tag": tag,
                    "n": len(logged),
                    "median": stat([float(np.median(v)) for v in logged]),
                    "max": stat([float(v.max()) for v in logged]),
                }
            )
    ratios = {}
    for e in entries:
        ref = next((x for x in entries if x["env"] == e["env"] and x["tag"] == e["tag"] and x["name"] == "separate"), None)
        e["median_ratio_to_separate"] = ratio(e["median"], ref and ref["median"])
        e["max_ratio_to_separate"] = ratio(e["max"], ref and ref["max"])
        if e["name"] != "separate":
            pair = ratios.setdefault(e["env"], {}).setdefault(f"{e['name']}/separate", {})
            pair[e["tag"]] = {"median": e["median_ratio_to_separate"], "max": e["max_ratio_to_separate"]}
    return entries, ratios


WINDOW = 10000  # env steps per row of rq2's windowed table


def rq2_windows(study, groups):
    """Per group and 10k-step window: each run's median of each backbone's grad norm and of Q1(s, a) on the sampled
    batch (losses/qf1_values: the Q scale, which a critic-loss gradient grows with), mean over seeds."""
    out = []
    for (env, label), runs in groups.items():
        name = group_name(study, label, runs)
        last = max((int(r.scalars[t][0][-1]) for r in runs for t in GRAD_TAGS + (Q_TAG,) if t in r.scalars), default=0)
        for start in range(0, last, WINDOW):
            row = {"env": env, "name": name, "steps": [start, start + WINDOW]}
            for tag in GRAD_TAGS + (Q_TAG,):
                medians = []
                for r in runs:
                    if tag in r.scalars:
                        steps, values = r.scalars[tag]
                        inside = values[(steps > start) & (steps <= start + WINDOW)]
                        medians.append(float(np.median(inside)) if len(inside) else None)
                row[tag] = stat(medians)
            if any(row[t] for t in GRAD_TAGS + (Q_TAG,)):
                out.append(row)
    return out


def rq3_slicing(study, groups):
    """Per group: the mean early reward of the first context-1 eval steps (never trained by within-episode slicing)
    and of the steps after, at each run's last evaluation; the update time (each run's median over its log windows) and
    its ratio to within_episode's."""
    early, update = [], []
    for (env, label), runs in groups.items():
        name = group_name(study, label, runs)
        ks, table = figures.early_rewards(runs)
        contexts = {r.args.get("context_len") for r in runs}
        context = int(contexts.pop()) if len(contexts) == 1 and str(next(iter(contexts), "")).isdigit() else 10
        first = [k for k in ks if k < context - 1]
        later = [k for k in ks if k >= context - 1]
        last_steps = []
        for r in runs:
            tags = [t for t in r.scalars if figures.EARLY_TAG.match(t)]
            last_steps.append(int(max(r.scalars[t][0][-1] for t in tags)) if tags else None)

        def mean_over(i, cols):
            vals = [table[i, k] for k in cols if not math.isnan(table[i, k])]
            return sum(vals) / len(vals) if vals else None

        early.append(
            {
                "env": env,
                "name": name,
                "n": sum(s is not None for s in last_steps),
                "context_len": context,
                "first_steps": [first[0], first[-1]] if first else None,
                "later_steps": [later[0], later[-1]] if later else None,
                "eval_steps": last_steps,
                "first": stat([early_first(r, "last") for r in runs]) if first else None,  # the verdicts' measure
                "later": stat([mean_over(i, later) for i in range(len(runs))]) if later else None,
            }
        )
        logged = [r.scalars[UPDATE_TAG][1] for r in runs if UPDATE_TAG in r.scalars and len(r.scalars[UPDATE_TAG][1])]
        update.append({"env": env, "name": name, "n": len(logged), "update_time": stat([float(np.median(v)) for v in logged])})
    for e in update:
        ref = by_env(update, "within_episode").get(e["env"])
        e["ratio_to_within_episode"] = ratio(e["update_time"], ref and ref["update_time"])
    return early, update


MEASURES = {
    "final": "final eval return",
    "best": "best eval return after learning starts",
    "early_first:last": "mean reward of the first context-1 eval steps, last evaluation",
    "early_first:all": "mean reward of the first context-1 eval steps, every evaluation after learning starts",
}


def measure_name(measure):
    return MEASURES.get(measure) or f"median of {measure.split(':', 1)[1]} over the run"


def early_first(run, which):
    """A run's mean eval/early_reward_KK over the first context-1 steps (which within-episode slicing never trains):
    at its last evaluation ("last") or averaged over every evaluation after learning starts ("all")."""
    context = int(float(run.args.get("context_len", 10)))
    tags = {int(m.group(1)): t for t in run.scalars for m in [figures.EARLY_TAG.match(t)] if m}
    first = [tags[k] for k in sorted(tags) if k < context - 1]
    if not first:
        return None
    steps = sorted(set.intersection(*(set(run.scalars[t][0].tolist()) for t in first)))
    steps = steps[-1:] if which == "last" else [x for x in steps if x > table.learning_starts(run)]
    per_eval = [np.mean([run.scalars[t][1][run.scalars[t][0] == x][-1] for t in first]) for x in steps]
    return float(np.mean(per_eval)) if per_eval else None


def measure_values(measure, runs):
    """One value per run of a claim's measure (None where the run did not log it): "final" (the last eval return),
    "best" (the highest eval return after learning starts), "median:TAG" (the median of TAG over the run), or
    "early_first:last|all" (early_first)."""
    out = []
    for r in runs:
        if measure in ("final", "best"):
            steps, values = r.scalars.get(RETURN_TAG, (np.array([]), np.array([])))
            v = (
                None
                if not len(values)
                else values[-1]
                if measure == "final"
                else table.best_after_learning_starts(r, steps, values)
            )
        elif measure.startswith("median:"):
            tag = measure.split(":", 1)[1]
            v = np.median(r.scalars[tag][1]) if tag in r.scalars and len(r.scalars[tag][1]) else None
        elif measure.startswith("early_first:"):
            v = early_first(r, measure.split(":", 1)[1])
        else:
            raise ValueError(f"unknown measure {measure!r}")
        out.append(None if v is None else float(v))
    return out


def verdicts(study, groups):
    """Each claim of the study with its arms' per-seed values and bench/verdict.py's verdict on them."""
    named = {(env, group_name(study, label, runs)): runs for (env, label), runs in groups.items()}
    out = []
    for c in STUDIES[study].get("claims", []):
        a, b = (named.get((c["env"], arm), []) for arm in (c["a"], c["b"]))
        va, vb = measure_values(c["measure"], a), measure_values(c["measure"], b)
        out.append(
            dict(
                c,
                seeds_a=[r.seed for r in a],
                seeds_b=[r.seed for r in b],
                values_a=va,
                values_b=vb,
                mean_a=stat(va),
                mean_b=stat(vb),
                **verdict.verdict(va, vb, c["kind"]),
            )
        )
    return out


def report(study, out, command, report_only, meta, written, notes):
    """The results report of <out>/runs/<study> into <out>/<study>/ and the study's summary; False on an error."""
    spec = STUDIES[study]
    runs_dir, report_dir = os.path.join(out, "runs", study), os.path.join(out, study)
    if report_only or meta is None:
        meta = json.loads(read(os.path.join(runs_dir, "records.json")) or "null")
    run_dirs = logs.find_run_dirs([runs_dir])[0] if os.path.isdir(runs_dir) else []
    summary = {
        "study": study,
        "what": spec["what"],
        "sweeps": [s for s, _ in spec["sweeps"]],
        "runs": rel(runs_dir),
        "status": status_line(meta, len(run_dirs)),
        "records": meta,
    }
    ok = True
    max_step = ["--max-step", str(spec["max_step"])] if spec.get("max_step") else []  # longer runs read at the budget
    if run_dirs:
        captured = io.StringIO()
        try:
            with contextlib.redirect_stdout(captured):
                results_main(["report", rel(runs_dir), "--out", rel(report_dir)] + max_step)
        except SystemExit as e:  # e.g. a seed repeated within a group
            ok = False
            summary["error"] = f"python -m results report failed: {e}"
            notes.append(f"{study}: {summary['error']}")
        for line in captured.getvalue().splitlines():
            if line.startswith("wrote "):
                written.append(line[len("wrote ") :])
        if ok:
            print(captured.getvalue().split("\nwrote ")[0].rstrip())
            runs = logs.load_runs([runs_dir], max_step=spec.get("max_step"))[0]
            groups = logs.group_runs(runs)
            rows = json.loads(read(os.path.join(report_dir, "table.json")))
            summary["report"] = rel(report_dir)
            summary["groups"] = return_rows(study, rows, groups)
            summary["wall_time"] = wall_time(runs)
            if study == "rq2_sharing":
                summary["grad_norms"], summary["grad_norm_ratios"] = rq2_grad_norms(study, groups)
                summary["windows"] = rq2_windows(study, groups)
            if study in ("rq3_slicing", "rq3_masking"):
                summary["early_rewards"], summary["update_time"] = rq3_slicing(study, groups)
            summary["verdicts"] = verdicts(study, groups)
    write_json(os.path.join(report_dir, "summary.json"), summary, written)
    write_text(os.path.join(report_dir, "summary.md"), summary_md(summary, command, report_dir), written)
    return ok


def verdict_table(verdicts, measure_label, digits=None, env=True):
    """A summary's verdict table in markdown lines: each claim's arms, their means over seeds (fmt's digits), d and its
    standard error (3 decimals, 1 from |d| = 10), the verdict; measure_label names a verdict's measure."""
    cols = ["claim"] + ["env"] * env + ["measure", "A", "B", "A (seeds)", "B (seeds)", "d ± s.e.", "verdict"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for v in verdicts:
        seeds = lambda m, k: f"{fmt(m, digits)} ({','.join(str(x) for x in v[k])})" if m else "-"  # noqa: E731
        d = "-" if v["verdict"] == verdict.NOT_MEASURED else verdict.fmt(v, 3 if abs(v["d"]) < 10 else 1)
        cells = [v["claim"]] + [v["env"]] * env + [measure_label(v["measure"]), v["a"], v["b"]]
        cells += [seeds(v["mean_a"], "seeds_a"), seeds(v["mean_b"], "seeds_b"), d, f"**{v['verdict']}**"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def summary_md(s, command, report_dir):
    lines = [f"# {s['study']}", "", s["what"] + ".", "", f"Runs: {s['status']}."]
    meta = s.get("records")
    if meta and meta["unfinished"]:
        lines += ["", f"Not finished ({len(meta['unfinished'])}):", ""] + [f"- {u}" for u in meta["unfinished"]]
    if s.get("error"):
        lines += ["", "Error:", "", "```", s["error"], "```"]
    if s.get("groups"):
        figs = sorted(os.path.basename(p) for p in glob.glob(os.path.join(report_dir, "*.png")))
        lines += [
            "",
            f"The results report of the copied runs (`{s['runs']}`): [table.md](table.md), "
            + ", ".join(f"[{f}]({f})" for f in figs)
            + ".",
            "",
            "## Eval return",
            "",
            "Mean ± standard error over seeds; final: each run's last evaluation, best: its best one after its learning "
            "starts (an evaluation before it scores the untrained policy).",
            "",
            "| env | group | report group | seeds | steps | final | best |",
            "|---|---|---|---|---|---|---|",
        ]
        for g in s["groups"]:
            steps = (
                "-" if g["steps"] is None else str(g["steps"]) + ("" if g["steps"] == g["steps_max"] else f"-{g['steps_max']}")
            )
            seeds = f"{g['n']} ({','.join(str(x) for x in g['seeds'])})"
            lines.append(
                f"| {g['env']} | {g['name']} | {g['group']} | {seeds} | {steps} | {fmt(g['final'], 1)} | {fmt(g['best'], 1)} |"
            )
        w = s["wall_time"]
        longest = "-" if w["longest_run"] is None else f"`{w['longest_run']}`, {hours(w['longest_seconds'])}"
        lines += [
            "",
            "## Wall time",
            "",
            f"Sum of the runs' seconds: {hours(w['seconds_total'])} over {w['runs_timed']} of {w['runs']} runs; "
            f"the longest run: {longest}. "
            f"Hosts: {', '.join(w['hosts']) or '-'}. Code (commit: runs): "
            f"{', '.join(f'{c}: {n}' for c, n in w['commits'].items()) or '-'}. The campaign runs 2 runs at a time "
            f"(bench/campaign.sh: two lanes of sweeps, --workers 1 each), each on OMP_NUM_THREADS={THREADS}.",
        ]
    if s.get("grad_norms"):
        lines += [
            "",
            "## RQ2: backbone gradient norms",
            "",
            "Per run the median and the max of the logged grad norm over the run; mean ± s.e. over seeds; "
            "the ratios are of those means to the separate group's.",
            "",
            "| env | group | tag | n | median | max | median / separate | max / separate |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for e in s["grad_norms"]:
            lines.append(
                f"| {e['env']} | {e['name']} | {e['tag']} | {e['n']} | {fmt(e['median'])} | {fmt(e['max'])} | "
                f"{fmt_ratio(e['median_ratio_to_separate'])} | {fmt_ratio(e['max_ratio_to_separate'])} |"
            )
    if s.get("windows"):
        lines += [
            "",
            "## RQ2: gradient norms and the Q scale, per 10k-step window",
            "",
            "Per run the median over the window's logged updates, mean ± s.e. over seeds. Q1: losses/qf1_values, the "
            "critic's value of the sampled batch; a critic-loss gradient scales with it, so a critic backbone's norm is "
            "read beside it.",
            "",
            "| env | group | steps | critic backbone grad norm | actor backbone grad norm | Q1 |",
            "|---|---|---|---|---|---|",
        ]
        for w in s["windows"]:
            cells = [fmt(w[t], 3 if w[t] and abs(w[t]["mean"]) < 10 else 1) for t in GRAD_TAGS + (Q_TAG,)]
            lines.append(
                f"| {w['env']} | {w['name']} | {w['steps'][0] // 1000}k-{w['steps'][1] // 1000}k | " + " | ".join(cells) + " |"
            )
    if s.get("early_rewards"):
        lines += [
            "",
            "## RQ3: early-episode rewards and update time",
            "",
            "Per run the mean of eval/early_reward_KK over the first context-1 steps of an eval episode (which "
            "within-episode slicing never trains) and over the steps after, at the run's last evaluation; mean ± s.e. "
            "over seeds. Update time: charts/update_time (seconds of update per env step), each run's median over its log "
            "windows (a window in which the run was paused or the machine busy counts once, not by its length).",
            "",
            "| env | group | n | first steps | mean reward | later steps | mean reward | update time (s) | / within_episode |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        update = {(u["env"], u["name"]): u for u in s["update_time"]}
        for e in s["early_rewards"]:
            u = update[(e["env"], e["name"])]
            first = "-" if e["first_steps"] is None else "%02d..%02d" % tuple(e["first_steps"])
            later = "-" if e["later_steps"] is None else "%02d..%02d" % tuple(e["later_steps"])
            lines.append(
                f"| {e['env']} | {e['name']} | {e['n']} | {first} | {fmt(e['first'], 3)} | {later} | {fmt(e['later'], 3)} | "
                f"{fmt(u['update_time'])} | {fmt_ratio(u['ratio_to_within_episode'])} |"
            )
    if s.get("verdicts"):
        lines += [
            "",
            "## Verdicts",
            "",
            "REPRODUCTION.md's rule (bench/verdict.py): d = mean(A) − mean(B) with Welch's standard error over seeds; "
            "resolved when |d| > 2 s.e. and d's sign holds in more than half of the seed pairs. A claim that A is "
            "higher holds when resolved with d > 0, does not hold when resolved with d < 0, is direction consistent, "
            "not resolved when d > 0 otherwise, and no difference detected when d ≤ 0 otherwise; a parity claim is no "
            "difference detected or (resolved) does not hold; an arm with fewer than 2 seeds is not measured.",
            "",
        ] + verdict_table(s["verdicts"], measure_name)
    return "\n".join(lines + [""] + provenance(command, THREADS))


# ---- restore: a new machine's campaign skips the runs that finished on another ---------------------------------


def restore(campaign, out, python, notes):
    """Rebuild the campaign's records of the finished runs copied under <out>/runs/ (committed), with their event files.

    A new machine's campaign worktree has no runs: without this, bench/campaign.sh would run every finished run again.
    Each restored record has exit_code 0 (benchmark.sh skips it) and its run's event files in <campaign>/runs/, so that
    collect finds it as before. Its command is the copied one with the campaign's python as its first word (what
    campaign.sh runs), and its record folder is named by that command's hash, as benchmark.sh names the record it plans.
    The latent study's copies are not restored: they are reruns of study runs, made in a worktree of their own for
    their final models, under the sweep and record names of the runs they rerun, so that restoring them would put a
    rerun in place of the study's own run. A run two studies share is restored from the copy with the most bytes of
    event files: the one that keeps the most tags (the studies' keeps nest), so that either study's collect finds its
    tags in it. Returns the records restored."""
    restored, seen = [], set()
    paths = sorted(glob.glob(os.path.join(out, "runs", "*", "*", "record.json")))
    paths = [p for p in paths if os.path.basename(os.path.dirname(os.path.dirname(p))) != "latent"]
    size = lambda p: sum(os.path.getsize(os.path.join(os.path.dirname(p), f)) for f in event_files(os.path.dirname(p)))  # noqa: E731
    for path in sorted(paths, key=lambda p: -size(p)):  # stable: equal sizes keep the paths' order
        r = json.loads(read(path))
        if r.get("exit_code") != "0":
            continue
        env_exp_seed, old_hash = r["record"].rsplit("__", 1)
        cmd = shlex.quote(python) + " " + r["cmd"].split(" ", 1)[1]  # the same command line under this python
        digest = hashlib.md5(cmd.encode()).hexdigest()[:8]  # benchmark.sh: printf '%s' "$line" | md5sum | cut -c1-8
        rec = os.path.join(campaign, "runs", "sweeps", r["sweep"], f"{env_exp_seed}__{digest}")
        if rec in seen:  # a run two studies share (study 1's separate runs are study 2's)
            continue
        seen.add(rec)
        if read(os.path.join(rec, "exit_code")) == "0":
            notes.append(f"restore: {rel(rec)} finished here already: left as it is")
            continue
        run_dir = os.path.join(campaign, "runs", os.path.basename(os.path.dirname(path)))
        os.makedirs(rec, exist_ok=True)
        for f in event_files(os.path.dirname(path)):
            os.makedirs(os.path.dirname(os.path.join(run_dir, f)), exist_ok=True)
            shutil.copy2(os.path.join(os.path.dirname(path), f), os.path.join(run_dir, f))
        m = re.match(r"(.*)__(.+)__(\d+)$", env_exp_seed)
        files = {
            "cmd": cmd,
            "cwd": campaign,
            "name": "\n".join(m.groups()) if m else "",
            "seconds": str(r["seconds"]),
            "host": r["host"],
            "run_dir": run_dir,
            "commit": r.get("commit") or "",
            "log": f"restored by bench/paper.py --restore from {rel(os.path.dirname(path))}: the run finished on "
            f"{r['host']} in {r['seconds']} s (record {r['sweep']}/{r['record']}); its checkpoints stayed there",
            "started": "",
            "exit_code": "0",  # written last, as benchmark.sh does: a record with an exit_code is complete
        }
        for name, text in files.items():
            with open(os.path.join(rec, name), "w") as f:
                f.write(text + "\n" if text else "")
        restored.append(rec)
        if digest != old_hash:
            notes.append(f"restore: {r['sweep']}/{r['record']} is {os.path.basename(rec)} here (python {python})")
    return restored


# ---- the latent study ------------------------------------------------------------------------------------------


def model_runs(campaign, sweep, only):
    """seed -> the finished run's final model (*.cleanrl_model) and its record, for the (env, exp_name) of a sweep."""
    found = {}
    for r in records(campaign, [(sweep, only)]):
        models = sorted(glob.glob(os.path.join(r["run_dir"], "*.cleanrl_model"))) if r["run_dir"] else []
        if r["exit_code"] == "0" and models and r["seed"] is not None:
            found.setdefault(r["seed"], (models[0], r))
    return found


def copy_run(r, dest_root, written):
    """A finished record's run: its event files (thinned to KEPT) and record.json into dest_root/<run folder>/ (as
    collect copies)."""
    dest = os.path.join(dest_root, os.path.basename(os.path.normpath(r["run_dir"])))
    for f in event_files(r["run_dir"]):
        dst, data = os.path.join(dest, f), thinned(os.path.join(r["run_dir"], f))
        if not (os.path.isfile(dst) and pathlib.Path(dst).read_bytes() == data):
            os.makedirs(os.path.dirname(dst), exist_ok=True)
            pathlib.Path(dst).write_bytes(data)
            written.append(dst)
    record = {k: r[k] for k in ("sweep", "record", "cmd", "seconds", "exit_code", "host", "run_dir", "commit")}
    write_json(os.path.join(dest, "record.json"), record, written, only_if_changed=True)


def latent_contrasts(campaign, folder, report_only, written, notes):
    """Study 5's h-space contrasts (STUDIES["latent"]["contrasts"]), one python -m results latent per contrast and
    seed into <folder>/contrast_<name>_<seed>.json (its rows and how they were made), rerun only where a model
    changed; --report-only reads the files alone. Returns (made, ok): the files' contents, sorted."""
    spec, ok = STUDIES["latent"], True
    if not report_only:
        agent = os.path.join(campaign, "td3_gpt.py")  # the script that trained the models (the campaign's commit)
        for name, models in spec["contrasts"].items():
            found = [model_runs(campaign, sweep, only) for sweep, only in models]
            for seed in sorted(set.intersection(*(set(f) for f in found))):
                paths = [f[seed][0] for f in found]
                for f in found:  # the models' runs, as the studies' finished runs are kept (a model reruns a study's seed)
                    copy_run(f[seed][1], os.path.join(os.path.dirname(folder), "runs", "latent"), written)
                key = [{"model": m, "size": os.stat(m).st_size, "mtime": int(os.stat(m).st_mtime)} for m in paths]
                path = os.path.join(folder, f"contrast_{name}_{seed}.json")
                if (json.loads(read(path) or "null") or {}).get("key") == key:
                    continue
                os.makedirs(folder, exist_ok=True)
                rows_path = path + ".rows"
                cmd = [sys.executable, "-m", "results", "latent", *paths, "--json", rows_path]
                cmd += ["--agent", agent] if os.path.isfile(agent) else []
                print(f"[latent] {shlex.join(cmd)}", flush=True)
                start = time.time()
                proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
                if proc.returncode != 0:
                    ok = False
                    notes.append(
                        f"latent: contrast {name}, seed {seed}: python -m results latent failed "
                        f"(exit {proc.returncode}): {proc.stderr.strip()[-2000:]}"
                    )
                    continue
                rows = json.loads(read(rows_path))
                os.remove(rows_path)
                made = dict(
                    contrast=name,
                    seed=seed,
                    key=key,
                    records=[f"{f[seed][1]['sweep']}/{f[seed][1]['record']}" for f in found],
                    commits=[f[seed][1]["commit"] for f in found],
                    command=shlex.join(["python"] + cmd[1 : cmd.index("--json")] + cmd[cmd.index("--json") + 2 :]),
                    seconds=round(time.time() - start, 1),
                    date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
                    rows=rows,
                )
                write_json(path, made, written)
    made = [json.loads(read(p)) for p in glob.glob(os.path.join(folder, "contrast_*.json"))]
    return sorted(made, key=lambda m: (list(spec["contrasts"]).index(m["contrast"]), m["seed"])), ok


def latent_row(made, arm):
    """A contrast file's "same contexts" row of a model (its index) or of the untrained weights."""
    same = [r for r in made["rows"] if r["view"] == "same contexts"]
    return same[-1] if arm == "untrained" else same[arm]


def latent_verdicts(made):
    """Each of study 5's claims on each measure: its per-seed values (one per contrast file) and the rule's verdict."""
    out = []
    for text, contrast, a, b, kind, measures in STUDIES["latent"]["latent_claims"]:
        files = [m for m in made if m["contrast"] == contrast]
        for measure in measures:
            va, vb = ([latent_row(m, arm)[measure] for m in files] for arm in (a, b))
            seeds = [m["seed"] for m in files]
            arm_name = lambda arm: arm if arm == "untrained" else STUDIES["latent"]["contrasts"][contrast][arm][1][1]  # noqa: E731
            out.append(
                dict(
                    claim=text,
                    env=HC,
                    a=arm_name(a),
                    b=arm_name(b),
                    kind=kind,
                    measure=measure,
                    seeds_a=seeds,
                    seeds_b=seeds,
                    values_a=va,
                    values_b=vb,
                    mean_a=stat(va),
                    mean_b=stat(vb),
                    **verdict.verdict(va, vb, kind),
                )
            )
    return out


def latent(campaign, out, command, report_only, written, notes):
    """t-SNE of one finished td3_gpt HalfCheetah-v4 run's final model into <out>/latent/tsne.png (kept if none)."""
    spec = STUDIES["latent"]
    folder = os.path.join(out, "latent")
    png, info_path = os.path.join(folder, "tsne.png"), os.path.join(folder, "tsne.json")
    made = json.loads(read(info_path) or "null")
    summary = {"study": "latent", "what": spec["what"], "sweeps": [s for s, _ in spec["sweeps"]], "records": None}
    ok = True
    candidates = []
    if not report_only:
        recs = records(campaign, spec["sweeps"])
        finished = [r for r in recs if r["exit_code"] == "0"]
        candidates = sorted(
            (r for r in finished if r["run_dir"] and os.path.isfile(os.path.join(r["run_dir"], MODEL))),
            key=lambda r: (r["seed"] is None, r["seed"]),
        )
        summary["records"] = {
            "records": len(recs),
            "finished": len(finished),
            "with_model": len(candidates),
            "planned": spec["planned"],
        }
        which = f"study mujoco's {SEPARATE[1]} {SEPARATE[0]} runs; the sweep plans {spec['planned']}"
        if not finished:
            summary["status"] = f"no finished run yet: 0 of {len(recs)} runs finished ({which})"
        else:
            summary["status"] = (
                f"{len(finished)} of {len(recs)} runs finished, {len(candidates)} with the final model {MODEL} ({which})"
            )
    if candidates:
        r = candidates[0]
        model = os.path.join(r["run_dir"], MODEL)
        st = os.stat(model)
        key = {"model": model, "model_size": st.st_size, "model_mtime": int(st.st_mtime)}
        if made and os.path.isfile(png) and all(made.get(k) == v for k, v in key.items()):
            summary["tsne"] = f"tsne.png is up to date: made from {made['run']} ({made['date']})"
        else:
            agent = os.path.join(campaign, "td3_gpt.py")  # the script that trained the model (the campaign's commit)
            cmd = [sys.executable, "-m", "results", "tsne", model, "--out", png]
            cmd += ["--agent", agent] if os.path.isfile(agent) else []
            os.makedirs(folder, exist_ok=True)
            print(f"[tsne] {shlex.join(cmd)}", flush=True)
            start = time.time()
            proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
            if proc.returncode != 0:
                ok = False
                summary["error"] = f"python -m results tsne failed (exit {proc.returncode}): {proc.stderr.strip()[-2000:]}"
                notes.append(f"latent: {summary['error']}")
                summary["tsne"] = "the t-SNE failed: " + (
                    "kept the existing tsne.png" if os.path.isfile(png) else "no tsne.png"
                )
                if made and os.path.isfile(png):
                    summary["tsne"] += f", made from {made['run']} ({made['date']})"
            else:
                m = re.search(r": (\d+) steps of (\d+) episodes, eval return (\S+)", proc.stdout)
                made = dict(
                    key,
                    run=os.path.basename(os.path.normpath(r["run_dir"])),
                    record=f"{r['sweep']}/{r['record']}",
                    record_cmd=r["cmd"],
                    record_seconds=r["seconds"],
                    agent=rel(agent) if os.path.isfile(agent) else None,
                    command=shlex.join(["python"] + cmd[1:]),
                    steps=int(m.group(1)) if m else None,
                    episodes=int(m.group(2)) if m else None,
                    eval_return=float(m.group(3)) if m else None,
                    seconds=round(time.time() - start, 1),
                    date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
                )
                write_json(info_path, made, written)
                written.append(png)
                summary["tsne"] = f"made tsne.png from {made['run']}"
    elif os.path.isfile(png):
        why = "--report-only" if report_only else "no finished run's final model"
        summary["tsne"] = f"{why}: kept the existing tsne.png" + (
            f", made from {made['run']} ({made['date']})" if made else ""
        )
    else:
        summary["tsne"] = "no tsne.png yet" + (" (--report-only: the campaign was not read)" if report_only else "")
    if report_only:  # the copies of study mujoco's runs say how many of the t-SNE's candidate runs finished
        copies = glob.glob(os.path.join(out, "runs", "mujoco", f"{SEPARATE[0]}__{SEPARATE[1]}__*", "record.json"))
        summary["status"] = (
            f"{len(copies)} of study mujoco's {SEPARATE[1]} {SEPARATE[0]} runs finished (its copied runs; --report-only: "
            "the campaign's models were not read)"
        )
    summary["made"] = made if os.path.isfile(png) else None
    contrasts, contrasts_ok = latent_contrasts(campaign, folder, report_only, written, notes)
    ok = ok and contrasts_ok
    summary["contrasts"] = [{k: v for k, v in m.items() if k != "rows"} for m in contrasts]
    summary["verdicts"] = latent_verdicts(contrasts)
    write_json(os.path.join(folder, "summary.json"), summary, written)
    lines = ["# latent", "", spec["what"] + ".", "", f"Runs: {summary['status']}.", "", f"t-SNE: {summary['tsne']}."]
    if summary.get("error"):
        lines += ["", "Error:", "", "```", summary["error"], "```"]
    if summary["made"]:
        m = summary["made"]
        agent = f"`{m['agent']}`" if m["agent"] else "the repository's (results tsne's default)"
        lines += [
            "",
            "![t-SNE of h_t](tsne.png)",
            "",
            f"- run: `{m['run']}` (record `{m['record']}`, {m['record_seconds']} s): `{m['record_cmd']}`",
            f"- model: `{m['model']}`; agent script: {agent}",
            f"- t-SNE: {m['steps']} steps of {m['episodes']} deterministic eval episodes, eval return {m['eval_return']}, "
            f"{m['seconds']} s: `{m['command']}` ({m['date']})",
        ]
    lines += ["", "## h-space contrasts", ""]
    if not contrasts:
        lines.append("No contrast yet: no seed has a final model of every model of a contrast.")
    else:
        lines += [
            "Per contrast and seed, `python -m results latent` on the models' final checkpoints: every model's actor "
            "backbone and the first model's agent with fresh weights (torch seed 0) read the same contexts (the first "
            "model's 5 deterministic eval episodes), each h_t scored against the first model's 6 action clusters, so "
            "that the rows differ only in the weights that map a context to h. Measures (results/tsne.py's structure): "
            "the share of each h_t's 10 nearest neighbours in its action cluster (chance: the clusters' squared "
            "shares), the clusters' silhouette in h-space and the adjusted mutual information of k-means clusters of h "
            "with them. Return: each model's own deterministic return over 5 episodes.",
            "",
            "| contrast | seed | model | return | 10-NN agreement (chance) | silhouette | AMI | commit |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for m in contrasts:
            same = [r for r in m["rows"] if r["view"] == "same contexts"]
            for i, r in enumerate(same):
                name = "untrained (fresh weights)" if i == len(same) - 1 else f"`{r['exp_name']}`"
                commit = "-" if i == len(same) - 1 else (m["commits"][i] or "-")[:7]
                lines.append(
                    f"| {m['contrast']} | {m['seed']} | {name} | {r['return']:.1f} | {r['knn_agreement']:.3f} "
                    f"({r['knn_chance']:.3f}) | {r['silhouette']:.3f} | {r['ami']:.3f} | {commit} |"
                )
        lines += [""] + [
            f"- {m['contrast']}, seed {m['seed']}: `{m['command']}` ({m['seconds']} s, {m['date']})" for m in contrasts
        ]
    lines += [
        "",
        "## Verdicts",
        "",
        "REPRODUCTION.md's rule (bench/verdict.py) over seeds, one value per seed and model; an arm with fewer than 2 "
        "seeds is not measured.",
        "",
    ] + verdict_table(summary["verdicts"], LATENT_MEASURES.get, digits=3, env=False)
    write_text(os.path.join(folder, "summary.md"), "\n".join(lines + [""] + provenance(command, THREADS)), written)
    return ok


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--campaign", default=os.path.join(BENCH, "work", "campaign"), help="the campaign's worktree")
    p.add_argument("--out", default=os.path.join(BENCH, "results", "paper"), help="where the copies, reports, summaries go")
    p.add_argument("--report-only", action="store_true", help="skip collecting: rebuild from <out>/runs/ alone")
    p.add_argument("--study", nargs="+", choices=list(STUDIES), default=list(STUDIES), help="only these studies")
    p.add_argument(
        "--restore",
        action="store_true",
        help="on a new machine, before bench/campaign.sh: rebuild the campaign's records of the finished runs in "
        "<out>/runs/ (their event files too), so that the campaign skips them; then exit",
    )
    p.add_argument(
        "--python",
        default=os.path.join(REPO, ".venv", "bin", "python"),
        help="with --restore: the python the campaign runs (bench/campaign.sh's PYTHON), the first word of each command",
    )
    options = p.parse_args()
    command = shlex.join(["python", rel(sys.argv[0])] + sys.argv[1:])
    campaign, out = os.path.abspath(options.campaign), os.path.abspath(options.out)
    os.chdir(REPO)  # the report's files name the copies relative to the repository (see rel)
    if options.restore:
        if not os.path.isdir(campaign):
            p.error(f"--campaign {options.campaign}: no such folder (bench/campaign.sh COMMIT makes the worktree first)")
        notes = []
        restored = restore(campaign, out, options.python, notes)
        for note in notes:
            print(f"note: {note}")
        print(f"restored {len(restored)} finished runs' records into {rel(os.path.join(campaign, 'runs', 'sweeps'))}")
        return
    if not options.report_only and not os.path.isdir(campaign):
        p.error(f"--campaign {options.campaign}: no such folder (--report-only rebuilds from {rel(out)}/runs/)")
    written, notes, failed = [], [], []
    for study in [s for s in STUDIES if s in options.study]:
        print(f"=== {study}", flush=True)
        if options.report_only:
            thin_copies(study, out, written)
        if study == "latent":
            ok = latent(campaign, out, command, options.report_only, written, notes)
        else:
            meta = None if options.report_only else collect(study, campaign, out, written, notes)
            ok = report(study, out, command, options.report_only, meta, written, notes)
        summary = json.loads(read(os.path.join(out, study, "summary.json")))
        print(f"{study}: {summary['status']}" + (f"; {summary['tsne']}" if "tsne" in summary else ""), flush=True)
        if not ok:
            failed.append(study)
    for note in notes:
        print(f"note: {note}")
    print(f"\ncommand: {command}")
    print(f"wrote {len(written)} files:")
    for path in written:
        print(f"  {rel(path)}")
    if failed:
        raise SystemExit(f"failed: {', '.join(failed)}")


if __name__ == "__main__":
    main()
