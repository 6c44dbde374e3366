"""How fast /health answers under client load: the real stack (`adhesion up`, one axle on the
simulator), then /health probed while clients load the API: none; many that read the estimate
routes as fast as they can (in a process of their own); live streams (SSE) that never read;
both. Issue 37 asks for 100 ms under any client load.

    python benchmarks/health_latency.py [--probes 200] [--stalled 60] [--readers 8]

Prints p50 / p99 / max per load and writes docs/benchmarks/health-latency.json (machine-written).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.bus.sessions import free_port  # noqa: E402


def get(port: int, path: str, timeout: float = 10.0) -> int | None:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=timeout) as r:
            r.read()
            return r.status
    except Exception:  # noqa: BLE001 - a load client counts failures, nothing more
        return None


def probe(port: int, n: int) -> dict:
    """n probes of /health, 20 ms apart: latency percentiles [ms] and the statuses seen."""
    took, codes = [], {}
    for _ in range(n):
        start = time.perf_counter()
        code = get(port, "/health")
        took.append(1e3 * (time.perf_counter() - start))
        codes[str(code)] = codes.get(str(code), 0) + 1
        time.sleep(0.02)
    a = np.asarray(took)
    return {
        "p50_ms": round(float(np.percentile(a, 50)), 2),
        "p99_ms": round(float(np.percentile(a, 99)), 2),
        "max_ms": round(float(a.max()), 2),
        "statuses": codes,
    }


def stalled_streams(port: int, n: int) -> list[socket.socket]:
    """n live streams opened and never read (their server-side queues fill and are evicted)."""
    socks = []
    for _ in range(n):
        s = socket.create_connection(("127.0.0.1", port))
        s.sendall(f"GET /stream HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nAccept: text/event-stream\r\n\r\n".encode())
        socks.append(s)
    return socks


def _read_flat_out(port: int, n: int, stop) -> None:
    def loop():
        while not stop.is_set():
            get(port, "/axles/axle1/friction")
            get(port, "/axles")

    threads = [threading.Thread(target=loop, daemon=True) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def readers(port: int, n: int):
    """n clients reading the estimate routes flat out, in a process of their own: in the probing
    process their threads would hold the probe's own GIL, and its latency would be theirs.
    Returns the event that stops them."""
    stop = multiprocessing.Event()
    multiprocessing.Process(target=_read_flat_out, args=(port, n, stop), daemon=True).start()
    return stop


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--probes", type=int, default=200)
    ap.add_argument("--stalled", type=int, default=60, help="live streams that never read (the cap is 64)")
    ap.add_argument("--readers", type=int, default=8, help="clients reading the estimate routes flat out")
    ap.add_argument("--out", default="docs/benchmarks/health-latency.json")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="adhesion-health-"))
    aport, zport = free_port(), free_port()
    up = subprocess.Popen([sys.executable, "-m", "services", "up", "--api-port", str(aport), "--zenoh-port",
                           str(zport), "--db", str(tmp / "s.sqlite"), "--rrd", str(tmp / "s.rrd")],
                          stdout=open(tmp / "up.log", "w"), stderr=subprocess.STDOUT)  # fmt: skip
    results = {}
    try:
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and get(aport, "/axles/axle1/friction") != 200:
            time.sleep(0.5)
        print("stack up; probing", file=sys.stderr)
        results["idle"] = probe(aport, args.probes)
        stop = readers(aport, args.readers)
        results[f"{args.readers} readers flat out"] = probe(aport, args.probes)
        stop.set()
        time.sleep(1.0)
        socks = stalled_streams(aport, args.stalled)
        results[f"{args.stalled} streams that never read"] = probe(aport, args.probes)
        stop = readers(aport, args.readers)
        results["both"] = probe(aport, args.probes)
        stop.set()
        for s in socks:
            s.close()
    finally:
        up.terminate()
        try:
            up.wait(30)
        except subprocess.TimeoutExpired:
            up.kill()
    for load, r in results.items():
        print(
            f"{load:34s} p50 {r['p50_ms']:7.2f} ms  p99 {r['p99_ms']:7.2f} ms  max {r['max_ms']:7.2f} ms  "
            f"{r['statuses']}"
        )
    Path(args.out).write_text(json.dumps({"probes": args.probes, "loads": results}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
