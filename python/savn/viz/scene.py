"""Top-down picture of a scene: walls (by material), doors, furniture, graph nodes, and an
episode's start, sources (coloured by class), target and shortest path."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

CLASS_COLORS = plt.get_cmap("tab10").colors
ARROWS = {0: (0, 1), 1: (-1, 0), 2: (0, -1), 3: (1, 0)}


def plot_scene(scene, episode: dict | None = None, classes=None, ax=None, show_nodes=True):
    """Draws `scene` (a `savn.scene.Scene`) on `ax`; returns the axes."""
    data = json.loads(scene.to_json())
    g = scene.graph()
    if ax is None:
        (x0, y0), (x1, y1) = scene.bounds()
        w = max(6.5, min(14.0, (x1 - x0) * 0.6))
        _, ax = plt.subplots(figsize=(w, w * (y1 - y0) / max(x1 - x0, 1e-6) + 0.8))
    for r in data["rooms"]:
        (ax0, ay0), (ax1, ay1) = r["min"], r["max"]
        ax.add_patch(Rectangle((ax0, ay0), ax1 - ax0, ay1 - ay0, color="#f4f1ea", zorder=0))
        ax.text(
            (ax0 + ax1) / 2,
            ay1 - 0.25,
            r["kind"].replace("_", " "),
            ha="center",
            va="top",
            fontsize=7,
            color="#555",
            zorder=8,
        )
    for b in data["boxes"]:
        (bx0, by0), (bx1, by1) = b["min"], b["max"]
        ax.add_patch(
            Rectangle(
                (bx0, by0),
                bx1 - bx0,
                by1 - by0,
                facecolor="#c9a97a",
                edgecolor="#6b5330",
                lw=0.6,
                zorder=2,
            )
        )
    mat_color = {"glass": "#5aa9e6", "tile": "#8a8a8a", "concrete": "#333", "drywall": "#555"}
    for w in data["walls"]:
        (ax_, ay_), (bx_, by_) = w["a"], w["b"]
        ax.plot(
            [ax_, bx_],
            [ay_, by_],
            color=mat_color.get(w["material"], "#222"),
            lw=2.2,
            solid_capstyle="butt",
            zorder=3,
        )
    for o in data["openings"]:
        (ax_, ay_), (bx_, by_) = o["a"], o["b"]
        ax.plot([ax_, bx_], [ay_, by_], color="#3cb371", lw=1.0, ls=(0, (2, 1)), zorder=3)
    pos = g["positions"]
    if show_nodes:
        ax.scatter(pos[:, 0], pos[:, 1], s=3, color="#9bb", zorder=4)
    if episode is not None:
        src = episode["sources"]
        tgt = src[episode["target"]]
        path = scene.shortest_path(episode["start"]["node"], tgt["node"]) or []
        if path:
            ax.plot(
                pos[path, 0],
                pos[path, 1],
                color="#d62728",
                lw=1.6,
                zorder=5,
                label=f"shortest path ({episode['geodesic_distance']:.1f} m)",
            )
        for i, s in enumerate(src):
            c = CLASS_COLORS[s["class_id"] % 10]
            name = classes[s["class_id"]] if classes else f"class {s['class_id']}"
            is_t = i == episode["target"]
            ax.scatter(
                [s["position"][0]],
                [s["position"][1]],
                s=220 if is_t else 90,
                marker="*" if is_t else "o",
                color=c,
                edgecolor="k",
                zorder=6,
                label=("target: " if is_t else "distractor: ") + name,
            )
        st = episode["start"]
        sx, sy = pos[st["node"]]
        dx, dy = ARROWS[st["heading"]]
        ax.annotate(
            "",
            xy=(sx + 0.45 * dx, sy + 0.45 * dy),
            xytext=(sx, sy),
            zorder=7,
            arrowprops=dict(arrowstyle="-|>", color="k", lw=1.5),
        )
        ax.scatter([sx], [sy], s=60, marker="s", color="k", zorder=7, label="start")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    ax.set_aspect("equal")
    ax.set_title(
        f"{scene.id} ({scene.kind}, {scene.floor_area:.0f} m², {scene.num_nodes} nodes)", fontsize=9
    )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    return ax


def save_scene_png(scene, out: str | Path, episode=None, classes=None) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ax = plot_scene(scene, episode, classes)
    fig = ax.figure
    fig.tight_layout()
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=130)
    plt.close(fig)
    tmp.replace(out)
    return out
