"""``ssins``: command-line front end (subcommand style).

Each subcommand lives in its own module under ``space_stable_ins.commands``
with ``add_parser(subparsers)`` registering it and setting ``func``.
"""

import argparse
import importlib
import sys

COMMANDS = ("run", "run_default", "reproduce", "graph", "raw", "allan", "bag", "compare",
            "budget", "montecarlo", "covariance", "attribute", "report", "study")


class CommandError(Exception):
    """A user-facing error: printed without a traceback, exit status 2."""


def build_parser():
    parser = argparse.ArgumentParser(prog="ssins", description=__doc__.splitlines()[0])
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
    from .core.platform import PlatformError
    from .core.scenario import ScenarioError
    try:
        return args.func(args) or 0
    except (CommandError, ScenarioError, FileNotFoundError, BagError, PlatformError) as exc:
        print(f"ssins {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:       # Ctrl-C in a long batch, study or Monte Carlo run
        print(f"ssins {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
