"""Soak: N axles at 10 kHz through the whole stack for a bounded time, with the books kept.

Sources in this process (paced at real time: by default one programme simulated before the soak
and published for every axle, with --live-sources a simulator per axle stepped as it runs) publish sample
batches through a router on loopback to the estimator service and the API service, each in
its own process. Reported, from what each part says it did:

- samples in (published) against samples estimated (the estimator's status messages count
  what it took in, up to the time they carry), and batches lost, duplicated or reordered;
- sample-to-estimate latency, p50 and p99, after the first seconds;
- estimates published against estimates stored by the API (records lost);
- resident memory of the estimator and the API near the start and at the end.

- sample-to-command latency likewise, from the commands the estimators sign (of four axles spread
  over the order the sources publish in and over the estimator processes; the estimates'
  latency of eight);
- CPU (in cores) of the estimators, the API and the sources, and the cost per axle.

Run: python benchmarks/soak.py [--axles 8] [--minutes 2]   (CI runs 2 minutes, tests/test_soak.py)
     python benchmarks/soak.py --axles 1 8 16 32 64 --minutes 1   (a table, in markdown at the end, and
     what each further axle cost between soaks with as many estimator processes)
"""

from __future__ import annotations

import argparse
import bisect
import json
import os
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from adhesion.scenario import load_scenario
from adhesion.simulate import Simulator
from services import bus
from services.bus.auth import BusKey, write_key_file
from services.bus.sessions import free_port, open_router, reliable_publisher, session_config
from services.estimator.service import SERVICE_FILTER_RATE

WARMUP = 3.0  # s left out of the latency figures and the first memory reading
LATENCY_AXLES = 8  # the axles whose estimates are taken for their latency (the books count every one)


