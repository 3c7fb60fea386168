"""Before / after pictures of the target extractor: mixture, clean target, estimate, mask."""

from __future__ import annotations

import numpy as np
import torch


def plot_examples(model, val: dict, classes, out, num: int = 4) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # Per target class, the example where the mixture is furthest from the target (strong
    # distractors); the `num` classes with the largest such errors (consecutive samples of one
    # env are alike, so one per class keeps the picture informative).
    err = ((val["mixture"] - val["target"]) ** 2).mean(axis=(1, 2, 3))
    best: dict[int, int] = {}
    for i in np.argsort(err)[::-1]:
        best.setdefault(int(val["target_class"][i]), int(i))
    pick = np.array(sorted(best.values(), key=lambda i: -err[i])[:num])
    m = torch.from_numpy(val["mixture"][pick])
    c = torch.from_numpy(val["target_class"][pick])
    with torch.no_grad():
        mask = model.mask(m, c).numpy()
    est = mask * val["mixture"][pick]
    cols = ["mixture", "clean target", "estimate", "mask"]
    fig, axes = plt.subplots(num, 4, figsize=(10, 2.1 * num), squeeze=False)
    vmax = float(max(val["mixture"][pick].max(), val["target"][pick].max()))
    for r, i in enumerate(pick):
        panels = [val["mixture"][i, 0], val["target"][i, 0], est[r, 0], mask[r, 0]]
        for j, (ax, p) in enumerate(zip(axes[r], panels, strict=True)):
            ax.imshow(
                p,
                origin="lower",
                aspect="auto",
                cmap="magma" if j < 3 else "viridis",
                vmin=0,
                vmax=vmax if j < 3 else model.mask_max,
            )
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(cols[j], fontsize=9)
        mse_mix = float(((val["mixture"][i] - val["target"][i]) ** 2).mean())
        mse_est = float(((est[r] - val["target"][i]) ** 2).mean())
        axes[r, 0].set_ylabel(
            f"{classes[int(val['target_class'][i])]}\n{int(val['num_sources'][i])} src",
            fontsize=8,
        )
        axes[r, 2].set_xlabel(f"MSE {mse_est:.3f} (mix {mse_mix:.3f})", fontsize=8)
    fig.suptitle("U-Net target extraction on val (left ear; log1p |STFT|, 65 bins x 26 frames)")
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
