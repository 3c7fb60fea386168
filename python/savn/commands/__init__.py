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
