"""What a Zenoh put costs alone and in a burst, as the estimator service's outbox puts them.

A client session connected to a router (in this process) puts estimate-sized messages (468 B)
and signed-command-sized ones (197 B, reliable and blocking) to a subscriber in another
process, in groups of 1, 2, 4, 8 and 32 pairs with 1 ms between groups, as an estimator serving
many axles does between its filter calls. Printed per put: the CPU of the putting thread and
of the whole process (zenoh's writer threads and the router's forwarding included, and the
1 ms sleeps, which weigh most on the rows of one pair), side by side in one run.

Run: python benchmarks/bench_puts.py [--pairs 3000]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

SUBSCRIBER = r"""
import sys, zenoh
sys.path.insert(0, sys.argv[2])
from services.bus.sessions import session_config
with zenoh.open(session_config("client", connect=[sys.argv[1]])) as s:
    sub = s.declare_subscriber("adhesion/**", lambda sample: None)
    print("ready", flush=True)
    sys.stdin.read()
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=3000, help="estimate and command pairs per group size")
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import zenoh

    from services.bus.sessions import free_port, open_router, reliable_publisher, session_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    root = str(Path(__file__).resolve().parents[1])
    sub = subprocess.Popen(
        [sys.executable, "-c", SUBSCRIBER, endpoint, root], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    assert sub.stdout.readline().strip() == "ready"
    session = zenoh.open(session_config("client", connect=[endpoint]))
    estimates = [session.declare_publisher(f"adhesion/bench/axle{i}/estimate") for i in range(32)]
    commands = [reliable_publisher(session, f"adhesion/bench/axle{i}/command") for i in range(32)]
    estimate, command = b"e" * 468, b"c" * 197
    time.sleep(0.5)  # the routes form (a warm-up, not a measurement)
    print("| pairs a group | caller's CPU a put [us] | process's CPU a put [us] |\n| --- | --- | --- |")
    try:
        for group in (1, 2, 4, 8, 32):
            groups = max(1, args.pairs // group)
            caller = 0.0
            process0 = time.process_time()
            for _ in range(groups):
                c0 = time.thread_time()
                for j in range(group):
                    estimates[j].put(estimate)
                    commands[j].put(command, attachment=b"t" * 32)
                caller += time.thread_time() - c0
                time.sleep(1e-3)
            puts = 2 * groups * group
            process = time.process_time() - process0
            print(f"| {group} | {caller / puts * 1e6:.1f} | {process / puts * 1e6:.1f} |", flush=True)
    finally:
        sub.stdin.close()
        sub.wait(10)
        session.close()
        router.close()


if __name__ == "__main__":
    main()