def spread_axles(axles: int, count: int, processes: int) -> list[int]:
    """``count`` axle indices spread evenly over 0 .. axles - 1, the j-th moved on to process j's
    axles (k % processes), so that every estimator process is timed."""
    picks = ((j * axles) // count for j in range(count))
    return sorted({min(axles - 1, k - k % processes + j % processes) for j, k in enumerate(picks)})


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def cpu_seconds(pid: int) -> float:
    """User and system CPU time [s] a process has used (/proc/PID/stat)."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def machine_ticks() -> tuple[float, float]:
    """The machine's busy and stolen CPU time [s] since boot (/proc/stat): steal is the time the
    hypervisor ran something else while this machine had work for its cores."""
    with open("/proc/stat") as fh:
        user, nice, system, idle, iowait, irq, softirq, steal = (int(v) for v in fh.readline().split()[1:9])
    tick = os.sysconf("SC_CLK_TCK")
    return (user + nice + system + irq + softirq) / tick, steal / tick


def soak(
    axles: int = 8,
    seconds: float = 120.0,
    batch: float = 0.01,
    processes: int = 2,
    progress=print,
    live_sources: bool = False,
    estimate_rate: float | None = None,
    filter_rate: float | None = None,
    min_filter_rate: float | None = None,
    min_estimate_rate: float | None = None,
    step_down_lag: float | None = None,
) -> dict:
    """processes : estimator processes, the axles split between them by vehicle (soak0, soak1 ...);
    one process has a core's worth of filter time, and 8 axles at 10 kHz need about that.

    live_sources : a simulator per axle stepped as the soak runs, on this machine's cores beside the
        services (about 1 us a sample, 0.3 cores at 32 axles). By default the programme is
        simulated once before the soak and its batches published, encoded once a round, for every
        axle (the same samples a simulator per axle gives here, since they share the programme):
        the soak then measures the services, as on a vehicle whose acquisition has its own
        computer, and not the load generator."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_router(endpoint)
    folder = Path(tempfile.mkdtemp(prefix="adhesion-soak-"))
    db = folder / "soak.sqlite"
    cli = [sys.executable, "-m", "services"]
    log = open(folder / "services.log", "w", buffering=1)
    key_path = write_key_file(folder / "bus.key")
    key = ["--key-file", str(key_path)]  # every message signed and checked, as under `up`
    rate = ["--estimate-rate", str(estimate_rate)] if estimate_rate else []
    if filter_rate is not None:
        rate += ["--filter-rate", str(filter_rate)]
    if min_filter_rate is not None:  # the estimators' own default otherwise (an older build has none)
        rate += ["--min-filter-rate", str(min_filter_rate)]
    if min_estimate_rate is not None:
        rate += ["--min-estimate-rate", str(min_estimate_rate)]
    if step_down_lag is not None:
        rate += ["--step-down-lag", str(step_down_lag)]
    ests = [
        subprocess.Popen(
            [*cli, "estimate", "--connect", endpoint, *key, *rate, "--vehicle", f"soak{p}"], stdout=log, stderr=log
        )
        for p in range(processes)
    ]
    api = subprocess.Popen(
        [*cli, "api", "--connect", endpoint, "--port", str(free_port()), "--db", str(db)], stdout=log, stderr=log
    )
    session = zenoh.open(session_config("client", connect=[endpoint]))
    lock = threading.Lock()
    sent: dict[str, tuple[list[float], list[float]]] = {}  # axle -> (batch end times, publish times)
    latency: list[float] = []
    command_latency: list[float] = []
    timeline: list[tuple[float, float]] = []  # (estimate time, latency) for the plot
    command_timeline: list[tuple[float, float]] = []  # (command time, latency)
    memory: list[tuple[float, float, float]] = []  # (programme time, estimators MB, API MB)
    status: dict[str, dict] = {}

    # the axles timed, spread over the order the sources publish in (each round's first batches
    # are served first) and over the estimator processes (axle k is process k % processes's):
    # estimates of LATENCY_AXLES of them, commands of four
    timed_k = spread_axles(axles, LATENCY_AXLES, processes)
    commanded = spread_axles(axles, 4, processes)

    def on_estimate(sample):
        now = time.perf_counter()
        msg = bus.decode_message(sample.payload.to_bytes(), "estimate")
        with lock:
            ends, pubs = sent[msg["axle"]]
            j = bisect.bisect_left(ends, msg["t"] - 1e-9)  # the batch that held the sample
            if j < len(ends) and msg["t"] > WARMUP:
                latency.append(now - pubs[j])
                timeline.append((msg["t"], now - pubs[j]))

    def on_command(sample):
        now = time.perf_counter()
        msg = bus.decode_message(sample.payload.to_bytes(), "command")
        with lock:
            ends, pubs = sent[msg["axle"]]
            j = bisect.bisect_left(ends, msg["t"] - 1e-9)  # the batch whose last sample it answers
            if j < len(ends) and msg["t"] > WARMUP:
                command_latency.append(now - pubs[j])
                command_timeline.append((msg["t"], now - pubs[j]))

    def on_status(sample):
        msg = bus.decode_message(sample.payload.to_bytes(), "status")
        if msg.get("role") == "estimator":
            with lock:
                status[msg["axle"]] = msg

    # the estimates of the timed axles only: how many were published the estimators' books say,
    # and a Python callback for each of every axle's would weigh on the sources in this process
    subs = [
        *(
            session.declare_subscriber(bus.key(f"soak{k % processes}", f"axle{k + 1}", "estimate"), on_estimate)
            for k in timed_k
        ),
        # the commands of four axles: their latency, without the observer's own load (a
        # Python callback per command of every axle) weighing on the sources in this process
        *(
            session.declare_subscriber(bus.key(f"soak{k % processes}", f"axle{k + 1}", "command"), on_command)
            for k in commanded
        ),
        session.declare_subscriber("adhesion/*/*/status", on_status),
    ]
    # the estimators load their kernels before they subscribe; start the sources once they have
    deadline = time.monotonic() + 300
    while (folder / "services.log").read_text().count("kernels ready") < processes:
        if time.monotonic() > deadline:
            raise RuntimeError(f"the estimator processes did not start; see {folder / 'services.log'}")
        time.sleep(0.1)
    time.sleep(1.0)  # and the API subscribes
    sc = load_scenario("ch5_water", {"load": {"case": 3}, "duration": seconds})
    sims = [Simulator(sc) for _ in range(axles if live_sources else 1)]
    recorded = None if live_sources else sims[0].run()
    names = [f"axle{k + 1}" for k in range(axles)]
    signer = BusKey.from_file(key_path)
    pubs = [
        reliable_publisher(session, bus.key(f"soak{k % processes}", a, "samples"), signer) for k, a in enumerate(names)
    ]
    for a in names:
        sent[a] = ([], [])
    n = max(1, int(round(batch * sc.sample_rate)))
    published_t = {a: [] for a in names}  # the end time and row count of every batch
    memory_start = None
    start = time.perf_counter()
    seq = 0
    next_report = 10.0
    try:
        programme_t = 0.0
        while programme_t < seconds - 0.5 / sc.sample_rate:
            shared = None
            if recorded is not None:
                rows = slice(seq * n, (seq + 1) * n)
                shared = {c: recorded[c][rows] for c in recorded.columns}
                payload = bus.encode_samples(shared, seq)
            for k, (a, pub) in enumerate(zip(names, pubs, strict=True)):
                b = shared if shared is not None else sims[k].step(n)
                t_pub = time.perf_counter()
                with lock:
                    sent[a][0].append(float(b["t"][-1]))
                    sent[a][1].append(t_pub)
                pub.put(payload if shared is not None else bus.encode_samples(b, seq))
                published_t[a].append((float(b["t"][-1]), len(b["t"])))
            seq += 1
            programme_t = float(b["t"][-1]) + 1.0 / sc.sample_rate
            if len(b["t"]) < n:
                break
            if memory_start is None and programme_t >= WARMUP:
                memory_start = {"estimator": sum(rss_mb(e.pid) for e in ests), "api": rss_mb(api.pid)}
                cpu_start = (
                    [cpu_seconds(e.pid) for e in ests],
                    cpu_seconds(api.pid),
                    sum(os.times()[:2]),
                    time.perf_counter(),
                    machine_ticks(),
                )
            if programme_t >= next_report:
                next_report += 10.0
                memory.append((programme_t, sum(rss_mb(e.pid) for e in ests), rss_mb(api.pid)))
                progress(
                    f"  soak {programme_t:5.0f} / {seconds:.0f} s of programme, "
                    f"{time.perf_counter() - start - programme_t:+.2f} s behind real time"
                )
            wait = start + programme_t - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        elapsed = time.perf_counter() - start
        # CPU over the run after the warm-up, in cores: the estimators', the API's, the sources' (this process)
        span = time.perf_counter() - cpu_start[3]
        cpu_used = [cpu_seconds(e.pid) - c0 for e, c0 in zip(ests, cpu_start[0], strict=True)]
        cpu = {
            "estimators": [c / span for c in cpu_used],
            "api": (cpu_seconds(api.pid) - cpu_start[1]) / span,
            "sources": (sum(os.times()[:2]) - cpu_start[2]) / span,
            "estimator_seconds": sum(cpu_used),
            "machine": [(b - a) / span for a, b in zip(cpu_start[4], machine_ticks(), strict=True)],
        }
        # the samples of the warm-up, before the CPU was first read
        cpu["warmup_samples"] = sum(rows for a in names for t, rows in published_t[a] if t <= WARMUP)
        time.sleep(2.0)  # the last batches are estimated and stored
        memory_end = {"estimator": sum(rss_mb(e.pid) for e in ests), "api": rss_mb(api.pid)}
        alive = all(p.poll() is None for p in (*ests, api))
    finally:
        for s in subs:
            s.undeclare()
        for p in pubs:
            p.undeclare()
        session.close()
        for p in (*ests, api):
            p.terminate()
            p.wait(timeout=10)
        router.close()
        log.close()
    # books: what the estimator says it took in, against what was published up to that time
    samples_in = samples_estimated = lost = duplicates = out_of_order = shed = estimates_published = 0
    for a in names:
        st = status.get(a)
        if st is None:
            continue
        samples_in += sum(rows for t, rows in published_t[a] if t <= st["t"] + 1e-9)
        axle_shed = st.get("shed") or 0
        shed += axle_shed
        samples_estimated += st["samples"] - axle_shed * n  # shed batches are whole ones
        lost += st["lost"]
        duplicates += st["duplicates"]
        out_of_order += st["out_of_order"]
        estimates_published += st.get("estimates") or 0
    with sqlite3.connect(db) as con:
        stored = con.execute("SELECT COUNT(*) FROM estimates").fetchone()[0]
        # the estimators' work ladder (backlog.WorkLadder): its steps, an event per axle
        steps = dict(
            con.execute("SELECT event, COUNT(*) FROM events WHERE event LIKE 'work_%' GROUP BY event").fetchall()
        )
        # the axles the estimators parked (backlog.Admission): those whose last such event parked them
        parking = con.execute(
            "SELECT vehicle, axle, event FROM events WHERE event IN ('axle_parked', 'axle_admitted') ORDER BY t"
        ).fetchall()
        last_parking = {(v, a): e for v, a, e in parking}
        # the rung of the first estimator over time, from its first axle's events (the plot)
        rung_steps = con.execute(
            "SELECT t, event FROM events WHERE vehicle = 'soak0' AND axle = 'axle1' AND event LIKE 'work_%' ORDER BY t"
        ).fetchall()

    def pct(q, values=latency):
        return 1e3 * float(np.percentile(values, q)) if values else float("nan")

    result = {
        "axles": axles,
        "estimator_processes": processes,
        "estimate_rate_hz": estimate_rate or 100.0,
        "filter_rate_hz": filter_rate if filter_rate is not None else SERVICE_FILTER_RATE,
        "sources": "live" if live_sources else "recorded",
        "seconds": seconds,
        "services_alive": alive,
        "axles_reporting": len(status),
        "samples_published": sum(rows for a in names for _, rows in published_t[a]),
        "samples_in": samples_in,  # published up to the time of each axle's last status
        "samples_estimated": samples_estimated,
        "samples_shed": shed * n,
        "batches_lost": lost,
        "batches_duplicated": duplicates,
        "batches_reordered": out_of_order,
        # taken in but not estimated: the estimator was behind by over its max_lag, or the axle parked
        "batches_shed": shed,
        "lag_behind_real_time_s": elapsed - seconds,
        "estimate_p50_ms": pct(50),
        "estimate_p99_ms": pct(99),
        "command_p50_ms": pct(50, command_latency),
        "command_p99_ms": pct(99, command_latency),
        "commands_received": len(command_latency),
        "estimates_published": estimates_published,  # the estimators' books
        "estimates_stored": stored,
        "work_lowered_events": steps.get("work_lowered", 0),  # one an axle a step
        "work_restored_events": steps.get("work_restored", 0),
        "axles_parked_events": sum(e == "axle_parked" for *_, e in parking),
        "axles_admitted_events": sum(e == "axle_admitted" for *_, e in parking),
        "axles_served_end": axles - sum(e == "axle_parked" for e in last_parking.values()),
        "filter_rate_end_hz": sorted({st.get("filter_rate") for st in status.values()} - {None}),
        "estimate_rate_end_hz": sorted({st.get("estimate_rate") for st in status.values()} - {None}),
        "cpu_estimators_cores": sum(cpu["estimators"]),
        "cpu_per_estimator_cores": cpu["estimators"],
        "cpu_per_axle_cores": sum(cpu["estimators"]) / axles,
        # what a sample costs the estimators, all in (filter, Python, Zenoh's threads, idle polls):
        # the cost per axle whether or not the run kept up
        "estimator_us_per_sample": 1e6 * cpu["estimator_seconds"] / max(samples_estimated - cpu["warmup_samples"], 1),
        "cpu_api_cores": cpu["api"],
        "cpu_sources_cores": cpu["sources"],
        "cpu_machine_busy_cores": cpu["machine"][0],  # every process of the machine's, this run's and others'
        "cpu_machine_steal_cores": cpu["machine"][1],
        "rss_estimators_start_mb": (memory_start or {}).get("estimator"),
        "rss_estimators_end_mb": memory_end["estimator"],
        "rss_api_start_mb": (memory_start or {}).get("api"),
        "rss_api_end_mb": memory_end["api"],
    }
    result["_timeline"] = np.array(timeline)
    result["_command_timeline"] = np.array(command_timeline)
    result["_start"] = start  # perf_counter at programme time 0 (the sources keep real time from it)
    level, rungs = 0, [(0.0, 0)]
    for t, event in rung_steps:
        level += 1 if event == "work_lowered" else -1
        rungs.append((t, level))
    result["_rungs"] = np.array(rungs + [(seconds, level)])
    result["_memory"] = np.array(memory)
    return result


def soak_figure(result: dict):
    """Latency of every estimate over the run, and the services' memory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 6), sharex=True, constrained_layout=True)
    tl, ct = result["_timeline"], result.get("_command_timeline", np.empty((0, 2)))
    if len(tl):
        a.semilogy(tl[:, 0], 1e3 * tl[:, 1], ".", ms=1.5, alpha=0.4, label="sample -> estimate")
    if len(ct):
        a.semilogy(ct[:, 0], 1e3 * ct[:, 1], ".", ms=1.5, alpha=0.4, label="sample -> command")
    a.axhline(20.0, color="k", ls="--", lw=1, label="20 ms")
    a.set_ylabel("latency [ms]")
    a.set_title(
        f"{result['axles']} axles at 10 kHz, {result['estimator_processes']} estimator processes: "
        f"command p50 {result['command_p50_ms']:.1f} ms, p99 {result['command_p99_ms']:.0f} ms; "
        f"estimate p99 {result['estimate_p99_ms']:.0f} ms",
        fontsize=10,
    )
    a.grid(alpha=0.3, which="both")
    a.legend(loc="upper left", markerscale=6, fontsize=8)
    rungs = result.get("_rungs")
    if rungs is not None and len(rungs) > 2:  # the work ladder stepped: its rung on a second axis
        r = a.twinx()
        r.step(rungs[:, 0], rungs[:, 1], where="post", color="tab:red", lw=1.2)
        r.set_ylabel("work ladder rung (first estimator)", color="tab:red")
        r.set_yticks(range(int(rungs[:, 1].max()) + 1))
    mem = result["_memory"]
    if len(mem):
        b.plot(mem[:, 0], mem[:, 1], "o-", label="estimators")
        b.plot(mem[:, 0], mem[:, 2], "s-", label="API")
    b.set_xlabel("programme time [s]")
    b.set_ylabel("resident memory [MB]")
    b.grid(alpha=0.3)
    b.legend()
    return fig


def scaling_figure(results: list[dict]):
    """How the soaks scale with the axles: the cores each part takes against the machine's, the
    estimators' cost per sample (all in, and of each further axle), and the p99 latency (log)
    against the 20 ms asked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["axles"] for r in results]
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(13, 4), constrained_layout=True)
    est = [r["cpu_estimators_cores"] for r in results]
    src = [r["cpu_sources_cores"] for r in results]
    api = [r["cpu_api_cores"] for r in results]
    a.stackplot(n, est, src, api, labels=("estimators", "sources + router", "API"), alpha=0.8)
    a.axhline(os.cpu_count() or 1, color="k", ls="--", lw=1, label="the machine's cores")
    a.set_xlabel("axles at 10 kHz")
    a.set_ylabel("cores")
    a.legend(loc="lower right", fontsize=8)
    b.plot(n, [r["estimator_us_per_sample"] for r in results], "o-", label="all in")
    steps = marginal_costs(results)
    if steps:  # drawn over the span each was measured on
        for k, st in enumerate(steps):
            b.plot(
                [st["from_axles"], st["to_axles"]],
                [st["us_per_sample"]] * 2,
                "-",
                color="tab:orange",
                lw=2.5,
                label="each further axle" if k == 0 else None,
            )
    b.set_xlabel("axles at 10 kHz")
    b.set_ylabel("estimator cost [us a sample]")
    b.set_ylim(bottom=0)
    b.legend(fontsize=8)
    for key, label in (("estimate_p99_ms", "sample -> estimate"), ("command_p99_ms", "sample -> command")):
        c.semilogy(n, [r[key] for r in results], "o-", label=label)
    c.axhline(20.0, color="k", ls="--", lw=1, label="20 ms (issue 16)")
    kept = [r["axles"] for r in results if r["estimate_p99_ms"] < 1000.0]
    c.set_title(f"kept up to {max(kept) if kept else 0} axles", fontsize=10)
    c.set_xlabel("axles at 10 kHz")
    c.set_ylabel("p99 latency [ms]")
    c.legend(fontsize=8)
    for ax in (a, b, c):
        ax.grid(alpha=0.3, which="both")
    return fig


