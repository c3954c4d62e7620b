"""The pinned type checker (mypy, settings in mypy.ini) passes on the typed public API packages."""
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_mypy_clean():
    mypy = Path(sys.executable).parent / "mypy"
    exe = str(mypy) if mypy.exists() else shutil.which("mypy")
    assert exe, "mypy is not installed (it is pinned in requirements.txt)"
    # the packages come from mypy.ini's `files`; its incremental cache (.mypy_cache) makes a rerun ~1 s
    r = subprocess.run([exe, "--config-file", str(ROOT / "mypy.ini")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
