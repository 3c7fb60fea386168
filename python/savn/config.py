"""Typed configuration. A config is a YAML file (see `configs/`) over embedded defaults;
`--set key.sub=value` overrides any field. Unknown keys are errors that name the key.

Sections:
- `env`: the simulator (scenes, navigation, episodes, reward, sensors, audio, vision); handed to
  the Rust core as JSON and validated there (`savn._sim.default_config_json()` lists every field);
- `sounds`: which sound bank the sources play (`synth` | `esc50` | a prepared bank folder) and
  which split of it (`heard` | `unheard`);
- `episodes`: dataset generation defaults;
- `model`: which agent and its architecture (`savn.models`);
- `ppo`: the one recurrent PPO (`savn.rl.ppo`), SoundSpaces' Replica values by default;
- `train`: frame budget, envs, evaluation and checkpoint cadence, device, threads;
- `eval`: evaluation defaults (`savn eval`);
- `extractor`: pre-training of the U-Net target extractor (`savn pretrain-extractor`);
- `run_dir`: where outputs of a command go.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any

import yaml

from savn import _sim, hrtf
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
class ModelConfig:
    """The agent (`savn.models.AGENTS`) and its architecture."""

    agent: str = "avnav-label"
    # Visual sensors the visual CNN sees, stacked as channels (rgb, depth); [] = no vision.
    visual: list[str] = field(default_factory=lambda: ["rgb"])
    hidden_size: int = 512
    # Disentanglers: features per class block (10 classes x 64 = 640) and the weight alpha of
    # the regulariser alpha * ||h (.) b||^2 on the blocks of absent classes.
    class_block: int = 64
    alpha: float = 0.01
    # How the policy decides to Stop. `supervised` (default): Stop is a separate Bernoulli head,
    # P(Stop) = sigmoid(s), trained only by the stop loss (ppo.stop_coef) towards the
    # privileged `on_target` flag at training time, the three moves a softmax trained by PPO
    # given "not Stop"; at evaluation the agent stops on its own estimate. `softmax`: one
    # 4-way softmax trained by PPO (plus the stop loss on its P(Stop) when ppo.stop_coef > 0).
    # See docs/training.md for why.
    stop_head: str = "supervised"
    # Weight of a training-time auxiliary loss (0 = off): a linear head on the actor's input
    # predicts the target's egocentric direction (cos, sin) and log(1 + distance), MSE against
    # the privileged ground truth (the target source's position and the agent's pose). Like the
    # stop loss, it shapes what the recurrent state encodes and is never read at evaluation,
    # where the agent acts on its sensors alone. See docs/training.md.
    goal_coef: float = 0.0
    # Extractor agent: the pre-trained U-Net (`savn pretrain-extractor`), frozen.
    extractor_checkpoint: str | None = None


@dataclass
class PPOConfig:
    """Recurrent PPO; defaults are SoundSpaces' Replica AV-Nav values."""

    rollout_steps: int = 150
    epochs: int = 4
    num_minibatches: int = 4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip: float = 0.1
    clip_decay: bool = True
    clip_value: bool = True
    value_coef: float = 0.5
    entropy_coef: float = 0.2
    lr: float = 2.5e-4
    adam_eps: float = 1e-5
    lr_decay: bool = True
    max_grad_norm: float = 0.5
    norm_adv: bool = True
    # Auxiliary stop loss: binary cross-entropy between the policy's P(Stop) and the privileged
    # `on_target` flag, at training time only (0 disables it). See docs/training.md.
    stop_coef: float = 1.0


@dataclass
class TrainConfig:
    frames: int = 2_000_000
    num_envs: int = 16
    seed: int = 0
    device: str = "auto"
    # Validation every `eval_every` updates on `eval_episodes` episodes of `eval_split`
    # (0: never); the best checkpoint is the one with the highest val SPL.
    eval_every: int = 20
    eval_episodes: int = 100
    eval_split: str = "val"
    checkpoint_every: int = 10
    # Wall-clock limit (minutes, 0 = none): the run stops at the first update boundary past it,
    # with a checkpoint and a validation, as if its budget were spent.
    max_minutes: float = 0.0
    # 0 = the cores this process may use; torch and rayon take turns within a step.
    torch_threads: int = 0
    env_threads: int = 0
    # torch.compile the policy for rollouts and updates (off by default: compiling takes
    # minutes and needs a C++ compiler; worth it on a GPU for long runs).
    compile: bool = False


