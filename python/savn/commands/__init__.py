"""Subcommands of the `savn` CLI. Each module defines `register(subparsers)` and is listed in
`savn.cli.COMMAND_MODULES`; a feature adds its commands by adding a module here."""
