"""The egocentric RGB-D renderer through its Python surface (savn.vision, savn bench/viz)."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
from savn import VisionError, vision
from savn import scene as scenes
from savn.vision import SEMANTIC_CLASSES

WALL, FLOOR, CEILING = (SEMANTIC_CLASSES.index(c) for c in ("wall", "floor", "ceiling"))


def pixel_ray(i: int, j: int, w: int, h: int, hfov_deg: float = 90.0) -> tuple[float, float]:
    """(right, up) components of pixel (i, j)'s ray for a forward component of 1."""
    f = (w / 2) / math.tan(math.radians(hfov_deg) / 2)
    return (i + 0.5 - w / 2) / f, (h / 2 - (j + 0.5)) / f


def room_json(boxes=()) -> str:
    c = [[0, 0], [6, 0], [6, 6], [0, 6]]
    return json.dumps(
        {
            "version": 1,
            "id": "test-room",
            "kind": "test",
            "ceiling_height": 2.5,
            "ceiling_material": "ceiling_plaster",
            "walls": [
                {"a": c[k], "b": c[(k + 1) % 4], "height": 2.5, "material": "plaster"}
                for k in range(4)
            ],
            "openings": [],
            "boxes": list(boxes),
            "rooms": [
                {
                    "name": "r",
                    "kind": "living_room",
                    "min": [0, 0],
                    "max": [6, 6],
                    "floor_material": "wood_floor",
                }
            ],
        }
    )


def test_facing_a_wall_depth_is_planar():
    sc = scenes.shoebox(6.0, 6.0, 2.5)
    out = vision.render(sc, (3.0, 1.0, 1.5), 0.0, width=64, height=64)
    assert out["rgb"].shape == (64, 64, 3) and out["rgb"].dtype == np.uint8
    assert out["depth"].shape == (64, 64) and out["depth"].dtype == np.float32
    assert out["semantic"].shape == (64, 64)
    # The centre pixels see the far wall 5 m away.
    assert abs(out["depth"][32, 32] - 5.0) < 1e-4
    # Every pixel of the horizon rows whose ray meets the far wall reads 5 m (planar depth),
    # not 5 / cos(theta): at theta = 30 degrees the ray length would be 5.77 m.
    n = 0
    for i in range(64):
        a, s = pixel_ray(i, 31, 64, 64)
        if 0.0 < 3.0 + 5.0 * a < 6.0:
            assert abs(out["depth"][31, i] - 5.0) < 1e-4, (i, math.degrees(math.atan(a)))
            assert out["semantic"][31, i] == WALL
            n += 1
    assert n > 30


def test_a_box_occludes_and_turning_round_shows_the_other_side():
    box = {"label": "wardrobe", "min": [2.5, 3.0], "max": [3.5, 3.5], "height": 2.0}
    sc = scenes.from_json(room_json([{**box, "material": "wood"}]))
    empty = scenes.from_json(room_json())
    wardrobe = SEMANTIC_CLASSES.index("wardrobe")
    front = vision.render(sc, (3.0, 1.0, 1.5), 0.0, width=65, height=65)
    bare = vision.render(empty, (3.0, 1.0, 1.5), 0.0, width=65, height=65)
    assert abs(front["depth"][32, 32] - 2.0) < 1e-4 and front["semantic"][32, 32] == wardrobe
    assert abs(bare["depth"][32, 32] - 5.0) < 1e-4 and bare["semantic"][32, 32] == WALL
    back = vision.render(sc, (3.0, 1.0, 1.5), math.pi, width=65, height=65)
    assert abs(back["depth"][32, 32] - 1.0) < 1e-4
    assert not (back["semantic"] == wardrobe).any()


def test_a_low_box_shows_its_top_and_the_wall_behind():
    box = {"label": "bed", "min": [2.0, 3.0], "max": [4.0, 4.0], "height": 0.5}
    sc = scenes.from_json(room_json([{**box, "material": "fabric"}]))
    out = vision.render(sc, (3.0, 1.0, 1.5), 0.0, width=65, height=65)
    col = out["semantic"][:, 32]
    bed = SEMANTIC_CLASSES.index("bed")
    rows_bed = np.flatnonzero(col == bed)
    rows_wall = np.flatnonzero(col == WALL)
    assert len(rows_bed) and len(rows_wall) and rows_wall.max() < rows_bed.min()
    d = out["depth"][rows_bed, 32]
    # Front face at 2 m, then the top between 2 m and 3 m (depth grows towards the horizon).
    assert d.min() == pytest.approx(2.0, abs=1e-4)
    assert (d[d > 2.0 + 1e-4] <= 3.0 + 1e-4).all() and (d > 2.0 + 1e-4).any()
    assert np.allclose(out["depth"][rows_wall, 32], 5.0, atol=1e-4)


