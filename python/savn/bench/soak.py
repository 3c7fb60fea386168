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


def rss_split() -> tuple[int, int] | None:
    """(anonymous, file-backed) resident bytes (Linux /proc/self/status: RssAnon, RssFile +
    RssShmem), or None elsewhere. Mapped bakes (`savn.bake`) are file-backed: page cache the
    kernel drops under pressure, growing as more of them is read, not memory the process holds."""
    try:
        kb = {}
        with open("/proc/self/status") as f:
            for line in f:
                k, _, v = line.partition(":")
                if k in ("RssAnon", "RssFile", "RssShmem"):
                    kb[k] = int(v.split()[0])
        return kb["RssAnon"] * 1024, (kb["RssFile"] + kb.get("RssShmem", 0)) * 1024
    except (OSError, ValueError, KeyError, IndexError):
        return None


def run(
    cfg, num_envs: int, steps: int, every: int, seed: int, out: str | None, keep_freed=True
) -> dict:
    """Steps `num_envs` envs with uniformly random actions until `steps` env steps (batch
    steps x num_envs) are done, reporting every `every` env steps. Returns (and writes to
    `out` as JSON) the reports and the drift of RSS after the first report (warm-up).
    `keep_freed`: glibc's allocator set as `savn train` sets it (`keep_freed_memory`)."""
    from savn.allocator import keep_freed_memory
    from savn.envs import SavnVectorEnv

    kept = keep_freed_memory() if keep_freed else False

    env = SavnVectorEnv(cfg, num_envs)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows = []
    done = 0
    next_report = every
    t0 = time.perf_counter()
    print(f"soak: {num_envs} envs, {steps} env steps, report every {every}")
    print(
        f"{'env steps':>12} {'seconds':>9} {'RSS MiB':>9} {'anon MiB':>9} {'file MiB':>9} "
        f"{'cache MiB':>10} {'budget MiB':>11} {'baked':>7}"
    )
    while done < steps:
        env.step(rng.integers(0, 4, num_envs))
        done += num_envs
        if done >= next_report or done >= steps:
            next_report += every
            st = env._sim.cache_stats() or {}
            split = rss_split()
            row = {
                "env_steps": done,
                "seconds": round(time.perf_counter() - t0, 2),
                "rss_bytes": rss_bytes(),
                "rss_anon_bytes": None if split is None else split[0],
                "rss_file_bytes": None if split is None else split[1],
                "baked_traces": int(st.get("baked_traces", 0)),
                "cache_used_bytes": int(st.get("used_bytes", 0)),
                "cache_peak_bytes": int(st.get("peak_bytes", 0)),
                "cache_budget_bytes": int(st.get("budget_bytes", 0)),
                "cache_entries": int(st.get("entries", 0)),
            }
            rows.append(row)
            mib = 1 << 20
            anon, file = (
                ("-", "-") if split is None else (f"{split[0] / mib:.1f}", f"{split[1] / mib:.1f}")
            )
            print(
                f"{done:>12} {row['seconds']:>9.1f} {row['rss_bytes'] / mib:>9.1f} {anon:>9} "
                f"{file:>9} {row['cache_used_bytes'] / mib:>10.1f} "
                f"{row['cache_budget_bytes'] / mib:>11.1f} {row['baked_traces']:>7}"
            )
    env.close()

    def drift_of(key):
        vals = [r[key] for r in rows[1:]] or [rows[-1][key]]
        if any(v is None for v in vals):
            return None
        return (max(vals) - min(vals)) / max(min(vals), 1)

    total_drift = drift_of("rss_bytes")
    anon_drift = drift_of("rss_anon_bytes")
    # The memory the process holds: anonymous RSS where the OS tells it apart (mapped bakes
    # grow the file-backed part as more of them is read), else the whole RSS.
    drift = total_drift if anon_drift is None else anon_drift
    over = [
        r
        for r in rows
        if r["cache_budget_bytes"] and r["cache_peak_bytes"] > r["cache_budget_bytes"]
    ]
    res = {
        "num_envs": num_envs,
        "steps": steps,
        "keep_freed_memory": kept,
        "every": every,
        "seed": seed,
        "reports": rows,
        "rss_drift_after_warmup": drift,
        "rss_total_drift_after_warmup": total_drift,
        "rss_anon_drift_after_warmup": anon_drift,
        "cache_within_budget": not over,
        "env_steps_per_s": steps / max(rows[-1]["seconds"], 1e-9),
    }
    what = "RSS" if anon_drift is None else "anonymous RSS"
    print(
        f"{what} drift after the first report: {100 * drift:.2f} % (flat: < 5 %; whole RSS "
        f"{100 * total_drift:.2f} %); cache within budget: {'yes' if not over else 'NO'}; "
        f"{res['env_steps_per_s']:.0f} env steps/s"
    )
    if out:
        write_json(Path(out), res)
        print(f"wrote {out}")
    return res
