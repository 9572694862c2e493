"""The ``corrview`` command line of the matcher: ``match``, ``batch``, ``info``, ``evaluate`` and ``train``.

Each sub-command lives in a module of its own (:mod:`matcher.cli.commands` for match/batch/info,
:mod:`matcher.cli.evaluate`, :mod:`matcher.cli.train`) that declares its options without importing anything heavy;
its handler imports the matcher, torch or matplotlib when it runs, so that building the parser (and ``--help``)
stays fast. The matcher's own options are declared once in :mod:`matcher.cli.options`; the program name, exit codes
and one-line errors are in :mod:`matcher.cli.common`. The library never imports this package.

``register(subparsers)`` adds the commands to an argparse sub-parser group (``main.py`` adds the viewer's beside
them); each handler, ``args.func(args)``, returns the exit code: 0 success, 1 some pairs failed, 2 bad input (one
``corrview: error: ...`` line on stderr), 130 interrupted. ``main(argv)`` runs a parser holding only these commands.
"""

from __future__ import annotations

import argparse
import importlib.util

from matcher.cli import commands
from matcher.cli.common import PROG
from matcher.cli.options import add_matcher_options, matcher_options

__all__ = ["register", "build_parser", "main", "add_matcher_options", "matcher_options"]

_OPTIONAL_COMMANDS = (
    ("matcher.learning.training", "matcher.cli.train"),
    ("matcher.benchmark.evaluation", "matcher.cli.evaluate"),
)
"""Commands offered only where the library module they run is installed: (library module, CLI module)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``match``, ``batch``, ``info`` (and ``train``/``evaluate`` when their modules exist) to ``subparsers``."""
    commands.register(subparsers)
    for library_module, cli_module in _OPTIONAL_COMMANDS:
        if importlib.util.find_spec(library_module) is not None:
            importlib.import_module(cli_module).register(subparsers)


def build_parser() -> argparse.ArgumentParser:
    """An argparse parser holding only the matcher's sub-commands."""
    parser = argparse.ArgumentParser(prog=PROG, description="Dense 3D shape correspondence.")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` (default: sys.argv[1:]) and run the chosen sub-command; returns the exit code."""
    args = build_parser().parse_args(argv)
    return args.func(args)
