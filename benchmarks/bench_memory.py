"""Memory of the running stack over time: `adhesion up` at N times real time, the resident set of
every process sampled each few seconds. Goal: flat (bounded history windows everywhere).

Run: python benchmarks/bench_memory.py [--minutes 2] [--speed 4]   (an hour: --minutes 60 --speed 1)
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from services.bus.sessions import free_port


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except FileNotFoundError:
        pass
    return float("nan")


def children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def names(pid: int) -> str:
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        return cmd[3].decode() if len(cmd) > 3 else "?"
    except FileNotFoundError:
        return "?"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=2.0)
    ap.add_argument("--speed", type=float, default=4.0)
    ap.add_argument("--every", type=float, default=10.0, help="seconds between samples of the memory")
    ap.add_argument("--rotate-minutes", type=float, default=10.0, help="the dashboard's .rrd parts")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp())
    proc = subprocess.Popen([sys.executable, "-m", "services", "up", "--speed", str(args.speed), "--zenoh-port",
                             str(free_port()), "--api-port", str(free_port()), "--db", str(tmp / "m.sqlite"), "--rrd",
                             str(tmp / "m.rrd"), "--rotate-minutes", str(args.rotate_minutes)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    time.sleep(8.0)
    kids = children(proc.pid)
    labels = [names(k) for k in kids]
    print(f"{'minute':>7s} " + " ".join(f"{lbl:>10s}" for lbl in ["up", *labels]) + "   [MB resident]")
    first = None
    end = time.monotonic() + 60 * args.minutes
    try:
        while time.monotonic() < end:
            row = [rss_mb(proc.pid), *(rss_mb(k) for k in kids)]
            first = first or row
            print(
                f"{(60 * args.minutes - (end - time.monotonic())) / 60:7.2f} " + " ".join(f"{v:10.1f}" for v in row),
                flush=True,
            )
            time.sleep(args.every)
        last = [rss_mb(proc.pid), *(rss_mb(k) for k in kids)]
        print("growth  " + " ".join(f"{b - a:+10.1f}" for a, b in zip(first, last, strict=True)))
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)


if __name__ == "__main__":
    main()
