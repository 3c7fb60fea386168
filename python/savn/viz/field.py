"""The audio-field map: energy (dB re max) reaching every navigation node from one source,
over the walls, doors and furniture of the plan."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def draw_plan(ax, scene) -> None:
    """Walls (black), openings (green) and furniture (grey) of `scene` on `ax`."""
    doc = json.loads(scene.to_json())
    for w in doc["walls"]:
        ax.plot([w["a"][0], w["b"][0]], [w["a"][1], w["b"][1]], color="k", lw=1.5)
    for o in doc["openings"]:
        ax.plot([o["a"][0], o["b"][0]], [o["a"][1], o["b"][1]], color="tab:green", lw=3, alpha=0.6)
    for b in doc["boxes"]:
        (x0, y0), (x1, y1) = b["min"], b["max"]
        ax.fill([x0, x1, x1, x0], [y0, y0, y1, y1], color="0.6", alpha=0.5, lw=0)


def save_field_png(scene, energy: np.ndarray, source_xyz, out: str | Path, title: str) -> Path:
    """Writes the field `energy` (one value per node of `scene.graph()`) as a PNG heatmap with
    the source marked by a star."""
    g = scene.graph()
    pos = g["positions"]
    db = 10 * np.log10(np.maximum(energy, 1e-12) / energy.max())
    fig, ax = plt.subplots(figsize=(8, 7))
    sca = ax.scatter(
        pos[:, 0],
        pos[:, 1],
        c=db,
        s=(g["grid_size"] * 36) ** 2 / 4,
        marker="s",
        cmap="inferno",
        vmin=max(db.min(), -50),
        vmax=0,
    )
    draw_plan(ax, scene)
    ax.plot(*source_xyz[:2], marker="*", color="cyan", ms=18, mec="k")
    ax.set_aspect("equal")
    ax.set_title(title)
    fig.colorbar(sca, ax=ax, label="dB")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