@dataclass
class WarmupConfig:
    """Supervised warm-up of a learned agent before PPO (SAVi-style; off with `frames: 0`):
    `frames` env steps of a random walk (a uniform move, or Stop with probability
    `stop_prob`, which ends the episode and starts another), then `epochs` passes over those
    rollouts training the perception, the GRU and the goal and Stop heads on the privileged
    training targets only (goal head: `goal_coef` x MSE; Stop head: ppo.stop_coef x BCE
    towards `on_target`; plus the agent's own regulariser). No action is imitated: the three
    moves and the critic are left as initialised, PPO alone trains them. The warm-up's frames count
    in train.frames (PPO gets the rest). Needs the goal head (model.goal_coef > 0)."""

    frames: int = 0
    epochs: int = 4
    lr: float = 1e-3
    stop_prob: float = 0.02
    goal_coef: float = 1.0


@dataclass
class EvalConfig:
    episodes: int = 500
    split: str = "val"
    num_envs: int = 16
    seed: int = 0
    greedy: bool = False


@dataclass
class ExtractorConfig:
    """Pre-training of the class-conditional U-Net extractor."""

    train_examples: int = 24000
    val_examples: int = 2400
    # Sources per mixture, drawn evenly among these counts.
    num_sources: list[int] = field(default_factory=lambda: [2, 3])
    # Random actions between samples of one env (decorrelates consecutive examples).
    decorrelate_steps: int = 3
    epochs: int = 10
    batch_size: int = 64
    lr: float = 1e-3
    base_channels: int = 32
    # The ratio mask lies in [0, mask_max] (a sigmoid scaled by mask_max).
    mask_max: float = 4.0
    seed: int = 0


@dataclass
class Config:
    env: dict[str, Any] = field(default_factory=dict)
    sounds: SoundsConfig = field(default_factory=SoundsConfig)
    episodes: EpisodesConfig = field(default_factory=EpisodesConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    extractor: ExtractorConfig = field(default_factory=ExtractorConfig)
    warmup: WarmupConfig = field(default_factory=WarmupConfig)
    run_dir: str = "runs/default"

    def env_json(self) -> str:
        """The env section for the Rust core (a named head under `audio.hrtf` resolved to its
        table, `savn.hrtf`)."""
        from savn import bake

        return json.dumps(bake.resolve_env(hrtf.resolve_env(self.env)))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)


SECTIONS = {
    "sounds": SoundsConfig,
    "episodes": EpisodesConfig,
    "model": ModelConfig,
    "ppo": PPOConfig,
    "train": TrainConfig,
    "eval": EvalConfig,
    "extractor": ExtractorConfig,
    "warmup": WarmupConfig,
}


def _typed(where: str, value: Any, default: Any) -> Any:
    """`value` converted to the type of the field's `default`, or a ConfigError naming it."""
    want = type(default)
    if default is None:  # optional string fields
        if value is None or isinstance(value, str):
            return value
        raise ConfigError(f"config `{where}`: expected a string or null, got {_short(value)}")
    if want is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"config `{where}`: expected true or false, got {_short(value)}")
    if want is int:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"config `{where}`: expected an integer, got {_short(value)}")
        if isinstance(value, float) and not value.is_integer():
            raise ConfigError(f"config `{where}`: expected an integer, got {_short(value)}")
        return int(value)
    if want is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"config `{where}`: expected a number, got {_short(value)}")
        if not math.isfinite(value):
            raise ConfigError(f"config `{where}`: expected a finite number, got {_short(value)}")
        return float(value)
    if want is list:
        if not isinstance(value, list):
            raise ConfigError(f"config `{where}`: expected a list, got {_short(value)}")
        return list(value)
    if want is str:
        if not isinstance(value, str):
            raise ConfigError(f"config `{where}`: expected a string, got {_short(value)}")
        return value
    return value


