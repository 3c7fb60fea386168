"""The sound-bank picture: log-magnitude spectrograms of a few clips of every class."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _spectrogram(x, n_fft: int = 512, hop: int = 128):
    win = np.hanning(n_fft)
    frames = np.lib.stride_tricks.sliding_window_view(np.pad(x, (n_fft // 2, n_fft // 2)), n_fft)[
        ::hop
    ]
    return 20 * np.log10(np.abs(np.fft.rfft(frames * win, axis=1)).T + 1e-6)


def plot_sounds(bank, out, per_class: int = 4, seed: int = 0) -> Path:
    """A PNG grid: one row per class, `per_class` clips (seeded choice), linear-frequency
    log-magnitude spectrograms (0-8 kHz, 80 dB range)."""
    rng = np.random.default_rng(seed)
    n_rows = len(bank.classes)
    fig, axes = plt.subplots(
        n_rows, per_class, figsize=(2.2 * per_class, 1.3 * n_rows), squeeze=False
    )
    for cid, cname in enumerate(bank.classes):
        idx = np.flatnonzero(bank.class_ids == cid)
        pick = rng.choice(idx, size=min(per_class, len(idx)), replace=False) if len(idx) else []
        for j in range(per_class):
            ax = axes[cid, j]
            ax.set_xticks([])
            ax.set_yticks([])
            if j < len(pick):
                s = _spectrogram(bank.clips[pick[j]].astype(np.float64))
                top = s.max()
                ax.imshow(
                    s,
                    origin="lower",
                    aspect="auto",
                    vmin=top - 80,
                    vmax=top,
                    extent=(0, 1, 0, bank.sample_rate / 2000),
                    cmap="magma",
                )
                ax.set_title(str(bank.meta[pick[j]].get("id", pick[j])), fontsize=6)
            if j == 0:
                ax.set_ylabel(cname.replace("_", "\n"), fontsize=7)
    fig.suptitle(f"bank {bank.name!r}: 1 s, 0-{bank.sample_rate // 2000} kHz", fontsize=9)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
