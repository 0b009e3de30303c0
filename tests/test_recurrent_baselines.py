"""Tests of the recurrent baselines: baselines/td3_lstm.py, baselines/sac_lstm.py and baselines/ppo_gru.py.

The LSTM agents: their code outside the network is their GPT sibling's (docstrings and comments aside); the LSTM's
state at a step ignores later steps and the masked contents of earlier episodes; the acting state is the training
state of the same step; the sharing modes' gradient flow. The GRU agent: the code it shares with ppo_gpt.py is the
same; the GRU ignores later steps and restarts at every episode start; the update recomputes the rollout's
log-probabilities and values exactly (ratio 1) across chunk and rollout boundaries; the truncation bootstrap;
evaluation carries the state. Then short end-to-end runs of all three on Pendulum-v1 (subprocesses in temporary
folders) with resume and evaluation-only mode.
"""

import ast
import copy
import functools
import importlib.util
import math
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import replace

sys.dont_write_bytecode = True  # the in-process imports below must not write __pycache__ into the repository

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
import tyro  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from family import changed_lines, code_of  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PATHS = {name: os.path.join(ROOT, "baselines", f"{name}.py") for name in ("td3_lstm", "sac_lstm", "ppo_gru")}
PATHS.update({name: os.path.join(ROOT, f"{name}.py") for name in ("td3_gpt", "sac_gpt", "ppo_gpt")})
RUN_TIMEOUT_S = 300
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def load_module(name):
    """An agent file imported by its path (baselines/ is not a package; module level holds only definitions)."""
    spec = importlib.util.spec_from_file_location(f"_recurrent_test_{name}", PATHS[name])
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # where inspect (and so tyro) finds the source of its classes
    sys.path.insert(0, ROOT)
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(ROOT)
    return module


td3_lstm, sac_lstm, ppo_gru = load_module("td3_lstm"), load_module("sac_lstm"), load_module("ppo_gru")


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Tiny networks: on a CPU shared with other work, more threads only wait on each other."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


class FakeVecEnv:
    single_observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    single_action_space = gym.spaces.Box(-2.0, 2.0, (2,), np.float32)


def snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def same(before, module):
    return all(torch.equal(a, b) for a, b in zip(before, module.parameters()))


# ------------------------------------------------------------------------ the code shared with the GPT siblings
# compared by code (family.py): docstrings and comments do not count


@functools.lru_cache(maxsize=None)
def parsed(name):
    with open(PATHS[name]) as f:
        text = f.read()
    return text.splitlines(), ast.parse(text)


def source(lines, node):
    """The whole lines of a statement (ast.get_source_segment, but without re-splitting the file each time)."""
    return "\n".join(lines[node.lineno - 1 : node.end_lineno])


def top_level(name):
    """{name: source} of a file's top-level functions and classes."""
    lines, tree = parsed(name)
    return {node.name: source(lines, node) for node in tree.body if isinstance(node, (ast.FunctionDef, ast.ClassDef))}


def main_block(name):
    """The code of each statement of a file's `if __name__ == "__main__":` block, App. B's --model-size preset left
    out (a GPT setting the recurrent agents do not take)."""
    lines, tree = parsed(name)
    (main,) = [node for node in tree.body if isinstance(node, ast.If) and "__main__" in source(lines, node.test)]
    return [code for code in (code_of(source(lines, s)) for s in main.body) if "model_size" not in code]


def module_statements(name):
    """The code of the top-level statements that are neither definitions, imports nor the path insert (constants)."""
    lines, tree = parsed(name)
    return code_of(
        "\n".join(
            source(lines, node)
            for node in tree.body[1:]
            if not isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.If, ast.Import, ast.ImportFrom))
            and "sys.path" not in source(lines, node)
            and "MODEL_SIZES" not in source(lines, node)
        )
    )


def imports(name):
    """A file's imports, but for `import sys` (a script in baselines/ needs it for its path insert) and dataclasses'
    replace (td3_gpt.py's --model-size presets, which the recurrent baselines do not have)."""
    lines, tree = parsed(name)
    found = [code_of(source(lines, node)) for node in tree.body if isinstance(node, (ast.Import, ast.ImportFrom))]
    return [i.replace("dataclass, replace", "dataclass") for i in found if i != "import sys"]


def arg_fields(name):
    """{field: the code of its line} of a file's Args, in order."""
    lines, tree = parsed(name)
    (args,) = [node for node in tree.body if isinstance(node, ast.ClassDef) and node.name == "Args"]
    return {node.target.id: code_of(source(lines, node)) for node in args.body if isinstance(node, ast.AnnAssign)}


GPT_NETWORK = {"Attention", "Block", "GPT"}
GPT_BACKBONE_FIELDS = {"n_layer", "n_head", "d_model", "d_ff", "dropout", "cross_attn_order", "model_size"}


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_lstm_agent_is_its_gpt_sibling_but_for_the_network(algo):
    lstm, gpt = f"{algo}_lstm", f"{algo}_gpt"
    ours, theirs = top_level(lstm), top_level(gpt)
    assert set(ours) - {"LSTM"} == set(theirs) - GPT_NETWORK
    for name in sorted(set(ours) - {"LSTM", "Args", "check_args", "ActorCritic"}):
        assert code_of(ours[name]) == code_of(theirs[name]), f"{name} of {lstm}.py differs from {gpt}.py's"
    # the actor-critic wiring is the GPT sibling's with the LSTM in place of the GPT
    assert code_of(ours["ActorCritic"]) == code_of(
        theirs["ActorCritic"].replace("GPT", "LSTM").replace("args.d_model", "args.lstm_hidden")
    )
    assert main_block(lstm) == main_block(gpt)
    assert module_statements(lstm) == module_statements(gpt)
    assert imports(lstm) == imports(gpt)
    # Args: the GPT's backbone fields give way to the LSTM's; every other field keeps its default
    ours_f, theirs_f = arg_fields(lstm), arg_fields(gpt)
    kept = [f for f in theirs_f if f not in GPT_BACKBONE_FIELDS]
    assert [f for f in ours_f if f not in ("lstm_hidden", "lstm_layers")] == kept
    assert all(ours_f[f] == theirs_f[f] for f in kept if f != "conditioning")
    assert ours_f["conditioning"] == code_of('conditioning: Literal["obs_only", "embed_concat"] = "obs_only"')
    # check_args: only the backbone's checks differ
    removed, added = changed_lines(theirs["check_args"], ours["check_args"])
    assert all(re.search(r"n_layer|d_model|dropout|model_size", line) or "raise" in line for line in removed), removed
    assert len(added) == 2 and "args.lstm_hidden < 1 or args.lstm_layers < 1" in added[0], added