def cast(sj: dict, x: float, y: float, z: float, heading: float, a: float, s: float):
    """Independent reference: first hit of one 3-D ray (planar depth, class)."""
    fx, fy = -math.sin(heading), math.cos(heading)
    rx, ry = math.cos(heading), math.sin(heading)
    dx, dy = fx + a * rx, fy + a * ry
    best = (math.inf, 0)

    def vertical(p, q, z0, z1):
        ex, ey = q[0] - p[0], q[1] - p[1]
        den = dx * ey - dy * ex
        if abs(den) < 1e-12:
            return None
        ox, oy = p[0] - x, p[1] - y
        t = (ox * ey - oy * ex) / den
        u = (ox * dy - oy * dx) / den
        zz = z + s * t
        return t if (t > 1e-9 and 0 <= u <= 1 and z0 < zz <= z1) else None

    cands = []
    for w in sj["walls"]:
        cands.append((vertical(w["a"], w["b"], 0.0, w["height"]), WALL))
    for o in sj["openings"]:
        cands.append((vertical(o["a"], o["b"], o["height"], sj["ceiling_height"]), 4))
    for b in sj["boxes"]:
        cls = SEMANTIC_CLASSES.index(b["label"]) if b["label"] in SEMANTIC_CLASSES else 5
        (x0, y0), (x1, y1) = b["min"], b["max"]
        c = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        for k in range(4):
            cands.append((vertical(c[k], c[(k + 1) % 4], 0.0, b["height"]), cls))
        if s < 0 and b["height"] < z:
            t = (b["height"] - z) / s
            px, py = x + t * dx, y + t * dy
            if x0 <= px <= x1 and y0 <= py <= y1:
                cands.append((t, cls))
    if s < 0:
        cands.append((-z / s, FLOOR))
    elif s > 0:
        cands.append(((sj["ceiling_height"] - z) / s, CEILING))
    for t, cls in cands:
        if t is not None and t < best[0]:
            best = (t, cls)
    return best


