"""Several agents' paths on one evaluation episode: the top-down map of `savn viz scene`
(walls, furniture, sources by class, the target, the shortest path) with each agent's path
replayed from its recorded actions, its stop point (or where it timed out) and its metrics."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from savn import ConfigError

FIGSIZE = (10.0, 7.0)
DPI = 100


class EvalRun:
    """An evaluation summary and its per-episode rows (with actions), the episodes of its
    dataset and the scenes of its split."""

    def __init__(self, path):
        from savn.table import read_rows, read_summary

        self.path = Path(path)
        if self.path.suffix == ".jsonl":
            self.path = self.path.with_suffix(".json")
        self.summary = read_summary(self.path)
        s = self.summary
        # `savn eval` names its evaluation set `dataset_file` (relative to the summary) and
        # its env in `env`; `savn reproduce` names the set `dataset`.
        self.env = s.get("env") or (s.get("settings") or {}).get("env")
        data = s.get("dataset_file") or s.get("dataset")
        for k, v in (("dataset_file", data), ("env", self.env), ("split", s.get("split"))):
            if v is None:
                raise ConfigError(
                    f"summary {self.path}: missing field `{k}`; trajectories need a summary "
                    "written by `savn eval` or `savn reproduce`"
                )
        p = Path(data)
        if not p.is_absolute() and (self.path.parent / p).is_file():
            p = self.path.parent / p
        self.dataset = p
        self.rows = {int(r["episode_id"]): r for r in read_rows(self.summary)}
        if self.rows and "actions" not in next(iter(self.rows.values())):
            raise ConfigError(
                f"{self.path.with_suffix('.jsonl')}: rows have no `actions` field (an "
                "evaluation older than the recorded actions): evaluate it again with `savn eval`"
            )
        self._episodes = None
        self._scenes = None

    @property
    def label(self) -> str:
        s = self.summary
        seed = s.get("train_seed")
        return s["agent"] + ("" if seed is None else f" (seed {seed})")

    def episodes(self) -> dict:
        if self._episodes is None:
            from savn.trajectories import load_dataset

            p = self.dataset
            if not p.is_file():
                raise FileNotFoundError(f"summary {self.path}: evaluation set {p} not found")
            self._order = load_dataset(p)["episodes"]
            self._episodes = {int(e["episode_id"]): e for e in self._order}
            self._index = {int(e["episode_id"]): i for i, e in enumerate(self._order)}
        return self._episodes

    def find(self, n: int, flag: str = "--episode") -> tuple[int, int]:
        """(index, id) of the episode `n` names, an id or an index (`savn.episodes.find`)."""
        from savn.episodes import find

        self.episodes()
        index, ep = find(self._order, n, flag, self.dataset)
        return index, int(ep["episode_id"])

    def index_of(self, eid: int) -> int:
        """The index in the evaluation set of the episode with id `eid`."""
        self.episodes()
        return self._index[eid]

    def episode_label(self, eid: int) -> str:
        """`episode INDEX (id ID)` of episode id `eid`."""
        from savn.episodes import label

        self.episodes()
        return label(self._index[eid], self._episodes[eid])

    def scenes(self) -> dict:
        if self._scenes is None:
            from savn.trajectories import scenes_by_id

            self._scenes = scenes_by_id(self.env, self.summary["split"])
        return self._scenes

    def episode(self, eid: int) -> dict:
        eps = self.episodes()
        if eid not in eps:
            raise ConfigError(
                f"--episode {eid}: not in {self.dataset} (ids {min(eps)}..{max(eps)})"
            )
        return eps[eid]

    def row(self, eid: int) -> dict:
        if eid not in self.rows:
            raise ConfigError(f"--episode {eid}: {self.path} did not evaluate it")
        return self.rows[eid]

    def states(self, eid: int) -> list[tuple[int, int]]:
        """(node, heading) before each action and after the last: the recorded poses, or
        (rows recorded without them) the actions replayed on the scene's graph."""
        from savn.trajectories import Navigator

        r = self.row(eid)
        if "poses" in r:
            return [(int(p[0]), int(p[3])) for p in r["poses"]]
        ep = self.episode(eid)
        nav = Navigator(self.scenes()[ep["scene_id"]])
        st = r.get("start", ep["start"])
        return nav.replay(st["node"], st["heading"], [int(c) for c in r["actions"]])["states"]


