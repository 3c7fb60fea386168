"""Gymnasium environments over the Rust batch.

`SavnVectorEnv` steps N environments in parallel in Rust (one call per step, GIL released) with
next-step autoreset: the step after an episode ends ignores its action and returns the first
observation of the next episode with reward 0 (declared in `metadata["autoreset_mode"]`).

Observations are a dict: one array per configured sensor (`env.sensors`, e.g. `pose`, `audio`,
`rgb`, `depth`) plus `target_class`, the class id the agent must reach. The info dict carries,
per env, what trainers and baselines need: `target_class`, `classes_present` (multi-hot),
`geodesic` (metres to the target), `on_target` (privileged, for perfect-stopping baselines),
`collided`, `is_first`, and on the step an episode ends (`terminated | truncated`) its `success`,
`spl`, `sna`, `path_length`, `num_actions`, `collisions` (zero elsewhere).
"""

from __future__ import annotations

import functools
import json
import threading
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from savn import ActionError, SavnError, _sim
from savn.config import Config, env_value, load_config

ACTIONS = ("stop", "move_forward", "turn_left", "turn_right")


@functools.lru_cache(maxsize=4)
def _bank(spec: str, path: str | None, seed: int):
    from savn import sounds

    return sounds.get_bank(spec, path, seed=seed)


@functools.lru_cache(maxsize=4)
def _core_bank(spec: str, path: str | None, seed: int, with_clips: bool):
    bank = _bank(spec, path, seed)
    clips = np.ascontiguousarray(bank.clips, dtype=np.float32) if with_clips else None
    return _sim.SoundBank(
        np.ascontiguousarray(bank.class_ids, dtype=np.int64),
        len(bank.classes),
        clips=clips,
        sample_rate=int(bank.sample_rate),
    )


def sound_inputs(cfg: Config, split: str):
    """(bank, class_ids, keep mask) of the configured sound bank for a scene split. Banks are
    cached per process (the synthetic bank takes a second or two to synthesise)."""
    bank = _bank(cfg.sounds.bank, cfg.sounds.path, cfg.sounds.seed)
    keep = np.zeros(len(bank.class_ids), dtype=bool)
    keep[bank.split_indices(cfg.sounds.split, split)] = True
    return bank, np.ascontiguousarray(bank.class_ids, dtype=np.int64), keep


def core_bank(cfg: Config, with_clips: bool = True):
    """The configured bank as the core's `SoundBank` (validated once, cached per process);
    `with_clips=False` hands over the labels only (for sampling episodes)."""
    return _core_bank(cfg.sounds.bank, cfg.sounds.path, cfg.sounds.seed, with_clips)


def _sensor_space(name: str, shape, dtype: str, low: float, high: float) -> spaces.Box:
    dt = np.dtype(dtype)
    if dt == np.uint8:
        return spaces.Box(low=0, high=255, shape=tuple(shape), dtype=np.uint8)
    return spaces.Box(low=low, high=high, shape=tuple(shape), dtype=dt)


class SavnVectorEnv(gym.vector.VectorEnv):
    """`num_envs` Semantic AudioGoal environments stepped in parallel by the Rust core."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        config: str | dict | Config | None = None,
        num_envs: int = 4,
        episodes: str | None = None,
        overrides: tuple | list = (),
    ):
        num_envs = count_arg("num_envs", num_envs)
        self.config = load_config(config, overrides)
        self.bank, _, keep = sound_inputs(self.config, env_value(self.config, "split"))
        self.classes = list(self.bank.classes)
        self._sim = _sim.BatchSim(
            self.config.env_json(),
            num_envs,
            core_bank(self.config),
            keep,
            episodes=None if episodes is None else str(episodes),
            sound_bank=self.bank.name,
            sound_split=self.config.sounds.split,
        )
        # One call at a time: a second thread stepping the same env gets a clear error, not
        # PyO3's "Already borrowed".
        self._busy = threading.Lock()
        self.num_envs = self._sim.num_envs
        obs = {s[0]: _sensor_space(*s) for s in self._sim.specs()}
        obs["target_class"] = spaces.Discrete(len(self.classes))
        self.single_observation_space = spaces.Dict(obs)
        self.single_action_space = spaces.Discrete(len(ACTIONS))
        self.observation_space = gym.vector.utils.batch_space(
            self.single_observation_space, self.num_envs
        )
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._needs_reset = True

    def _obs(self, obs: dict, info: dict) -> dict:
        obs["target_class"] = info["target_class"].astype(np.int64)
        return obs

    def _live(self):
        if self._sim is None:
            raise gym.error.ClosedEnvironmentError(
                "SavnVectorEnv: the env is closed (close() was called); make a new one"
            )
        return self._sim

    def _core(self):
        """The Rust batch, held for one call: errors if the env is closed or busy."""
        sim = self._live()
        if not self._busy.acquire(blocking=False):
            raise SavnError(
                "SavnVectorEnv: called from two threads at once; an env is not thread-safe "
                "(give each thread its own env, or a lock)"
            )
        return sim

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            seed = count_arg("seed", seed, low=0, high=2**64 - 1)
        sim = self._core()
        try:
            obs, info = sim.reset(seed)
        finally:
            self._busy.release()
        self._needs_reset = False
        return self._obs(obs, info), info

    def check_actions(self, actions) -> np.ndarray:
        a = np.asarray(actions)
        if a.dtype.kind not in "iu":
            if a.dtype.kind == "f" and np.all(np.abs(a) <= 2**53) and np.all(a == np.round(a)):
                a = a.astype(np.int64)
            else:
                raise ActionError(
                    f"actions: expected integers in 0..3 (0 stop, 1 move_forward, 2 turn_left, "
                    f"3 turn_right), got dtype {a.dtype}"
                )
        if a.shape != (self.num_envs,):
            raise ActionError(
                f"actions: expected shape ({self.num_envs},), one per env, got {a.shape}"
            )
        # The value range is checked by the core (one check, naming the env).
        return np.ascontiguousarray(a, dtype=np.int64)

    def step(self, actions):
        self._live()
        if self._needs_reset:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = self.check_actions(actions)
        sim = self._core()
        try:
            obs, reward, terminated, truncated, info = sim.step(a)
        finally:
            self._busy.release()
        return self._obs(obs, info), reward, terminated, truncated, info

    def episode(self, i: int) -> dict[str, Any]:
        """The episode env `i` is playing (sources, target, start, ...)."""
        return json.loads(self._live().episode_json(i))

    def scenes(self):
        """The scenes of this batch (`savn.scene.Scene`, with `.graph()`)."""
        return self._live().scenes()

    def get_state(self) -> str:
        """The batch's resumable state (JSON: episodes, poses, counters, RNG positions)."""
        return self._live().snapshot()

    def set_state(self, state: str) -> None:
        """Continues exactly from a `get_state()` of an env of the same config and size; the
        next `step` gives what it would have given then."""
        self._live().restore(state)
        self._needs_reset = False

    def close_extras(self, **kwargs):
        # Drops the Rust batch (its scenes, caches, thread pool and buffers) now, not at GC.
        self._sim = None