@pytest.mark.parametrize("kind,seed", [("apartment", 2), ("office", 5)])
def test_centre_column_matches_an_independent_ray_cast(kind, seed):
    sc = scenes.generate(kind, seed)
    sj = json.loads(sc.to_json())
    pos = sc.graph()["positions"]
    w = h = 64
    cam = vision.Renderer(sc, w, h, 90.0, 1.5)
    bad = total = 0
    for k in range(0, len(pos), max(1, len(pos) // 12)):
        x, y = pos[k]
        heading = 0.37 * k
        out = cam.render(x, y, heading)
        for j in range(h):
            a, s = pixel_ray(w // 2, j, w, h)
            t, cls = cast(sj, x, y, 1.5, heading, a, s)
            total += 1
            if abs(out["depth"][j, w // 2] - t) > 1e-4 * max(1.0, t):
                bad += 1
            elif out["semantic"][j, w // 2] != cls:
                bad += 1
    assert total > 500 and bad <= total // 1000, f"{bad} of {total} pixels differ"


def test_frames_are_deterministic_across_calls_and_threads():
    sc = scenes.generate("apartment", 3)
    pos = sc.graph()["positions"]
    xs = np.repeat(pos[:, 0], 4).copy()
    ys = np.repeat(pos[:, 1], 4).copy()
    hs = np.tile(np.arange(4) * (np.pi / 2), len(pos))
    cam = vision.Renderer(sc, 32, 24, 90.0, 1.5)
    one = cam.render_many(xs, ys, hs, num_threads=1)
    two = cam.render_many(xs, ys, hs, num_threads=2)
    for key in ("rgb", "depth", "semantic", "material"):
        assert np.array_equal(one[key], two[key]), key
    single = cam.render(xs[5], ys[5], hs[5])
    assert np.array_equal(single["rgb"], one["rgb"][5])
    again = cam.render(xs[5], ys[5], hs[5])
    assert np.array_equal(single["rgb"], again["rgb"])
    assert not np.array_equal(one["rgb"][4], one["rgb"][5])


def test_render_many_into_preallocated_buffers():
    sc = scenes.generate("apartment", 3)
    pos = sc.graph()["positions"][:10]
    xs, ys = pos[:, 0].copy(), pos[:, 1].copy()
    hs = np.linspace(0, 6, 10)
    cam = vision.Renderer(sc, 16, 12, 90.0, 1.5)
    want = cam.render_many(xs, ys, hs)
    out = {k: np.zeros_like(v) for k, v in want.items()}
    got = cam.render_many(xs, ys, hs, num_threads=2, out=out)
    assert got is out
    for k in want:
        assert np.array_equal(out[k], want[k]), k
    bad = {**out, "depth": np.zeros((10, 12, 15), np.float32)}
    with pytest.raises(VisionError, match="depth"):
        cam.render_many(xs, ys, hs, out=bad)
    with pytest.raises(VisionError, match="rgb"):
        cam.render_many(xs, ys, hs, out={**out, "rgb": out["rgb"].astype(np.float32)})
    with pytest.raises(VisionError, match="one length"):
        cam.render_many(xs, ys[:5], hs)


def test_surfaces_are_distinguishable_in_rgb():
    sc = scenes.generate("apartment", 1)
    pos = sc.graph()["positions"]
    out = vision.render(sc, (*pos[len(pos) // 2], 1.5), 0.4, width=128, height=128)
    rgb, sem = out["rgb"].astype(float), out["semantic"]
    means = {c: rgb[sem == c].mean(axis=0) for c in (WALL, FLOOR, CEILING) if (sem == c).any()}
    assert len(means) == 3
    assert np.abs(means[FLOOR] - means[WALL]).sum() > 20
    # A texture: wall pixels are not one flat colour.
    assert rgb[sem == WALL].std(axis=0).max() > 3


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"width": 0}, "width"),
        ({"height": 0}, "height"),
        ({"hfov_deg": 0.0}, "hfov_deg"),
        ({"hfov_deg": 180.0}, "hfov_deg"),
        ({"hfov_deg": 270.0}, "hfov_deg"),
    ],
)
def test_bad_camera_parameters_raise(kwargs, field):
    sc = scenes.shoebox(4.0, 4.0, 2.5)
    with pytest.raises(VisionError, match=field) as e:
        vision.render(sc, (2.0, 2.0, 1.5), 0.0, **kwargs)
    assert "expected" in str(e.value)


@pytest.mark.parametrize("z", [2.5, 3.0, 0.0, -0.5])
def test_camera_outside_floor_to_ceiling_raises(z):
    sc = scenes.shoebox(4.0, 4.0, 2.5)
    with pytest.raises(VisionError, match="camera_height"):
        vision.render(sc, (2.0, 2.0, z), 0.0)
    cam = vision.Renderer(sc, 8, 8, 90.0, 1.5)
    with pytest.raises(ValueError, match="camera_height"):
        cam.render(2.0, 2.0, 0.0, z)


def test_shortest_path_frames():
    sc = scenes.generate("apartment", 0)
    g = sc.graph()
    goal = int(np.argmax(sc.geodesic_from(0)))
    path = vision.shortest_path(sc, 0, goal)
    assert path[0] == 0 and path[-1] == goal
    steps = np.linalg.norm(np.diff(g["positions"][path], axis=0), axis=1)
    assert np.allclose(steps, g["grid_size"])
    assert (len(path) - 1) * g["grid_size"] == pytest.approx(sc.geodesic_from(goal)[0])
    fr = vision.frames_along_path(sc, 0, goal, width=32, height=32)
    assert fr["rgb"].shape == (len(path), 32, 32, 3)
    # Each frame faces the next node: that node's direction is straight ahead.
    p = fr["poses"]
    d = g["positions"][path[1]] - g["positions"][path[0]]
    assert np.allclose([-math.sin(p[0, 2]), math.cos(p[0, 2])], d / np.linalg.norm(d))


def _cli(argv):
    from savn.commands import vision as cmd

    p = argparse.ArgumentParser()
    top = p.add_subparsers(dest="c")
    groups = {"top": top}
    for g in ("viz", "bench", "data", "episodes"):
        groups[g] = top.add_parser(g).add_subparsers(dest=f"{g}_c")
    cmd.register(groups)
    args = p.parse_args(argv)
    return args.func(args)


def test_viz_view_and_bench_vision_commands(tmp_path):
    from matplotlib.image import imread

    out = tmp_path / "view.png"
    frames = tmp_path / "frames"
    argv = ["viz", "view", "--seed", "2", "--width", "32", "--height", "24", "--max-frames", "4"]
    assert _cli([*argv, "--out", str(out), "--frames-dir", str(frames)]) == 0
    strip = imread(out)
    assert strip.shape[:2] == (2 * 24 + 2, 4 * (32 + 2))
    saved = np.load(frames / "frames.npz")
    assert saved["rgb"].shape[1:] == (24, 32, 3) and len(list(frames.glob("frame_*.png"))) > 1
    js = tmp_path / "bench.json"
    argv = ["bench", "vision", "--sizes", "16", "--threads", "1", "2", "--seconds", "0.05"]
    assert _cli([*argv, "--reference-frames", "3", "--json", str(js)]) == 0
    rep = json.loads(js.read_text())
    assert [r["threads"] for r in rep["results"]] == [1, 2]
    for r in rep["results"]:  # frames rendered over at least the 0.05 s asked for
        assert r["frames"] > 0 and r["seconds"] >= 0.05
        assert r["fps"] == pytest.approx(r["frames"] / r["seconds"], rel=0.02, abs=0.1)
    assert all(r["depth_agreement_vs_numpy"] > 0.999 for r in rep["results"])