# Agents' paths: colours outside tab10 (the sources' class colours) and distinct dashes.
PATH_STYLES = (
    ("#111111", "-"),
    ("#d4008f", "--"),
    ("#0072b2", "-."),
    ("#8b5a00", ":"),
    ("#6a3d9a", (0, (5, 1, 1, 1))),
)


def path_style(k: int) -> tuple:
    return PATH_STYLES[k % len(PATH_STYLES)]


def draw_path(ax, positions, states, style, label, offset=(0.0, 0.0), row=None) -> None:
    color, dash = style
    nodes = [s[0] for s in states]
    xy = positions[nodes] + np.asarray(offset)
    ax.plot(xy[:, 0], xy[:, 1], ls=dash, color=color, lw=2.0, alpha=0.9, zorder=9, label=label)
    stopped = row is not None and row.get("stopped", False)
    ok = row is not None and row.get("success", 0) > 0
    marker = "o" if ok else ("X" if stopped else "D")
    ax.scatter(
        [xy[-1, 0]], [xy[-1, 1]], s=110, marker=marker, color=color, edgecolor="k", zorder=10
    )


def metrics_text(row: dict) -> str:
    end = "success" if row["success"] > 0 else ("stopped" if row["stopped"] else "timed out")
    return (
        f"{end}; SPL {row['spl']:.2f}, SNA {row['sna']:.2f}, {row['num_actions']} actions, "
        f"{row['collisions']} collisions"
    )


def plot_trajectories(runs, episode: int, out, labels=None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from savn.sounds import CLASSES
    from savn.viz.scene import plot_scene

    evs = [EvalRun(r) for r in runs]
    episode = evs[0].find(episode)[1]  # an id or an index: the id from here on
    ep = evs[0].episode(episode)
    for e in evs[1:]:
        other = e.episode(episode)
        if other["scene_id"] != ep["scene_id"] or other["start"] != ep["start"]:
            raise ConfigError(
                f"--runs: {e.path} and {evs[0].path} were evaluated on different episodes "
                f"({evs[0].episode_label(episode)}: scene {other['scene_id']} vs {ep['scene_id']})"
            )
    scene = evs[0].scenes()[ep["scene_id"]]
    pos = scene.graph()["positions"]
    fig = plt.figure(figsize=FIGSIZE)
    ax = fig.add_axes([0.07, 0.12, 0.6, 0.78])
    plot_scene(scene, ep, CLASSES, ax=ax, show_nodes=False)
    n = len(evs)
    lines = []
    for k, e in enumerate(evs):
        off = 0.06 * (k - (n - 1) / 2)
        row = e.row(episode)
        label = labels[k] if labels else e.label
        draw_path(ax, pos, e.states(episode), path_style(k), label, (off, off), row)
        lines.append(f"{label}: {metrics_text(row)}")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    ax.set_title(
        f"{evs[0].episode_label(episode)} in {scene.id}: geodesic {ep['geodesic_distance']:.1f} m, "
        f"{ep['optimal_actions']} optimal actions\n(o success, X stopped elsewhere, "
        "◆ timed out)",
        fontsize=9,
    )
    fig.text(0.01, 0.01, "\n".join(lines), fontsize=7, va="bottom", family="monospace")
    return save(fig, out)


def save(fig, out) -> Path:
    import matplotlib.pyplot as plt

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=DPI)
    plt.close(fig)
    tmp.replace(out)
    return out


__all__ = ["EvalRun", "plot_trajectories"]
