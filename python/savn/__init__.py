"""savn: Semantic AudioGoal navigation simulator and training stack.

The Rust core (`savn._sim`) generates scenes, episodes, acoustics and views; this package adds
configuration, gymnasium environments, learning and pictures.
"""

import importlib as _importlib

from savn import scene  # noqa: F401  (submodule as attribute)
from savn._sim import (
    ActionError,
    AudioError,
    ConfigError,
    DatasetError,
    InfeasibleError,
    InternalError,
    SavnError,
    SceneError,
    VisionError,
)
from savn._sim import __version__ as __version__

_importlib.import_module("savn.config")  # savn.config as an attribute

__all__ = [
    "ActionError",
    "AudioError",
    "ConfigError",
    "DatasetError",
    "InfeasibleError",
    "InternalError",
    "SavnError",
    "SceneError",
    "VisionError",
    "make_env",
    "make_vector_env",
]


def make_env(config=None, episodes=None, overrides=()):
    """A single `gymnasium.Env` over the Rust simulator (see `savn.envs.SavnEnv`).

    `config`: a YAML path, a dict or a `savn.config.Config` (None: embedded defaults);
    `episodes`: a dataset file from `savn episodes generate` (None: sample on the fly);
    `overrides`: `key.sub=value` strings."""
    from savn.envs import make_env as _make_env

    return _make_env(config, episodes=episodes, overrides=overrides)


def make_vector_env(config=None, num_envs=4, episodes=None, overrides=()):
    """A `gymnasium.vector.VectorEnv` of `num_envs` environments stepped in parallel in Rust
    (next-step autoreset; see `savn.envs.SavnVectorEnv`)."""
    from savn.envs import make_vector_env as _make_vector_env

    return _make_vector_env(config, num_envs, episodes=episodes, overrides=overrides)


_SUBMODULES = ("acoustics", "vision", "sounds", "envs", "config", "scene", "episodes")


def __getattr__(name):
    """`savn.acoustics`, `savn.vision`, ... load on first use."""
    if name in _SUBMODULES:
        return _importlib.import_module(f"savn.{name}")
    raise AttributeError(f"module 'savn' has no attribute {name!r}")
