"""The ``python -m cabra_models`` parser: every command group's subcommands, and the dispatch."""
from __future__ import annotations

import argparse
import logging
import sys

from cabra_models import __version__
from cabra_models.cli import evaluation, release, sweeps, training, transfer
from cabra_models.persistence.checkpoint import CheckpointError

__all__ = ["build_parser", "main"]

GROUPS = (training, evaluation, release, transfer, sweeps)


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command (``-q`` is taken before or after the command)."""
    import cabra_models.cli as package

    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="no progress bar or log lines")
    parser = argparse.ArgumentParser(prog="python -m cabra_models", description=package.__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar or log lines")
    parser.add_argument("--version", action="version", version=f"cabra {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        group.add_parsers(sub, common)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit status (2 for a usage error, with one ``error:`` line)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.quiet else logging.INFO, format="%(message)s")
    handler = next(g.COMMANDS[args.command] for g in GROUPS if args.command in g.COMMANDS)
    try:
        return handler(parser, args, argv)
    except (CheckpointError, FileNotFoundError) as err:
        parser.exit(2, f"{parser.prog} {args.command}: error: {err}\n")