def marginal_costs(results: list[dict]) -> list[dict]:
    """What each further axle cost, between consecutive soaks with as many estimator processes
    and every axle served at the work configured (none parked, shed or stepped down): the
    estimators' extra cores over the extra axles, in cores and in us a sample.

    The cost of a sample "all in" falls as the axles grow, and so does this: an estimator wakes
    at every batch period (10 ms) whatever its axles, and the first batch it takes runs on a
    core that halted or ran something else meanwhile, at 2-2.5 times the cost of the next ones
    (benchmarks/cold_core.py). The more axles a process serves, the more of its batches run
    back to back.
    """
    rows = sorted(
        (
            r
            for r in results
            if r["axles_served_end"] == r["axles"] and not r["work_lowered_events"] and not r["batches_shed"]
        ),
        key=lambda r: r["axles"],
    )
    out = []
    for lo, hi in zip(rows, rows[1:], strict=False):
        if lo["estimator_processes"] != hi["estimator_processes"] or hi["axles"] <= lo["axles"]:
            continue
        cores = (hi["cpu_estimators_cores"] - lo["cpu_estimators_cores"]) / (hi["axles"] - lo["axles"])
        out.append(
            {
                "from_axles": lo["axles"],
                "to_axles": hi["axles"],
                "cores_per_axle": cores,
                "us_per_sample": 1e6 * cores / 1e4,
            }
        )
    return out


