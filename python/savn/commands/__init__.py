"""Subcommands of the `savn` CLI. Each module defines `register(groups)` and is listed in
`savn.cli.COMMAND_MODULES`; a feature adds its commands by adding a module here."""

from __future__ import annotations

import argparse


def add_config_args(p: argparse.ArgumentParser) -> None:
    """`--config FILE` and repeatable `--set key.sub=value`."""
    p.add_argument("--config", "-c", default=None, help="YAML config (default: embedded defaults)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config field, e.g. --set env.episode.num_sources=3 (repeatable)",
    )


def config_from_args(args: argparse.Namespace, extra: list[str] | None = None):
    """The config of a command: file, then the command's own flags (`extra`), then --set."""
    from savn.config import load_config

    return load_config(args.config, [*(extra or []), *args.overrides])


def add_bench_parser(
    groups, name: str, help: str, description: str, *, steps: int, steps_help: str, out: str
) -> argparse.ArgumentParser:
    """`savn bench NAME` for an env benchmark, with the flags they all share: the config
    flags, `--envs`, `--steps` and `--out` (JSON results)."""
    p = groups["bench"].add_parser(name, help=help, description=description)
    add_config_args(p)
    p.add_argument("--envs", type=positive_int, default=16, help="envs in the batch")
    p.add_argument("--steps", type=positive_int, default=steps, help=steps_help)
    p.add_argument("--out", "-o", default=out, help="JSON results")
    return p


def add_scene_args(p: argparse.ArgumentParser, seed: int = 0) -> None:
    """`--kind` and `--seed` of a generated scene (for commands that work on one scene)."""
    p.add_argument(
        "--kind", default="apartment", help="layout kind: apartment, office, hotel, room"
    )
    p.add_argument("--seed", type=int, default=seed, help=f"layout seed (default {seed})")


def _int_arg(text: str, low: int, what: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer {what}, got {text!r}") from None
    if v < low:
        raise argparse.ArgumentTypeError(f"expected an integer {what}, got {v}")
    return v


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (argparse names the flag in its error)."""
    return _int_arg(text, 1, ">= 1")


def nonneg_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _int_arg(text, 0, ">= 0")


def device_arg(name: str, flag: str = "--device"):
    """The torch device a command's `--device` names (auto, cpu, cuda[:N]), checked against
    this machine: a ConfigError naming `flag` (not the config field the flag may set)."""
    import torch

    from savn import ConfigError

    text = str(name)
    kind, _, index = text.partition(":")
    if text not in ("auto", "cpu") and not (kind == "cuda" and (not index or index.isdigit())):
        raise ConfigError(f"{flag} {text!r}: expected auto, cpu or cuda[:N]")
    if text == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if kind == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(
                f"{flag} {text}: CUDA is not available on this machine (use {flag} cpu or auto)"
            )
        if index and int(index) >= torch.cuda.device_count():
            raise ConfigError(
                f"{flag} {text}: this machine has {torch.cuda.device_count()} CUDA device(s)"
            )
    return torch.device(text)
