"""Egocentric RGB-D views of a scene, rendered by the Rust core.

`render(scene, (x, y, z), heading)` gives one frame; `Renderer` renders many poses in parallel;
`frames_along_path` renders the frames of a shortest path (for `savn viz view` and episode
videos). Headings are radians, 0 facing +y (north), counter-clockwise positive; depth is the
planar distance along the view axis in metres.
"""

from __future__ import annotations

import numpy as np

from savn import _sim
from savn._sim import VisionError

Renderer = _sim.Renderer

#: Names of the semantic classes (index = pixel value of the `semantic` image).
SEMANTIC_CLASSES: tuple[str, ...] = tuple(_sim.vision_semantic_classes())


def render(
    scene,
    position_xyz,
    heading_rad: float,
    width: int = 64,
    height: int = 64,
    hfov_deg: float = 90.0,
    max_depth: float | None = None,
) -> dict[str, np.ndarray]:
    """One frame from camera position (x, y, z) metres looking along `heading_rad`.

    Returns `rgb` uint8 [H, W, 3], `depth` float32 [H, W] (planar metres, unnormalised; clipped
    to `max_depth` if given), `semantic` uint8 [H, W] (ids of `SEMANTIC_CLASSES`) and `material`
    uint8 [H, W] (index in the scene's material table, 255 where none).
    """
    if max_depth is not None and not (np.isfinite(max_depth) and max_depth > 0):
        raise VisionError(f"vision `max_depth`: expected a depth > 0 m, got {max_depth!r}")
    x, y, z = (float(v) for v in position_xyz)
    cam = Renderer(scene, width, height, hfov_deg, z)
    out = cam.render(x, y, float(heading_rad))
    if max_depth is not None:
        np.minimum(out["depth"], np.float32(max_depth), out=out["depth"])
    return out


def heading_towards(dx: float, dy: float) -> float:
    """The heading (radians) that faces the plan direction (dx, dy)."""
    return float(np.arctan2(-dx, dy))


def shortest_path(scene, start: int, goal: int) -> list[int]:
    """Nodes of a shortest path from `start` to `goal` over the navigability graph (the core's
    `Scene.shortest_path`). Raises `ValueError` for a bad node id or an unreachable goal."""
    path = scene.shortest_path(int(start), int(goal))
    if path is None:
        raise ValueError(f"`goal`: node {goal} is not reachable from node {start}")
    return list(path)


def farthest_node(scene, start: int) -> int:
    """The node reachable from `start` with the largest geodesic distance to it."""
    d = scene.geodesic_from(int(start))
    d[~np.isfinite(d)] = -1
    return int(np.argmax(d))


def path_poses(scene, path: list[int]) -> np.ndarray:
    """[N, 3] (x, y, heading) along `path`: at each node, facing the next one (the last node
    keeps the previous heading)."""
    pos = scene.graph()["positions"][np.asarray(path, dtype=np.int64)]
    poses = np.zeros((len(path), 3))
    poses[:, :2] = pos
    heading = 0.0
    for k in range(len(path)):
        if k + 1 < len(path):
            d = pos[k + 1] - pos[k]
            heading = heading_towards(d[0], d[1])
        poses[k, 2] = heading
    return poses


def frames_along_path(
    scene,
    start: int,
    goal: int,
    width: int = 128,
    height: int = 128,
    hfov_deg: float = 90.0,
    camera_height: float = 1.5,
) -> dict[str, np.ndarray]:
    """The frames seen walking a shortest path from `start` to `goal`: `rgb` [N, H, W, 3],
    `depth` [N, H, W], `semantic` [N, H, W], `poses` [N, 3] (x, y, heading), `nodes` [N]."""
    path = shortest_path(scene, start, goal)
    poses = path_poses(scene, path)
    cam = Renderer(scene, width, height, hfov_deg, camera_height)
    out = cam.render_many(
        np.ascontiguousarray(poses[:, 0]),
        np.ascontiguousarray(poses[:, 1]),
        np.ascontiguousarray(poses[:, 2]),
    )
    out["poses"] = poses
    out["nodes"] = np.asarray(path, dtype=np.int64)
    return out


__all__ = [
    "Renderer",
    "SEMANTIC_CLASSES",
    "farthest_node",
    "frames_along_path",
    "heading_towards",
    "path_poses",
    "render",
    "shortest_path",
]