def describe_marginal(steps: list[dict]) -> str:
    return "each further axle [us a sample]: " + ", ".join(
        f"{s['from_axles']} -> {s['to_axles']}: {s['us_per_sample']:.2f}" for s in steps
    )


TABLE_COLUMNS = ("axles", "estimator_processes", "lag_behind_real_time_s", "batches_lost", "batches_shed",
                 "estimate_p50_ms",
                 "estimate_p99_ms", "command_p50_ms", "command_p99_ms", "cpu_estimators_cores",
                 "estimator_us_per_sample", "cpu_sources_cores", "cpu_api_cores", "cpu_machine_steal_cores",
                 "work_lowered_events", "axles_served_end", "rss_estimators_start_mb",
                 "rss_estimators_end_mb")  # fmt: skip


def markdown(results: list[dict]) -> str:
    def cell(v):
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(TABLE_COLUMNS) + " |", "|" + "---|" * len(TABLE_COLUMNS)]
    lines += ["| " + " | ".join(cell(r[c]) for c in TABLE_COLUMNS) + " |" for r in results]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--axles", type=int, nargs="+", default=[8], help="one soak per count given (a table)")
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--batch", type=float, default=0.01, help="s of samples per batch")
    ap.add_argument("--processes", type=int, help="estimator processes (default: one per core, at most one per axle)")
    ap.add_argument(
        "--live-sources",
        action="store_true",
        help="a simulator per axle stepped during the soak, on the same cores (default: simulated before)",
    )
    ap.add_argument("--estimate-rate", type=float, metavar="HZ", help="the estimators' (default theirs, 100 Hz)")
    ap.add_argument(
        "--filter-rate",
        type=float,
        metavar="HZ",
        help=f"the estimators' (default {SERVICE_FILTER_RATE:g}; 0: every sample)",
    )
    ap.add_argument(
        "--min-filter-rate",
        type=float,
        metavar="HZ",
        help="the least rate the estimators' filters step down to when behind (0: never; default theirs)",
    )
    ap.add_argument(
        "--min-estimate-rate",
        type=float,
        metavar="HZ",
        help="the estimate rate the estimators step down to first when behind (0: never; default theirs)",
    )
    ap.add_argument(
        "--step-down-lag",
        type=float,
        metavar="S",
        help="s a pass may run behind before the estimators' work steps down (default theirs, 0.05)",
    )
    ap.add_argument("--plot", metavar="FILE.png", help="latency and memory over the (last) run")
    ap.add_argument("--scaling-plot", metavar="FILE.png", help="cores, cost and p99 against the axles (several counts)")
    ap.add_argument(
        "--json",
        metavar="FILE.json",
        help="also write the figures as JSON (one soak: its object; several: soaks, each_further_axle)",
    )
    args = ap.parse_args()
    results = []
    for axles in args.axles:
        processes = args.processes or max(1, min(axles, os.cpu_count() or 1))
        print(f"soak: {axles} axles at 10 kHz, {processes} estimator processes, {args.minutes:g} min", flush=True)
        result = soak(
            axles,
            args.minutes * 60.0,
            args.batch,
            processes,
            live_sources=args.live_sources,
            estimate_rate=args.estimate_rate,
            filter_rate=args.filter_rate,
            min_filter_rate=args.min_filter_rate,
            min_estimate_rate=args.min_estimate_rate,
            step_down_lag=args.step_down_lag,
        )
        shown = {k: v for k, v in result.items() if not k.startswith("_")}
        results.append(shown)
        width = max(map(len, shown))
        for k, v in shown.items():
            print(f"{k:<{width}}  {v:.3f}" if isinstance(v, float) else f"{k:<{width}}  {v}", flush=True)
    if args.plot:
        soak_figure(result).savefig(args.plot, dpi=110)
        print(f"plot: {args.plot}")
    if args.scaling_plot:
        scaling_figure(results).savefig(args.scaling_plot, dpi=110)
        print(f"plot: {args.scaling_plot}")
    steps = marginal_costs(results)
    if args.json:
        written = results[0] if len(results) == 1 else {"soaks": results, "each_further_axle": steps}
        Path(args.json).write_text(json.dumps(written, indent=1))
    if len(results) > 1:
        print(markdown(results))
    if steps:
        print(describe_marginal(steps))


if __name__ == "__main__":
    main()
