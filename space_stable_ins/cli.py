"""``ssins``: command-line front end (subcommand style).

Each subcommand lives in its own module under ``space_stable_ins.commands``
with ``add_parser(subparsers)`` registering it and setting ``func``.
"""

from __future__ import annotations

import argparse
import errno
import functools
import importlib
import os
import sys
from typing import NoReturn

COMMANDS = ("run", "run_default", "reproduce", "graph", "raw", "allan", "bag", "compare",
            "budget", "montecarlo", "covariance", "attribute", "report", "study")


class CommandError(Exception):
    """A user-facing error: printed without a traceback, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage block): ``ssins run: error: ... (see ssins run --help)``."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def one_line(exc: object) -> str:
    """An error's text on one line (a library's message may span several), control characters escaped."""
    text = "; ".join(x.strip() for x in str(exc).splitlines() if x.strip()) or type(exc).__name__
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


@functools.cache
def build_parser(only: str | None = None) -> Parser:
    """The ``ssins`` parser (built once per process: parsing does not change it); with ``only`` (a module of
    COMMANDS) just that command's, so ``ssins report ...`` does not import the batch engine of the others."""
    parser = Parser(prog="ssins", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMANDS if only is None else (only,):
        try:
            module = importlib.import_module(f"space_stable_ins.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"space_stable_ins.commands.{name}":
                raise
            continue
        module.add_parser(sub)
    if only is not None and not sub.choices:        # that command is not installed: the full list in the error
        return build_parser()
    return parser


def _command_module(argv: list[str] | None) -> str | None:
    """The module of COMMANDS that argv's first word names (``run-default``: run_default), else None (``ssins
    --help``, a typo: the full parser lists every command)."""
    words = sys.argv[1:] if argv is None else argv
    name = words[0].replace("-", "_") if words else ""
    return name if name in COMMANDS and name.replace("_", "-") == words[0] else None


USER_ERRORS = (("space_stable_ins.bags.errors", "BagError"), ("space_stable_ins.checks", "InputError"),
               ("space_stable_ins.core.platform", "PlatformError"), ("space_stable_ins.core.scenario", "ScenarioError"))


def _user_errors() -> tuple[type[BaseException], ...]:
    """The exceptions printed as one line with exit status 2. Evaluated when one is raised, from the modules
    loaded by then: a class whose module was never imported cannot have been raised, and a light command
    (``ssins report``) does not import the numba-compiled platform model just to name its error."""
    loaded = (getattr(sys.modules[module], name) for module, name in USER_ERRORS if module in sys.modules)
    return (CommandError, FileNotFoundError, *loaded)


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser(_command_module(argv)).parse_args(argv)    # imports command modules: Ctrl-C may come here
    except KeyboardInterrupt:
        print("ssins: interrupted", file=sys.stderr)
        return 130
    try:
        return args.func(args) or 0
    except _user_errors() as exc:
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
