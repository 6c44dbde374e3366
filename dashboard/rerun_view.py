"""The Rerun dashboard: a blueprint with one panel per axle, and loggers that send batches.

Per axle: mu0 (estimate against truth where known), creepage, creep force, the torque
command and its limit, as time series over a cursor-relative window, and the
creepage-creep force points with the fitted Polach curve. Everything goes out in columns
(`send_columns`): a 10 kHz stream needs batches.
"""

from __future__ import annotations

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

WINDOW = 20.0  # s of history the time series show, behind the cursor
TIMELINE = "time"


def _window():
    return [
        rrb.VisibleTimeRange(
            TIMELINE,
            start=rrb.TimeRangeBoundary.cursor_relative(seconds=-WINDOW),
            end=rrb.TimeRangeBoundary.cursor_relative(),
        )
    ]


def axle_panel(axle: str):
    series = [
        rrb.TimeSeriesView(origin=f"{axle}/{name}", name=f"{axle}: {label}", time_ranges=_window())
        for name, label in (
            ("mu0", "mu0, estimate and truth"),
            ("creepage", "creepage [-]"),
            ("creep_force", "creep force [N]"),
            ("torque", "torque command and limit [N m]"),
        )
    ]
    return rrb.Horizontal(
        rrb.Vertical(*series),
        rrb.Vertical(
            rrb.Spatial2DView(origin=f"{axle}/curve", name=f"{axle}: creepage [%] - creep force [N]"),
            rrb.TextLogView(origin=f"{axle}/events", name=f"{axle}: alarms and events"),
            row_shares=[3, 1],
        ),
        column_shares=[3, 2],
    )


def vehicle_panel(vehicle: str, axles: list[str]):
    """A vehicle (docs/VEHICLE.md): its speed, the estimate (with 2 sigma) against the truth, over
    its axles side by side, each with its creepage and its friction (mu0 of the contact, the
    adhesion it used, mu0's estimate where it slips)."""
    columns = [
        rrb.Vertical(
            rrb.TimeSeriesView(origin=f"{a}/creepage", name=f"{a.split('.')[-1]}: creepage [-]", time_ranges=_window()),
            rrb.TimeSeriesView(origin=f"{a}/mu0", name=f"{a.split('.')[-1]}: friction [-]", time_ranges=_window()),
            rrb.TextLogView(origin=f"{a}/events", name=f"{a.split('.')[-1]}: alarms"),
            row_shares=[2, 2, 1],
        )
        for a in axles
    ]
    return rrb.Vertical(
        rrb.TimeSeriesView(
            origin=f"{vehicle}.car/speed", name=f"{vehicle}: speed [m/s], estimate and truth", time_ranges=_window()
        ),
        rrb.Horizontal(*columns),
        row_shares=[1, 3],
        name=vehicle,
    )


def blueprint(axles: list[str]) -> rrb.Blueprint:
    """A tab per rig axle and one per vehicle (its car and axles together, side by side)."""
    cars = sorted(a[: -len(".car")] for a in axles if a.endswith(".car"))
    panels = [vehicle_panel(v, [a for a in axles if a.startswith(f"{v}.") and a != f"{v}.car"]) for v in cars]
    panels += [axle_panel(a) for a in axles if not any(a.startswith(f"{v}.") for v in cars)]
    panels = panels or [rrb.TextDocumentView(origin="/", name="waiting for axles")]
    return rrb.Blueprint(rrb.Tabs(*panels) if len(panels) > 1 else panels[0], collapse_panels=True)


def open_recording(app_id: str = "adhesion", rrd: str | None = None, grpc_url: str | None = None):
    """A recording stream saved to ``rrd`` and/or sent to a viewer at ``grpc_url``.

    Both at once through set_sinks: save() and connect_grpc() each replace the stream's sink,
    so calling both left the .rrd empty while the web viewer was in use."""
    rec = rr.RecordingStream(app_id)
    sinks = ([rr.FileSink(rrd)] if rrd else []) + ([rr.GrpcSink(grpc_url)] if grpc_url else [])
    if sinks:
        rec.set_sinks(*sinks)
    return rec


def _send(rec, path: str, t: np.ndarray, y: np.ndarray) -> None:
    y = np.asarray(y, float)
    keep = np.isfinite(y)
    if keep.any():
        rec.send_columns(
            path,
            indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(t, float)[keep])],
            columns=rr.Scalars.columns(scalars=y[keep]),
        )


class AxleLogger:
    """Logs one axle's samples and estimates to a recording stream."""

    SAMPLE_SERIES = {
        "true_mu0": "mu0/truth",
        "true_creepage": "creepage/truth",
        "true_creep_force": "creep_force/truth",
        "t_e_command": "torque/command",
        "torque_limit": "torque/limit",
        "true_speed": "speed/truth",  # a vehicle's car
    }
    ESTIMATE_SERIES = {
        "mu0": "mu0/estimate",
        "creepage": "creepage/estimate",
        "creep_force": "creep_force/estimate",
        # a vehicle's axle: the adhesion it used; the car: its speed and 2 sigma about it
        # the published interval of mu0 (its ends: a band; the top absent where unbounded)
        "mu0_low": "mu0/interval_low",
        "mu0_high": "mu0/interval_high",
        "mu_used": "mu0/adhesion_used",
        "speed": "speed/estimate",
        "speed_low": "speed/minus_2_sigma",
        "speed_high": "speed/plus_2_sigma",
    }

    def __init__(self, rec, axle: str, decimate: int = 20):
        self.rec, self.axle, self.decimate = rec, axle, max(1, decimate)
        self._styled = False

    def _style(self) -> None:
        for path, colour in (("mu0/truth", [0, 0, 0]), ("torque/limit", [200, 30, 30]), ("speed/truth", [0, 0, 0])):
            self.rec.log(f"{self.axle}/{path}", rr.SeriesLines(colors=[colour], names=[path]), static=True)
        self._styled = True

    def samples(self, columns: dict[str, np.ndarray]) -> None:
        if not self._styled:
            self._style()
        t = np.asarray(columns["t"], float)[:: self.decimate]
        for col, path in self.SAMPLE_SERIES.items():
            if col in columns:
                _send(self.rec, f"{self.axle}/{path}", t, np.asarray(columns[col], float)[:: self.decimate])

    def estimates(self, t: np.ndarray, columns: dict[str, np.ndarray]) -> None:
        if not self._styled:
            self._style()
        for col, path in self.ESTIMATE_SERIES.items():
            if col in columns:
                _send(self.rec, f"{self.axle}/{path}", t, columns[col])

    def event(self, t: float, text: str, level: str = "INFO") -> None:
        """An alarm or event (sensor fault, filter restart) on the axle's timeline."""
        self.rec.set_time(TIMELINE, duration=float(t))
        self.rec.log(f"{self.axle}/events", rr.TextLog(text, level=level))

    def curve(self, t: float, creepage: np.ndarray, force: np.ndarray, fitted: np.ndarray | None = None) -> None:
        """The recent creepage-creep force points (creepage in per cent) and the fitted curve."""
        self.rec.set_time(TIMELINE, duration=float(t))
        pts = np.column_stack([100 * np.asarray(creepage, float), -np.asarray(force, float)])  # y down in 2D views
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        self.rec.log(f"{self.axle}/curve/points", rr.Points2D(pts, radii=0.15))
        if fitted is not None and len(fitted):
            line = np.column_stack([100 * fitted[:, 0], -fitted[:, 1]])
            self.rec.log(f"{self.axle}/curve/fit", rr.LineStrips2D([line], colors=[[220, 120, 0]]))
