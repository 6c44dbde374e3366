"""The recording source: a docs/recording.md file published as sample batches at its own pace or faster.

A recording cannot take torque limits; commands are not listened to."""

from __future__ import annotations

import argparse
import math
import threading
import time

import zenoh

from services import bus
from services.bus.auth import signed_publisher
from services.bus.sessions import reliable_publisher
from services.sources.base import SourceStats

NAME = "replay"


class ReplaySource:
    """A recording file (docs/recording.md) published as sample batches at its own pace or faster.

    A recording cannot take torque limits; commands are not listened to."""

    def __init__(
        self,
        path: str,
        vehicle: str,
        axle: str,
        session: zenoh.Session,
        batch: float = 0.01,
        speed: float = 1.0,
        bus_key=None,
    ):
        from adhesion.recording import read_recording

        self.rec = read_recording(path)
        self.vehicle, self.axle, self.session = vehicle, axle, session
        self.batch, self.speed, self.bus_key = batch, speed, bus_key
        self.stats = SourceStats()

    def run(self, stop: threading.Event | None = None) -> SourceStats:
        stop = stop or threading.Event()
        t = self.rec["t"]
        n = max(1, int(round(self.batch * self.rec.rate)))
        pub = reliable_publisher(self.session, bus.key(self.vehicle, self.axle, "samples"), self.bus_key)
        status = signed_publisher(self.session, bus.key(self.vehicle, self.axle, "status"), self.bus_key)
        try:
            start = time.monotonic()
            for seq, lo in enumerate(range(0, len(t), n)):
                if stop.is_set():
                    break
                batch = {k: v[lo : lo + n] for k, v in self.rec.columns.items() if k in bus.COLUMN_ID}
                pub.put(bus.encode_samples(batch, seq))
                self.stats.batches += 1
                self.stats.samples += len(batch["t"])
                if math.isfinite(self.speed):
                    wait = start + (t[min(lo + n, len(t) - 1)] - t[0]) / self.speed - time.monotonic()
                    if wait > 0:
                        stop.wait(wait)
            status.put(bus.encode_message("status", self.vehicle, self.axle, 0, t=float(t[-1]), state="finished"))
        finally:
            pub.undeclare()
            status.undeclare()
        return self.stats


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--replay", metavar="RECORDING", help="publish a recording file instead of simulating")


def selected(args: argparse.Namespace) -> bool:
    return bool(args.replay)


def from_args(args: argparse.Namespace, session: zenoh.Session) -> ReplaySource:
    from services.bus.auth import key_from

    return ReplaySource(
        args.replay, args.vehicle, args.axle, session, args.batch, args.speed, bus_key=key_from(args.key_file, "source")
    )
