"""Audio commands: `savn viz field` (audio-field heatmap), `savn listen` (binaural WAV along a
path) and `savn bench audio` (per-step audio and RIR benchmarks against numpy/scipy and
pyroomacoustics, which are benchmark-only dependencies)."""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from savn.commands import add_scene_args

FS = 16000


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
    p.add_argument("--rays", type=int, default=4000, help="rays traced for the tail")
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
    p.add_argument("--steps", type=int, default=8, help="steps to render (1 s each)")
    p.add_argument("--out", default="runs/listen/path.wav", help="output WAV")
    p.set_defaults(func=cmd_listen)

    p = groups["bench"].add_parser(
        "audio",
        help="per-step audio and RIR benchmarks vs numpy/scipy and pyroomacoustics",
        description="(a) savn per-step audio (2 and 3 sources, cached RIRs, 1 and 2 threads), "
        "(b) a numpy/scipy reference of the same work, (c) a full-tail shoebox RIR against "
        "pyroomacoustics' hybrid ISM(3) + ray tracing. Prints a table, writes JSON.",
    )
    p.add_argument("--poses", type=int, default=32, help="distinct poses per batch")
    p.add_argument("--iters", type=int, default=20, help="timed batches per configuration")
    p.add_argument("--ref-steps", type=int, default=20, help="steps timed for the numpy reference")
    p.add_argument("--no-pra", action="store_true", help="skip the pyroomacoustics comparison")
    p.add_argument("--out", default="runs/bench/audio.json", help="JSON results")
    p.set_defaults(func=cmd_bench)


def _make_scene(args):
    from savn import scene

    return scene.generate(args.kind, seed=args.seed)


def _plan(ax, sc) -> None:
    doc = json.loads(sc.to_json())
    for w in doc["walls"]:
        ax.plot([w["a"][0], w["b"][0]], [w["a"][1], w["b"][1]], color="k", lw=1.5)
    for o in doc["openings"]:
        ax.plot([o["a"][0], o["b"][0]], [o["a"][1], o["b"][1]], color="tab:green", lw=3, alpha=0.6)
    for b in doc["boxes"]:
        (x0, y0), (x1, y1) = b["min"], b["max"]
        ax.fill([x0, x1, x1, x0], [y0, y0, y1, y1], color="0.6", alpha=0.5, lw=0)


