"""How long `adhesion up` takes to show its first axle (the first estimate answered by the API,
from the command's start, warm kernel cache) and to stop on Ctrl-C (SIGINT), with the machine
busy or not.

Run: python benchmarks/up_stop.py [--times 3] [--load]   (--load runs benchmarks/soak.py beside it)
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

from services.bus.sessions import free_port


def one_stop(folder: Path) -> tuple[float, float]:
    """(s from the command to its first estimate on the API, s from Ctrl-C to its exit)."""
    zport, aport = free_port(), free_port()
    started, first = time.monotonic(), None
    up = subprocess.Popen([sys.executable, "-m", "services", "up", "--zenoh-port", str(zport), "--api-port",
                           str(aport), "--db", str(folder / "s.sqlite"), "--rrd", str(folder / "s.rrd")],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:  # until estimates flow: the whole stack is busy
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{aport}/axles/axle1/friction", timeout=2) as r:
                t = json.loads(r.read())["t"]
                first = first if first is not None or t is None else time.monotonic() - started
                if t is not None and t > 3.0:
                    break
        except OSError:
            pass
        time.sleep(0.2)
    t0 = time.monotonic()
    up.send_signal(signal.SIGINT)
    up.wait(timeout=30)
    return first if first is not None else float("nan"), time.monotonic() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--times", type=int, default=3)
    ap.add_argument("--load", action="store_true", help="run an 8-axle soak beside it")
    args = ap.parse_args()
    load = None
    if args.load:
        load = subprocess.Popen([sys.executable, str(Path(__file__).with_name("soak.py")), "--axles", "8",
                                 "--minutes", str(1.5 * args.times)], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)  # fmt: skip
        time.sleep(20)
    try:
        with tempfile.TemporaryDirectory() as d:
            runs = [one_stop(Path(d) / f"run{k}") for k in range(args.times) if (Path(d) / f"run{k}").mkdir() is None]
    finally:
        if load is not None:
            # Ctrl-C, so the soak stops its own services too (SIGTERM left its estimators running)
            load.send_signal(signal.SIGINT)
            load.wait(timeout=60)
    busy = " (under an 8-axle soak)" if args.load else ""
    print("first axle [s] " + ", ".join(f"{a:.2f}" for a, _ in runs) + busy)
    print("stop times [s] " + ", ".join(f"{b:.2f}" for _, b in runs) + busy)


if __name__ == "__main__":
    main()
