"""CorrView entry point.

``python main.py`` (or the ``corrview`` console script) with no sub-command opens the viewer on the bundled
sample pair; sub-commands do command-line work: ``match``, ``batch``, ``info``, ``train``, ``evaluate``
(matcher) and ``view``, ``render`` (viewer). ``python main.py --help`` lists them.
"""
from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    """The parser of every sub-command; building it imports no torch, matplotlib, Qt or VTK (handlers import what
    they need when they run)."""
    import app.cli
    import matcher.cli
    from matcher.cli.common import PROG

    parser = argparse.ArgumentParser(prog=PROG, description="Dense 3D shape correspondence: match, inspect, export.")
    parser.add_argument("--version", action="version", version=f"{PROG} {_version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    matcher.cli.register(subparsers)
    app.cli.register(subparsers)
    return parser


def _version() -> str:
    import matcher

    return matcher.__version__


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        import app.cli

        return app.cli.run_gui([])
    args = build_parser().parse_args(argv)
    if args.command is None:
        import app.cli

        return app.cli.run_gui([])
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
