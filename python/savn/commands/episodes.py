"""`savn episodes generate|show`, `savn viz scene`, `savn bench nav`."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from savn.commands import (
    add_bench_parser,
    add_config_args,
    config_from_args,
    nonneg_int,
    positive_int,
)


def register(groups) -> None:
    ep = groups["episodes"]
    p = ep.add_parser(
        "generate",
        help="sample an episode dataset (gzip JSON)",
        description="Sample multi-source episodes on the scenes of a split and write them as "
        "gzip JSON. Every source-source and start-source distance is at least "
        "env.episode.min_spacing (1.5 m); the target is reachable.",
    )
    add_config_args(p)
    p.add_argument("--split", choices=["train", "val", "test"], default="train")
    p.add_argument(
        "--num", type=positive_int, default=None, help="number of episodes (default: episodes.num)"
    )
    p.add_argument(
        "--sources", type=positive_int, default=None, help="sources per episode (2 or 3 ...)"
    )
    p.add_argument("--seed", type=int, default=None, help="sampling seed (default: episodes.seed)")
    p.add_argument("--out", "-o", default=None, help="output file (.json.gz)")
    p.set_defaults(func=cmd_generate)

    p = ep.add_parser(
        "show",
        help="summarise a dataset and print one episode",
        description="Summarise a dataset and print one episode with its index (position in "
        "the dataset) and its id (scene << 32 | index for a generated dataset); the viz "
        "commands' --episode takes either.",
    )
    p.add_argument("path", help="dataset file (.json.gz)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--index", type=nonneg_int, default=None, help="episode index (default 0)")
    g.add_argument("--episode", type=nonneg_int, default=None, help="episode id or index")
    p.set_defaults(func=cmd_show)

    p = groups["viz"].add_parser(
        "scene",
        help="top-down PNG of a scene (and an episode)",
        description="Draw walls, doors, furniture, graph nodes and one episode: start, sources "
        "coloured by class, the target (star) and the shortest path.",
    )
    add_config_args(p)
    p.add_argument("--split", choices=["train", "val", "test"], default="train")
    p.add_argument(
        "--scene",
        type=nonneg_int,
        default=None,
        help="scene index within the split (default: the --episode's scene, else 0)",
    )
    p.add_argument("--dataset", default=None, help="draw an episode of this dataset")
    p.add_argument(
        "--episode",
        type=nonneg_int,
        default=None,
        help="episode id or index in --dataset (it must be on --scene when both are given); "
        "without a dataset, the seed of the episode sampled on --scene",
    )
    p.add_argument("--out", "-o", default=None, help="PNG path")
    p.set_defaults(func=cmd_viz_scene)

    p = add_bench_parser(
        groups,
        "nav",
        help="batch env steps/s (pose sensor only), 1 and 2 threads",
        description="Step a batch of envs with random actions and report steps/s per thread count.",
        steps=2000,
        steps_help="batch steps per measurement",
        out="runs/bench/nav.json",
    )
    p.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    p.add_argument(
        "--sensors",
        default="pose",
        help="comma-separated sensors to render each step (e.g. rgb,depth,audio: the full "
        "observation; default pose, the navigation cost alone)",
    )
    p.set_defaults(func=cmd_bench_nav)

    p = add_bench_parser(
        groups,
        "env",
        help="env steps/s with the full observation: random policy, ~150-step episodes, warm",
        description="Step a batch of envs with rgb, depth and audio in the three regimes of a "
        "training run (uniformly random actions incl. Stop; Stop about every 150 steps; warm "
        "cache, no resets) and time the numpy/scipy reference of one step's audio beside them.",
        steps=300,
        steps_help="batch steps per regime",
        out="runs/bench/env.json",
    )
    p.add_argument("--threads", type=positive_int, default=2, help="env threads")
    p.add_argument("--sources", type=positive_int, default=3, help="sources per episode")
    p.add_argument(
        "--sensors", default="rgb,depth,audio", help="comma-separated sensors (default: all)"
    )
    p.add_argument(
        "--ref-steps", type=positive_int, default=100, help="poses of the numpy reference"
    )
    p.set_defaults(func=cmd_bench_env)


def _default_out(cfg, split, num, sources) -> Path:
    if cfg.episodes.out:
        return Path(cfg.episodes.out)
    return Path(cfg.run_dir) / "episodes" / f"{split}-{num}x{sources}.json.gz"


def cmd_generate(args) -> int:
    from savn import episodes
    from savn.config import env_value

    extra = []
    if args.sources is not None:
        extra.append(f"env.episode.num_sources={args.sources}")
    cfg = config_from_args(args, extra)
    num = args.num if args.num is not None else cfg.episodes.num
    seed = args.seed if args.seed is not None else cfg.episodes.seed
    sources = env_value(cfg, "episode.num_sources")
    out = Path(args.out) if args.out else _default_out(cfg, args.split, num, sources)
    t0 = time.perf_counter()
    counts = episodes.generate(cfg, args.split, num, seed, out)
    dt = time.perf_counter() - t0
    ds = episodes.load(out)
    print(
        f"wrote {num} episodes ({sources} sources, split {args.split}, sounds "
        f"{ds['sound_bank']}/{ds['sound_split']}) to {out} in {dt:.2f} s"
    )
    for sid, c in sorted(counts.items()):
        print(f"  {sid}: {c}")
    from savn.sounds import CLASSES

    _print_episode(0, ds["episodes"][0], CLASSES)
    return 0


def _print_episode(index: int, ep: dict, classes) -> None:
    from savn.episodes import label

    print(
        f"{label(index, ep)} in {ep['scene_id']}: start node {ep['start']['node']} "
        f"heading {ep['start']['heading']}, geodesic {ep['geodesic_distance']:.1f} m, "
        f"optimal {ep['optimal_actions']} actions"
    )
    for i, s in enumerate(ep["sources"]):
        mark = "target" if i == ep["target"] else "      "
        name = classes[s["class_id"]] if classes else s["class_id"]
        x, y, z = s["position"]
        print(
            f"  {mark} {name:<16} node {s['node']:>4} at ({x:.2f}, {y:.2f}, {z:.2f}) "
            f"clip {s['clip_id']}"
        )


def cmd_show(args) -> int:
    from savn import episodes

    ds = episodes.load(args.path)
    eps = ds["episodes"]
    if args.episode is not None:
        index = episodes.find(eps, args.episode, "--episode", args.path)[0]
    else:
        index = 0 if args.index is None else args.index
        if not 0 <= index < len(eps):
            raise ValueError(f"--index: expected 0..{len(eps) - 1}, got {index}")
    geo = np.array([e["geodesic_distance"] for e in eps])
    print(
        f"{args.path}: {len(eps)} episodes, split {ds['split']}, {ds['num_sources']} sources, "
        f"min spacing {ds['min_spacing']} m, sounds {ds['sound_bank']}/{ds['sound_split']}"
    )
    print(f"  geodesic distance: mean {geo.mean():.2f} m, min {geo.min():.2f}, max {geo.max():.2f}")
    print(f"  scenes: {len({e['scene_id'] for e in eps})}")
    from savn.sounds import CLASSES

    _print_episode(index, eps[index], CLASSES)
    return 0


def cmd_viz_scene(args) -> int:
    from savn import episodes
    from savn.envs import sound_inputs
    from savn.viz.scene import save_scene_png

    cfg = config_from_args(args)
    scenes = episodes.scene_set(cfg, args.split)
    if args.scene is not None and not 0 <= args.scene < len(scenes):
        raise ValueError(f"--scene: expected 0..{len(scenes) - 1} for split {args.split}")
    scene = scenes[args.scene or 0]
    episode = None
    if args.dataset:
        eps = episodes.load(args.dataset)["episodes"]
        if args.episode is not None:
            index, episode = episodes.find(eps, args.episode, "--episode", args.dataset)
            at = [k for k, s in enumerate(scenes) if s.id == episode["scene_id"]]
            if not at:
                raise ValueError(
                    f"--episode {args.episode}: {episodes.label(index, episode)} is on scene "
                    f"{episode['scene_id']}, which is not in split {args.split} (--split)"
                )
            if args.scene is not None and at[0] != args.scene:
                raise ValueError(
                    f"--scene {args.scene} ({scene.id}) and --episode {args.episode} disagree: "
                    f"{episodes.label(index, episode)} is on scene {at[0]} "
                    f"({episode['scene_id']}); give one of them"
                )
            scene = scenes[at[0]]
        else:
            episode = next((e for e in eps if e["scene_id"] == scene.id), None)
    else:
        seed = args.episode if args.episode is not None else cfg.episodes.seed
        episode = episodes.sample(cfg, args.split, 1, seed, scene=args.scene or 0)[0]
    out = Path(args.out) if args.out else Path(cfg.run_dir) / "viz" / f"{scene.id}.png"
    bank = sound_inputs(cfg, args.split)[0]
    save_scene_png(scene, out, episode, bank.classes)
    print(f"wrote {out}")
    return 0


def cmd_bench_env(args) -> int:
    from savn.bench import env
    from savn.config import load_config

    cfg = load_config(config_from_args(args), [f"env.episode.num_sources={args.sources}"])
    sensors = [x.strip() for x in args.sensors.split(",") if x.strip()]
    env.run(cfg, args.envs, args.steps, args.threads, sensors, args.ref_steps, args.out)
    return 0


def cmd_bench_nav(args) -> int:
    from savn.bench import nav

    threads = [int(t) for t in args.threads.split(",") if t.strip()]
    sensors = [x.strip() for x in args.sensors.split(",") if x.strip()]
    nav.run(config_from_args(args), args.envs, args.steps, threads, sensors, args.out)
    return 0
