"""``ssins``: command-line front end (subcommand style).

Each subcommand lives in its own module under ``space_stable_ins.commands``
with ``add_parser(subparsers)`` registering it and setting ``func``.
"""

import argparse
import errno
import functools
import importlib
import os
import sys

COMMANDS = ("run", "run_default", "reproduce", "graph", "raw", "allan", "bag", "compare",
            "budget", "montecarlo", "covariance", "attribute", "report", "study")


class CommandError(Exception):
    """A user-facing error: printed without a traceback, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage block): ``ssins run: error: ... (see ssins run --help)``."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def one_line(exc):
    """An error's text on one line (a library's message may span several), control characters escaped."""
    text = "; ".join(x.strip() for x in str(exc).splitlines() if x.strip()) or type(exc).__name__
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


@functools.cache
def build_parser():
    """The ``ssins`` parser (built once per process: parsing does not change it)."""
    parser = Parser(prog="ssins", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"space_stable_ins.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"space_stable_ins.commands.{name}":
                raise
            continue
        module.add_parser(sub)
    return parser


def main(argv=None):
    try:
        args = build_parser().parse_args(argv)      # imports every command module: Ctrl-C may come here
    except KeyboardInterrupt:
        print("ssins: interrupted", file=sys.stderr)
        return 130
    from .bags.errors import BagError
    from .checks import InputError
    from .core.platform import PlatformError
    from .core.scenario import ScenarioError
    try:
        return args.func(args) or 0
    except (CommandError, InputError, ScenarioError, FileNotFoundError, BagError, PlatformError) as exc:
        print(f"ssins {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:       # Ctrl-C in a long batch, study or Monte Carlo run
        print(f"ssins {args.command}: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:          # a write that failed (disk full, the output gone): a runtime failure
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"ssins {args.command}: FAILED: {where}{exc.strerror or one_line(exc)}"
              + (f" ({errno.errorcode.get(exc.errno, exc.errno)})" if exc.errno else ""), file=sys.stderr)
        return 1
    except Exception as exc:        # a bug: one line for the user, SSINS_DEBUG=1 for the traceback
        if os.environ.get("SSINS_DEBUG"):
            raise
        print(f"ssins {args.command}: internal error: {type(exc).__name__}: {one_line(exc)} "
              "(SSINS_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
