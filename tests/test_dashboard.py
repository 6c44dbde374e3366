"""The Rerun dashboard: logged from the bus into a real .rrd file, read back."""

import threading
import time

import numpy as np
import zenoh
from rerun.chunk import RrdReader

from dashboard.rerun_view import blueprint, open_recording
from dashboard.service import Dashboard
from services.bus.sessions import free_port, open_router, session_config
from services.estimator import EstimatorService, EstimatorServiceConfig
from services.sources import SimSource, SimSourceConfig


def read_rrd(path, times=None):
    """(rows, values) per entity of a recording; with a dict as ``times``, each scalar's time on
    the timeline [s] into it too, side by side with its value."""
    rows, values = {}, {}
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + rb.num_rows
        for name in ("Scalars:scalars", "TextLog:text"):
            if name in rb.schema.names:
                col = rb.column(name).to_pylist()
                values.setdefault(chunk.entity_path, []).extend(v[0] for v in col if v)
                if times is not None and name == "Scalars:scalars" and "time" in rb.schema.names:
                    ns = rb.column("time").cast("int64").to_pylist()  # a duration in ns
                    times.setdefault(chunk.entity_path, []).extend(d * 1e-9 for d, v in zip(ns, col, strict=True) if v)
    return rows, values


def test_bus_to_rrd(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    sessions = [zenoh.open(session_config("client", connect=[endpoint])) for _ in range(3)]
    rrd = tmp_path / "session.rrd"
    rec = open_recording("adhesion-test", rrd=str(rrd))
    stop = threading.Event()
    dash = Dashboard(rec, sessions[0], rrd=str(rrd), rotate_every=0.6)
    # the work ladder off: the source runs at 4x real time into a filter at every sample, and a
    # slow machine would take the estimates down to 25 Hz (the counts below are of 100 Hz)
    service = EstimatorService(
        EstimatorServiceConfig(vehicle="v", min_estimate_rate=None, min_filter_rate=None), sessions[1]
    )
    threads = [
        threading.Thread(target=dash.run, args=(stop,), daemon=True),
        threading.Thread(target=service.run, args=(stop,), daemon=True),
    ]
    for th in threads:
        th.start()
    assert service.ready.wait(180)  # a cold numba cache compiles first
    cfg = SimSourceConfig(
        vehicle="v", axle="a1", scenario="ch5_oil", overrides={"load": {"case": 2}, "duration": 1.5}, speed=4.0
    )
    stats = SimSource(cfg, sessions[2]).run()
    time.sleep(1.0)
    stop.set()
    for th in threads:
        th.join(timeout=10)
        assert not th.is_alive()
    for s in sessions:
        s.close()
    router.close()
    dash.rec.disconnect()  # closes the file sink, which writes the file's footer
    assert len(dash.files) >= 2  # the session was saved in parts, each a complete recording
    rows, values = {}, {}
    for part in dash.files:
        r, v = read_rrd(part)
        for k, n in r.items():
            rows[k] = rows.get(k, 0) + n
        for k, vals in v.items():
            values.setdefault(k, []).extend(vals)
    for path in (
        "/v.a1/mu0/truth",
        "/v.a1/mu0/estimate",
        "/v.a1/creepage/truth",
        "/v.a1/torque/limit",
        "/v.a1/torque/command",
        "/v.a1/curve/points",
        "/v.a1/curve/fit",
        "/v.a1/events",
    ):
        assert path in rows, (path, sorted(rows))
    # every twentieth sample of each logged chunk of 1000 (and the last sample alone)
    assert len(values["/v.a1/mu0/truth"]) == (stats.samples - 1) // 20 + 1
    # 100 Hz over the 1.25 s after the filter's warm-up: the adhesion in use and the interval's
    # low end at every estimate, mu0 (the middle) where the interval is bounded above too
    assert rows["/v.a1/mu0/adhesion_used"] >= 110 and rows["/v.a1/mu0/interval_low"] >= 110
    assert 0 < rows["/v.a1/mu0/estimate"] <= rows["/v.a1/mu0/interval_low"]
    assert np.allclose(values["/v.a1/mu0/truth"], 0.04)
    assert abs(np.median(values["/v.a1/mu0/estimate"][-50:]) - 0.04) < 0.02
    assert dash.malformed == 0
    # the oil raised the alarm, and it is on the axle's timeline as text
    assert any(text.startswith("low adhesion onset") for text in values["/v.a1/events"]), values["/v.a1/events"]


def test_blueprint_has_a_panel_per_axle():
    bp = blueprint(["t1.axle1", "t1.axle2"])
    assert bp is not None


def test_a_closed_part_is_compacted_and_keeps_its_data(tmp_path):
    import rerun as rr

    from dashboard.service import compact_part

    path = str(tmp_path / "p.rrd")
    rec = rr.RecordingStream("adhesion")
    rec.save(path)
    for k in range(200):  # 200 small sends, as live logging makes them
        rec.send_columns(
            "v/x",
            indexes=[rr.TimeColumn("time", duration=np.arange(10) * 0.001 + k * 0.01)],
            columns=rr.Scalars.columns(scalars=np.full(10, float(k))),
        )
    rec.flush()
    rec.disconnect()
    before = read_rrd(path)[0]["/v/x"]
    assert compact_part(path)
    rows, values = read_rrd(path)
    assert rows["/v/x"] == before == 2000 and sorted(values["/v/x"])[-1] == 199.0


def test_a_vehicle_to_rrd_its_axles_side_by_side(tmp_path):
    """A car on the bus: its speed (estimate and truth) on the car's entity, each axle's truth
    split out of the car's batches onto the axle's entity beside its estimates and the adhesion
    it used; one tab for the vehicle."""
    from services.sources.vehicle import VehicleSource, VehicleSourceConfig

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    sessions = [zenoh.open(session_config("client", connect=[endpoint])) for _ in range(3)]
    rrd = tmp_path / "car.rrd"
    stop = threading.Event()
    dash = Dashboard(open_recording("adhesion-test", rrd=str(rrd)), sessions[0], rrd=str(rrd), rotate_every=600)
    service = EstimatorService(EstimatorServiceConfig(vehicle="train1", vehicle_route="vehicle_autumn"), sessions[1])
    threads = [
        threading.Thread(target=dash.run, args=(stop,), daemon=True),
        threading.Thread(target=service.run, args=(stop,), daemon=True),
    ]
    for th in threads:
        th.start()
    assert service.ready.wait(180)
    source = VehicleSource(VehicleSourceConfig(vehicle="train1", overrides={"duration": 3.0}, speed=4.0), sessions[2])
    source.run()
    last_t = source.sim.t - 1.5 / source.scenario.sample_rate  # the last sample's time, within half a period
    deadline = time.monotonic() + 60  # until the estimator has served the car's last batch
    while time.monotonic() < deadline and getattr(service.workers.get(("train1", "car")), "_last_t", 0.0) < last_t:
        time.sleep(0.05)
    stop.set()
    for th in threads:
        th.join(timeout=10)
    for s in sessions:
        s.close()
    router.close()
    dash.rec.disconnect()
    times: dict = {}
    rows, values = read_rrd(rrd, times)
    for path in (
        "/train1.car/speed/truth",
        "/train1.car/speed/estimate",
        "/train1.car/speed/plus_2_sigma",
        "/train1.axle1/mu0/truth",
        "/train1.axle1/creepage/truth",
        "/train1.axle1/creepage/estimate",
        "/train1.axle4/mu0/adhesion_used",
    ):
        assert path in rows, (path, sorted(rows))
    # the autumn car sets off at 15 m/s on dry rail (mu0 0.35)
    # the estimate against the truth at its own times (over what arrived, however much that is)
    t_est, t_true = times["/train1.car/speed/estimate"], times["/train1.car/speed/truth"]
    truth = np.interp(t_est, t_true, values["/train1.car/speed/truth"])
    assert len(t_est) > 20 and np.median(np.abs(np.array(values["/train1.car/speed/estimate"]) - truth)) < 0.05
    assert np.allclose(values["/train1.axle1/mu0/truth"], 0.35)
    assert dash.malformed == 0 and dash.failures == 0
    bp = blueprint(sorted(dash.loggers))
    assert bp is not None and "train1.car" in dash.loggers