def cmd_field(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from savn import acoustics

    sc = _make_scene(args)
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
    db = 10 * np.log10(np.maximum(e, 1e-12) / e.max())
    fig, ax = plt.subplots(figsize=(8, 7))
    g = sc.graph()["grid_size"]
    sca = ax.scatter(
        pos[:, 0],
        pos[:, 1],
        c=db,
        s=(g * 36) ** 2 / 4,
        marker="s",
        cmap="inferno",
        vmin=max(db.min(), -50),
        vmax=0,
    )
    _plan(ax, sc)
    ax.plot(*src[:2], marker="*", color="cyan", ms=18, mec="k")
    ax.set_aspect("equal")
    ax.set_title(f"{sc.id}: energy from node {node} (dB re max), {len(pos)} nodes, {dt:.2f} s")
    fig.colorbar(sca, ax=ax, label="dB")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    print(f"wrote {out} (source node {node}, field in {dt:.2f} s)")
    return 0


def synthetic_clips() -> np.ndarray:
    """Two 1 s test sounds: a warbling harmonic tone and bursts of bright noise."""
    t = np.arange(FS) / FS
    f = 440 * (1 + 0.05 * np.sin(2 * np.pi * 5 * t))
    tone = sum(np.sin(2 * np.pi * k * np.cumsum(f) / FS) / k for k in range(1, 6))
    tone *= 0.5 * (1 + np.sin(2 * np.pi * 2 * t))
    rng = np.random.default_rng(0)
    noise = rng.standard_normal(FS) * (np.sin(2 * np.pi * 3 * t) > 0.3)
    noise = np.diff(noise, prepend=0.0)
    clips = np.stack([tone / np.abs(tone).max(), noise / np.abs(noise).max()]) * 0.5
    return clips.astype(np.float32)


def _lag_ms(left, right) -> float:
    """Lag of the right ear behind the left (ms) by GCC-PHAT cross-correlation, which weights
    all frequencies equally and so locks onto the first (direct or diffracted) arrival rather
    than onto the reverberation."""
    n = len(left)
    x = np.fft.rfft(right, 2 * n) * np.conj(np.fft.rfft(left, 2 * n))
    xc = np.fft.irfft(x / np.maximum(np.abs(x), 1e-12))
    xc = np.concatenate([xc[-n:], xc[:n]])
    lim = 12  # a head of 8.75 cm gives |ITD| <= 0.66 ms (10.5 samples)
    k = int(np.argmax(xc[n - lim : n + lim])) + n - lim
    return (k - n) / FS * 1000.0


def cmd_listen(args) -> int:
    import soundfile
    from tqdm import tqdm

    from savn import acoustics

    sc = _make_scene(args)
    g = sc.graph()
    pos, edges = g["positions"], g["edges"]
    nbrs = [[] for _ in range(len(pos))]
    for a, b in edges:
        nbrs[a].append(b)
        nbrs[b].append(a)
    # Target: the node farthest (geodesically) from node 0's component start; distractor elsewhere.
    start = 0
    geo_start = sc.geodesic_from(start)
    reach = np.isfinite(geo_start)
    target = int(np.argmax(np.where(reach, geo_start, -1)))
    mid = np.where(reach)[0]
    distractor = int(mid[np.argmin(np.abs(geo_start[mid] - geo_start[target] / 2))])
    geo = sc.geodesic_from(target)
    path = [start]
    while path[-1] != target and len(path) < args.steps:
        path.append(min(nbrs[path[-1]], key=lambda j: geo[j]))
    clips = synthetic_clips()[::-1].copy()  # target: noise bursts (clear onsets); distractor: tone
    srcs = np.array([[*pos[target], 1.5], [*pos[distractor], 1.5]])
    out, rows = [], []
    heading = 0.0
    for i, node in enumerate(tqdm(path, desc="listen", unit="step")):
        if i + 1 < len(path):
            d = pos[path[i + 1]] - pos[node]
            heading = float(np.arctan2(-d[0], d[1]))  # 0 faces +y, left turns positive
        w = acoustics.mix(sc, srcs, clips, (*pos[node], 1.5), heading)
        out.append(w.T)
        rel = srcs[0, :2] - pos[node]
        az = np.degrees(np.arctan2(-rel[0], rel[1]) - heading)
        az = (az + 180) % 360 - 180
        lvl = 10 * np.log10(np.mean(w[0] ** 2) / max(np.mean(w[1] ** 2), 1e-20))
        # The target alone: ITD of its first 10 ms after the onset (precedence), against
        # Woodworth's ITD for the straight line to it (they differ when it is heard via a door).
        tw = acoustics.mix(sc, srcs[:1], clips[:1], (*pos[node], 1.5), heading)
        env = np.abs(tw).max(axis=0)
        on = int(np.argmax(env > 0.2 * env.max()))
        win = slice(max(on - 32, 0), on + 128)
        lat = np.arcsin(np.clip(np.sin(np.radians(az)), -1, 1))
        woodworth = 0.0875 / 343.0 * (abs(lat) + np.sin(abs(lat))) * np.sign(lat) * 1000
        rows.append(
            (i, node, np.degrees(heading), az, _lag_ms(tw[0, win], tw[1, win]), woodworth, lvl)
        )
    audio = np.concatenate(out)
    peak = np.abs(audio).max()
    audio = audio / peak * 0.9 if peak > 0 else audio
    p = Path(args.out)
    p.parent.mkdir(parents=True, exist_ok=True)
    soundfile.write(p, audio, FS)
    print(f"wrote {p}: {len(path)} steps, {audio.shape[0] / FS:.1f} s stereo at {FS} Hz")
    print(" step  node  heading  target-az  target ITD ms  line-of-sight ITD ms  mix L-R dB")
    for r in rows:
        print(
            f"{r[0]:5d} {r[1]:5d} {r[2]:8.0f} {r[3]:10.0f} {r[4]:14.3f} {r[5]:21.3f} {r[6]:11.2f}"
        )
    return 0


def _numpy_spectrogram(w):
    from scipy.signal import get_window

    win = np.zeros(512)
    win[56:456] = get_window("hann", 400, fftbins=True)
    out = []
    for ch in w:
        y = np.pad(ch, 256, mode="reflect")
        frames = np.lib.stride_tricks.sliding_window_view(y, 512)[::160]
        mag = np.abs(np.fft.rfft(frames * win, axis=1)).T
        pad = np.zeros((260, 104))
        pad[:257, :101] = mag
        out.append(np.log1p(pad.reshape(65, 4, 26, 4).mean(axis=(1, 3))))
    return np.stack(out).astype(np.float32)


def _bench_steps(args, results) -> None:
    from scipy.signal import fftconvolve

    from savn import acoustics, scene

    sc = scene.generate("apartment", seed=0)
    n_nodes = sc.graph()["positions"].shape[0]
    clips = synthetic_clips()
    clips = np.concatenate([clips, clips[::-1] * 0.7, clips * -0.5])
    rng = np.random.default_rng(0)
    n = args.poses
    for n_src in (2, 3):
        batch = dict(
            scene=np.zeros(n, np.uint32),
            receiver=rng.integers(0, n_nodes, n).astype(np.uint32),
            heading=rng.integers(0, 4, n).astype(np.uint8),
            source_nodes=rng.integers(0, n_nodes, (n, n_src)).astype(np.uint32),
            clip_ids=rng.integers(0, len(clips), (n, n_src)).astype(np.uint32),
            target=np.zeros(n, np.uint32),
        )
        renderer = acoustics.AudioRenderer([sc], clips, num_threads=1)
        t0 = time.perf_counter()
        first = renderer.render(**batch)
        warm = time.perf_counter() - t0
        results["rows"].append(
            {
                "name": f"savn RIR traces + spectra, {n_src} sources, {n} poses (cold cache)",
                "seconds": warm,
            }
        )
        for threads in (1, 2):
            r = acoustics.AudioRenderer([sc], clips, num_threads=threads)
            r.render(**batch)  # fill the cache
            t0 = time.perf_counter()
            for _ in range(args.iters):
                out = r.render(**batch)
            dt = time.perf_counter() - t0
            assert np.array_equal(out, first)
            sps = n * args.iters / dt
            results["rows"].append(
                {
                    "name": f"savn per-step audio, {n_src} sources, {threads} thread(s)",
                    "steps_per_s": sps,
                    "steps_per_s_per_core": sps / threads,
                    "cache": r.cache_stats(),
                }
            )
        # numpy / scipy reference of the same work with the same RIRs.
        rirs = {}
        for i in range(n):
            for k in range(n_src):
                key = (
                    int(batch["source_nodes"][i, k]),
                    int(batch["receiver"][i]),
                    int(batch["heading"][i]),
                )
                if key not in rirs:
                    rirs[key] = renderer.rir(0, *key)
        m = min(args.ref_steps, n)
        ref = np.zeros((m, 2, 65, 26), np.float32)
        t0 = time.perf_counter()
        for i in range(m):
            acc = np.zeros((2, FS))
            for k in range(n_src):
                h = rirs[
                    (
                        int(batch["source_nodes"][i, k]),
                        int(batch["receiver"][i]),
                        int(batch["heading"][i]),
                    )
                ]
                c = clips[batch["clip_ids"][i, k]]
                for e in range(2):
                    acc[e] += fftconvolve(c, h[e])[:FS]
            ref[i] = _numpy_spectrogram(acc / n_src)
        dt = time.perf_counter() - t0
        got = first.reshape(n, 2, 65, 26)[:m]
        err = float(np.abs(got - ref).max())
        ref_sps = m / dt
        results["rows"].append(
            {
                "name": f"numpy/scipy reference, {n_src} sources, 1 thread",
                "steps_per_s": ref_sps,
                "max_abs_diff": err,
            }
        )
        one = [
            r
            for r in results["rows"]
            if r["name"] == f"savn per-step audio, {n_src} sources, 1 thread(s)"
        ][0]
        one["ratio_to_numpy"] = one["steps_per_s"] / ref_sps


def _bench_rir(args, results) -> None:
    from savn import acoustics, scene

    room = scene.shoebox(6, 5, 3, absorption=0.2)
    src, rcv = (2.0, 1.5, 1.5), (4.5, 3.5, 1.2)
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        h = acoustics.rir(room, src, rcv, 0.0, seconds=1.0)
        times.append(time.perf_counter() - t0)
    omni = acoustics.rir(room, src, rcv, 0.0, binaural=False, seconds=1.5)[0]
    # The same on one core: rays are traced in parallel chunks on rayon's global pool, whose
    # size is fixed per process, so time it in a child process with RAYON_NUM_THREADS=1.
    child = (
        "import time; from savn import acoustics, scene\n"
        "r = scene.shoebox(6, 5, 3, absorption=0.2); ts = []\n"
        "for _ in range(3):\n"
        "    t = time.perf_counter()\n"
        f"    acoustics.rir(r, {src}, {rcv}, 0.0, seconds=1.0)\n"
        "    ts.append(time.perf_counter() - t)\n"
        "print(min(ts))\n"
    )
    env = dict(os.environ, RAYON_NUM_THREADS="1")
    one = float(
        subprocess.run(
            [sys.executable, "-c", child], env=env, capture_output=True, text=True, check=True
        ).stdout.strip()
    )
    one_row = {"name": "savn binaural RIR, same, 1 thread", "seconds": one}
    results["rows"].append(one_row)
    row = {
        "name": "savn binaural RIR, shoebox 6x5x3, a=0.2, ISM(3) + 2000 rays, 1.0 s, 2 threads",
        "seconds": min(times),
        "rt60_t20": acoustics.rt60(omni),
        "rt60_t30": acoustics.rt60(omni, decay_db=30),
        "length": h.shape[1],
    }
    results["rows"].append(row)
    if args.no_pra:
        return
    import pyroomacoustics as pra

    def pra_rir():
        r = pra.ShoeBox(
            [6, 5, 3],
            fs=FS,
            materials=pra.Material(energy_absorption=0.2, scattering=0.0),
            max_order=3,
            ray_tracing=True,
            air_absorption=True,
        )
        r.add_source(list(src))
        r.add_microphone(list(rcv))
        r.compute_rir()
        return r.rir[0][0]

    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        ph = pra_rir()
        times.append(time.perf_counter() - t0)
    results["rows"].append(
        {
            "name": "pyroomacoustics hybrid ISM(3) + ray tracing, same room (omni)",
            "seconds": min(times),
            "rt60_t20": acoustics.rt60(ph),
            "rt60_t30": acoustics.rt60(ph, decay_db=30),
            "length": len(ph),
        }
    )
    row["ratio_to_pyroomacoustics"] = min(times) / row["seconds"]
    one_row["ratio_to_pyroomacoustics"] = min(times) / one


def cmd_bench(args) -> int:
    results = {
        "command": "savn bench audio "
        + " ".join(
            f"--{k.replace('_', '-')} {v}"
            for k, v in vars(args).items()
            if k in ("poses", "iters", "ref_steps")
        ),
        "machine": f"{platform.machine()}, {platform.system()}, cpus={os.cpu_count()}",
        "date": time.strftime("%Y-%m-%d"),
        "rows": [],
    }
    _bench_steps(args, results)
    _bench_rir(args, results)
    results["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    print(f"{'benchmark':72s} {'value':>14s}  ratio")
    for r in results["rows"]:
        if "steps_per_s" in r:
            val = f"{r['steps_per_s']:.0f} steps/s"
        else:
            val = f"{r['seconds'] * 1000:.1f} ms"
        ratio = r.get("ratio_to_numpy", r.get("ratio_to_pyroomacoustics"))
        extra = f"  x{ratio:.1f}" if ratio else ""
        if r.get("rt60_t20") is not None:
            extra += f"  RT60 T20 {r['rt60_t20']:.3f} s T30 {r['rt60_t30']:.3f} s"
        if "max_abs_diff" in r:
            extra += f"  max |diff| vs savn {r['max_abs_diff']:.1e}"
        print(f"{r['name']:72s} {val:>14s}{extra}")
    print(f"peak RSS {results['peak_rss_mb']:.0f} MB; wrote {out}")
    return 0
