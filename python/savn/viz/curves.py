"""Learning curves of training runs: episode reward, SR, SPL and the Stop share vs frames
(training episodes, moving window of 100), with the validation points of each run."""

from __future__ import annotations

import json
from pathlib import Path


def read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def plot_curves(run_dirs, out, labels=None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("train/reward", "val/reward", "episode reward"),
        ("train/success", "val/success", "SR"),
        ("train/spl", "val/spl", "SPL"),
        ("train/stop_frac", None, "Stop share of actions"),
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4))
    for k, d in enumerate(run_dirs):
        d = Path(d)
        label = labels[k] if labels else d.name
        m = read_jsonl(d / "metrics.jsonl")
        v = read_jsonl(d / "eval.jsonl")
        if not m:
            raise FileNotFoundError(f"run directory {d}: no metrics.jsonl")
        color = f"C{k}"
        for ax, (tk, vk, title) in zip(axes, panels, strict=True):
            xs = [r["frames"] / 1e3 for r in m if tk in r]
            ys = [r[tk] for r in m if tk in r]
            ax.plot(xs, ys, color=color, lw=1.2, label=f"{label} (train)")
            if vk and v:
                vx = [r["frames"] / 1e3 for r in v if vk in r]
                vy = [r[vk] for r in v if vk in r]
                ax.plot(vx, vy, "o--", color=color, ms=4, lw=0.8, label=f"{label} (val)")
            ax.set_title(title)
            ax.set_xlabel("frames (k)")
            ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
