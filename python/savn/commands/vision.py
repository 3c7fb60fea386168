"""`savn viz view` (RGB + depth frames along a shortest path) and `savn bench vision`."""

from __future__ import annotations

from pathlib import Path

from savn.commands import add_scene_args, positive_int


def register(groups) -> None:
    p = groups["viz"].add_parser(
        "view",
        help="RGB + depth frames along a shortest path, as a PNG strip (and a frame sequence)",
        description="Renders the egocentric RGB-D frames seen walking the shortest path between "
        "two nodes of a generated scene; writes a strip (RGB above, depth below) as PNG.",
    )
    add_scene_args(p)
    p.add_argument("--start", type=int, default=None, help="start node (default 0)")
    p.add_argument("--goal", type=int, default=None, help="goal node (default: the farthest)")
    p.add_argument("--width", type=positive_int, default=128)
    p.add_argument("--height", type=positive_int, default=128)
    p.add_argument("--hfov", type=float, default=90.0, help="horizontal field of view, degrees")
    p.add_argument("--max-depth", type=float, default=10.0, help="depth colour range, metres")
    p.add_argument(
        "--max-frames", type=positive_int, default=10, help="frames in the strip (evenly spaced)"
    )
    p.add_argument("--out", type=Path, default=Path("view.png"), help="PNG strip to write")
    p.add_argument(
        "--frames-dir",
        type=Path,
        default=None,
        help="also write every frame (frame_###.png) and frames.npz (rgb, depth, poses) here",
    )
    p.set_defaults(func=cmd_view)

    b = groups["bench"].add_parser(
        "vision",
        help="RGB-D frames per second of the renderer (64x64 and 128x128, 1 and 2 threads)",
        description="Renders every (node, heading) pose of a generated scene repeatedly and "
        "reports frames/s; a vectorised numpy ray caster of the same scene is the reference.",
    )
    add_scene_args(b, seed=1)
    b.add_argument("--sizes", type=int, nargs="+", default=[64, 128], help="square resolutions")
    b.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    b.add_argument("--seconds", type=float, default=2.0, help="minimum timing per case")
    b.add_argument("--reference-frames", type=int, default=20, help="frames for numpy reference")
    b.add_argument("--json", type=Path, default=None, help="write the results here as JSON")
    b.set_defaults(func=cmd_bench)


def cmd_view(args) -> int:
    from savn import scene as scenes
    from savn import vision
    from savn.viz.view import save_frames, save_view_strip

    sc = scenes.generate(args.kind, args.seed)
    start = 0 if args.start is None else args.start
    goal = vision.farthest_node(sc, start) if args.goal is None else args.goal
    frames = vision.frames_along_path(
        sc, start, goal, args.width, args.height, args.hfov, camera_height=1.5
    )
    save_view_strip(frames, args.out, args.max_frames, args.max_depth)
    n = len(frames["rgb"])
    print(f"{sc.id}: path {start} -> {goal}, {n} frames; strip written to {args.out}")
    if args.frames_dir is not None:
        save_frames(frames, args.frames_dir, args.max_depth)
        print(f"{n} frames and frames.npz written to {args.frames_dir}")
    return 0


def cmd_bench(args) -> int:
    from savn.bench import vision

    vision.run(
        args.kind,
        args.seed,
        args.sizes,
        args.threads,
        args.seconds,
        args.reference_frames,
        args.json,
    )
    return 0