def test_td3_and_sac_lstms_are_one_network():
    assert code_of(top_level("td3_lstm")["LSTM"]) == code_of(top_level("sac_lstm")["LSTM"])


def test_ppo_gru_shares_ppo_gpts_code():
    ours, theirs = top_level("ppo_gru"), top_level("ppo_gpt")
    assert set(ours) - {"GRU"} == set(theirs) - GPT_NETWORK
    for name in (
        "make_env",
        "check_env",
        "layer_init",
        "RunningMeanStd",
        "Normalizer",
        "compute_advantages",
        "save_checkpoint",
    ):
        assert code_of(ours[name]) == code_of(theirs[name]), f"{name} of ppo_gru.py differs from ppo_gpt.py's"
    for method in ("record", "add", "end_episodes", "acting_window", "rollout_steps", "state_dict", "load_state_dict"):
        assert code_of(top_level_method("ppo_gru", "RolloutStorage", method)) == code_of(
            top_level_method("ppo_gpt", "RolloutStorage", method)
        ), method
    # the PPO step: the same but for the network's call, which reads every step of the chunks
    removed, added = changed_lines(theirs["update"], ours["update"])
    assert removed == [
        "    _, newlogprob, entropy, newvalue = agent.get_action_and_value(batch.window, batch.read_step, batch.actions)"
    ]
    assert len(removed) == len(added) == 1
    # evaluation: the same but for its storage and the GRU states it carries
    removed, added = changed_lines(theirs["evaluate"], ours["evaluate"])
    assert len(removed) == 2 and "agent.act(window, read_step)" in removed[1]
    assert added[1:] == [
        "            actions, hidden = agent.act(window, read_step)",
        "        stream.carry(hidden.cpu().numpy())",
        "        actions = actions.cpu().numpy()",
    ]
    # the training loop: the storage, the carried GRU states, the chunks as minibatch units, explained variance
    removed, added = changed_lines("\n".join(main_block("ppo_gpt")), "\n".join(main_block("ppo_gru")))
    assert len(removed) == 4 and len(added) == 6, (removed, added)
    assert "rb.carry(hidden.cpu().numpy())" in [a.strip() for a in added]  # the GRU states the next step starts from
    assert module_statements("ppo_gru") == module_statements("ppo_gpt")
    assert imports("ppo_gru") == [
        i for i in imports("ppo_gpt") if i != "import torch.nn.functional as F"
    ]  # attention's, not needed by a GRU
    # the heads are PPO-GPT's, on the GRU's width
    assert code_of(top_level_method("ppo_gru", "Agent", "__init__")) == code_of(
        top_level_method("ppo_gpt", "Agent", "__init__").replace("GPT", "GRU").replace("args.d_model", "args.gru_hidden")
    )


def top_level_method(name, cls, method):
    lines, tree = parsed(name)
    (node,) = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == cls]
    (fn,) = [n for n in node.body if isinstance(n, ast.FunctionDef) and n.name == method]
    return source(lines, fn)


# ------------------------------------------------------------------------------------------- the LSTM


def lstm_args(**kw):
    return replace(td3_lstm.Args(context_len=5, lstm_hidden=16, head_hidden=32, batch_size=8), **kw)


