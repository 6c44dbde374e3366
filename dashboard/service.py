"""Dashboard service: samples and estimates from the bus into Rerun, saved as an .rrd file for
later review and, with --web, shown live in the web viewer bound to 127.0.0.1 (silent toward the
internet: dashboard.webviewer)."""

from __future__ import annotations

import argparse
import logging
import os
import queue
import subprocess
import threading
import time
from collections import deque

import numpy as np
import zenoh

from adhesion.detect import shown
from dashboard.rerun_view import AxleLogger, blueprint, open_recording
from dashboard.webviewer import WebViewer
from services import bus
from services.bus.auth import TagError, key_from, payload_of
from services.options import (
    DEFAULT_RERUN_GRPC_PORT,
    DEFAULT_RERUN_WEB_PORT,
    add_bus_key_option,
    add_bus_options,
    open_session,
)
from services.refusals import Refusals

log = logging.getLogger("adhesion.dashboard")
CURVE_EVERY = 1.0  # s between redraws of the creepage-creep force picture
SAMPLE_CHUNK = 10_000  # samples gathered per axle before they are logged: 1 s at 10 kHz, one chunk a series
ESTIMATE_CHUNK = 50  # estimates gathered per axle before they are logged (0.5 s at 100 Hz); each send is a chunk


def part_path(rrd: str, part: int) -> str:
    """The file of a session's n-th part: session.rrd, session.part2.rrd, ..."""
    if part <= 1:
        return rrd
    stem, dot, ext = rrd.rpartition(".")
    return f"{stem}.part{part}.{ext}" if dot else f"{rrd}.part{part}"


def compact_part(path: str) -> bool:
    """Merge a closed part's small chunks (``rerun rrd optimize``): live logging sends a chunk a
    series every half second; merged, a 10-minute part is tens of chunks and a sixth smaller
    (60 s of a 10 kHz axle: 660 chunks, 2.9 MB -> 34 chunks, 2.4 MB). Keeps the part as it was
    if that fails."""
    from dashboard.webviewer import ViewerMissing, find_rerun

    try:
        exe = find_rerun()
    except ViewerMissing:
        return False
    tmp = path + ".optimizing"
    done = subprocess.run([exe, "rrd", "optimize", path, "-o", tmp], capture_output=True, timeout=600, check=False)
    if done.returncode != 0 or not os.path.exists(tmp):
        log.warning("part %s not compacted: %s", path, done.stderr.decode(errors="replace")[-300:])
        if os.path.exists(tmp):
            os.remove(tmp)
        return False
    os.replace(tmp, path)
    return True


