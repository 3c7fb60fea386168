"""`savn bench vision`: RGB-D frames per second of the renderer, against a vectorised numpy
ray caster of the same scene (the reference, depth only)."""

from __future__ import annotations

import json
import platform
import time

import numpy as np

from savn import scene as scenes
from savn import vision


def numpy_depth(scene_json: dict, x, y, z, heading, width, height, hfov_deg) -> np.ndarray:
    """Reference: planar depth [H, W] by brute force in numpy (every pixel's 3-D ray against
    every wall, lintel, box face and box top, the floor and the ceiling)."""
    f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
    a = (np.arange(width) + 0.5 - width / 2) / f
    s = (height / 2 - (np.arange(height) + 0.5)) / f
    fwd = np.array([-np.sin(heading), np.cos(heading)])
    right = np.array([np.cos(heading), np.sin(heading)])
    d2 = fwd[None, :] + a[:, None] * right[None, :]  # [W, 2]
    ceil = scene_json["ceiling_height"]
    segs = [(w["a"], w["b"], 0.0, w["height"]) for w in scene_json["walls"]]
    segs += [(o["a"], o["b"], o["height"], ceil) for o in scene_json["openings"]]
    tops = []
    for b in scene_json["boxes"]:
        (x0, y0), (x1, y1) = b["min"], b["max"]
        c = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        segs += [(c[k], c[(k + 1) % 4], 0.0, b["height"]) for k in range(4)]
        tops.append((x0, y0, x1, y1, b["height"]))
    sa = np.array([sg[0] for sg in segs], float)  # [S, 2]
    sb = np.array([sg[1] for sg in segs], float)
    z0 = np.array([sg[2] for sg in segs])
    z1 = np.array([sg[3] for sg in segs])
    e = sb - sa
    ao = sa - np.array([x, y])
    den = d2[:, None, 0] * e[None, :, 1] - d2[:, None, 1] * e[None, :, 0]  # [W, S]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ao[None, :, 0] * e[None, :, 1] - ao[None, :, 1] * e[None, :, 0]) / den
        u = (ao[None, :, 0] * d2[:, None, 1] - ao[None, :, 1] * d2[:, None, 0]) / den
    ok = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
    zz = z + s[:, None, None] * t[None]  # [H, W, S]
    hit = ok[None] & (zz > z0) & (zz <= z1)
    depth = np.where(hit, t[None], np.inf).min(axis=2)
    with np.errstate(divide="ignore"):
        plane = np.where(s < 0, -z / s, np.where(s > 0, (ceil - z) / s, np.inf))
    depth = np.minimum(depth, plane[:, None])
    for x0, y0, x1, y1, h in tops:
        if h >= z:
            continue
        with np.errstate(divide="ignore"):
            th = np.where(s < 0, (h - z) / s, np.inf)[:, None]  # [H, 1]
        px = x + th * d2[None, :, 0]
        py = y + th * d2[None, :, 1]
        inside = (px >= x0) & (px <= x1) & (py >= y0) & (py <= y1)
        depth = np.where(inside & (th < depth), th, depth)
    return depth.astype(np.float32)


def _time(fn, seconds: float) -> tuple[int, float]:
    fn()  # warm-up
    n, t0 = 0, time.perf_counter()
    while True:
        n += fn()
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n, dt


def run(
    kind: str, seed: int, sizes, threads, seconds: float, reference_frames: int, json_out=None
) -> dict:
    """Renders every (node, heading) pose of a generated scene repeatedly per (size, thread
    count); prints a table, writes JSON to `json_out` if given, returns the report."""
    sc = scenes.generate(kind, seed)
    pos = sc.graph()["positions"]
    n_nodes = len(pos)
    xs = np.repeat(pos[:, 0], 4).copy()
    ys = np.repeat(pos[:, 1], 4).copy()
    hs = np.tile(np.arange(4) * (np.pi / 2), n_nodes)
    sj = json.loads(sc.to_json())
    results = []
    for size in sizes:
        cam = vision.Renderer(sc, size, size, 90.0, 1.5)
        # numpy reference (depth only, a subset of poses), and agreement with the renderer.
        k = min(reference_frames, len(xs))
        t0 = time.perf_counter()
        ref = [numpy_depth(sj, xs[i], ys[i], 1.5, hs[i], size, size, 90.0) for i in range(k)]
        ref_fps = k / (time.perf_counter() - t0)
        got = cam.render_many(xs[:k], ys[:k], hs[:k], num_threads=1)["depth"]
        agree = float(np.mean(np.abs(got - np.stack(ref)) <= 1e-3 * np.maximum(1, got)))
        # Output buffers allocated once and reused, as the batch env does.
        buf = cam.render_many(xs, ys, hs, num_threads=1)
        for n_threads in threads:

            def step(cam=cam, n_threads=n_threads, buf=buf) -> int:
                cam.render_many(xs, ys, hs, num_threads=n_threads, out=buf)
                return len(xs)

            frames, dt = _time(step, seconds)
            fps = frames / dt
            results.append(
                {
                    "size": size,
                    "threads": n_threads,
                    "frames": frames,
                    "seconds": round(dt, 3),
                    "fps": round(fps, 1),
                    "fps_per_thread": round(fps / n_threads, 1),
                    "numpy_reference_fps": round(ref_fps, 2),
                    "speedup_vs_numpy": round(fps / ref_fps, 1),
                    "depth_agreement_vs_numpy": round(agree, 5),
                }
            )
    base = {r["size"]: r["fps"] for r in results if r["threads"] == results[0]["threads"]}
    for r in results:
        r["ratio_vs_first_threads"] = round(r["fps"] / base[r["size"]], 2)
    report = {
        "benchmark": "vision",
        "scene": sc.id,
        "poses": int(len(xs)),
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "date": time.strftime("%Y-%m-%d"),
        "results": results,
    }
    print(f"savn bench vision: {sc.id}, {len(xs)} poses (every node x 4 headings), RGB-D frames")
    hdr = f"{'size':>9} {'threads':>7} {'frames/s':>10} {'per thread':>10} "
    hdr += f"{'numpy fps':>9} {'x numpy':>8} {'agree':>7}"
    print(hdr)
    for r in results:
        print(
            f"{r['size']:>4}x{r['size']:<4} {r['threads']:>7} {r['fps']:>10.0f} "
            f"{r['fps_per_thread']:>10.0f} {r['numpy_reference_fps']:>9.1f} "
            f"{r['speedup_vs_numpy']:>8.0f} {r['depth_agreement_vs_numpy']:>7.4f}"
        )
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(report, indent=2))
        print(f"written to {json_out}")
    return report
