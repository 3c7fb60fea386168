"""t-SNE of a policy's features, coloured by the set of classes in the mixture (the report's
Fig. 7), with two numbers that say how clustered the raw features are, so runs compare:
- the silhouette score of the class-set labels (cosine distance; -1..1, higher = tighter);
- the k-NN class-set accuracy with cross-validation grouped by episode (neighbours come from
  other episodes, so the near-identical steps of one episode cannot vouch for each other),
  against the chance rate of always guessing the most frequent class set.
Features: the GRU output h_t at every step; for `disentangler-audio` also the audio encoder's
output f_A (the report's proposed place for the regulariser).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

KNN_K = 5


def collect_features(agent, env, episodes: int, device, seed: int = 0) -> dict:
    """Per step: features (by name), the class-set label, the episode id."""
    from savn.evaluate import evaluate

    feats: dict[str, list] = {}
    labels, groups = [], []
    current = [None] * env.num_envs

    def on_step(obs, info, actions, runner):
        for i in np.flatnonzero(info["is_first"]):
            current[i] = int(env.episode(int(i))["episode_id"])
        out = runner.last
        keys = ["gru"] + (["audio"] if "audio" in out.extras else [])
        for k in keys:
            feats.setdefault(k, []).append(out.extras[k].float().cpu().numpy())
        present = np.asarray(info["classes_present"]) > 0.5
        labels.extend(tuple(np.flatnonzero(p).tolist()) for p in present)
        groups.extend(current)

    evaluate(agent, env, episodes, device=device, seed=seed, progress=False, on_step=on_step)
    return {
        "features": {k: np.concatenate(v) for k, v in feats.items()},
        "labels": labels,
        "groups": np.asarray(groups),
    }


def cluster_scores(x: np.ndarray, labels: list, groups: np.ndarray, seed: int = 0) -> dict:
    from sklearn.metrics import silhouette_score
    from sklearn.model_selection import GroupKFold, cross_val_score
    from sklearn.neighbors import KNeighborsClassifier

    names = sorted(set(labels))
    y = np.array([names.index(lab) for lab in labels])
    counts = np.bincount(y)
    res = {
        "points": int(len(y)),
        "class_sets": len(names),
        "chance": float(counts.max() / len(y)),
        "knn_k": KNN_K,
        "silhouette": float("nan"),
        "knn_accuracy": float("nan"),
    }
    if len(names) >= 2 and len(y) > len(names):
        res["silhouette"] = float(
            silhouette_score(
                x, y, metric="cosine", sample_size=min(len(y), 2000), random_state=seed
            )
        )
    n_groups = len(set(groups.tolist()))
    if len(names) >= 2 and n_groups >= 2:
        cv = GroupKFold(n_splits=min(5, n_groups))
        knn = KNeighborsClassifier(n_neighbors=min(KNN_K, len(y) - 1))
        res["knn_accuracy"] = float(cross_val_score(knn, x, y, groups=groups, cv=cv).mean())
    return res


def plot_tsne(
    checkpoint,
    out,
    *,
    episodes: int = 20,
    split: str = "test",
    pairs: int = 10,
    max_points: int = 3000,
    config=None,
    overrides=(),
    device="auto",
    json_out=None,
    seed: int = 0,
) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sklearn.manifold import TSNE

    from savn.config import load_config
    from savn.evaluate import eval_env
    from savn.fileio import write_json
    from savn.sounds import CLASSES
    from savn.train import agent_from_checkpoint, resolve_device
    from savn.viz.trajectory import save

    dev = resolve_device(device)
    agent, run_cfg = agent_from_checkpoint(checkpoint, dev)
    cfg = load_config(config if config else run_cfg, list(overrides))
    if config:
        cfg.env["sensors"] = run_cfg.env.get("sensors", cfg.env.get("sensors"))
    env = eval_env(cfg, split, episodes, seed, cfg.eval.num_envs, Path(cfg.run_dir) / "episodes")
    data = collect_features(agent, env, episodes, dev, seed)
    env.close()
    rng = np.random.default_rng(seed)
    n = len(data["labels"])
    keep = np.sort(rng.choice(n, size=min(n, max_points), replace=False))
    labels = [data["labels"][i] for i in keep]
    groups = data["groups"][keep]
    names = {
        lab: " + ".join(CLASSES[c] if c < len(CLASSES) else str(c) for c in lab)
        for lab in set(labels)
    }
    freq: dict = {}
    for lab in labels:
        freq[lab] = freq.get(lab, 0) + 1
    shown = sorted(freq, key=lambda k: (-freq[k], k))[:pairs]
    feats = data["features"]
    fig, axes = plt.subplots(1, len(feats), figsize=(7.5 * len(feats) + 3.5, 6.5), squeeze=False)
    res = {"checkpoint": str(checkpoint), "agent": agent.name, "episodes": episodes, "features": {}}
    for ax, (name, x_all) in zip(axes[0], feats.items(), strict=True):
        x = x_all[keep]
        sc = cluster_scores(x, labels, groups, seed)
        res["features"][name] = sc
        perplexity = float(min(30.0, max(2.0, (len(x) - 1) / 3.0)))
        emb = TSNE(
            n_components=2, perplexity=perplexity, init="pca", random_state=seed, n_jobs=1
        ).fit_transform(x.astype(np.float32))
        other = np.array([lab not in shown for lab in labels])
        ax.scatter(emb[other, 0], emb[other, 1], s=4, color="#ccc", label="other class sets")
        for j, lab in enumerate(shown):
            m = np.array([la == lab for la in labels])
            ax.scatter(
                emb[m, 0], emb[m, 1], s=6, color=plt.get_cmap("tab10")(j % 10), label=names[lab]
            )
        title = "GRU output h_t" if name == "gru" else "audio encoder output f_A"
        ax.set_title(
            f"{agent.name}: {title} ({x.shape[1]} d, {len(x)} steps)\nsilhouette "
            f"{sc['silhouette']:.3f}, {KNN_K}-NN class-set accuracy {sc['knn_accuracy']:.3f} "
            f"(chance {sc['chance']:.3f})",
            fontsize=9,
        )
        ax.set_xticks([])
        ax.set_yticks([])
    axes[0][-1].legend(
        loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False, markerscale=2
    )
    fig.tight_layout()
    save(fig, out)
    if json_out:
        write_json(json_out, res)
    return res
