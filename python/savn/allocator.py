"""The C allocator's settings for long-running loops (no torch import: the env benchmarks use
it too)."""

from __future__ import annotations

import os


def keep_freed_memory() -> bool:
    """Tells glibc's allocator to keep the memory a PPO minibatch frees for the next one.

    By default glibc serves every block above its mmap threshold with a fresh mapping and
    returns it to the kernel when freed, so each minibatch's ~30 MB activations (a
    [600, 3, 64, 64] float image batch, the conv outputs and their gradients) arrive as new
    pages: measured here 114 000 - 138 000 minor page faults per epoch of 16 envs, ~0 with
    this. The threshold goes to glibc's maximum (32 MiB) and the heap is trimmed only above
    1 GiB free. Arenas are capped at one per core this process may use: glibc adds an arena
    whenever a thread finds its own locked, and each keeps the pieces of what it freed, so
    with the RIR cache's churn of 256 KiB spectra and 13.5 KB observations the anonymous RSS
    of `savn bench soak` (2 cores, 480 000 steps) rose 7.5 % after the cache had filled, 2.4 %
    with `MALLOC_ARENA_MAX=2` and 4.0 % with this cap (BENCHMARKS.md). No-op (False) where
    the C library is not glibc."""
    import ctypes
    import platform

    if platform.libc_ver()[0] != "glibc":
        return False
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_top_pad, m_mmap_threshold, m_arena_max = -1, -2, -3, -8
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return bool(
        mallopt(m_mmap_threshold, 32 << 20)
        and mallopt(m_trim_threshold, 1 << 30)
        and mallopt(m_top_pad, 64 << 20)
        and mallopt(m_arena_max, max(1, cores))
    )
