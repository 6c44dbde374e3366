"""Re-adhesion over the bus, as it runs live: N simulated axles (one source process each), a
router, and the estimator service in its own process, commands signed with the run's key.

Each source runs a programme in real time with the drive's slip loop under the estimator's
commands, and reports from its own books: the truth's peak creepage, the commands it took and
refused as stale, the lapses to its fallback, the steps with no limit at all (must be 0), and
the sample-to-command latency it saw (from sending a batch to taking the command computed
from it). Printed as one row per run; ``--json`` writes them.

Run: python benchmarks/bus_control.py [--axles 1 8] [--scenario oil_patch] [--duration 8]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from services.bus.auth import write_key_file
from services.bus.sessions import free_port, open_router


def run(axles: int, scenario: str, duration: float, overrides: list[str], processes: int) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    folder = Path(tempfile.mkdtemp(prefix="adhesion-bus-control-"))
    key = ["--command-key-file", str(write_key_file(folder / "command.key"))]
    cli = [sys.executable, "-m", "services"]
    log = open(folder / "services.log", "w", buffering=1)
    ready = [folder / f"estimator{p}.ready" for p in range(processes)]
    ests = [
        subprocess.Popen(
            [*cli, "estimate", "--connect", endpoint, *key, "--vehicle", f"bench{p}", "--ready-file", str(ready[p])],
            stdout=log,
            stderr=log,
        )
        for p in range(processes)
    ]
    sources = []
    try:
        deadline = time.monotonic() + 300  # a cold numba cache compiles first
        while not all(r.exists() for r in ready):
            if time.monotonic() > deadline or any(e.poll() is not None for e in ests):
                raise RuntimeError(f"the estimator did not get ready; see {folder / 'services.log'}")
            time.sleep(0.1)
        books = [folder / f"axle{k}.json" for k in range(axles)]
        sets = [x for o in overrides for x in ("--set", o)]
        sources = [subprocess.Popen([*cli, "acquire", "--connect", endpoint, *key, "--vehicle", f"bench{k % processes}",
                                     "--axle", f"axle{k}", "--scenario", scenario, "--set", f"duration={duration}",
                                     *sets, "--stats-json", str(books[k])], stdout=log, stderr=log)
                   for k in range(axles)]  # fmt: skip
        for s in sources:
            s.wait(timeout=duration * 20 + 300)
        rows = [json.loads(b.read_text()) for b in books]
    finally:
        for p in (*sources, *ests):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
        router.close()
        log.close()
    lat = [r["command_latency_ms"] for r in rows]
    return {
        "axles": axles,
        "scenario": scenario,
        "peak_creepage": max(r["peak_creepage"] for r in rows),
        "commands": sum(r["commands"] for r in rows),
        "commands_stale": sum(r["commands_stale"] for r in rows),
        "lapses": sum(r["lapses"] for r in rows),
        "unbounded_steps": sum(r["unbounded"] for r in rows),
        "latency_p50_ms": max(x["p50"] for x in lat),
        "latency_p99_ms": max(x["p99"] for x in lat),
        "latency_max_ms": max(x["max"] for x in lat),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--axles", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--scenario", default="oil_patch")
    ap.add_argument("--duration", type=float, default=8.0, help="s of programme")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override")
    ap.add_argument("--processes", type=int, default=2, help="estimator processes (axles split between them)")
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    results = []
    for n in args.axles:
        print(f"{n} axle(s) of {args.scenario}, {args.duration:g} s in real time ...", file=sys.stderr, flush=True)
        r = run(n, args.scenario, args.duration, args.set, min(args.processes, n))
        results.append(r)
        print(
            "  "
            + ", ".join(
                f"{k} {v:.4g}" if isinstance(v, float) and math.isfinite(v) else f"{k} {v}" for k, v in r.items()
            ),
            flush=True,
        )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
