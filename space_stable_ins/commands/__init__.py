"""Subcommands of the ``ssins`` command line (one module each)."""

import argparse
from typing import TypeAlias

#: what each module's ``add_parser`` registers its subcommand on (``ssins``'s subparsers)
Subparsers: TypeAlias = "argparse._SubParsersAction[argparse.ArgumentParser]"
