"""Failure cases of one evaluation, selected automatically and counted over its episodes.

Every failed episode (no success) is put in the first category it fits:
- `stopped one step off`: it chose Stop on a node one grid step (geodesic) from the target;
- `walked to a distractor`: it ended within 1 m (geodesic) of a distractor and nearer to it
  than to the target;
- `timed out oscillating`: it ran out of steps having mostly revisited nodes or turned / bumped
  in place (revisit share of its forward moves or in-place share of its actions >= 0.5);
- `other`: stopped elsewhere, or timed out while still exploring.
One example of each of the first three is drawn (the clearest one: the nearest to the
distractor, the most oscillating), with the counts.
"""

from __future__ import annotations

import numpy as np

CATEGORIES = ("stopped one step off", "walked to a distractor", "timed out oscillating", "other")
OSCILLATION = 0.5
DISTRACTOR_M = 1.0


def episode_facts(run, eid: int) -> dict:
    """Where the agent ended and how it moved on episode `eid` of `run` (an EvalRun)."""
    ep = run.episode(eid)
    row = run.row(eid)
    scene = run.scenes()[ep["scene_id"]]
    states = run.states(eid)
    final = states[-1][0]
    tgt = ep["sources"][ep["target"]]["node"]
    d_t = float(np.asarray(scene.geodesic_from(tgt))[final])
    d_d = [
        float(np.asarray(scene.geodesic_from(s["node"]))[final])
        for i, s in enumerate(ep["sources"])
        if i != ep["target"]
    ]
    acts = [int(c) for c in row["actions"]]
    moves = [b[0] for a, b in zip(states, states[1:], strict=False) if b[0] != a[0]]
    seen = {states[0][0]}
    revisits = 0
    for n in moves:
        revisits += n in seen
        seen.add(n)
    in_place = sum(1 for a, b in zip(states, states[1:], strict=False) if b[0] == a[0])
    grid = float(scene.graph().get("grid_size", 0.5))
    return {
        "episode_id": eid,
        "stopped": bool(row["stopped"]),
        "success": float(row["success"]) > 0,
        "to_target_m": d_t,
        "to_distractor_m": min(d_d) if d_d else float("inf"),
        "revisit_share": revisits / max(len(moves), 1),
        "in_place_share": in_place / max(len(acts), 1),
        "grid": grid,
    }


def categorise(f: dict) -> str | None:
    if f["success"]:
        return None
    if f["stopped"] and f["to_target_m"] <= f["grid"] + 1e-6:
        return "stopped one step off"
    if f["to_distractor_m"] <= DISTRACTOR_M + 1e-6 and f["to_distractor_m"] < f["to_target_m"]:
        return "walked to a distractor"
    if not f["stopped"] and max(f["revisit_share"], f["in_place_share"]) >= OSCILLATION:
        return "timed out oscillating"
    return "other"


def classify(run) -> dict:
    cats: dict[str, list[dict]] = {c: [] for c in CATEGORIES}
    for eid in sorted(run.rows):
        f = episode_facts(run, eid)
        c = categorise(f)
        if c is not None:
            cats[c].append(f)
    return cats


def pick(cat: str, facts: list[dict]) -> dict | None:
    if not facts:
        return None
    if cat == "walked to a distractor":
        return min(facts, key=lambda f: (f["to_distractor_m"], f["episode_id"]))
    if cat == "timed out oscillating":
        return max(
            facts, key=lambda f: (max(f["revisit_share"], f["in_place_share"]), -f["episode_id"])
        )
    return min(facts, key=lambda f: f["episode_id"])


FIGSIZE = (18.0, 6.5)
DPI = 90


def plot_failures(run_path, out, json_out=None) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from savn.sounds import CLASSES
    from savn.viz.scene import plot_scene
    from savn.viz.trajectory import EvalRun, draw_path, metrics_text, path_style, save

    run = EvalRun(run_path)
    cats = classify(run)
    n_fail = sum(len(v) for v in cats.values())
    fig, axes = plt.subplots(1, 3, figsize=FIGSIZE)
    chosen = {}
    for ax, cat in zip(axes, CATEGORIES[:3], strict=True):
        f = pick(cat, cats[cat])
        head = f"{cat}: {len(cats[cat])} of {n_fail} failures"
        if f is None:
            ax.text(0.5, 0.5, "no such episode", ha="center", va="center", transform=ax.transAxes)
            ax.set_axis_off()
            ax.set_title(head, fontsize=9)
            continue
        eid = f["episode_id"]
        chosen[cat] = f
        ep = run.episode(eid)
        scene = run.scenes()[ep["scene_id"]]
        plot_scene(scene, ep, CLASSES, ax=ax, show_nodes=False)
        draw_path(
            ax,
            scene.graph()["positions"],
            run.states(eid),
            path_style(0),
            run.label,
            row=run.row(eid),
        )
        ax.get_legend().remove()
        ax.set_title(f"{head}\n{run.episode_label(eid)}: {metrics_text(run.row(eid))}", fontsize=8)
    other = len(cats["other"])
    fig.suptitle(
        f"{run.label}, {run.summary['setting']}: {n_fail} failures of {len(run.rows)} episodes "
        f"({other} other: stopped elsewhere or timed out exploring)",
        fontsize=10,
    )
    fig.tight_layout()
    save(fig, out)
    res = {
        "run": str(run.path),
        "episodes": len(run.rows),
        "failures": n_fail,
        "counts": {c: len(v) for c, v in cats.items()},
        "examples": {c: {**f, "index": run.index_of(f["episode_id"])} for c, f in chosen.items()},
    }
    if json_out:
        from savn.fileio import write_json

        write_json(json_out, res)
    return res


__all__ = ["CATEGORIES", "categorise", "classify", "plot_failures"]
