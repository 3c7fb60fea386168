"""The `savn` command. Subcommands live in `savn.commands.*`; each module's `register(groups)`
adds its parsers to the top level (`groups["top"]`) or to a group (`groups["viz"]`,
`groups["bench"]`, `groups["data"]`, `groups["episodes"]`) and sets `func` on each parser."""

from __future__ import annotations

import argparse
import importlib
import sys

# Feature modules that contribute commands (order = order in --help).
COMMAND_MODULES = [
    "savn.commands.episodes",
    "savn.commands.data",
    "savn.commands.vision",
    "savn.commands.audio",
    "savn.commands.train",
    "savn.commands.results",
    "savn.commands.soak",
]

GROUPS = {
    "episodes": "episode datasets (generate, show)",
    "data": "sound banks (ESC-50 preparation, the synthetic bank)",
    "viz": "pictures: scenes, fields, views, sounds",
    "bench": "benchmarks (results printed and written as JSON)",
    "acoustics": "acoustic precomputation (bake the ray-traced tails of a scene set)",
}


def build_parser() -> argparse.ArgumentParser:
    from savn import __version__

    parser = argparse.ArgumentParser(
        prog="savn",
        description="Semantic AudioGoal navigation: simulator, training and evaluation.",
    )
    parser.add_argument("--version", action="version", version=f"savn {__version__}")
    top = parser.add_subparsers(dest="command", metavar="COMMAND")
    groups = {"top": top}
    for name, help_text in GROUPS.items():
        p = top.add_parser(name, help=help_text, description=help_text)
        groups[name] = p.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND")
        p.set_defaults(func=_group_help(p))
    for mod in COMMAND_MODULES:
        importlib.import_module(mod).register(groups)
    return parser


def _group_help(p: argparse.ArgumentParser):
    def show(_args) -> int:
        p.print_help()
        return 2

    return show


def main(argv: list[str] | None = None) -> int:
    from savn import SavnError

    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (SavnError, ValueError, OSError) as e:
        # OSError: a missing input, an --out that is a folder, a full disk, no permission.
        print(f"savn: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("savn: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
