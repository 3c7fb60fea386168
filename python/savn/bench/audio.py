"""`savn bench audio`: (a) savn per-step audio (2 and 3 sources, cached RIRs, 1 and 2
threads), (b) a numpy/scipy reference of the same work, (c) a full-tail shoebox RIR against
pyroomacoustics' hybrid ISM(3) + ray tracing, the fixed cost of an `acoustics.rir` call (direct
sound only) and a field-map pattern (many receivers on one Scene object).

scipy and pyroomacoustics are references only (the `dev` extra): savn never needs them, and
the benchmark says which to install when one is missing."""

from __future__ import annotations

import importlib
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from savn import SavnError, acoustics, scene

FS = acoustics.SAMPLE_RATE


class MissingReference(SavnError):
    """A benchmark reference package (scipy, pyroomacoustics) is not installed."""


def _optional(module: str, what: str):
    try:
        return importlib.import_module(module)
    except ImportError:
        top = module.split(".")[0]
        raise MissingReference(
            f"savn bench audio: {what} needs `{top}`, a benchmark-only package; install it with "
            "`pip install savn[dev]` (or `pip install " + top + "`)"
        ) from None


def pyroomacoustics_rir(room, absorption: float, src, rcv) -> np.ndarray:
    """The reference RIR: pyroomacoustics' hybrid ISM(3) + ray tracing in a shoebox `room`
    (w, d, h metres) of uniform energy `absorption`, scattering 0, air absorption, omni."""
    pra = _optional("pyroomacoustics", "the RIR comparison (or pass --no-pra)")
    r = pra.ShoeBox(
        list(room),
        fs=FS,
        materials=pra.Material(energy_absorption=absorption, scattering=0.0),
        max_order=3,
        ray_tracing=True,
        air_absorption=True,
    )
    r.add_source(list(src))
    r.add_microphone(list(rcv))
    r.compute_rir()
    return np.asarray(r.rir[0][0])


def _numpy_spectrogram(w):
    get_window = _optional("scipy.signal", "the numpy/scipy reference").get_window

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


def _steps_setup(n: int, n_src: int, seed: int = 0):
    """A generated apartment, a clip set and `n` random poses with `n_src` sources each."""
    sc = scene.generate("apartment", seed=0)
    n_nodes = sc.graph()["positions"].shape[0]
    clips = acoustics.test_clips()
    clips = np.concatenate([clips, clips[::-1] * 0.7, clips * -0.5])
    rng = np.random.default_rng(seed)
    batch = dict(
        scene=np.zeros(n, np.uint32),
        receiver=rng.integers(0, n_nodes, n).astype(np.uint32),
        heading=rng.integers(0, 4, n).astype(np.uint8),
        source_nodes=rng.integers(0, n_nodes, (n, n_src)).astype(np.uint32),
        clip_ids=rng.integers(0, len(clips), (n, n_src)).astype(np.uint32),
        target=np.zeros(n, np.uint32),
    )
    return sc, clips, batch


def _numpy_reference(renderer, batch, clips, m: int) -> tuple[np.ndarray, float]:
    """The first `m` poses of `batch` with numpy/scipy (fftconvolve of each clip with the
    engine's own RIRs, then the spectrogram): (spectrograms, poses per second, 1 thread)."""
    fftconvolve = _optional("scipy.signal", "the numpy/scipy reference").fftconvolve
    n_src = batch["source_nodes"].shape[1]
    key = lambda i, k: (  # noqa: E731
        int(batch["source_nodes"][i, k]),
        int(batch["receiver"][i]),
        int(batch["heading"][i]),
    )
    rirs = {key(i, k): renderer.rir(0, *key(i, k)) for i in range(m) for k in range(n_src)}
    ref = np.zeros((m, 2, 65, 26), np.float32)
    t0 = time.perf_counter()
    for i in range(m):
        acc = np.zeros((2, FS))
        for k in range(n_src):
            h = rirs[key(i, k)]
            c = clips[batch["clip_ids"][i, k]]
            for e in range(2):
                acc[e] += fftconvolve(c, h[e])[:FS]
        ref[i] = _numpy_spectrogram(acc / n_src)
    return ref, m / (time.perf_counter() - t0)


# The per-step rows time the mixing, inverse FFTs and spectrograms of poses met before, so the
# rendered observations are not kept (`audio.cache_observations`).
RENDER_EVERY_STEP = json.dumps({"cache_observations": False})


def numpy_reference_steps_per_s(n_src: int, m: int) -> float:
    """Poses per second of the numpy/scipy reference of one step's audio (`savn bench env`)."""
    sc, clips, batch = _steps_setup(m, n_src)
    return _numpy_reference(acoustics.AudioRenderer([sc], clips, num_threads=1), batch, clips, m)[1]


def _bench_steps(args, results) -> None:
    n = args.poses
    for n_src in (2, 3):
        sc, clips, batch = _steps_setup(n, n_src)
        renderer = acoustics.AudioRenderer([sc], clips, RENDER_EVERY_STEP, num_threads=1)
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
            r = acoustics.AudioRenderer([sc], clips, RENDER_EVERY_STEP, num_threads=threads)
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
        m = min(args.ref_steps, n)
        ref, ref_sps = _numpy_reference(renderer, batch, clips, m)
        got = first.reshape(n, 2, 65, 26)[:m]
        err = float(np.abs(got - ref).max())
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


