"""`adhesion up`: the stack as processes on loopback, stopped by Ctrl-C within 3 s."""

import json
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request

from services.zsession import free_port


def children_of(pid):
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def test_up_serves_the_friction_and_stops_on_ctrl_c(tmp_path):
    zport, aport = free_port(), free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "up", "--speed", "4", "--zenoh-port", str(zport), "--api-port",
         str(aport), "--db", str(tmp_path / "s.sqlite"), "--rrd", str(tmp_path / "s.rrd")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        friction = None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{aport}/axles/axle1/friction", timeout=2) as r:
                    friction = json.loads(r.read())
                    if friction["t"] > 3.0:
                        break
            except (urllib.error.URLError, ConnectionError, OSError):
                pass
            time.sleep(0.3)
        assert friction is not None and friction["t"] > 3.0
        # water (0.08), excited by load case 3: within 0.03 of the truth
        assert abs(friction["mu0"] - 0.08) < 0.03 and friction["condition"] in ("low", "very_low")
        kids = children_of(proc.pid)
        assert len(kids) == 4
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
        assert time.monotonic() - t0 < 3.5
        for pid in kids:
            assert not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] == "Z"
        assert proc.returncode == 0
        assert (tmp_path / "s.rrd").stat().st_size > 10_000  # the dashboard saved the session
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
