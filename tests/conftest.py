import hashlib
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# one numba cache per state of the library's sources, as the Makefile keys it: numba notices a
# change to a kernel's own file, not to the kernels it inlines from another
_SOURCES = hashlib.sha1(b"".join(p.read_bytes() for p in sorted((ROOT / "adhesion").rglob("*.py")))).hexdigest()
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache" / _SOURCES[:12]))
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402

from adhesion.params import load_rig  # noqa: E402


@pytest.fixture(scope="session")
def rig():
    return load_rig()


@pytest.fixture(scope="session")
def rig_text():
    from adhesion.params import default_rig_path

    return default_rig_path().read_text()


def stop_process(proc, grace: float = 10.0) -> None:
    """Ctrl-C a started service (or `up`), and kill it if it has not gone within ``grace`` s."""
    import signal
    import subprocess

    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def wait_for(what: str, check, timeout: float, poll: float = 0.05, hint: str = ""):
    """check()'s first true value, polled until ``timeout`` s; AssertionError naming ``what`` after."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out waiting for {what}{hint}")
