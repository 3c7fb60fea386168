"""`savn bench soak`: a long random-policy run of one batch env that reports resident memory
(RSS) and the RIR cache's size against its budget at regular intervals, to show memory stays
flat once the caches are warm (issue 14)."""

from __future__ import annotations

import os
import resource
import time
from pathlib import Path

import numpy as np

from savn.fileio import write_json


def rss_bytes() -> int:
    """Current resident set size of this process (Linux /proc; elsewhere the peak)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return int(peak) * 1024


def run(cfg, num_envs: int, steps: int, every: int, seed: int, out: str | None) -> dict:
    """Steps `num_envs` envs with uniformly random actions until `steps` env steps (batch
    steps x num_envs) are done, reporting every `every` env steps. Returns (and writes to
    `out` as JSON) the reports and the drift of RSS after the first report (warm-up)."""
    from savn.envs import SavnVectorEnv

    env = SavnVectorEnv(cfg, num_envs)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows = []
    done = 0
    next_report = every
    t0 = time.perf_counter()
    print(f"soak: {num_envs} envs, {steps} env steps, report every {every}")
    print(f"{'env steps':>12} {'seconds':>9} {'RSS MiB':>9} {'cache MiB':>10} {'budget MiB':>11}")
    while done < steps:
        env.step(rng.integers(0, 4, num_envs))
        done += num_envs
        if done >= next_report or done >= steps:
            next_report += every
            st = env._sim.cache_stats() or {}
            row = {
                "env_steps": done,
                "seconds": round(time.perf_counter() - t0, 2),
                "rss_bytes": rss_bytes(),
                "cache_used_bytes": int(st.get("used_bytes", 0)),
                "cache_peak_bytes": int(st.get("peak_bytes", 0)),
                "cache_budget_bytes": int(st.get("budget_bytes", 0)),
                "cache_entries": int(st.get("entries", 0)),
            }
            rows.append(row)
            mib = 1 << 20
            print(
                f"{done:>12} {row['seconds']:>9.1f} {row['rss_bytes'] / mib:>9.1f} "
                f"{row['cache_used_bytes'] / mib:>10.1f} {row['cache_budget_bytes'] / mib:>11.1f}"
            )
    env.close()
    warm = [r["rss_bytes"] for r in rows[1:]] or [rows[-1]["rss_bytes"]]
    drift = (max(warm) - min(warm)) / max(min(warm), 1)
    over = [
        r
        for r in rows
        if r["cache_budget_bytes"] and r["cache_peak_bytes"] > r["cache_budget_bytes"]
    ]
    res = {
        "num_envs": num_envs,
        "steps": steps,
        "every": every,
        "seed": seed,
        "reports": rows,
        "rss_drift_after_warmup": drift,
        "cache_within_budget": not over,
        "env_steps_per_s": steps / max(rows[-1]["seconds"], 1e-9),
    }
    print(
        f"RSS drift after the first report: {100 * drift:.2f} % (flat: < 5 %); cache within "
        f"budget: {'yes' if not over else 'NO'}; {res['env_steps_per_s']:.0f} env steps/s"
    )
    if out:
        write_json(Path(out), res)
        print(f"wrote {out}")
    return res
