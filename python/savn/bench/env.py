"""`savn bench env`: the batch env with the full observation in the three regimes a training
run goes through (issue 10), with the numpy/scipy reference of the per-step audio work.

- `random`: uniformly random actions including Stop, as an untrained policy acts (an episode
  ends every ~4 steps, so nearly every step meets never-heard sources);
- `stop-150`: random moves with Stop at probability 1/150 (episodes of about 150 steps);
- `warm`: moves only, timed after a warm-up pass over the same actions (no resets: every
  source traced, the audio path alone).
"""

from __future__ import annotations

import numpy as np

from savn.bench.nav import measure, write_results
from savn.config import Config

REGIMES = ("random", "stop-150", "warm")


def _actions(regime: str, steps: int, num_envs: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """(warm-up, timed) action arrays of one regime."""
    if regime == "random":
        a = rng.integers(0, 4, size=(steps + 20, num_envs))
        return a[:20], a[20:]
    moves = rng.integers(1, 4, size=(steps, num_envs))
    if regime == "stop-150":
        moves[rng.random(moves.shape) < 1 / 150] = 0
        return moves[:0], moves
    return moves, moves  # warm: the same moves twice, the second pass timed


def run(cfg: Config, num_envs: int, steps: int, threads: int, sensors, ref_steps: int, out):
    """Measures every regime and the numpy reference; prints a table, writes JSON."""
    from savn.bench.audio import numpy_reference_steps_per_s

    rng = np.random.default_rng(0)
    rows = []
    for regime in REGIMES:
        warm, timed = _actions(regime, steps, num_envs, rng)
        row = measure(cfg, num_envs, steps, threads, sensors, timed, warm, f"bench env, {regime}")
        row["regime"] = regime
        rows.append(row)
    n_src = int(cfg.env.get("episode", {}).get("num_sources", 3))
    ref = numpy_reference_steps_per_s(n_src, ref_steps)
    print(f"{'regime':>9} {'env steps/s':>12} {'vs numpy audio':>15} {'RSS MiB':>8}")
    for r in rows:
        r["ratio_to_numpy_audio"] = r["env_steps_per_s"] / ref
        print(
            f"{r['regime']:>9} {r['env_steps_per_s']:>12.0f} {r['ratio_to_numpy_audio']:>14.1f}x "
            f"{r['rss_bytes'] / 2**20:>8.0f}"
        )
    print(f"numpy/scipy reference of one env step's audio ({n_src} sources, 1 thread): {ref:.0f}/s")
    doc = {"bench": "env", "numpy_audio_steps_per_s": ref, "results": rows}
    write_results(out, doc)
    return doc
