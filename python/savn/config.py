"""Typed configuration. A config is a YAML file (see `configs/`) over embedded defaults;
`--set key.sub=value` overrides any field. Unknown keys are errors that name the key.

Sections:
- `env`: the simulator (scenes, navigation, episodes, reward, sensors, audio, vision); handed to
  the Rust core as JSON and validated there (`savn._sim.default_config_json()` lists every field);
- `sounds`: which sound bank the sources play (`synth` | `esc50` | a prepared bank folder) and
  which split of it (`heard` | `unheard`);
- `episodes`: dataset generation defaults;
- `run_dir`: where outputs of a command go.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import yaml

from savn import _sim
from savn._sim import ConfigError


@dataclass
class SoundsConfig:
    """The sound bank: `bank` is `synth` (embedded, the default), `esc50` (prepared with
    `savn data esc50`, found at `path` or `data/esc50-bank`) or a path to a prepared bank."""

    bank: str = "synth"
    path: str | None = None
    # heard: every clip in every split; unheard: per class 8:1:1 disjoint train/val/test clips.
    split: str = "heard"
    seed: int = 0


@dataclass
class EpisodesConfig:
    num: int = 2000
    seed: int = 0
    out: str | None = None


@dataclass
class Config:
    env: dict[str, Any] = field(default_factory=dict)
    sounds: SoundsConfig = field(default_factory=SoundsConfig)
    episodes: EpisodesConfig = field(default_factory=EpisodesConfig)
    run_dir: str = "runs/default"
    # Sections owned by later stages (train, eval, ...) are kept as plain dicts.
    extra: dict[str, Any] = field(default_factory=dict)

    def env_json(self) -> str:
        return json.dumps(self.env)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        extra = d.pop("extra")
        d.update(extra)
        return d


SECTIONS = {"sounds": SoundsConfig, "episodes": EpisodesConfig}
EXTRA_SECTIONS = ("train", "eval", "model", "ppo", "extractor")


def default_env() -> dict[str, Any]:
    """Every env field with its default, from the Rust core."""
    return json.loads(_sim.default_config_json())


def _check_keys(d: dict, defaults: dict, where: str) -> None:
    for k, v in d.items():
        if k not in defaults:
            raise ConfigError(
                f"config `{where}{k}`: unknown key; expected one of: {', '.join(sorted(defaults))}"
            )
        if isinstance(v, dict) and isinstance(defaults[k], dict):
            _check_keys(v, defaults[k], f"{where}{k}.")


def _parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise ConfigError(f"--set `{item}`: expected key=value, e.g. env.episode.num_sources=3")
    key, _, raw = item.partition("=")
    path = [p for p in key.strip().split(".") if p]
    if not path:
        raise ConfigError(f"--set `{item}`: empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as e:
        raise ConfigError(f"--set `{item}`: cannot parse value: {e}") from None
    return path, value


def from_dict(d: dict[str, Any]) -> Config:
    """Builds a Config from a plain dict (the YAML content), validating every key."""
    d = dict(d or {})
    known = {"env", "run_dir", *SECTIONS, *EXTRA_SECTIONS}
    for k in d:
        if k not in known:
            raise ConfigError(
                f"config `{k}`: unknown key; expected one of: {', '.join(sorted(known))}"
            )
    env = d.pop("env", None) or {}
    if not isinstance(env, dict):
        raise ConfigError(f"config `env`: expected a mapping, got {type(env).__name__}")
    _check_keys(env, default_env(), "env.")
    kwargs: dict[str, Any] = {"env": env, "extra": {}}
    for name, cls in SECTIONS.items():
        sec = d.pop(name, None) or {}
        if not isinstance(sec, dict):
            raise ConfigError(f"config `{name}`: expected a mapping, got {type(sec).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        for k in sec:
            if k not in names:
                raise ConfigError(
                    f"config `{name}.{k}`: unknown key; expected one of: {', '.join(sorted(names))}"
                )
        kwargs[name] = cls(**sec)
    if "run_dir" in d:
        kwargs["run_dir"] = str(d.pop("run_dir"))
    kwargs["extra"] = d
    cfg = Config(**kwargs)
    validate(cfg)
    return cfg


def validate(cfg: Config) -> None:
    if cfg.sounds.split not in ("heard", "unheard"):
        raise ConfigError(
            f"config `sounds.split`: expected heard or unheard, got {cfg.sounds.split!r}"
        )
    if not isinstance(cfg.episodes.num, int) or cfg.episodes.num < 1:
        raise ConfigError(
            f"config `episodes.num`: expected a positive integer, got {cfg.episodes.num!r}"
        )
    # The Rust core checks the env section's types and ranges, naming the field.
    _sim.check_env_config(json.dumps(cfg.env))


def load_config(
    path: str | PathLike | dict | Config | None = None, overrides: list[str] | tuple = ()
) -> Config:
    """Loads a config: embedded defaults, then the YAML file (or dict), then `overrides`
    (`key.sub=value` strings, values parsed as YAML)."""
    if isinstance(path, Config):
        base = path.to_dict()
    elif isinstance(path, dict):
        base = copy.deepcopy(path)
    elif path is None:
        base = {}
    else:
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"config file {p}: not found")
        try:
            base = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as e:
            raise ConfigError(f"config file {p}: invalid YAML: {e}") from None
        if not isinstance(base, dict):
            raise ConfigError(f"config file {p}: expected a mapping at the top level")
    for item in overrides:
        keys, value = _parse_override(item)
        cur = base
        for k in keys[:-1]:
            nxt = cur.setdefault(k, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set `{item}`: `{k}` is not a section")
            cur = nxt
        cur[keys[-1]] = value
    return from_dict(base)
