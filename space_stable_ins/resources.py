"""Locate installed data (config/*.yaml, msg_defs/*.msg) of space_stable_ins, and the shipped scenarios.

Works for a colcon/ament install, a source checkout and a plain pip install.
No ROS import at module import time.
"""

from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = 'space_stable_ins'
#: the file of config/ that holds node parameters, not a scenario
NODE_PARAMETERS = 'nodes.yaml'


def _has_data(path):
    return (path / 'config').is_dir() and (path / 'msg_defs').is_dir()


def share_dir() -> Path:
    """Return the directory that contains ``config/`` and ``msg_defs/``."""
    # 1. ament index (colcon install, or a venv on AMENT_PREFIX_PATH)
    try:
        from ament_index_python.packages import get_package_share_directory
        candidate = Path(get_package_share_directory(PACKAGE))
        if _has_data(candidate):
            return candidate
    except Exception:  # noqa: BLE001 - not importable, or package not in the index (any of its errors)
        pass
    # 2. source checkout (also `pip install -e .`)
    candidate = Path(__file__).resolve().parents[1]
    if (candidate / 'msg_defs').is_dir():
        return candidate
    # 3. plain `pip install .`: data_files land under sys.prefix/share/<pkg>
    return Path(sys.prefix) / 'share' / PACKAGE


def config_path(name: str) -> Path:
    """Path of a config file, e.g. ``config_path('default.yaml')``."""
    return share_dir() / 'config' / name


def msg_defs_dir() -> Path:
    """Directory holding the .msg definitions."""
    return share_dir() / 'msg_defs'


def shipped_scenarios() -> dict[str, Path]:
    """{name: path} of the scenarios in config/ (``default``, ``paper_168h``, ...), by name."""
    config = share_dir() / 'config'
    return {p.stem: p for p in sorted(config.glob('*.yaml')) if p.name != NODE_PARAMETERS}


def expand_user(path: str | Path) -> Path:
    """``Path(path).expanduser()``; a ``~user`` that names nobody stays as written (as a shell leaves it), so
    the file check that follows names it, instead of pathlib's RuntimeError."""
    try:
        return Path(path).expanduser()
    except RuntimeError:
        return Path(path)


def scenario_path(name_or_path: str | Path) -> Path:
    """The file of a scenario given as a path or as the name of a shipped one (``default``, ``paper_168h.yaml``).

    An existing file, or anything with a directory part, is a path; a bare name that is not a file here is
    looked up among :func:`shipped_scenarios` (returned unchanged when it is none of them).
    """
    path = expand_user(name_or_path)
    try:
        if path.exists() or path.parent != Path('.'):
            return path
    except (OSError, ValueError):           # a name too long, a NUL byte: the loader says so
        return path
    stem = path.stem if path.suffix in ('.yaml', '.yml') else path.name
    return shipped_scenarios().get(stem, path)

