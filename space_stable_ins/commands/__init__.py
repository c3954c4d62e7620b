"""Subcommands of the ``ssins`` command line (one module each)."""
