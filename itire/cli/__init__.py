"""The ``itire`` command: one module per subcommand (cf. cantools).

Each module in :data:`COMMANDS` defines ``add_subparser(subparsers)`` which registers its
parser and sets ``func=`` to a callable taking the parsed namespace and returning an exit
code. An :class:`~itire.errors.ItireError` becomes one line on stderr and its exit code
(2 for bad input); ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from itire import __version__
from itire.errors import ItireError

# Subcommand modules, in the order ``itire --help`` lists them.
COMMANDS: tuple[str, ...] = (
    "simulate",
    "paper",
    "query",
    "run",
    "demo",
    "report",
    "monitor",
    "estimate",
    "calibrate",
    "sync",
    "config",
    # (one line per command: add yours on its own line)
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="itire",
        description="Data acquisition and tire-force monitoring for a strain-gauge intelligent tire.",
    )
    parser.add_argument("--version", action="version", version=f"itire {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"itire.cli.{name}").add_subparser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    logging.captureWarnings(True)
    try:
        return int(args.func(args) or 0)
    except ItireError as exc:
        if args.debug:
            raise
        from itire.redact import redact_text

        print(f"itire {args.command}: error: {redact_text(str(exc))}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"itire {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