class Dashboard:
    """Logs the bus to Rerun. With ``rrd`` and ``rotate_every`` the session is saved in parts:
    closing a recording stream frees what the SDK held of it, so memory stays bounded."""

    def __init__(self, rec, session: zenoh.Session, pattern: str = bus.FLEET, rig=None, rrd: str | None = None,
                 rotate_every: float = 600.0, grpc_url: str | None = None, bus_key=None):  # fmt: skip
        from adhesion.params import load_rig

        self.rec, self.session, self.pattern = rec, session, pattern
        self.bus_key = bus_key  # what comes without the run's tag is not shown
        self.rig = rig or load_rig()
        self.rrd, self.rotate_every, self.grpc_url = rrd, rotate_every, grpc_url
        self.part = 1
        self.files = [rrd] if rrd else []
        self._part_started = time.monotonic()
        self.loggers: dict[str, AxleLogger] = {}
        self.malformed = 0
        self.unauthenticated = 0  # messages without the run's tag (refused)
        self.dropped = 0  # messages dropped because the logging loop was behind
        self.failures = 0  # messages that could not be logged (counted, the loop goes on)
        self.refusals = Refusals(log, "dashboard message")
        self._queue: queue.Queue = queue.Queue(maxsize=50_000)
        self._points: dict[str, deque] = {}
        self._pending: dict[str, list] = {}
        self._samples: dict[str, list] = {}
        self._last_curve: dict[str, float] = {}

    def _flush_samples(self, name: str) -> None:
        parts = self._samples.pop(name, [])
        if parts:
            cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if all(k in p for p in parts)}
            self._logger(name).samples(cols)

    def _on(self, sample) -> None:
        try:
            vehicle, axle, kind = bus.parse_key(str(sample.key_expr))
            if kind not in ("samples", "estimate", "alarm", "event"):
                return
            payload = payload_of(sample, self.bus_key)
            if kind == "samples":
                item = bus.decode_samples(payload).columns
            elif kind in ("estimate", "alarm", "event"):
                item = bus.decode_message(payload, kind)
            else:
                return
        except TagError as exc:
            self.unauthenticated += 1
            self.refusals("tag", str(exc))
            return
        except bus.CodecError as exc:
            self.malformed += 1
            self.refusals("codec", f"on {sample.key_expr}: {exc}")
            return
        except Exception as exc:  # a subscriber callback must not die of one message
            self.refusals("error", f"{type(exc).__name__}: {exc}")
            return
        try:
            self._queue.put_nowait((f"{vehicle}.{axle}", kind, item))
        except queue.Full:  # the viewer is behind: drop rather than hold zenoh's thread
            self.dropped += 1

    def _log_event(self, name: str, kind: str, msg: dict) -> None:
        if msg.get("t") is None:
            return
        if kind == "alarm":
            text = f"low adhesion {msg['event']}: {shown(msg['condition'])}"
            level = "WARN" if msg["event"] == "onset" else "INFO"
        else:
            text = f"{msg['event']}: {msg['detail']}"
            warn = (
                "onset",
                "reinitialised",
                "covariance_restart",
                "model_inconsistent",
                "drive_detuned",
                "overload_shed",
                "work_lowered",
                "axle_parked",
            )
            level = "WARN" if msg["event"] in warn else "INFO"
        self._logger(name).event(msg["t"], text, level)

    def _logger(self, name: str) -> AxleLogger:
        if name not in self.loggers:
            self.loggers[name] = AxleLogger(self.rec, name)
            self.rec.send_blueprint(blueprint(sorted(self.loggers)))
        return self.loggers[name]

    def _flush_estimates(self, name: str) -> None:
        rows = self._pending.pop(name, [])
        if not rows:
            return
        t = np.array([r["t"] for r in rows], float)
        cols = {
            k: np.array([np.nan if r[k] is None else r[k] for r in rows], float)
            for k in ("mu0", "creepage", "creep_force")
        }
        for k in ("mu0_low", "mu0_high", "mu_used", "speed", "speed_std"):  # the interval, the adhesion in use, a car's
            if any(r.get(k) is not None for r in rows):
                cols[k] = np.array([np.nan if r.get(k) is None else r[k] for r in rows], float)
        if "speed" in cols and "speed_std" in cols:
            cols["speed_low"] = cols["speed"] - 2 * cols["speed_std"]
            cols["speed_high"] = cols["speed"] + 2 * cols["speed_std"]
        lg = self._logger(name)
        lg.estimates(t, cols)
        pts = self._points.setdefault(name, deque(maxlen=2000))
        pts.extend(zip(cols["creepage"], cols["creep_force"], strict=True))
        if t[-1] - self._last_curve.get(name, -np.inf) >= CURVE_EVERY:
            self._last_curve[name] = t[-1]
            a = np.array(pts, float)
            lg.curve(t[-1], a[:, 0], a[:, 1], self._fit(a, rows[-1]))

    def _fit(self, a: np.ndarray, last: dict):
        """The Polach curve fitted to the recent points, at the latest rolling speed (or None)."""
        from adhesion.identify import curve_of_points

        if len(a) < 50 or last.get("omega_roller") is None or last.get("speed") is not None:  # not a car's axle
            return None
        fit, grid, force = curve_of_points(a[:, 0], a[:, 1], np.full(len(a), last["omega_roller"]), self.rig)
        return None if fit is None else np.column_stack([grid, force])

    def _rotate(self) -> None:
        for name in list(self._samples):
            self._flush_samples(name)
        for name in list(self._pending):
            self._flush_estimates(name)
        self.rec.flush()
        self.rec.disconnect()
        threading.Thread(target=compact_part, args=(self.files[-1],), daemon=True).start()
        self.part += 1
        path = part_path(self.rrd, self.part)
        self.files.append(path)
        self.rec = open_recording("adhesion", rrd=path, grpc_url=self.grpc_url)
        for lg in self.loggers.values():
            lg.rec = self.rec
            lg._styled = False
        if self.loggers:
            self.rec.send_blueprint(blueprint(sorted(self.loggers)))
        self._part_started = time.monotonic()

    def _handle(self, name: str, kind: str, item) -> None:
        if kind in ("alarm", "event"):
            self._log_event(name, kind, item)
        elif kind == "samples" and name.endswith(f".{bus.CAR}"):
            self._car_samples(name, item)
        elif kind == "samples":
            self._samples.setdefault(name, []).append(item)
            if sum(len(p["t"]) for p in self._samples[name]) >= SAMPLE_CHUNK:
                self._flush_samples(name)
        else:
            self._pending.setdefault(name, []).append(item)
            if len(self._pending[name]) >= ESTIMATE_CHUNK:
                self._flush_estimates(name)

    def _car_samples(self, name: str, cols: dict) -> None:
        """A vehicle's batch (its axles and its car together): each axle's truth and torques to its
        own logger, the car's speed to the car's."""
        vehicle = name[: -len(bus.CAR) - 1]
        prefix_names = ("true_mu0", "true_creepage", "true_creep_force", "t_e_command", "torque_limit")
        for k in range(1, 5):
            part = {"t": cols["t"]}
            part.update({n: cols[f"axle{k}_{n}"] for n in prefix_names if f"axle{k}_{n}" in cols})
            self._handle(f"{vehicle}.axle{k}", "samples", part)
        car = {n: cols[n] for n in ("t", "true_speed") if n in cols}
        self._samples.setdefault(name, []).append(car)
        if sum(len(p["t"]) for p in self._samples[name]) >= SAMPLE_CHUNK:
            self._flush_samples(name)

    def _flush_all(self) -> None:
        for name in list(self._pending):
            self._flush_estimates(name)
        for name in list(self._samples):
            self._flush_samples(name)

    def _guarded(self, what: str, fn, *args) -> None:
        """Run one step of the loop; a failure is counted and logged, never the end of the loop."""
        try:
            fn(*args)
        except Exception as exc:
            self.failures += 1
            self._pending.clear()
            self._samples.clear()
            self.refusals("error", f"{what}: {type(exc).__name__}: {exc}")

    def run(self, stop: threading.Event) -> None:
        sub = self.session.declare_subscriber(self.pattern, self._on)
        try:
            while not stop.is_set() or not self._queue.empty():
                if self.rrd and time.monotonic() - self._part_started > self.rotate_every:
                    self._guarded("rotating the .rrd", self._rotate)
                try:
                    name, kind, item = self._queue.get(timeout=0.1)
                except queue.Empty:
                    self._guarded("flushing", self._flush_all)
                    continue
                self._guarded(f"logging a {kind} of {name}", self._handle, name, kind, item)
            self._guarded("flushing", self._flush_all)
        finally:
            sub.undeclare()
            self.rec.flush()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="adhesion dashboard", description=__doc__)
    ap.add_argument("--rrd", default=f"out/session-{time.strftime('%Y%m%d-%H%M%S')}.rrd")
    ap.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1")
    ap.add_argument("--grpc-port", type=int, default=DEFAULT_RERUN_GRPC_PORT)
    ap.add_argument("--web-port", type=int, default=DEFAULT_RERUN_WEB_PORT)
    add_bus_options(ap)
    add_bus_key_option(ap)
    ap.add_argument("--rotate-minutes", type=float, default=10.0, help="a new part of the .rrd every so often")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO)
    from pathlib import Path

    Path(args.rrd).parent.mkdir(parents=True, exist_ok=True)
    viewer = WebViewer(args.grpc_port, args.web_port).start() if args.web else None  # ViewerMissing: one line
    url = f"rerun+http://127.0.0.1:{args.grpc_port}/proxy" if viewer else None
    if viewer:
        print(f"rerun web viewer    {viewer.url}", flush=True)
    rec = open_recording("adhesion", rrd=args.rrd, grpc_url=url)
    stop = threading.Event()
    with open_session(args) as session:
        dash = Dashboard(
            rec,
            session,
            rrd=args.rrd,
            rotate_every=60.0 * args.rotate_minutes,
            grpc_url=url,
            bus_key=key_from(args.key_file, "dashboard"),
        )
        try:
            dash.run(stop)
        except KeyboardInterrupt:
            stop.set()
        finally:
            dash.rec.flush()
            dash.rec.disconnect()  # closes the file sink: the .rrd gets its footer
            if viewer:
                viewer.stop()
    return 0