class SavnEnv(gym.Env):
    """One Semantic AudioGoal environment (a batch of one). `graph()` exports the current
    scene's navigability graph (positions, edges) for analysis."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        config: str | dict | Config | None = None,
        episodes: str | None = None,
        overrides: tuple | list = (),
    ):
        self._vec = SavnVectorEnv(config, 1, episodes=episodes, overrides=overrides)
        self.config = self._vec.config
        self.classes = self._vec.classes
        self.observation_space = self._vec.single_observation_space
        self.action_space = self._vec.single_action_space
        self._done = True

    @staticmethod
    def _first(d: dict) -> dict:
        return {k: v[0] for k, v in d.items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self._vec.reset(seed=seed)
        self._done = False
        return self._first(obs), self._first(info)

    def step(self, action):
        if self._done:
            raise gym.error.ResetNeeded("the episode has ended; call reset()")
        a = np.asarray(action)
        if a.shape not in ((), (1,)):
            raise ActionError(f"action: expected a single integer in 0..3, got shape {a.shape}")
        obs, r, term, trunc, info = self._vec.step(a.reshape(1))
        self._done = bool(term[0] or trunc[0])
        return self._first(obs), float(r[0]), bool(term[0]), bool(trunc[0]), self._first(info)

    def episode(self) -> dict[str, Any]:
        return self._vec.episode(0)

    def scene(self):
        return self._vec.scenes()[self._vec._sim.scene_index(0)]

    def graph(self) -> dict:
        """The current scene's graph: `positions` [n, 2] metres, `edges` [m, 2], `grid_size`."""
        return self.scene().graph()

    def close(self):
        """Releases the Rust batch (scenes, caches, threads); later calls raise
        `gymnasium.error.ClosedEnvironmentError`."""
        self._vec.close()
        super().close()


def count_arg(name: str, value, low: int = 1, high: int | None = None) -> int:
    """An integer argument in [low, high] (bools and non-integral numbers rejected), or a
    `SavnError` naming it: `num_envs=2.7` is an error, not 2; `-1` an error, not an
    OverflowError."""
    if high is None:
        high = MAX_NUM_ENVS if name == "num_envs" else 2**63 - 1
    ok = isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
    if not ok and isinstance(value, float | np.floating) and float(value).is_integer():
        ok, value = True, int(value)
    if not ok:
        raise SavnError(f"`{name}`: expected an integer in {low}..={high}, got {value!r}")
    if not low <= int(value) <= high:
        raise SavnError(f"`{name}`: expected an integer in {low}..={high}, got {int(value)}")
    return int(value)


MAX_NUM_ENVS = 4096
"""Most envs in one batch (the core's limit, docs/limits.md)."""


def make_env(config=None, episodes=None, overrides=()) -> SavnEnv:
    return SavnEnv(config, episodes=episodes, overrides=overrides)


def make_vector_env(config=None, num_envs=4, episodes=None, overrides=()) -> SavnVectorEnv:
    return SavnVectorEnv(config, num_envs, episodes=episodes, overrides=overrides)
