"""adhesion: wheel-rail adhesion estimation from traction-motor signals (after Zhao 2013)."""

import hashlib
import os
from pathlib import Path


def _numba_cache_dir() -> str:
    """One compiled-kernel cache per state of the library's sources, however the package is
    started (make run, a plain `adhesion up`, the tests): numba notices a change to a kernel's own
    file, not to the kernels it inlines from another, so the sources' hash keys the folder. In a
    source tree it lies beside the package (.numba_cache/, as the Makefile's); installed, in the
    user's cache."""
    package = Path(__file__).resolve().parent
    digest = hashlib.sha1(b"".join(p.read_bytes() for p in sorted(package.rglob("*.py")))).hexdigest()[:12]
    tree = package.parent
    base = tree / ".numba_cache" if (tree / "pyproject.toml").exists() else Path.home() / ".cache" / "adhesion-numba"
    return str(base / digest)


os.environ.setdefault("NUMBA_CACHE_DIR", _numba_cache_dir())  # before anything imports numba

from adhesion.params import ParameterError, Rig, load_rig  # noqa: E402

__all__ = ["ParameterError", "Rig", "load_rig"]
__version__ = "0.1.0"
