"""t-SNE map of the transformer's final hidden states h_t, coloured by the action taken (the paper's Fig. 4).

From a checkpoint: the agent script is imported as a module from its path (importlib), the agent is
rebuilt from the checkpoint's args and weights, and the script's own `evaluate` runs a few
deterministic episodes with its acting context; forward hooks collect h_t (the output of
`actor_backbone`) and the action (the output of `actor`) at every step.

Supported: agents shaped like td3_gpt.py and td3_gpt_pomdp.py: a module with `Args`, `make_env(env_id,
seed, idx, capture_video, run_name)`, `ActorCritic(envs, args)` with `actor_backbone` and `actor`
submodules, and `evaluate(agent, envs, args, device, seed)`; a checkpoint holding "args" and "agent".
`python -m results latent` measures the same structure in h-space, not on a picture (structure, latent_table): on
one set of contexts and labels (the first checkpoint's episodes and action clusters) read by each model's backbone
and by an untrained one, so that what training added is separated from what the inputs alone give.

Not supported: agents without that shape (the MLP/LSTM baselines have no transformer backbone; an agent
whose actor is stochastic or whose env layer differs, e.g. ManiSkill3's GPU envs, needs its own adapter).
"""

import dataclasses
import glob
import importlib.util
import os
import sys

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REQUIRED = ("Args", "make_env", "ActorCritic", "evaluate")


class Unsupported(Exception):
    """The checkpoint or its agent script does not have the shape this tool knows."""


def find_checkpoint(path):
    """A checkpoint file, or the final model (else the last checkpoint.pt) of a run folder."""
    if os.path.isfile(path):
        return path
    found = sorted(glob.glob(os.path.join(path, "*.cleanrl_model"))) or sorted(glob.glob(os.path.join(path, "checkpoint.pt")))
    if not found:
        raise FileNotFoundError(f"{path}: no checkpoint (*.cleanrl_model or checkpoint.pt); train with --save-model")
    return found[0]


def import_agent(path, tool="t-SNE"):
    """Import an agent script as a module (its folder goes on sys.path for its own imports)."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such agent script")
    folder = os.path.dirname(os.path.abspath(path))
    if folder not in sys.path:
        sys.path.insert(0, folder)
    name = "agent_" + os.path.basename(path)[: -len(".py")].replace("-", "_")
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    missing = [a for a in REQUIRED if not hasattr(module, a)]
    if missing:
        raise Unsupported(
            f"{path} has no {', '.join(missing)}: {tool} supports agents shaped like td3_gpt.py only (results/tsne.py)"
        )
    return module


def agent_script(args, agent=None):
    """The agent script: the one given, else <exp_name without grid labels>.py in the repository, its baselines/ or
    the cwd."""
    if agent:
        return agent
    stem = str(args.get("exp_name", "")).split("+")[0]
    for folder in (REPO, os.path.join(REPO, "baselines"), os.getcwd()):
        candidate = os.path.join(folder, f"{stem}.py")
        if stem and os.path.isfile(candidate):
            return candidate
    raise Unsupported(f"no agent script {stem}.py found for exp_name {args.get('exp_name')!r}: pass --agent PATH")


def load_agent(checkpoint_path, agent=None, episodes=5, seed=None, tool="t-SNE"):
    """The agent of a checkpoint, rebuilt from its args and weights, on one fresh eval env (the eval seed by default).

    Returns (module, net, envs, args, seed, path); args asks for `episodes` eval episodes."""
    import gymnasium as gym
    import torch

    path = find_checkpoint(checkpoint_path)
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(checkpoint, dict) or "args" not in checkpoint or "agent" not in checkpoint:
        raise Unsupported(f"{path}: not a checkpoint with 'args' and 'agent' (the layout td3_gpt.save_checkpoint writes)")
    module = import_agent(agent_script(checkpoint["args"], agent), tool)
    fields = {f.name for f in dataclasses.fields(module.Args)}
    args = module.Args(**{k: v for k, v in checkpoint["args"].items() if k in fields})
    args = dataclasses.replace(args, eval_episodes=episodes, capture_video=False, cuda=False)
    seed = args.seed + 100_000 if seed is None else seed
    envs = gym.vector.SyncVectorEnv(
        [module.make_env(args.env_id, seed, 0, False, "eval")], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    net = module.ActorCritic(envs, args)
    net.load_state_dict(checkpoint["agent"])
    return module, net, envs, args, seed, path


def fresh_agent(module, envs, args):
    """The agent of a script with fresh weights: its own initialisation under torch seed 0 (the untrained contrast)."""
    import torch

    torch.manual_seed(0)
    return module.ActorCritic(envs, args)


def clone_inputs(value):
    """A copy of a forward call's inputs (tensors, tuples of them, NamedTuples such as a Window), detached."""
    import torch

    if isinstance(value, torch.Tensor):
        return value.detach().clone()
    if isinstance(value, tuple) and hasattr(value, "_fields"):
        return type(value)(*(clone_inputs(v) for v in value))
    if isinstance(value, (tuple, list)):
        return type(value)(clone_inputs(v) for v in value)
    return value


