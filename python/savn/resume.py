"""`savn train --resume`: the run continues as recorded.

The recorded config is the one the checkpoint carries (what ran). A resume may be asked with a
config (`--config FILE`, else the run directory's `config.yaml`) and flags (`--set`, `--frames`,
`--seed`, ...): the resolved request is compared field by field with the recorded config, and
any difference outside `CHANGEABLE` is refused, naming the fields and both values. The
changeable fields (budget, wall-clock limit, validation and checkpoint cadence, threads) are
taken from the request, so a run that stopped on a bad value that only a later step read (say
`train.eval_episodes`) resumes with it repaired.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from savn import ConfigError

# Fields a resume may change: they decide how long the run goes on, how often it validates and
# saves, and how many threads it uses, never what a finished update computed.
CHANGEABLE = (
    "train.frames",
    "train.max_minutes",
    "train.eval_every",
    "train.checkpoint_every",
    "train.eval_episodes",
    "train.torch_threads",
    "train.env_threads",
    "env.num_threads",
)
# Not part of what ran: where outputs go by default (the run directory is --run-dir).
IGNORED = ("run_dir",)

HELP = (
    "continue the run in --run-dir as recorded; only these fields may differ from what ran "
    "(via --frames, --set, --config or an edit of RUN/config.yaml): "
    + ", ".join(CHANGEABLE)
    + " (and --no-progress); any other difference is refused, naming the fields"
)


@dataclass
class ResumeRequest:
    """What a resume was asked with: a config file (None: the run directory's config.yaml)
    and `key=value` overrides (the command's flags, then --set)."""

    config: str | None = None
    overrides: list[str] = field(default_factory=list)


def _flat(d: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(d, dict):
        return {prefix.rstrip("."): d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _resolved(d: dict) -> dict[str, Any]:
    """A config dict flattened to dotted keys, the env section over the core's defaults (so a
    field left out and the same field at its default compare equal)."""
    from savn.config import default_env

    d = dict(d)
    env = _deep_merge(default_env(), d.pop("env", None) or {})
    flat = _flat(d)
    flat.update(_flat(env, "env."))
    return flat


def _read_yaml(path: Path) -> dict:
    from savn.config import read_yaml_mapping

    return read_yaml_mapping(path)


def requested_dict(request: ResumeRequest, recorded: dict, run_dir: Path) -> dict:
    """The config dict a resume asks for: the file (or RUN/config.yaml, else the recorded
    config) with the overrides applied, unvalidated."""
    from savn.config import apply_overrides

    if request.config is not None:
        base = _read_yaml(Path(request.config))
    elif (run_dir / "config.yaml").is_file():
        base = _read_yaml(run_dir / "config.yaml")
    else:
        base = copy.deepcopy(recorded)
    return apply_overrides(base, request.overrides)


def resumed_config(recorded: dict, run_dir, request: ResumeRequest | None, frames=None):
    """The config a resume continues with: `recorded` with the changeable fields of the
    request; ConfigError naming every other field the request changes."""
    from savn.config import apply_overrides, from_dict
    from savn.train import prepare_config

    run_dir = Path(run_dir)
    overrides = list(request.overrides) if request is not None else []
    if frames is not None:
        overrides.append(f"train.frames={int(frames)}")
    if request is None:
        want = apply_overrides(copy.deepcopy(recorded), overrides)
        source = "the recorded config"
    else:
        want = requested_dict(ResumeRequest(request.config, overrides), recorded, run_dir)
        source = f"--config {request.config}" if request.config else f"{run_dir / 'config.yaml'}"
    # The request as the run would have resolved it (defaults, the agent's sensors), checked.
    want_cfg = prepare_config(from_dict(copy.deepcopy(want)))
    want_flat = _resolved(want_cfg.to_dict())
    # What ran, over today's defaults (a field added since the run was recorded ran at its
    # default, so it compares equal to a request that leaves it out).
    from savn.config import Config

    have_flat = _resolved(_deep_merge(Config().to_dict(), recorded))
    changed = []
    for k in sorted(set(want_flat) | set(have_flat)):
        if k in CHANGEABLE or k in IGNORED:
            continue
        a, b = have_flat.get(k, "<absent>"), want_flat.get(k, "<absent>")
        if a != b:
            changed.append(f"{k}: ran with {a!r}, asked {b!r}")
    if changed:
        raise ConfigError(
            f"--resume of {run_dir}: the request ({source} and the flags) changes what ran: "
            + "; ".join(changed)
            + ". A resume continues the run as recorded; only "
            + ", ".join(CHANGEABLE)
            + " may change (start a new run in another --run-dir for the rest)"
        )
    out = copy.deepcopy(recorded)
    for k in CHANGEABLE:
        sec, _, name = k.partition(".")
        if k == "env.num_threads":
            # An explicit request wins; else the thread count resolves anew on this machine.
            env = out.setdefault("env", {})
            if "num_threads" in (want.get("env") or {}):
                env["num_threads"] = want["env"]["num_threads"]
            else:
                env.pop("num_threads", None)
            continue
        out.setdefault(sec, {})[name] = getattr(getattr(want_cfg, sec), name)
    return from_dict(out)


def recorded_from_yaml(run_dir) -> dict | None:
    """RUN/config.yaml as a dict (the run as recorded before its first checkpoint), or None."""
    p = Path(run_dir) / "config.yaml"
    if not p.is_file():
        return None
    return _read_yaml(p)


__all__ = ["CHANGEABLE", "HELP", "ResumeRequest", "recorded_from_yaml", "resumed_config"]
