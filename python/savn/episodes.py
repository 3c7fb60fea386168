"""Episode datasets: sample them on the scenes of a split, write and read them (gzip JSON).

Sampling runs in the Rust core (the 1.5 m rule, reachability, distinct classes; deterministic
in (seed, scene, index)); this module only resolves the config's sound bank and split.
"""

from __future__ import annotations

import json
from os import PathLike
from typing import Any

from savn import _sim
from savn.config import Config
from savn.envs import core_bank, count_arg, sound_inputs


def scene_set(cfg: Config, split: str) -> list:
    """The scenes of `split` of the config's scene set (`savn.scene.Scene`, with graphs)."""
    return _sim.scene_set(cfg.env_json(), split)


def _request(cfg: Config, split: str, num: int, seed: int) -> tuple:
    """The leading arguments of the core's samplers: config, split, count, seed, labels, pool."""
    _, _, keep = sound_inputs(cfg, split)
    num = count_arg("num", num, 1, MAX_DATASET_EPISODES)
    seed = count_arg("seed", seed, 0, 2**64 - 1)
    return (cfg.env_json(), split, num, seed, core_bank(cfg, with_clips=False), keep)


MAX_DATASET_EPISODES = 2_000_000
"""Most episodes in one dataset (the core's limit, docs/limits.md)."""


def generate(cfg: Config, split: str, num: int, seed: int, out: str | PathLike) -> dict[str, int]:
    """Samples `num` episodes round-robin over the scenes of `split` and writes them to `out`
    (atomically). Returns the number of episodes per scene id."""
    bank = sound_inputs(cfg, split)[0]
    return _sim.generate_dataset(
        *_request(cfg, split, num, seed),
        str(out),
        sound_bank=bank.name,
        sound_split=cfg.sounds.split,
    )


def load(path: str | PathLike) -> dict[str, Any]:
    """A dataset file as a dict (`episodes`, `split`, `num_sources`, ...), validated."""
    return json.loads(_sim.load_dataset_json(str(path)))


def sample(
    cfg: Config, split: str, num: int, seed: int, scene: int | None = None
) -> list[dict[str, Any]]:
    """`num` episodes of `split` without writing a dataset: all on scene index `scene` of the
    split if given, else round-robin over its scenes."""
    return json.loads(_sim.sample_episodes_json(*_request(cfg, split, num, seed), scene=scene))


def label(index: int, episode: dict) -> str:
    """How an episode is named to a user: its index in its dataset and its id (a generated
    episode's id is `scene << 32 | index`, so the two differ except on the first scene)."""
    return f"episode {index} (id {int(episode['episode_id'])})"


def find(episodes: list[dict], n: int, flag: str = "--episode", where=None) -> tuple[int, dict]:
    """(index, episode) of `n`, which may be an episode id or an index into `episodes`: the
    two agree where both exist (a generated dataset); where they name different episodes, or
    neither, a ConfigError naming `flag`, the dataset `where` and what each would mean."""
    from savn import ConfigError

    n = int(n)
    by_id = [i for i, e in enumerate(episodes) if int(e["episode_id"]) == n]
    at = ": " if where is None else f" of {where}: "
    if len(by_id) > 1:
        raise ConfigError(f"{flag} {n}: {len(by_id)} episodes have that id{at}ambiguous")
    if by_id and 0 <= n < len(episodes) and by_id[0] != n:
        raise ConfigError(
            f"{flag} {n}: ambiguous{at}it is the id of {label(by_id[0], episodes[by_id[0]])} "
            f"and the index of {label(n, episodes[n])}; for the latter pass its id "
            f"{int(episodes[n]['episode_id'])}, for the former its index {by_id[0]}"
        )
    if by_id:
        return by_id[0], episodes[by_id[0]]
    if 0 <= n < len(episodes):
        return n, episodes[n]
    ids = [int(e["episode_id"]) for e in episodes]
    span = f"indices 0..{len(episodes) - 1}, ids {min(ids)}..{max(ids)}" if ids else "no episodes"
    raise ConfigError(f"{flag} {n}: no such episode index or id{at}{span}")
