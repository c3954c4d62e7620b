"""Locate installed data (config/*.yaml, msg_defs/*.msg) of space_stable_ins.

Works for a colcon/ament install, a source checkout and a plain pip install.
No ROS import at module import time.
"""
import sys
from pathlib import Path

PACKAGE = 'space_stable_ins'


def _has_data(path):
    return (path / 'config').is_dir() and (path / 'msg_defs').is_dir()


def share_dir():
    """Return the directory that contains ``config/`` and ``msg_defs/``."""
    # 1. ament index (colcon install, or a venv on AMENT_PREFIX_PATH)
    try:
        from ament_index_python.packages import get_package_share_directory
        candidate = Path(get_package_share_directory(PACKAGE))
        if _has_data(candidate):
            return candidate
    except Exception:  # not importable, or package not in the index
        pass
    # 2. source checkout (also `pip install -e .`)
    candidate = Path(__file__).resolve().parents[1]
    if (candidate / 'msg_defs').is_dir():
        return candidate
    # 3. plain `pip install .`: data_files land under sys.prefix/share/<pkg>
    return Path(sys.prefix) / 'share' / PACKAGE


def config_path(name):
    """Path of a config file, e.g. ``config_path('default.yaml')``."""
    return share_dir() / 'config' / name


def msg_defs_dir():
    """Directory holding the .msg definitions."""
    return share_dir() / 'msg_defs'
