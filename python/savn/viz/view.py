"""Egocentric frames as pictures: a strip of RGB frames above their colour-mapped depth."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def colour_depth(depth: np.ndarray, max_depth: float) -> np.ndarray:
    """Depth in metres -> uint8 RGB (viridis over [0, max_depth])."""
    from matplotlib import colormaps

    d = np.clip(depth / max_depth, 0.0, 1.0)
    return (colormaps["viridis"](d)[..., :3] * 255).astype(np.uint8)


def view_strip(frames: dict, max_frames: int, max_depth: float) -> np.ndarray:
    """An [2H + 2, k (W + 2), 3] uint8 strip: RGB frames above their depth images."""
    n = len(frames["rgb"])
    idx = np.unique(np.linspace(0, n - 1, min(max_frames, n)).round().astype(int))
    h, w = frames["rgb"].shape[1:3]
    strip = np.full((2 * h + 2, len(idx) * (w + 2), 3), 255, np.uint8)
    for k, i in enumerate(idx):
        x = k * (w + 2)
        strip[:h, x : x + w] = frames["rgb"][i]
        strip[h + 2 :, x : x + w] = colour_depth(frames["depth"][i], max_depth)
    return strip


def save_view_strip(frames: dict, out: str | Path, max_frames: int, max_depth: float) -> Path:
    """Writes `view_strip(frames, ...)` as a PNG."""
    from matplotlib.image import imsave

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    imsave(out, view_strip(frames, max_frames, max_depth))
    return out


def save_frames(frames: dict, folder: str | Path, max_depth: float) -> Path:
    """Writes every frame (RGB beside depth) as frame_###.png and the arrays as frames.npz."""
    from matplotlib.image import imsave

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(len(frames["rgb"])):
        pair = np.concatenate(
            [frames["rgb"][i], colour_depth(frames["depth"][i], max_depth)], axis=1
        )
        imsave(folder / f"frame_{i:03d}.png", pair)
    np.savez_compressed(
        folder / "frames.npz",
        rgb=frames["rgb"],
        depth=frames["depth"],
        poses=frames["poses"],
        nodes=frames["nodes"],
    )
    return folder
