"""`savn bench nav`: batch env steps per second with random actions, per thread count."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from savn.config import Config, load_config


def measure(
    cfg: Config,
    num_envs: int,
    steps: int,
    threads: int,
    sensors: list[str],
    actions: np.ndarray,
    warmup: np.ndarray,
    desc: str,
) -> dict:
    """Steps a fresh batch of `num_envs` envs through `warmup` then, timed, `actions`
    ([steps, num_envs] action ids); returns steps/s and the env's RSS and cache use."""
    from tqdm import tqdm

    from savn.bench.soak import rss_bytes
    from savn.envs import SavnVectorEnv

    c = load_config(cfg, [f"env.num_threads={threads}", f"env.sensors=[{','.join(sensors)}]"])
    env = SavnVectorEnv(c, num_envs)
    env.reset(seed=0)
    for a in warmup:
        env.step(a)
    t0 = time.perf_counter()
    for a in tqdm(actions[:steps], desc=desc, leave=False):
        env.step(a)
    dt = time.perf_counter() - t0
    row = {
        "threads": threads,
        "envs": num_envs,
        "sensors": sensors,
        "batch_steps": steps,
        "env_steps_per_s": num_envs * steps / dt,
        "batch_steps_per_s": steps / dt,
        "rss_bytes": rss_bytes(),
        "cache": env._sim.cache_stats() or {},
    }
    env.close()
    return row


def run(
    cfg: Config, num_envs: int, steps: int, threads: list[int], sensors: list[str], out
) -> list[dict]:
    """Steps a batch of `num_envs` envs `steps` times per thread count (after 50 warm-up
    steps) rendering `sensors`; prints a table, writes JSON to `out`, returns the rows."""
    rng = np.random.default_rng(0)
    acts = rng.integers(0, 4, size=(steps + 50, num_envs))
    rows = [
        measure(cfg, num_envs, steps, t, sensors, acts[50:], acts[:50], f"bench nav, {t} thread(s)")
        for t in threads
    ]
    base = rows[0]["env_steps_per_s"]
    print(f"{'threads':>7} {'envs':>5} {'env steps/s':>12} {'batch steps/s':>14} {'vs first':>9}")
    for r in rows:
        print(
            f"{r['threads']:>7} {r['envs']:>5} {r['env_steps_per_s']:>12.0f} "
            f"{r['batch_steps_per_s']:>14.0f} {r['env_steps_per_s'] / base:>8.2f}x"
        )
    write_results(out, {"bench": "nav", "results": rows})
    return rows


def write_results(out, doc: dict) -> None:
    """Writes a benchmark's JSON with the machine, load and date under `meta`."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc["meta"] = {
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "load_average": os.getloadavg(),
        "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d"),
    }
    out.write_text(json.dumps(doc, indent=2))
    print(f"wrote {out}")