def collect(checkpoint_path, agent=None, episodes=5, seed=None, untrained=False, keep_inputs=False):
    """Run `episodes` deterministic eval episodes of a checkpoint; returns h (N, d), actions (N, act_dim), info.
    untrained: the checkpoint's agent with fresh weights (its script's initialisation, torch seed 0) instead of its
    own, the contrast of a model that learned nothing. keep_inputs: info["inputs"] also holds what the actor backbone
    read at each step (its acting windows), for backbone_hidden."""
    import torch

    module, net, envs, args, seed, path = load_agent(checkpoint_path, agent, episodes, seed)
    if untrained:
        net = fresh_agent(module, envs, args)
    if not (hasattr(net, "actor_backbone") and hasattr(net, "actor")):
        envs.close()
        raise Unsupported(
            f"{module.__file__}: ActorCritic has no actor_backbone/actor: t-SNE supports td3_gpt-style agents only"
        )
    hidden, actions, inputs = [], [], []

    def on_backbone(module_, args_, out):
        hidden.append(out.detach().reshape(-1, out.shape[-1]))
        if keep_inputs:
            inputs.append(clone_inputs(args_))

    hooks = [
        net.actor_backbone.register_forward_hook(on_backbone),
        net.actor.register_forward_hook(lambda m, i, out: actions.append(out.detach().reshape(-1, out.shape[-1]))),
    ]
    try:
        returns, lengths, _ = module.evaluate(net, envs, args, torch.device("cpu"), seed=seed)
    finally:
        for hook in hooks:
            hook.remove()
        envs.close()
    if len(hidden) != len(actions):
        raise Unsupported(f"{module.__file__}: evaluate called actor_backbone and actor unequally: not a td3_gpt-style act()")
    info = {
        "path": path + (" (untrained: fresh weights)" if untrained else ""),
        "env_id": args.env_id,
        "exp_name": args.exp_name,
        "seed": args.seed,
        "return": float(np.mean(returns)),
        "episodes": len(returns),
        "steps": int(np.sum(lengths)),
    }
    if keep_inputs:
        info["inputs"] = inputs
    return torch.cat(hidden).numpy(), torch.cat(actions).numpy(), info


def backbone_hidden(net, inputs, name="the model"):
    """h_t of another model's actor backbone on the recorded inputs of collect(keep_inputs=True): the same contexts,
    read by other weights. A backbone that cannot read them (another context length or observation size) is
    Unsupported."""
    import torch

    net.eval()
    hidden = []
    try:
        with torch.no_grad():
            for step in inputs:
                out = net.actor_backbone(*step)
                hidden.append(out.reshape(-1, out.shape[-1]))
    except (RuntimeError, IndexError, TypeError) as e:
        raise Unsupported(f"{name}: its actor backbone cannot read the first model's windows ({e})") from e
    return torch.cat(hidden).numpy()


