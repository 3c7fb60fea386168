"""One seed, bit-identical results whatever the thread count (DESIGN.md, Errors and
determinism): a seeded rollout of 8 envs with random actions is hashed (audio, RGB, depth,
pose, rewards, flags, episode ids and metrics) in separate processes under
RAYON_NUM_THREADS = 1, 2, 8, and twice under 2.

The CI default is 1 000 steps x 8 envs at 16x16 images with a light acoustic config (ISM order
1, 100 rays, RIRs of 0.25 s), which keeps the four processes to a few seconds each on a
laptop; set SAVN_DETERMINISM_STEPS (and SAVN_DETERMINISM_FULL=1 for the default 64x64 images
and acoustics) for a heavier check."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

SCRIPT = r"""
import hashlib, os, sys
import numpy as np
import savn

steps = int(sys.argv[1])
full = sys.argv[2] == "1"
env_cfg = {"sensors": ["pose", "rgb", "depth", "audio"], "scenes": {"train": 3}, "num_threads": 0}
if not full:
    env_cfg["vision"] = {"width": 16, "height": 16}
    env_cfg["audio"] = {"ism_order": 1, "rays": 100, "rir_seconds": 0.25}
env = savn.make_vector_env({"env": env_cfg}, num_envs=8)
obs, info = env.reset(seed=1234)
h = hashlib.sha256()
rng = np.random.default_rng(99)
keys = ("success", "spl", "sna", "path_length", "num_actions", "collisions", "geodesic",
        "episode_id", "scene_index", "is_first", "collided")
for _ in range(steps):
    obs, r, te, tr, info = env.step(rng.integers(0, 4, 8))
    for k in sorted(obs):
        h.update(k.encode())
        h.update(np.ascontiguousarray(obs[k]).tobytes())
    for a in (r, te, tr, *(info[k] for k in keys)):
        h.update(np.ascontiguousarray(a).tobytes())
print(h.hexdigest(), int(info["episode_id"].sum()))
"""


def _digest(threads: int, steps: int, full: bool) -> str:
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(steps), "1" if full else "0"],
        capture_output=True,
        text=True,
        env=env,
        timeout=1800,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip()


@pytest.mark.parametrize("steps", [int(os.environ.get("SAVN_DETERMINISM_STEPS", "1000"))])
def test_rollout_hash_identical_across_thread_counts_and_runs(steps):
    full = os.environ.get("SAVN_DETERMINISM_FULL") == "1"
    digests = {
        f"threads={t} run={k}": _digest(t, steps, full) for t, k in [(1, 0), (2, 0), (8, 0), (2, 1)]
    }
    assert len(set(digests.values())) == 1, digests