def random_window(module, B=4, M=5, obs_dim=3, act_dim=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return module.Window(
        torch.randn(B, M, obs_dim, generator=g), torch.randn(B, M, act_dim, generator=g), torch.randn(B, M, generator=g)
    )


@pytest.mark.parametrize("conditioning", ["obs_only", "embed_concat"])
@pytest.mark.parametrize("layers", [1, 2])
def test_lstm_output_at_t_ignores_the_future(conditioning, layers):
    torch.manual_seed(0)
    lstm = td3_lstm.LSTM(3, 2, lstm_args(conditioning=conditioning, lstm_layers=layers)).eval()
    w = random_window(td3_lstm)
    full = lstm(w)
    assert full.shape == (4, 5, 16)
    for t in range(5):
        read = torch.full((4,), t)
        assert torch.allclose(lstm(w, read)[:, 0], full[:, t], atol=1e-6)
        future = td3_lstm.Window(*(x.clone() for x in w))
        future.obs[:, t + 1 :] += 5.0
        future.prev_actions[:, t + 1 :] += 5.0  # includes a_t, the current action, at position t + 1
        future.prev_rewards[:, t + 1 :] += 5.0
        assert torch.allclose(lstm(future, read)[:, 0], full[:, t], atol=1e-6), t
        past = td3_lstm.Window(w.obs.clone(), w.prev_actions.clone(), w.prev_rewards.clone())
        past.obs[:, t] += 5.0
        assert not torch.allclose(lstm(past, read)[:, 0], full[:, t], atol=1e-4), t
        past.obs[:, t] -= 5.0
        past.prev_actions[:, t] += 5.0
        past.prev_rewards[:, t] += 5.0  # EmbedConcat reads a_{t-1} and r_t; ObsOnly does not
        assert torch.allclose(lstm(past, read)[:, 0], full[:, t], atol=1e-6) == (conditioning == "obs_only"), t
    # rows are independent: the read step of one row does not change another's h
    read = torch.tensor([0, 4, 2, 1])
    assert torch.allclose(lstm(w, read)[:, 0], full[torch.arange(4), read], atol=1e-6)


def random_stream(rb, steps, seed=0):
    """Feed a random stream (unit-scale values, so the LSTM does not saturate) with random episode ends; returns the
    acting windows seen before each step."""
    rng = np.random.default_rng(seed)
    E, D = rb.num_envs, rb.obs.shape[2]

    def observation(t):
        return rng.normal(size=(E, D))

    seen = []
    rb.observe(observation(0))
    for t in range(steps):
        window, read_step = rb.acting_window()
        seen.append((rb.t, window, read_step))
        actions = rng.normal(size=(E, rb.actions.shape[2]))
        end = rng.random(E) < 0.2
        term = end & (rng.random(E) < 0.5)
        rb.add(actions, rng.normal(size=E), term, end & ~term, -observation(t))
        rb.observe(observation(t + 1))
    return seen


@pytest.mark.parametrize("slicing", ["within_episode", "cross_episode", "every_token"])
@pytest.mark.parametrize("masking", ["none", "zeros", "first_obs"])
def test_acting_state_is_the_training_state(slicing, masking):
    """The LSTM's state at step t of the acting window equals its state at t in the buffer's training window."""
    torch.manual_seed(0)
    args = lstm_args(context_len=4, slicing=slicing, masking=masking, conditioning="embed_concat")
    agent = td3_lstm.ActorCritic(FakeVecEnv, args)
    rb = td3_lstm.SequenceReplayBuffer(
        1000, 2, 3, 2, context_len=args.context_len, slicing=slicing, masking=masking, device="cpu"
    )
    seen = random_stream(rb, 50)
    crossing = 0
    with torch.no_grad():
        for t, window, read_step in seen[:-1]:
            acted = agent.actor_backbone(window, read_step)[:, 0]
            action = agent.act(window, read_step)
            for env in range(2):
                p = int(read_step[env])
                if slicing == "every_token":  # the window starting at the acting window's first step, read at p
                    trained = agent.actor_backbone(rb.gather(np.array([t - p]), np.array([env])).window)[0, p]
                else:
                    batch = rb.gather(np.array([t]), np.array([env]))
                    assert int(batch.read_step[0]) == p
                    trained = agent.actor_backbone(batch.window, batch.read_step)[0, 0]
                crossing += p == args.context_len - 1 and rb.episode_step[t % rb.capacity, env] < p
                assert torch.allclose(acted[env], trained, atol=1e-6, rtol=0), (t, env)
                assert torch.allclose(action[env], agent.actor(trained), atol=1e-6, rtol=0), (t, env)
    assert crossing > 0 or slicing != "cross_episode"  # windows that reach into earlier episodes were checked


@pytest.mark.parametrize("masking", ["none", "zeros", "first_obs"])
def test_masked_steps_hide_earlier_episodes_from_the_lstm(masking):
    """Under zeros and first_obs masking, the LSTM's h at a step is the same whatever the earlier episodes held."""
    torch.manual_seed(0)
    args = lstm_args(context_len=6, masking=masking, conditioning="embed_concat")
    lstm = td3_lstm.LSTM(3, 2, args)
    rb = td3_lstm.SequenceReplayBuffer(
        1000, 2, 3, 2, context_len=args.context_len, slicing="cross_episode", masking=masking, device="cpu"
    )
    random_stream(rb, 80, seed=1)
    checked = 0
    for t in range(args.context_len, rb.t):
        for env in range(2):
            start = t - int(rb.episode_step[t, env])
            if start <= t - args.context_len + 1:
                continue  # the window lies inside one episode
            other = copy.deepcopy(rb)  # the same stream, with other contents before the episode's start
            gen = torch.Generator().manual_seed(t)
            other.obs[:start, env] = torch.randn(other.obs[:start, env].shape, generator=gen)
            other.actions[:start, env] = torch.randn(other.actions[:start, env].shape, generator=gen)
            other.rewards[:start, env] = torch.randn(start, generator=gen)
            rows = other.final_row[:start, env]  # the final observations of the earlier episodes
            rows = rows[rows >= 0]
            other.final_obs[rows] = torch.randn((len(rows), 3), generator=gen)
            with torch.no_grad():
                ours = rb.gather(np.array([t]), np.array([env]))
                theirs = other.gather(np.array([t]), np.array([env]))
                h = [lstm(b.window, b.read_step) for b in (ours, theirs)] + [
                    lstm(b.next_window, b.read_step) for b in (ours, theirs)
                ]
            unchanged = torch.equal(h[0], h[1]) and torch.equal(h[2], h[3])
            assert unchanged == (masking != "none"), (t, env)
            checked += 1
    assert checked >= 10


@pytest.mark.parametrize("sharing", ["separate", "shared", "frozen"])
@pytest.mark.parametrize("slicing", ["cross_episode", "every_token"])
def test_td3_lstm_sharing_gradient_flow(sharing, slicing):
    torch.manual_seed(0)
    args = lstm_args(sharing=sharing, slicing=slicing)
    agent = td3_lstm.ActorCritic(FakeVecEnv, args)
    target = copy.deepcopy(agent)
    q_opt = torch.optim.Adam(agent.critic_parameters(), lr=1e-3)
    a_opt = torch.optim.Adam(agent.actor_parameters(), lr=1e-3)
    rb = td3_lstm.SequenceReplayBuffer(
        400, 2, 3, 2, context_len=args.context_len, slicing=args.slicing, masking=args.masking, device="cpu"
    )
    random_stream(rb, 40)
    batch = rb.sample(args.batch_size)
    low, high = torch.full((2,), -2.0), torch.full((2,), 2.0)
    actor_bb, critic_bb, heads, actor_head = (
        snapshot(m) for m in (agent.actor_backbone, agent.critic_backbone, agent.qf1, agent.actor)
    )

    stats = td3_lstm.update_critic(agent, target, q_opt, batch, args, low, high)
    assert not same(heads, agent.qf1) and same(actor_head, agent.actor)
    if sharing == "shared":
        assert not same(actor_bb, agent.actor_backbone) and stats["grad_norm/critic_backbone"] > 0
    elif sharing == "frozen":  # the critic's gradients do not reach the shared LSTM
        assert same(actor_bb, agent.actor_backbone) and stats["grad_norm/critic_backbone"] == 0
        assert all(p.grad is None for p in agent.actor_backbone.parameters())
    else:
        assert agent.critic_backbone is not agent.actor_backbone
        assert same(actor_bb, agent.actor_backbone) and not same(critic_bb, agent.critic_backbone)

    critic_bb, heads, actor_bb = snapshot(agent.critic_backbone), snapshot(agent.qf1), snapshot(agent.actor_backbone)
    stats = td3_lstm.update_actor(agent, a_opt, batch)
    assert not same(actor_bb, agent.actor_backbone) and stats["grad_norm/actor_backbone"] > 0
    assert same(heads, agent.qf1)  # the actor loss never moves the critic heads
    if sharing == "separate":
        assert same(critic_bb, agent.critic_backbone)
    # the target network copies every parameter once, the LSTMs included
    lstm_params = len(list(agent.actor_backbone.parameters()))
    assert lstm_params == 4  # one layer: input and recurrent weights and biases
    assert (
        len(list(agent.parameters()))
        == len(list(target.parameters()))
        == (
            lstm_params * (2 if sharing == "separate" else 1)
            + len(list(agent.actor.parameters()))
            + 2 * len(list(agent.qf1.parameters()))
        )
    )


def test_lstm_sizes_are_the_papers():
    # SAC-LSTM: the paper's SAC table, 256 wide as SAC-GPT's d_model; TD3-LSTM (no width in the TD3 table): by the same
    # rule TD3-GPT's d_model, 128
    td3_gpt, sac_gpt = load_module("td3_gpt"), load_module("sac_gpt")
    for module, width, gpt in ((td3_lstm, 128, td3_gpt), (sac_lstm, 256, sac_gpt)):
        args = module.Args()
        assert (args.lstm_layers, args.lstm_hidden, args.context_len) == (1, width, 10) and gpt.Args().d_model == width
        lstm = module.LSTM(17, 6, args).lstm
        assert (lstm.num_layers, lstm.hidden_size, lstm.input_size) == (1, width, 17)
        assert module.LSTM(17, 6, replace(args, conditioning="embed_concat")).lstm.input_size == 17 + 6 + 1


def test_sac_lstm_acts_on_the_lstm_state():
    torch.manual_seed(0)
    args = replace(sac_lstm.Args(context_len=4, lstm_hidden=16, head_hidden=32), sharing="frozen")
    agent = sac_lstm.ActorCritic(FakeVecEnv, args)
    assert agent.critic_backbone is agent.actor_backbone
    rb = sac_lstm.SequenceReplayBuffer(400, 2, 3, 2, context_len=4, slicing="cross_episode", masking="first_obs", device="cpu")
    seen = random_stream(rb, 12)
    t, window, read_step = seen[-1]
    with torch.no_grad():
        h = agent.actor_backbone(rb.gather(np.array([t, t]), np.array([0, 1])).window)[:, -1:]
        assert torch.allclose(agent.act(window, read_step), agent.actor.get_action(h)[2][:, 0], atol=1e-6)


@pytest.mark.parametrize(
    "module, changes, names",
    [
        (td3_lstm, {"lstm_hidden": 0}, ["--lstm-hidden"]),
        (sac_lstm, {"lstm_layers": 0}, ["--lstm-layers"]),
        (td3_lstm, {"context_len": 0}, ["--context-len"]),
        (ppo_gru, {"bptt_len": 30}, ["--bptt-len 30", "--num-steps 2048"]),
        (
            ppo_gru,
            {"num_envs": 1, "num_steps": 64, "bptt_len": 32, "num_minibatches": 4, "total_timesteps": 64},
            ["--num-minibatches 4", "2"],
        ),
        (ppo_gru, {"gru_hidden": 0}, ["--gru-hidden"]),
    ],
    ids=[
        "lstm_hidden",
        "lstm_layers",
        "context_len",
        "bptt_len_does_not_divide",
        "more_minibatches_than_chunks",
        "gru_hidden",
    ],
)
def test_check_args_names_the_flag(module, changes, names):
    with pytest.raises(ValueError) as error:
        module.check_args(replace(module.Args(), **changes))
    assert all(name in str(error.value) for name in names) and "\n" not in str(error.value), str(error.value)


def test_transformer_only_choices_are_rejected(capsys):
    for module, flags in (
        (td3_lstm, ["--conditioning", "interleaved"]),
        (sac_lstm, ["--conditioning", "cross_attn"]),
        (ppo_gru, ["--slicing", "cross_episode"]),
    ):
        with pytest.raises(SystemExit) as exit_:
            tyro.cli(module.Args, args=flags)
        assert exit_.value.code != 0
        assert flags[0] in capsys.readouterr().err


# -------------------------------------------------------------------------------------------- the GRU


def gru_args(**kw):
    return replace(ppo_gru.Args(gru_hidden=16, head_hidden=32, num_steps=24, bptt_len=6, num_minibatches=4), **kw)


def make_gru_agent(args, seed=0):
    torch.manual_seed(seed)
    agent = ppo_gru.Agent(FakeVecEnv, args)
    torch.nn.init.normal_(agent.actor_mean[-1].weight, std=1.0)  # so the log-probabilities depend on the state
    return agent


def gru_window(B=4, T=6, layers=1, hidden=16, starts=None, seed=0):
    g = torch.Generator().manual_seed(seed)
    return ppo_gru.Window(
        torch.randn(B, T, 3, generator=g),
        torch.randn(B, T, 2, generator=g),
        torch.randn(B, T, generator=g),
        torch.zeros(B, T) if starts is None else starts,
        torch.randn(B, 2, layers, hidden, generator=g),
    )


@pytest.mark.parametrize("conditioning", ["obs_only", "embed_concat"])
@pytest.mark.parametrize("layers", [1, 2])
def test_gru_output_at_t_ignores_the_future(conditioning, layers):
    gru = ppo_gru.GRU(3, 2, gru_args(conditioning=conditioning, gru_layers=layers))
    w = gru_window(layers=layers)
    full, state = gru(w, w.hidden[:, 0])
    assert full.shape == (4, 6, 16) and state.shape == (4, layers, 16)
    assert torch.allclose(state[:, -1], full[:, -1], atol=1e-6)  # the top layer's state is its last output
    for t in range(6):
        read = torch.full((4,), t)
        assert torch.allclose(gru(w, w.hidden[:, 0], read)[0][:, 0], full[:, t], atol=1e-6)
        future = w._replace(obs=w.obs.clone(), prev_actions=w.prev_actions.clone(), prev_rewards=w.prev_rewards.clone())
        future.obs[:, t + 1 :] += 5.0
        future.prev_actions[:, t + 1 :] += 5.0
        future.prev_rewards[:, t + 1 :] += 5.0
        assert torch.allclose(gru(future, w.hidden[:, 0])[0][:, : t + 1], full[:, : t + 1], atol=1e-6), t
        past = w._replace(obs=w.obs.clone())
        past.obs[:, t] += 5.0
        assert not torch.allclose(gru(past, w.hidden[:, 0])[0][:, t], full[:, t], atol=1e-4), t
    # the state carried in is the state the first step continues from
    assert not torch.allclose(gru(w, torch.zeros_like(w.hidden[:, 0]))[0][:, 0], full[:, 0], atol=1e-4)


def test_gru_restarts_at_every_episode_start():
    """From an episode's first step on, the GRU's output is that of a fresh run from zeros: what came before is gone."""
    gru = ppo_gru.GRU(3, 2, gru_args(conditioning="embed_concat", gru_layers=2))
    starts = torch.zeros(4, 6)
    starts[0, 2] = starts[1, 0] = starts[2, 5] = starts[3, 1] = starts[3, 4] = 1.0
    w = gru_window(layers=2, starts=starts)
    h, state = gru(w, w.hidden[:, 0])
    for b, k in [(0, 2), (1, 0), (2, 5), (3, 4)]:  # the last start of each row
        fresh = ppo_gru.Window(*(x[b : b + 1, k:] for x in w[:4]), torch.zeros(1, 2, 2, 16))
        h_fresh, state_fresh = gru(fresh._replace(starts=torch.zeros_like(fresh.starts)), fresh.hidden[:, 0])
        assert torch.allclose(h[b, k:], h_fresh[0], atol=1e-6) and torch.allclose(state[b], state_fresh[0], atol=1e-6), b
        before = w._replace(obs=w.obs.clone(), prev_actions=w.prev_actions.clone(), hidden=w.hidden * 3.0)
        before.obs[b, :k] += 5.0
        before.prev_actions[b, :k] += 5.0
        assert torch.allclose(gru(before, before.hidden[:, 0])[0][b, k:], h[b, k:], atol=1e-6), b
    assert not torch.allclose(gru(w._replace(hidden=w.hidden * 3.0), w.hidden[:, 0] * 3.0)[0][0, :2], h[0, :2], atol=1e-4)


def run_rollouts(agent, rb, args, rollouts, check, seed=0, end_p=0.1):
    """What ppo_gru's training loop does, on a random stream with random terminations and truncations: act on the
    acting window, record, carry the GRU states, step, store; GAE after each rollout, then check(carried), where
    carried holds the GRU states each acting call returned, by (step, env). Observations are of unit scale, so the
    GRU does not saturate (its inputs are the agent's normalised ones)."""
    rng = np.random.default_rng(seed)
    E = rb.num_envs
    carried = {}

    def observation(t):
        return rng.normal(size=(E, 3))

    rb.observe(observation(0))
    for _ in range(rollouts):
        for _ in range(args.num_steps):
            with torch.no_grad():
                action, logprob, _, value, hidden = agent.get_action_and_value(*rb.acting_window())
            rb.record(logprob.numpy(), value.numpy())
            rb.carry(hidden.numpy())
            for e in range(E):
                carried[(rb.t, e)] = hidden[e].clone()
            end = rng.random(E) < end_p
            term = end & (rng.random(E) < 0.5)
            rb.add(action.numpy(), rng.normal(size=E), term, end & ~term, -observation(rb.t))
            rb.observe(observation(rb.t))
        ppo_gru.compute_advantages(agent, rb, args)
        check(carried)


def storage(args, E=2):
    return ppo_gru.RolloutStorage(
        args.num_steps,
        E,
        3,
        2,
        bptt_len=args.bptt_len,
        hidden_shape=(2, args.gru_layers, args.gru_hidden),
        device="cpu",
        seed=0,
    )


@pytest.mark.parametrize(
    "sharing,conditioning,layers",
    [("separate", "obs_only", 1), ("shared", "embed_concat", 1), ("separate", "embed_concat", 2)],
)
def test_update_recomputes_the_rollouts_log_probs_and_values(sharing, conditioning, layers):
    """Before any step of the first epoch the ratio is exactly 1 at every step: inside chunks, at chunk starts (from the
    recorded states) and at the first chunk of a rollout (from the state carried over from the previous one)."""
    args = gru_args(sharing=sharing, conditioning=conditioning, gru_layers=layers)
    agent = make_gru_agent(args)
    rb = storage(args)
    seen = {"terminated": 0, "truncated": 0, "mid_episode_chunks": 0, "carried_into_a_rollout": 0}

    def check(carried):
        slots = rb.rollout_steps(args.num_steps)[1]
        seen["terminated"] += int(rb.terminations[slots].sum())
        seen["truncated"] += int(rb.truncations[slots].sum())
        steps, env = rb.chunk_starts(args.num_steps)
        assert len(steps) == 2 * args.num_steps // args.bptt_len
        assert sorted(set(steps.tolist())) == list(range(rb.t - args.num_steps, rb.t, args.bptt_len))
        # the recorded states: those the previous step's acting call returned, zeros at an episode's first step
        for n in range(rb.t - args.num_steps, rb.t):
            for e in range(2):
                recorded = torch.as_tensor(rb.hidden[n % rb.capacity, e])
                if rb.episode_step[n % rb.capacity, e] == 0:
                    assert not recorded.any(), (n, e)
                else:
                    assert torch.equal(recorded, carried[(n - 1, e)]), (n, e)
                    assert torch.equal(recorded[0], recorded[1]) == (sharing == "shared")
        batch = rb.gather(steps, env)
        assert batch.window.obs.shape == (len(steps), args.bptt_len, 3)
        assert batch.logprobs.shape == (len(steps) * args.bptt_len,)
        with torch.no_grad():
            _, newlogprob, _, newvalue, _ = agent.get_action_and_value(batch.window, None, batch.actions)
        assert torch.allclose(newlogprob, batch.logprobs, atol=1e-5, rtol=0)
        assert torch.allclose(newvalue, batch.values, atol=1e-5, rtol=0)
        assert torch.allclose((newlogprob - batch.logprobs).exp(), torch.ones(len(newlogprob)), atol=1e-5, rtol=0)
        # the recorded chunk-start states matter: from zeros, the chunks that do not start an episode score differently
        mid = (batch.window.starts[:, 0] == 0).numpy()
        seen["mid_episode_chunks"] += int(mid.sum())
        seen["carried_into_a_rollout"] += int((mid & (steps == rb.t - args.num_steps)).sum()) if rb.t > args.num_steps else 0
        if mid.any():
            with torch.no_grad():
                _, cut_logprob, _, cut_value, _ = agent.get_action_and_value(
                    batch.window._replace(hidden=torch.zeros_like(batch.window.hidden)), None, batch.actions
                )
            first = np.flatnonzero(mid) * args.bptt_len
            assert (cut_value[first] - batch.values[first]).abs().min() > 1e-4
            assert (cut_logprob[first] - batch.logprobs[first]).abs().max() > 1e-3

    run_rollouts(agent, rb, args, rollouts=4, check=check)
    assert seen["terminated"] >= 2 and seen["truncated"] >= 2, seen  # episodes ended inside chunks, both ways
    assert seen["mid_episode_chunks"] >= 8 and seen["carried_into_a_rollout"] >= 2, seen
    # the update's own statistics, computed before its step
    batch = rb.gather(*rb.chunk_starts(args.num_steps))
    stats = ppo_gru.update(agent, torch.optim.Adam(agent.parameters(), lr=1e-3), batch, args)
    assert abs(stats["losses/old_approx_kl"].item()) < 1e-6 and stats["losses/clipfrac"].item() == 0.0
    assert all(math.isfinite(v.item()) for v in stats.values())


def test_truncation_bootstraps_from_the_gru_state_at_that_step():
    """A truncated step t bootstraps from the critic's GRU run from the state step t started from, over step t, then
    over the episode's final observation (a_t and r_t as its previous action and reward); termination does not."""
    args = gru_args(conditioning="embed_concat", gamma=0.9)
    agent = make_gru_agent(args)
    rb = storage(args)
    gru, critic = agent.critic_backbone.gru, agent.critic
    counts = {"truncated": 0, "terminated": 0}

    def check(carried):
        steps, slots = rb.rollout_steps(args.num_steps)
        for i, e in zip(*np.nonzero(rb.truncations[slots])):
            n, s = steps[i], slots[i]
            prev = (n - 1) % rb.capacity
            first = rb.episode_step[s, e] == 0
            x_n = np.concatenate(
                [rb.obs[s, e], np.zeros(2) if first else rb.actions[prev, e], [0.0 if first else rb.rewards[prev, e]]]
            )
            x_final = np.concatenate([rb.final_obs[(s, e)], rb.actions[s, e], [rb.rewards[s, e]]])
            state = torch.as_tensor(rb.hidden[s, e, 1])[:, None]  # (layers, 1, hidden)
            with torch.no_grad():
                for x in (x_n, x_final):
                    out, state = gru(torch.as_tensor(x, dtype=torch.float32)[None, None], state)
                v_final = critic(out[0, 0]).item()
            expected = rb.rewards[s, e] + args.gamma * v_final - rb.values[s, e]  # GAE stops at the episode's end
            assert rb.advantages[s, e] == pytest.approx(expected, abs=1e-5), (n, e)
            counts["truncated"] += 1
        for i, e in zip(*np.nonzero(rb.terminations[slots])):
            assert rb.advantages[slots[i], e] == pytest.approx(rb.rewards[slots[i], e] - rb.values[slots[i], e], abs=1e-5)
            counts["terminated"] += 1

    run_rollouts(agent, rb, args, rollouts=3, check=check, end_p=0.15)
    assert counts["truncated"] >= 3 and counts["terminated"] >= 3, counts


def test_evaluation_carries_the_gru_state_and_restarts_it_at_episode_starts():
    args = gru_args(env_id="Pendulum-v1", eval_episodes=2, early_steps=3)
    envs = gym.vector.SyncVectorEnv(
        [ppo_gru.make_env("Pendulum-v1", 0, 0, False, "x")], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    torch.manual_seed(0)
    agent = ppo_gru.Agent(envs, args)
    calls = []
    act = agent.act

    def recording_act(window, read_step):
        action, hidden = act(window, read_step)
        calls.append((window.hidden.clone(), window.starts.clone(), hidden.clone()))
        return action, hidden

    agent.act = recording_act
    returns, lengths, _ = ppo_gru.evaluate(agent, ppo_gru.Normalizer(3, 1, args.gamma), envs, args, "cpu", seed=3)
    envs.close()
    assert lengths.tolist() == [200, 200] and len(calls) == 400
    for k, (hidden_in, starts, _) in enumerate(calls):
        if k % 200 == 0:  # an episode's first step starts from zeros
            assert starts.tolist() == [[1.0]] and not hidden_in.any(), k
        else:
            assert starts.tolist() == [[0.0]] and torch.equal(hidden_in, calls[k - 1][2]), k


# ------------------------------------------------------------------------------------------ end to end

OFF_POLICY_TINY = [
    "--env-id",
    "Pendulum-v1",
    "--total-timesteps",
    "300",
    "--learning-starts",
    "100",
    "--batch-size",
    "16",
    "--buffer-size",
    "1000",
    "--eval-freq",
    "150",
    "--eval-episodes",
    "1",
    "--lstm-hidden",
    "16",
    "--head-hidden",
    "32",
    "--context-len",
    "4",
    "--log-freq",
    "10",
    "--no-cuda",
    "--save-model",
    "--checkpoint-freq",
    "200",
]  # checkpoint.pt at step 200, the final model at 300
PPO_TINY = [
    "--env-id",
    "Pendulum-v1",
    "--total-timesteps",
    "512",
    "--num-envs",
    "2",
    "--num-steps",
    "64",
    "--num-minibatches",
    "4",
    "--update-epochs",
    "2",
    "--gru-hidden",
    "16",
    "--head-hidden",
    "16",
    "--bptt-len",
    "16",
    "--eval-freq",
    "256",
    "--eval-episodes",
    "1",
    "--save-model",
    "--no-cuda",
]
E2E = {  # the LSTM runs between them: every sharing mode but separate (tested above), two slicings, both conditionings
    # frozen sharing, a loss at every token, EmbedConcat inputs
    "td3_lstm": (
        "td3_lstm",
        OFF_POLICY_TINY
        + ["--sharing", "frozen", "--slicing", "every_token", "--conditioning", "embed_concat", "--save-buffer"],
    ),
    "sac_lstm": ("sac_lstm", OFF_POLICY_TINY + ["--utd", "1", "--sharing", "shared", "--masking", "zeros", "--save-buffer"]),
    # the periodic checkpoint is the one at step 384: the resume test continues it
    "ppo_gru": ("ppo_gru", PPO_TINY + ["--checkpoint-freq", "384"]),
    # one minibatch, one epoch: every update is computed before its step, so its ratio is exactly 1
    "ppo_gru_ratio": (
        "ppo_gru",
        PPO_TINY
        + [
            "--checkpoint-freq",
            "256",
            "--update-epochs",
            "1",
            "--num-minibatches",
            "1",
            "--sharing",
            "shared",
            "--conditioning",
            "embed_concat",
        ],
    ),
}
EARLY = [f"eval/early_reward_{k:02d}" for k in range(14)]
OFF_POLICY_TAGS = [
    "charts/episodic_return",
    "charts/SPS",
    "charts/update_time",
    "losses/qf1_loss",
    "losses/qf2_loss",
    "losses/qf1_values",
    "losses/actor_loss",
    "grad_norm/actor_backbone",
    "grad_norm/critic_backbone",
    "grad_norm/actor",
    "grad_norm/critic",
    "eval/episodic_return",
] + EARLY
PPO_TAGS = [
    "losses/value_loss",
    "losses/policy_loss",
    "losses/entropy",
    "losses/old_approx_kl",
    "losses/approx_kl",
    "losses/clipfrac",
    "losses/explained_variance",
    "charts/learning_rate",
    "charts/SPS",
    "charts/update_time",
    "grad_norm/actor_backbone",
    "grad_norm/critic_backbone",
    "grad_norm/actor",
    "grad_norm/critic",
]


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

    def run_dir(self):
        runs = os.path.join(self.cwd, "runs")
        dirs = sorted(os.listdir(runs)) if os.path.isdir(runs) else []
        assert len(dirs) == 1, f"expected exactly one run folder, got {dirs}"
        return os.path.join(runs, dirs[0])


def run(script, flags, cwd):
    env = dict(
        os.environ, PYTHONDONTWRITEBYTECODE="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", WANDB_MODE="offline", COLUMNS="200"
    )
    start = time.time()
    proc = subprocess.run(
        [sys.executable, PATHS[script], *flags], cwd=cwd, env=env, capture_output=True, text=True, timeout=RUN_TIMEOUT_S
    )
    return Result(proc, cwd, time.time() - start)


def scalars(run_dir, newest=False):
    """{tag: [(step, value), ...]} of a run's (only, or newest) tensorboard event file."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(
        (f for f in os.listdir(run_dir) if f.startswith("events.out.tfevents")),
        key=lambda f: os.path.getmtime(os.path.join(run_dir, f)),
    )
    assert newest or len(files) == 1, files
    acc = EventAccumulator(os.path.join(run_dir, files[-1]), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def load(path):
    return torch.load(path, map_location="cpu", weights_only=True)


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    """e2e(key): the run of E2E[key], made once per module in its own temporary working directory."""
    cache = {}

    def get(key):
        if key not in cache:
            script, flags = E2E[key]
            cache[key] = run(script, flags, tmp_path_factory.mktemp(key))
        return cache[key]

    return get


@pytest.mark.parametrize("key", ["td3_lstm", "sac_lstm"])
def test_lstm_end_to_end_run(e2e, key):
    script = E2E[key][0]
    module = td3_lstm if script == "td3_lstm" else sac_lstm
    res = e2e(key)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    assert re.search(r"step 300/300 \| SPS \d+ \| ETA [\d.]+ min", res.stdout), res.describe()
    run_dir = res.run_dir()
    assert os.path.basename(run_dir).startswith(f"Pendulum-v1__{script}__1__")
    logged = scalars(run_dir)
    missing = [t for t in OFF_POLICY_TAGS + (["losses/alpha"] if script == "sac_lstm" else []) if t not in logged]
    assert not missing, f"missing tags {missing}; logged {sorted(logged)}"
    for tag in ["eval/episodic_return"] + EARLY:
        assert [s for s, _ in logged[tag]] == [150, 300], (tag, logged[tag])
    assert all(-3300 < v <= 0 for _, v in logged["eval/episodic_return"])
    assert [s for s, _ in logged["charts/episodic_return"]] == [200]
    for tag in OFF_POLICY_TAGS:  # one update per env step from step 101 on, logged every 10 updates
        if tag.startswith(("losses/", "grad_norm/")) or tag in ("charts/SPS", "charts/update_time"):
            assert [s for s, _ in logged[tag]] == list(range(110, 301, 10)), tag
            assert all(math.isfinite(v) for _, v in logged[tag]), (tag, logged[tag])
    critic_backbone = [v for _, v in logged["grad_norm/critic_backbone"]]
    assert all((v == 0.0) if "frozen" in E2E[key][1] else (v > 0) for v in critic_backbone), critic_backbone
    assert all(v > 0 for _, v in logged["grad_norm/actor_backbone"] + logged["grad_norm/critic"] + logged["grad_norm/actor"])
    # checkpoints load with weights_only=True and rebuild the saved networks from the saved arguments
    model, checkpoint = (load(os.path.join(run_dir, f)) for f in (f"{script}.cleanrl_model", "checkpoint.pt"))
    assert f"model saved to runs/{os.path.basename(run_dir)}/{script}.cleanrl_model" in res.stdout
    assert (model["global_step"], checkpoint["global_step"]) == (300, 200)
    for ckpt in (model, checkpoint):
        assert {"args", "agent", "target", "actor_optimizer", "q_optimizer", "torch_rng", "buffer"} <= set(ckpt)
        assert ckpt["buffer"] is not None and ckpt["buffer"]["t"] == ckpt["global_step"]  # --save-buffer
    args = module.Args(**model["args"])
    assert args.lstm_hidden == 16 and args.context_len == 4
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1")])
    torch.manual_seed(0)
    agent = module.ActorCritic(envs, args)
    envs.close()
    fresh = {k: v.clone() for k, v in agent.state_dict().items()}
    agent.load_state_dict(model["agent"])  # strict
    assert any(not torch.equal(fresh[k], v) for k, v in agent.state_dict().items() if k.startswith("actor_backbone."))
    assert set(model["target"]) == set(model["agent"])


@pytest.mark.parametrize("key", ["td3_lstm", "sac_lstm"])
def test_lstm_resume_continues_the_run(e2e, key, tmp_path):
    script = E2E[key][0]
    first = e2e(key)
    assert first.returncode == 0, first.describe()
    shutil.copytree(os.path.join(first.cwd, "runs"), tmp_path / "runs")  # leave the cached run as it was
    run_dir = os.path.join(tmp_path, "runs", os.path.basename(first.run_dir()))
    start = time.time()
    res = run(script, ["--resume", os.path.join("runs", os.path.basename(run_dir), "checkpoint.pt")], tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    assert re.search(r"resumed \S+ at step 200\b", res.stdout) and "replay buffer restored" in res.stdout, res.describe()
    assert res.run_dir() == run_dir
    assert os.path.getmtime(os.path.join(run_dir, f"{script}.cleanrl_model")) >= start - 1.0
    model = load(os.path.join(run_dir, f"{script}.cleanrl_model"))
    assert model["global_step"] == 300 and model["buffer"]["t"] == 300 and model["args"]["lstm_hidden"] == 16
    logged = scalars(run_dir, newest=True)
    assert [s for s, _ in logged["eval/episodic_return"]] == [300]
    assert [s for s, _ in logged["losses/qf1_loss"]] == list(range(210, 301, 10))  # the buffer is there: no refill


@pytest.mark.parametrize("key", ["td3_lstm", "sac_lstm", "ppo_gru"])
def test_eval_checkpoint_replays_the_final_evaluation(e2e, key, tmp_path):
    """The saved arguments rebuild the network; the same weights on the same eval seed give the run's last eval."""
    script = E2E[key][0]
    trained = e2e(key)
    assert trained.returncode == 0, trained.describe()
    model = os.path.join(trained.run_dir(), f"{script}.cleanrl_model")
    res = run(script, ["--eval-checkpoint", model, "--eval-episodes", "1", "--no-cuda"], tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    lines = [line for line in res.stdout.splitlines() if "eval/episodic_return" in line]
    assert len(lines) == 1 and "over 1 episodes" in lines[0] and "length 200.0" in lines[0], res.describe()
    value = float(re.search(r"eval/episodic_return (-?[\d.]+)", lines[0]).group(1))
    assert value == pytest.approx(scalars(trained.run_dir())["eval/episodic_return"][-1][1], abs=0.02)
    assert not os.path.exists(tmp_path / "runs")


@pytest.mark.parametrize("key", ["ppo_gru", "ppo_gru_ratio"])
def test_ppo_gru_end_to_end_run(e2e, key):
    res = e2e(key)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    assert re.search(r"step 512/512 \| SPS \d+ \| ETA [\d.]+ min", res.stdout), res.describe()
    run_dir = res.run_dir()
    assert os.path.basename(run_dir).startswith("Pendulum-v1__ppo_gru__1__")
    s = scalars(run_dir)
    missing = [t for t in PPO_TAGS + ["charts/episodic_return", "eval/episodic_return"] + EARLY if t not in s]
    assert not missing, (missing, sorted(s))
    for tag in PPO_TAGS:  # once per iteration of 2 x 64 steps
        assert [step for step, _ in s[tag]] == [128, 256, 384, 512], (tag, s[tag])
        assert all(math.isfinite(v) for _, v in s[tag]), (tag, s[tag])
    for tag in (
        "losses/value_loss",
        "grad_norm/actor_backbone",
        "grad_norm/critic_backbone",
        "grad_norm/actor",
        "grad_norm/critic",
    ):
        assert all(v > 0 for _, v in s[tag]), (tag, s[tag])
    assert [v for _, v in s["charts/learning_rate"]] == pytest.approx([3e-4, 2.25e-4, 1.5e-4, 0.75e-4])  # annealed
    shared = "shared" in E2E[key][1]
    assert all((a == b) == shared for (_, a), (_, b) in zip(s["grad_norm/actor_backbone"], s["grad_norm/critic_backbone"]))
    if key == "ppo_gru_ratio":  # the rollout's own log-probabilities, recomputed over the chunks
        assert all(abs(v) < 1e-6 for _, v in s["losses/old_approx_kl"]) and all(v == 0 for _, v in s["losses/clipfrac"])
    assert [step for step, _ in s["charts/episodic_return"]] == [400, 400]
    assert all(-3300 < v <= 0 for _, v in s["charts/episodic_return"] + s["eval/episodic_return"])
    for tag in ["eval/episodic_return"] + EARLY:
        assert [step for step, _ in s[tag]] == [256, 512], tag
    model = os.path.join(run_dir, "ppo_gru.cleanrl_model")
    assert f"model saved to runs/{os.path.basename(run_dir)}/ppo_gru.cleanrl_model" in res.stdout
    for path in (model, os.path.join(run_dir, "checkpoint.pt")):
        ckpt = load(path)
        assert {"args", "run_name", "agent", "optimizer", "normalizer", "rollout", "torch_rng", "global_step"} <= set(ckpt)
    ckpt = load(model)
    assert ckpt["global_step"] == 512 and ckpt["rollout"]["t"] == 256
    assert ckpt["rollout"]["hidden"].shape == (64 + 2, 2, 2, 1, 16)  # ring, envs, actor/critic, layers, width
    assert float(ckpt["normalizer"]["obs_count"]) == pytest.approx(2 + 512 + 1e-4)
    args = ppo_gru.Args(**ckpt["args"])
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1")])
    agent = ppo_gru.Agent(envs, args)
    envs.close()
    agent.load_state_dict(ckpt["agent"])  # strict
    assert (agent.critic_backbone is agent.actor_backbone) == shared


def test_ppo_gru_resume_continues_the_run(e2e, tmp_path):
    first = e2e("ppo_gru")
    assert first.returncode == 0, first.describe()
    shutil.copytree(os.path.join(first.cwd, "runs"), tmp_path / "runs")
    run_dir = os.path.join(tmp_path, "runs", os.path.basename(first.run_dir()))
    checkpoint = os.path.join("runs", os.path.basename(run_dir), "checkpoint.pt")
    restored = load(tmp_path / checkpoint)
    assert restored["global_step"] == 384
    time.sleep(1.0)  # a new event file name
    res = run("ppo_gru", ["--resume", checkpoint], tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.describe()
    assert re.search(r"resumed \S+ at step 384\b", res.stdout), res.describe()
    assert os.listdir(tmp_path / "runs") == [os.path.basename(run_dir)]
    s = scalars(run_dir, newest=True)
    assert [step for step, _ in s["losses/value_loss"]] == [512] and [step for step, _ in s["eval/episodic_return"]] == [512]
    assert [v for _, v in s["charts/learning_rate"]] == pytest.approx([0.75e-4])  # the annealing goes on
    ckpt = load(os.path.join(run_dir, "ppo_gru.cleanrl_model"))
    assert ckpt["global_step"] == 512 and ckpt["rollout"]["t"] == 256 and ckpt["args"]["bptt_len"] == 16
    # the stored stream ends its episode at the resume, so the resumed rollout's first step starts from zeros
    last, first_new = (192 - 1) % (64 + 2), 192 % (64 + 2)
    assert not bool(restored["rollout"]["truncations"][last].any()) and bool(restored["rollout"]["hidden"][last].any())
    assert bool(ckpt["rollout"]["truncations"][last].all())
    assert ckpt["rollout"]["episode_step"][first_new].tolist() == [0, 0] and not ckpt["rollout"]["hidden"][first_new].any()
