"""Audio commands: `savn viz field` (audio-field heatmap), `savn listen` (binaural WAV along a
path), `savn bench audio` (per-step audio and RIR benchmarks, `savn.bench.audio`) and
`savn acoustics bake` (precomputed traces, `savn.bake`)."""

from __future__ import annotations

import time
from pathlib import Path

from savn.commands import add_config_args, add_scene_args, config_from_args, positive_int


def register(groups) -> None:
    p = groups["viz"].add_parser(
        "field",
        help="audio-field heatmap of a scene for one source (energy at every node)",
        description="Writes a PNG of the energy (dB) reaching every navigation node from one "
        "source, with the walls and doors of the plan.",
    )
    add_scene_args(p)
    p.add_argument(
        "--source-node",
        type=int,
        default=None,
        help="source node (default: a node near the plan's centre)",
    )
    p.add_argument("--source-height", type=float, default=1.5, help="source height in metres")
    p.add_argument("--rays", type=int, default=2000, help="rays traced for the tail")
    p.add_argument("--out", default="runs/viz/field.png", help="output PNG")
    p.set_defaults(func=cmd_field)

    p = groups["top"].add_parser(
        "listen",
        help="write the binaural WAV of what the agent hears along a path",
        description="Places two synthetic sources in a scene, walks the agent along the "
        "shortest path to the first one, and writes 1 s of binaural audio per step (16 kHz "
        "stereo WAV). Prints the interaural lag and level per step.",
    )
    add_scene_args(p)
    p.add_argument("--steps", type=positive_int, default=8, help="steps to render (1 s each)")
    p.add_argument("--out", default="runs/listen/path.wav", help="output WAV")
    p.set_defaults(func=cmd_listen)

    p = groups["bench"].add_parser(
        "audio",
        help="per-step audio and RIR benchmarks vs numpy/scipy and pyroomacoustics",
        description="(a) savn per-step audio (2 and 3 sources, cached RIRs, 1 and 2 threads), "
        "(b) a numpy/scipy reference of the same work, (c) a full-tail shoebox RIR against "
        "pyroomacoustics' hybrid ISM(3) + ray tracing. Prints a table, writes JSON.",
    )
    p.add_argument("--poses", type=positive_int, default=32, help="distinct poses per batch")
    p.add_argument("--iters", type=positive_int, default=20, help="timed batches per configuration")
    p.add_argument("--ref-steps", type=int, default=20, help="steps timed for the numpy reference")
    p.add_argument("--no-pra", action="store_true", help="skip the pyroomacoustics comparison")
    p.add_argument("--out", default="runs/bench/audio.json", help="JSON results")
    p.set_defaults(func=cmd_bench)

    p = groups["acoustics"].add_parser(
        "bake",
        help="precompute the ray-traced tail of a source on every node of a scene set",
        description="Traces every navigation node of the config's scenes as a source (at "
        "env.episode.source_height) and writes, per scene, the late-energy histograms the "
        "engine would compute, atomically, under a folder keyed by a hash of everything they "
        "depend on. Envs of the same settings then read them memory-mapped instead of tracing "
        "(env.audio.bake_dir, default auto: $SAVN_BAKE_DIR or ~/.cache/savn/bake). Scenes "
        "already baked are skipped.",
    )
    add_config_args(p)
    p.add_argument(
        "--splits",
        nargs="+",
        default=["train"],
        choices=["train", "val", "test"],
        help="scene splits to bake (default: train)",
    )
    p.add_argument("--dir", default=None, help="bake folder (default: env.audio.bake_dir)")
    p.add_argument("--json", default=None, help="write the per-scene report here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--prune",
        action="store_true",
        help="then delete this folder's other bakes of the same scenes (left by older savn "
        "versions or other audio settings; a bake is never found by other code or settings)",
    )
    p.set_defaults(func=cmd_bake)


def cmd_field(args) -> int:
    from savn import acoustics, scene
    from savn.viz.field import save_field_png

    sc = scene.generate(args.kind, seed=args.seed)
    pos = sc.graph()["positions"]
    if args.source_node is None:
        (x0, y0), (x1, y1) = sc.bounds()
        node = sc.nearest_node((x0 + x1) / 2, (y0 + y1) / 2)
    else:
        node = args.source_node
        if not 0 <= node < len(pos):
            raise ValueError(f"--source-node: expected a node id in [0, {len(pos)}), got {node}")
    src = (pos[node, 0], pos[node, 1], args.source_height)
    t0 = time.perf_counter()
    e = acoustics.field(sc, src, acoustics.AudioSettings(rays=args.rays))
    dt = time.perf_counter() - t0
    title = f"{sc.id}: energy from node {node} (dB re max), {len(pos)} nodes, {dt:.2f} s"
    out = save_field_png(sc, e, src, args.out, title)
    print(f"wrote {out} (source node {node}, field in {dt:.2f} s)")
    return 0


def cmd_listen(args) -> int:
    import numpy as np
    import soundfile

    from savn import acoustics, scene

    sc = scene.generate(args.kind, seed=args.seed)
    audio, rows = acoustics.listen_along_path(sc, args.steps)
    peak = np.abs(audio).max()
    audio = audio / peak * 0.9 if peak > 0 else audio
    p = Path(args.out)
    p.parent.mkdir(parents=True, exist_ok=True)
    fs = acoustics.SAMPLE_RATE
    soundfile.write(p, audio, fs)
    print(f"wrote {p}: {len(rows)} steps, {audio.shape[0] / fs:.1f} s stereo at {fs} Hz")
    print(" step  node  heading  target-az  target ITD ms  line-of-sight ITD ms  mix L-R dB")
    for i, r in enumerate(rows):
        print(
            f"{i:5d} {r.node:5d} {np.degrees(r.heading_rad):8.0f} "
            f"{np.degrees(r.target_azimuth_rad):10.0f} {r.target_itd * 1e3:14.3f} "
            f"{r.line_of_sight_itd * 1e3:21.3f} {r.level_difference_db:11.2f}"
        )
    return 0


def cmd_bench(args) -> int:
    from savn.bench import audio

    audio.run(args)
    return 0


def cmd_bake(args) -> int:
    import dataclasses

    from savn import bake
    from savn.fileio import write_json

    cfg = config_from_args(args)
    t0 = time.perf_counter()
    done = bake.bake(cfg, splits=args.splits, out=args.dir, progress=not args.no_progress)
    wall = time.perf_counter() - t0
    new = [d for d in done if not d.existed]
    size = sum(d.bytes for d in done)
    for d in done:
        state = "already baked" if d.existed else f"baked in {d.seconds:.1f} s"
        print(f"{d.scene}: {d.sources} sources, {d.bytes / 2**20:.1f} MiB, {state}")
    print(
        f"{len(done)} scenes ({len(new)} baked now) in {wall:.1f} s, "
        f"{size / 2**30:.2f} GiB under {Path(done[0].path).parent if done else args.dir}"
    )
    if args.prune:
        old = bake.stale(done)
        freed = 0
        for f in old:
            freed += f.stat().st_size
            f.unlink()
        print(f"pruned {len(old)} stale bakes of these scenes, {freed / 2**30:.2f} GiB")
    if args.json:
        scenes = [dataclasses.asdict(d) for d in done]
        write_json(args.json, {"splits": args.splits, "seconds": wall, "scenes": scenes})
    return 0