def _section(name: str, cls, sec: Any):
    if not isinstance(sec, dict):
        got = "null" if sec is None else type(sec).__name__
        raise ConfigError(f"config `{name}`: expected a mapping (a section), got {got}")
    defaults = cls()
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for k, v in sec.items():
        if k not in names:
            raise ConfigError(
                f"config `{name}.{k}`: unknown key{_did_you_mean(k, names)}; expected one of: "
                f"{', '.join(sorted(names))}"
            )
        kwargs[k] = _typed(f"{name}.{k}", v, getattr(defaults, k))
    return cls(**kwargs)


def _did_you_mean(key: str, names) -> str:
    """` (did you mean `x`?)` for the known name nearest a mistyped `key`, or nothing."""
    import difflib

    near = difflib.get_close_matches(str(key), [str(n) for n in names], n=1, cutoff=0.6)
    return f" (did you mean `{near[0]}`?)" if near else ""


def default_env() -> dict[str, Any]:
    """Every env field with its default, from the Rust core; `audio.bake_dir` is `auto`
    (`savn.bake`: the user's bake folder) where the core's own default reads no bake."""
    from savn import bake

    d = json.loads(_sim.default_config_json())
    d["audio"]["bake_dir"] = bake.AUTO
    return d


def _check_keys(d: dict, defaults: dict, where: str) -> None:
    for k, v in d.items():
        if k not in defaults:
            raise ConfigError(
                f"config `{where}{k}`: unknown key{_did_you_mean(k, defaults)}; expected one of: "
                f"{', '.join(sorted(defaults))}"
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
    value = parse_yaml(raw, f"--set `{key.strip()}`") if raw.strip() else None
    if isinstance(value, str) and _NUMBER.fullmatch(value.strip()):
        # YAML 1.1 reads `1e9` (no dot) as a string; on the command line it means a number.
        value = float(value)
    return path, value


_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


def from_dict(d: dict[str, Any]) -> Config:
    """Builds a Config from a plain dict (the YAML content), validating every key."""
    d = dict(d or {})
    known = {"env", "run_dir", *SECTIONS}
    for k in d:
        if k not in known:
            raise ConfigError(
                f"config `{k}`: unknown key{_did_you_mean(k, known)}; expected one of: "
                f"{', '.join(sorted(known))}"
            )
    env = d.pop("env", {})
    if not isinstance(env, dict):
        got = "null" if env is None else type(env).__name__
        raise ConfigError(f"config `env`: expected a mapping (a section), got {got}")
    _check_keys(env, default_env(), "env.")
    env = resolve_scene_files(env, Path.cwd())
    kwargs: dict[str, Any] = {"env": env}
    for name, cls in SECTIONS.items():
        kwargs[name] = _section(name, cls, d.pop(name, {}))
    if "run_dir" in d:
        kwargs["run_dir"] = _typed("run_dir", d.pop("run_dir"), "")
        if not kwargs["run_dir"]:
            raise ConfigError("config `run_dir`: expected a folder path, got an empty string")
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
    _positive(cfg, "ppo.rollout_steps", "ppo.epochs", "ppo.num_minibatches", "train.num_envs")
    _positive(cfg, "model.hidden_size", "model.class_block", "eval.episodes", "eval.num_envs")
    _positive(cfg, "extractor.train_examples", "extractor.val_examples", "extractor.epochs")
    _positive(cfg, "extractor.batch_size", "extractor.base_channels", "train.frames")
    for key in ("ppo.gamma", "ppo.gae_lambda"):
        v = _get(cfg, key)
        if not 0.0 <= v <= 1.0:
            raise ConfigError(f"config `{key}`: expected a value in [0, 1], got {v!r}")
    for key in ("ppo.clip", "ppo.lr", "ppo.adam_eps", "ppo.max_grad_norm", "extractor.lr"):
        v = _get(cfg, key)
        if not v > 0.0:
            raise ConfigError(f"config `{key}`: expected a positive number, got {v!r}")
    for key in (
        "ppo.value_coef",
        "ppo.entropy_coef",
        "ppo.stop_coef",
        "model.alpha",
        "model.goal_coef",
        "train.max_minutes",
        "warmup.frames",
        "warmup.goal_coef",
    ):
        v = _get(cfg, key)
        if not v >= 0.0:
            raise ConfigError(f"config `{key}`: expected a number >= 0, got {v!r}")
    for key in ("train.eval_every", "train.checkpoint_every", "train.eval_episodes"):
        if _get(cfg, key) < 0:
            raise ConfigError(f"config `{key}`: expected an integer >= 0, got {_get(cfg, key)!r}")
    if cfg.train.eval_every > 0 and cfg.train.eval_episodes < 1:
        raise ConfigError(
            f"config `train.eval_episodes`: expected a positive integer while train.eval_every "
            f"> 0 (validation on), got {cfg.train.eval_episodes}"
        )
    for key in ("train.torch_threads", "train.env_threads", "extractor.decorrelate_steps"):
        if _get(cfg, key) < 0:
            raise ConfigError(f"config `{key}`: expected an integer >= 0, got {_get(cfg, key)!r}")
    _positive(cfg, "warmup.epochs")
    if not cfg.warmup.lr > 0.0:
        raise ConfigError(f"config `warmup.lr`: expected a positive number, got {cfg.warmup.lr!r}")
    if not 0.0 <= cfg.warmup.stop_prob < 1.0:
        raise ConfigError(
            f"config `warmup.stop_prob`: expected a value in [0, 1), got {cfg.warmup.stop_prob!r}"
        )
    if cfg.warmup.frames > 0 and cfg.model.goal_coef <= 0:
        raise ConfigError(
            "config `warmup.frames`: the warm-up trains the goal head, which needs "
            "model.goal_coef > 0"
        )
    if cfg.warmup.frames >= cfg.train.frames:
        raise ConfigError(
            f"config `warmup.frames`: {cfg.warmup.frames} leaves no PPO frames of "
            f"train.frames ({cfg.train.frames}); the warm-up counts in the budget"
        )
    for key in ("train.eval_split", "eval.split"):
        if _get(cfg, key) not in ("train", "val", "test"):
            raise ConfigError(
                f"config `{key}`: expected train, val or test, got {_get(cfg, key)!r}"
            )
    if cfg.train.device not in ("auto", "cpu") and not cfg.train.device.startswith("cuda"):
        raise ConfigError(
            f"config `train.device`: expected auto, cpu or cuda[:N], got {cfg.train.device!r}"
        )
    if cfg.model.stop_head not in ("supervised", "softmax"):
        raise ConfigError(
            f"config `model.stop_head`: expected supervised or softmax, got {cfg.model.stop_head!r}"
        )
    if cfg.model.stop_head == "supervised" and cfg.ppo.stop_coef <= 0:
        raise ConfigError(
            "config `ppo.stop_coef`: must be > 0 with model.stop_head: supervised (nothing "
            "else trains the Stop head); use model.stop_head: softmax for PPO-only Stop"
        )
    for i, v in enumerate(cfg.model.visual):
        if v not in ("rgb", "depth"):
            raise ConfigError(f"config `model.visual[{i}]`: expected rgb or depth, got {v!r}")
    if not cfg.extractor.num_sources or any(
        not isinstance(n, int) or n < 1 for n in cfg.extractor.num_sources
    ):
        raise ConfigError(
            f"config `extractor.num_sources`: expected a list of source counts >= 1, "
            f"got {cfg.extractor.num_sources!r}"
        )
    if not cfg.extractor.mask_max > 0:
        raise ConfigError(
            f"config `extractor.mask_max`: expected a positive number, got "
            f"{cfg.extractor.mask_max!r}"
        )
    # The Rust core checks the env section's types and ranges, naming the field.
    _sim.check_env_config(cfg.env_json())


def _get(cfg: Config, key: str):
    sec, name = key.split(".")
    return getattr(getattr(cfg, sec), name)


def _positive(cfg: Config, *keys: str) -> None:
    for key in keys:
        v = _get(cfg, key)
        if v < 1:
            raise ConfigError(f"config `{key}`: expected a positive integer, got {v!r}")


def env_value(cfg: Config, key: str):
    """An env field (dotted, e.g. `episode.num_sources`) as the core resolves it: the config's
    value, else the core's default (one source of defaults)."""
    cur: Any = cfg.env
    dflt: Any = default_env()
    for k in key.split("."):
        dflt = dflt[k]
        cur = cur.get(k) if isinstance(cur, dict) else None
    return dflt if cur is None else cur


class _UniqueKeyLoader(yaml.SafeLoader):
    """A safe loader that rejects a key given twice in one mapping (PyYAML keeps the last one
    silently, so a repeated `ppo:` section would drop the first one's fields)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if not isinstance(key, (str, int, float, bool, type(None))):
                continue  # the base constructor reports unhashable keys
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key `{key}`", key_node.start_mark
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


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
        base = read_yaml_mapping(Path(path))
        if isinstance(base.get("env"), dict):
            # A config file's scene files are relative to the file's folder; `--set` values
            # and dicts are relative to the working directory (`from_dict`).
            base["env"] = anchor_scene_files(base["env"], Path(path).parent)
    base = apply_overrides(base, overrides)
    return from_dict(base)


SCENE_SPLITS = ("train", "val", "test")
_GLOB_CHARS = re.compile(r"[*?\[]")


def anchor_scene_files(env: dict, folder: Path) -> dict:
    """`env` with the relative entries of its scene file lists joined to `folder` (a config
    file's), nothing checked yet: `--set` may still replace them (`resolve_scene_files`
    checks and expands what is left). Returns a copy where anything changes."""
    import os

    return _map_scene_lists(
        env,
        lambda split, entries: [
            os.path.normpath(Path(folder) / Path(e).expanduser())
            if isinstance(e, str) and e.strip()
            else e
            for e in entries
        ],
    )


def _map_scene_lists(env: dict, fn) -> dict:
    """`env` with each list under `env.scenes.{train,val,test}` replaced by `fn(split, list)`
    (a copy; `env` itself when it has no scenes mapping)."""
    scenes = env.get("scenes")
    if not isinstance(scenes, dict):
        return env
    out = dict(scenes)
    for split in SCENE_SPLITS:
        entries = scenes.get(split)
        if isinstance(entries, list):
            out[split] = fn(split, entries)
    return {**env, "scenes": out}


def resolve_scene_files(env: dict, folder: Path) -> dict:
    """`env` with the scene file lists of `env.scenes.{train,val,test}` (`scenes.name:
    files`) made absolute: a relative entry is relative to `folder`; an entry naming an
    existing file is that file; otherwise an entry with `*`, `?` or `[` is a glob (`**`
    recursive), replaced by the files it matches sorted by path. A pattern matching nothing
    or a missing file is a ConfigError naming the entry (`env.scenes.train[2]`) and the path.
    Already absolute lists come back unchanged, so a run's saved config resolves to itself.
    Symbolic links are kept as named. Returns a copy where anything changes; values of other
    types are left for the core to name."""
    import glob
    import os

    def resolve(split: str, entries: list) -> list:
        files: list[Any] = []
        for k, entry in enumerate(entries):
            if not isinstance(entry, str) or not entry.strip():
                files.append(entry)  # the core names the type or the empty path
                continue
            where = f"config `env.scenes.{split}[{k}]`"
            p = Path(entry).expanduser()
            p = p if p.is_absolute() else Path(folder) / p
            full = os.path.normpath(os.path.abspath(p))
            if os.path.isfile(full):
                files.append(full)
            elif _GLOB_CHARS.search(entry):
                found = sorted(
                    os.path.normpath(os.path.abspath(m))
                    for m in glob.glob(full, recursive=True)
                    if os.path.isfile(m)
                )
                if not found:
                    raise ConfigError(f"{where}: the pattern {entry!r} ({full}) matches no file")
                files.extend(found)
            elif os.path.exists(full):
                raise ConfigError(f"{where}: {full} is not a file; expected a scene JSON file")
            else:
                raise ConfigError(f"{where}: {full}: no such file; expected a scene JSON file")
        return files

    return _map_scene_lists(env, resolve)


def apply_overrides(base: dict, overrides) -> dict:
    """`base` (a config dict, changed in place and returned) with `key.sub=value` overrides."""
    for item in overrides:
        keys, value = _parse_override(item)
        cur = base
        for k in keys[:-1]:
            nxt = cur.setdefault(k, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set `{item}`: `{k}` is not a section")
            cur = nxt
        cur[keys[-1]] = value
    return base


MAX_CONFIG_BYTES = 1 << 20
"""Largest config file (or `--set` value) read, in bytes."""
MAX_CONFIG_NODES = 100_000
"""Most YAML nodes a config may hold once its aliases are expanded (an alias bomb of a few
hundred bytes would otherwise expand to gigabytes)."""


def _expanded_nodes(root, where: str) -> int:
    """Nodes of a composed YAML document with its aliases expanded, counted without expanding
    them (each node's count once, memoised); ConfigError past MAX_CONFIG_NODES or on a cycle."""
    sizes: dict[int, int] = {}
    stack = [(root, False)]
    active: set[int] = set()
    while stack:
        node, done = stack.pop()
        nid = id(node)
        if nid in sizes:
            continue
        if isinstance(node, yaml.SequenceNode):
            kids = list(node.value)
        elif isinstance(node, yaml.MappingNode):
            kids = [x for pair in node.value for x in pair]
        else:
            kids = []
        if not done:
            if nid in active:
                raise ConfigError(f"{where}: a YAML alias refers to itself (a recursive value)")
            active.add(nid)
            stack.append((node, True))
            stack.extend((k, False) for k in kids if id(k) not in sizes)
            continue
        active.discard(nid)
        n = 1 + sum(sizes.get(id(k), 0) for k in kids)
        if n > MAX_CONFIG_NODES:
            raise ConfigError(
                f"{where}: more than {MAX_CONFIG_NODES} YAML values once its aliases are "
                "expanded (an alias bomb?)"
            )
        sizes[nid] = n
    return sizes.get(id(root), 0)


def parse_yaml(text: str, where: str):
    """YAML text parsed with the duplicate-key check, its size and its expanded size bounded
    before anything is built; ConfigError naming `where`."""
    if len(text) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{where}: {len(text)} bytes, more than the {MAX_CONFIG_BYTES} allowed")
    loader = _UniqueKeyLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _expanded_nodes(node, where)
        return loader.construct_document(node)
    except yaml.YAMLError as e:
        raise ConfigError(f"{where}: invalid YAML: {e}") from None
    except RecursionError:
        raise ConfigError(f"{where}: YAML nested too deeply") from None
    finally:
        loader.dispose()


def read_yaml_mapping(p: Path) -> dict:
    """A config file's top-level mapping (an empty file: {}), checked and bounded."""
    p = Path(p)
    if not p.is_file():
        raise FileNotFoundError(f"config file {p}: not found{_configs_here()}")
    if p.stat().st_size > MAX_CONFIG_BYTES:
        raise ConfigError(
            f"config file {p}: {p.stat().st_size} bytes, more than the {MAX_CONFIG_BYTES} allowed"
        )
    base = parse_yaml(p.read_text(), f"config file {p}")
    if base is None:
        return {}
    if not isinstance(base, dict):
        raise ConfigError(f"config file {p}: expected a mapping at the top level")
    return base


def _configs_here() -> str:
    """`; the configs that exist: ...` (in the working directory's configs/ and in that of
    the source checkout this package runs from), for a missing config file's error."""
    found: dict[str, str] = {}
    for d in (Path("configs"), Path(__file__).resolve().parents[2] / "configs"):
        if d.is_dir():
            for f in sorted(d.glob("*.yaml")):
                found.setdefault(f.name, str(f))
    return f"; the configs that exist: {', '.join(found.values())}" if found else ""


def _short(value: Any, n: int = 120) -> str:
    r = repr(value)
    return r if len(r) <= n else r[:n] + f"... ({len(r)} characters)"