def embed(hidden, max_points=3000, seed=0):
    """2-D t-SNE of the hidden states (a random subset of at most max_points); returns the points and their indices."""
    from sklearn.manifold import TSNE

    rng = np.random.default_rng(seed)
    index = np.sort(rng.choice(len(hidden), max_points, replace=False)) if len(hidden) > max_points else np.arange(len(hidden))
    perplexity = float(min(30.0, max(2.0, (len(index) - 1) / 3)))
    points = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(hidden[index])
    return points, index


def plot_tsne(checkpoints, path, agent=None, episodes=5, color="kmeans", clusters=6, action_dim=0, max_points=3000):
    """One t-SNE panel per checkpoint, points coloured by k-means cluster of the actions or by one action dimension."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sklearn.cluster import KMeans

    fig, axes = plt.subplots(1, len(checkpoints), figsize=(5.2 * len(checkpoints), 4.6), squeeze=False)
    infos = []
    for ax, checkpoint in zip(axes[0], checkpoints):
        hidden, actions, info = collect(checkpoint, agent, episodes)
        points, index = embed(hidden, max_points)
        acts = actions[index]
        if color == "kmeans":
            k = min(clusters, len(np.unique(acts, axis=0)))
            km = KMeans(n_clusters=k, n_init=10, random_state=0).fit(acts)
            for c in np.argsort(km.cluster_centers_[:, 0]):
                sel = km.labels_ == c
                centre = ", ".join(f"{a:+.2f}" for a in km.cluster_centers_[c][:3])
                more = ", .." if acts.shape[1] > 3 else ""
                ax.scatter(points[sel, 0], points[sel, 1], s=5, color=plt.cm.tab10(c % 10), label=f"a ≈ ({centre}{more})")
            ax.legend(fontsize=6, markerscale=2, title="action cluster", title_fontsize=7)
        else:
            dim = min(action_dim, acts.shape[1] - 1)
            sc = ax.scatter(points[:, 0], points[:, 1], s=5, c=acts[:, dim], cmap="coolwarm")
            fig.colorbar(sc, ax=ax, label=f"action[{dim}]")
        ax.set_title(
            f"{info['env_id']}: {info['exp_name']} seed {info['seed']}\n"
            f"{info['episodes']} episodes, return {info['return']:.1f}, {len(index)} of {len(hidden)} steps",
            fontsize=8,
        )
        ax.set_xticks([])
        ax.set_yticks([])
        infos.append(info)
    fig.suptitle("t-SNE of the final hidden states h_t, coloured by action", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path, infos


def action_clusters(actions, clusters=6):
    """k-means labels of the actions (k = clusters, or fewer distinct actions), as the t-SNE colours them."""
    from sklearn.cluster import KMeans

    k = min(clusters, len(np.unique(actions, axis=0)))
    return KMeans(n_clusters=k, n_init=10, random_state=0).fit(actions).labels_


def structure(hidden, labels, neighbours=10, max_points=3000, seed=0):
    """How h_t is organised by action cluster, measured in h-space (standardised per dimension), not on a picture:

    knn_agreement: the share of each point's `neighbours` nearest neighbours (Euclidean) that are in its action
        cluster, against chance (the share two random points would: sum of the clusters' squared shares);
    silhouette: the action clusters' silhouette score in h-space (-1 to 1: 1 compact and apart, 0 overlapping);
    ami: the adjusted mutual information of k-means clusters of h (as many as the action clusters) with the action
        clusters (0: unrelated, 1: the same partition).
    The action is a smooth function of h_t for any network, so the knn agreement of even an untrained model is above
    chance: the numbers mean something only against a contrast (an untrained, a collapsed or another conditioning's
    model)."""
    from sklearn.cluster import KMeans
    from sklearn.metrics import adjusted_mutual_info_score, silhouette_score
    from sklearn.neighbors import NearestNeighbors

    rng = np.random.default_rng(seed)
    index = np.sort(rng.choice(len(hidden), max_points, replace=False)) if len(hidden) > max_points else np.arange(len(hidden))
    h, y = hidden[index], np.asarray(labels)[index]
    h = (h - h.mean(0)) / np.where(h.std(0) > 0, h.std(0), 1.0)
    k = min(neighbours, len(h) - 1)
    _, near = NearestNeighbors(n_neighbors=k + 1).fit(h).kneighbors(h)
    agreement = float((y[near[:, 1:]] == y[:, None]).mean())  # column 0 is the point itself
    shares = np.bincount(y) / len(y)
    n_clusters = len(np.unique(y))
    ok = 1 < n_clusters < len(h)
    h_labels = KMeans(n_clusters=n_clusters, n_init=10, random_state=0).fit(h).labels_ if ok else np.zeros(len(h), int)
    return {
        "points": int(len(h)),
        "clusters": int(n_clusters),
        "knn_agreement": agreement,
        "knn_chance": float((shares**2).sum()),
        "silhouette": float(silhouette_score(h, y)) if ok else float("nan"),
        "ami": float(adjusted_mutual_info_score(y, h_labels)) if ok else float("nan"),
    }


def latent_table(checkpoints, agent=None, episodes=5, clusters=6, neighbours=10, untrained=True, max_points=3000):
    """structure() of h_t in two views, as rows (each with its "view"):

    "same contexts": every checkpoint's actor backbone and (untrained) the first checkpoint's agent with fresh weights
        read the contexts of the first checkpoint's episodes, and each h is scored against the first checkpoint's
        action clusters. Inputs and labels are the same in every row, so the rows differ only in the weights that map a
        context to h: the contrast that tells what training added to how h is organised by action.
    "own episodes": each model on its own episodes, against its own actions' clusters. A model's action is a smooth
        function of its own h, so this is high almost whatever it learned (an untrained policy's near-constant actions
        even fall into one cluster); shown for reference.
    A row's return is its model's own deterministic return."""
    first_hidden, first_actions, first = collect(checkpoints[0], agent, episodes, keep_inputs=True)
    inputs, labels = first.pop("inputs"), action_clusters(first_actions, clusters)
    own, same = [(first_hidden, first_actions, first)], [(first_hidden, first)]
    for checkpoint in checkpoints[1:]:
        hidden, actions, info = collect(checkpoint, agent, episodes)
        own.append((hidden, actions, info))
        _, net, envs, _, _, path = load_agent(checkpoint, agent, episodes=1)
        envs.close()
        same.append((backbone_hidden(net, inputs, path), info))
    if untrained:
        hidden, actions, info = collect(checkpoints[0], agent, episodes, untrained=True)
        own.append((hidden, actions, info))
        module, _, envs, args, _, _ = load_agent(checkpoints[0], agent, episodes=1)
        net = fresh_agent(module, envs, args)
        envs.close()
        same.append((backbone_hidden(net, inputs, info["path"]), info))
    rows = [
        dict(info, view="same contexts", steps=first["steps"], **structure(hidden, labels, neighbours, max_points))
        for hidden, info in same
    ]
    for hidden, actions, info in own:
        own_labels = action_clusters(actions, clusters)
        rows.append(dict(info, view="own episodes", **structure(hidden, own_labels, neighbours, max_points)))
    return rows


def latent_markdown(rows, neighbours=10):
    lines = [
        f"| model | view | env | return | steps | action clusters | {neighbours}-NN agreement (chance) | silhouette | AMI |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| `{r['path']}` | {r['view']} | {r['env_id']} | {r['return']:.1f} | {r['points']} of {r['steps']} | "
            f"{r['clusters']} | {r['knn_agreement']:.3f} ({r['knn_chance']:.3f}) | {r['silhouette']:.3f} | {r['ami']:.3f} |"
        )
    return "\n".join(lines) + "\n"