# The one-thread RIR rows, timed in a child process with RAYON_NUM_THREADS=1: rays are traced in
# parallel chunks on rayon's global pool, whose size is fixed per process. It prints a JSON dict
# of seconds. `acoustics.rir` keeps what does not depend on the call's paths: the band kernels
# and tail noise per (rate, RIR length, seed) in the process, a scene's geometry, wall
# visibility and ray-tracer cells per Scene object, so the first call of a process pays for the
# tables and the first on a Scene object for its state; the warm rows are the best of repeats.
_RIR_CHILD = """
import json, sys, time
from savn import acoustics, scene
src, rcv = {src}, {rcv}
def shoebox():
    return scene.shoebox(6, 5, 3, absorption=0.2)
def timed(f):
    t = time.perf_counter(); f(); return time.perf_counter() - t
room = shoebox()
out = dict(first=timed(lambda: acoustics.rir(room, src, rcv, 0.0, seconds=1.0)))
out["warm"] = min(timed(lambda: acoustics.rir(room, src, rcv, 0.0, seconds=1.0)) for _ in range(5))
direct = lambda r: acoustics.rir(r, src, rcv, 0.0, seconds=1.0, ism_order=0, rays=0)
out["direct"] = min(timed(lambda: direct(room)) for _ in range(20))
fresh = []
for _ in range(5):
    r = shoebox()
    fresh.append(timed(lambda: direct(r)))
out["direct_new_scene"] = min(fresh)
grid = [(0.5 * i, 0.5 * j, 1.2) for i in range(1, 12) for j in range(1, 10)]
best = float("inf")
for _ in range(2):
    t = time.perf_counter()
    for p in grid:
        acoustics.rir(room, src, p, 0.0, seconds=1.0)
    best = min(best, (time.perf_counter() - t) / len(grid))
out["grid"] = best
out["grid_n"] = len(grid)
json.dump(out, sys.stdout)
"""


def _bench_rir(args, results) -> None:
    room = scene.shoebox(6, 5, 3, absorption=0.2)
    src, rcv = (2.0, 1.5, 1.5), (4.5, 3.5, 1.2)
    env = dict(os.environ, RAYON_NUM_THREADS="1")
    child = subprocess.run(
        [sys.executable, "-c", _RIR_CHILD.format(src=src, rcv=rcv)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    c = json.loads(child.stdout)
    one_row = {
        "name": "savn binaural RIR, shoebox 6x5x3, a=0.2, ISM(3) + 500 rays, 1.0 s, 1 thread",
        "seconds": c["warm"],
    }
    rows = [
        one_row,
        {"name": "same, the first call of a process (builds the tables)", "seconds": c["first"]},
        {
            "name": "savn binaural RIR, direct sound only (ISM 0, rays 0), 1.0 s: fixed cost",
            "seconds": c["direct"],
        },
        {
            "name": "same, the first call on a new Scene object (its state built)",
            "seconds": c["direct_new_scene"],
        },
        {
            "name": f"field-map pattern: {c['grid_n']} receivers on one Scene, per RIR, 1 thread",
            "seconds": c["grid"],
            "ratio_to_single_call": c["warm"] / c["grid"],
        },
    ]
    results["rows"].extend(rows)
    acoustics.rir(room, src, rcv, 0.0, seconds=1.0)  # this process's tables and state
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        h = acoustics.rir(room, src, rcv, 0.0, seconds=1.0)
        times.append(time.perf_counter() - t0)
    omni = acoustics.rir(room, src, rcv, 0.0, binaural=False, seconds=1.5)[0]
    row = {
        "name": "same, 2 threads (rays in parallel chunks)",
        "seconds": min(times),
        "rt60_t20": acoustics.rt60(omni),
        "rt60_t30": acoustics.rt60(omni, decay_db=30),
        "length": h.shape[1],
    }
    results["rows"].append(row)
    if args.no_pra:
        return
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        ph = pyroomacoustics_rir((6, 5, 3), 0.2, src, rcv)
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
    one_row["ratio_to_pyroomacoustics"] = min(times) / one_row["seconds"]


def run(args) -> dict:
    """Runs both benchmarks for the parsed `savn bench audio` arguments; prints a table, writes
    JSON to `args.out`, returns the results."""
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
            val = f"{r['seconds'] * 1000:.2f} ms"
        ratio = r.get("ratio_to_numpy", r.get("ratio_to_pyroomacoustics"))
        extra = f"  x{ratio:.1f}" if ratio else ""
        if "ratio_to_single_call" in r:
            extra += f"  x{r['ratio_to_single_call']:.2f} of a single call's speed"
        if r.get("rt60_t20") is not None:
            extra += f"  RT60 T20 {r['rt60_t20']:.3f} s T30 {r['rt60_t30']:.3f} s"
        if "max_abs_diff" in r:
            extra += f"  max |diff| vs savn {r['max_abs_diff']:.1e}"
        print(f"{r['name']:72s} {val:>14s}{extra}")
    print(f"peak RSS {results['peak_rss_mb']:.0f} MB; wrote {out}")
    return results
