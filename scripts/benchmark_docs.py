"""docs/benchmarks.md from the machine-written figures in docs/benchmarks/*.json.

    python scripts/benchmark_docs.py          # writes docs/benchmarks.md
    python scripts/benchmark_docs.py --check  # exit 1 if docs/benchmarks.md is not what it writes

Each benchmark writes its own JSON (the command is named beside each table below); this script
only lays them out, so the page changes when a benchmark is run again and never by hand.
``tests/test_codebase.py`` holds the page equal to what this writes, and every JSON file in the
folder to a section here.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[1]
FOLDER = ROOT / "docs" / "benchmarks"
PAGE = ROOT / "docs" / "benchmarks.md"


def _num(x, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, int):
        return f"{x:,}".replace(",", " ")
    return f"{x:.{digits}g}"


def _rate(x) -> str:
    return "-" if x is None else f"{x:.0f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


SOAK_HEADER = ["run", "axles", "served at the end", "estimates / filter, configured [Hz]", "seconds", "batches lost",
               "batches shed", "command p50 / p99 [ms]", "estimate p99 [ms]", "estimators [cores]", "cost [us/sample]",
               "estimators' memory [MB]"]  # fmt: skip


def _soak_row(label: str, r: dict) -> list[str]:
    rates = f"{_rate(r.get('estimate_rate_hz'))} / {_rate(r.get('filter_rate_hz'))}"
    memory = "-"
    if "rss_estimators_start_mb" in r:
        memory = f"{r['rss_estimators_start_mb']:.0f} -> {r['rss_estimators_end_mb']:.0f}"
    served = r.get("axles_served_end")
    return [label, str(r["axles"]), "-" if served is None else str(served), rates, _num(r.get("seconds")),
            _num(r.get("batches_lost")),
            _num(r.get("batches_shed", 0)), f"{_num(r['command_p50_ms'])} / {_num(r['command_p99_ms'])}",
            _num(r.get("estimate_p99_ms")), _num(r.get("cpu_estimators_cores")),
            _num(r.get("estimator_us_per_sample"))] + [memory]  # fmt: skip


def soak(data) -> list[str]:
    runs = data if isinstance(data, list) else [data]
    rows = []
    for i, r in enumerate(runs, 1):
        label = str(i) if len(runs) > 1 else "1"
        if r.get("build"):
            label += f" ({r['build']}{', ' + r['note'] if r.get('note') else ''})"
        rows.append(_soak_row(label, r))
    return _table(SOAK_HEADER, rows)


def cost_per_axle(data) -> list[str]:
    lines = soak(data["soaks"])
    further = [[f"{e['from_axles']} -> {e['to_axles']}", _num(e["us_per_sample"])] for e in data["each_further_axle"]]
    return (
        lines
        + ["", "Each further axle (the extra cores over the extra axles between two soaks):", ""]
        + _table(["axles", "each further axle [us/sample]"], further)
    )


def bus_control(data) -> list[str]:
    header = ["axles", "peak creepage", "commands taken / refused stale", "lapses to the fallback",
              "steps with no limit", "sample-to-command p50 / p99 / max [ms]"]  # fmt: skip
    rows = [[str(r["axles"]), f"{100 * r['peak_creepage']:.2f} %", f"{r['commands']} / {r['commands_stale']}",
             str(r["lapses"]), str(r["unbounded_steps"]),
             f"{_num(r['latency_p50_ms'])} / {_num(r['latency_p99_ms'])} / {_num(r['latency_max_ms'])}"]
            for r in data]  # fmt: skip
    return _table(header, rows)


def health_latency(data) -> list[str]:
    rows = [[load, _num(v["p50_ms"]), _num(v["p99_ms"]), _num(v["max_ms"]),
             ", ".join(f"{k}: {n}" for k, n in v["statuses"].items())]
            for load, v in data["loads"].items()]  # fmt: skip
    return [f"{data['probes']} probes of `/health` under each load.", ""] + _table(
        ["load", "p50 [ms]", "p99 [ms]", "slowest [ms]", "answers"], rows
    )


def _worst(rows: list[dict], key: str, n: int = 2) -> str:
    """The n largest |key| among rows, each with its recording."""
    finite = [r for r in rows if isinstance(r[key], float) and math.isfinite(r[key])]
    finite.sort(key=lambda r: -abs(r[key]))
    return "; ".join(f"{_num(r[key])} ({r['case']})" for r in finite[:n]) or "-"


def filter_rate(data) -> list[str]:
    rows = []
    for rate, cost, _, _, shift in data["summary"]:
        mine = [r for r in data["rows"] if r["filter_rate_hz"] == rate] if not isinstance(rate, str) else []
        label = rate if isinstance(rate, str) else f"{rate:.0f} Hz"
        missed = not math.isfinite(shift)
        rows.append([label, _num(cost), _worst(mine, "mu0_rms_change") if mine else "-",
                     "an onset missed" if missed else f"{_num(shift)} s"])  # fmt: skip
    header = ["filter rate", "replay cost, median [us/sample]",
              "largest changes of mu0 RMS over the excited time from every sample's (recording)",
              "worst onset shift"]  # fmt: skip
    cases = len({r["case"] for r in data["rows"]})
    return [f"{cases} recordings at each rate (every row is in the JSON).", ""] + _table(header, rows)


class Section(NamedTuple):
    file: str  # in docs/benchmarks/
    title: str
    command: str  # what writes the file
    render: Callable[[object], list[str]]
    plot: str | None = None  # a figure beside it in docs/benchmarks/


SECTIONS = (
    Section("soak-32-axles-3min.json", "32 axles for 3 minutes at the default work",
            "python benchmarks/soak.py --axles 32 --minutes 3 --json docs/benchmarks/soak-32-axles-3min.json "
            "--plot docs/benchmarks/soak-32-axles.png", soak, "soak-32-axles.png"),
    Section("soak-32-axles-3min-runs.json", "32 axles for 3 minutes, five runs in one afternoon",
            "python benchmarks/soak.py --axles 32 --minutes 3 (each run's JSON gathered, with its build)", soak),
    Section("soak-32-axles-3min-ladder.json", "32 axles for 3 minutes with the work ladder, on a slower machine",
            "python benchmarks/soak.py --axles 32 --minutes 3 --json docs/benchmarks/soak-32-axles-3min-ladder.json "
            "--plot docs/benchmarks/soak-32-axles-ladder.png", soak, "soak-32-axles-ladder.png"),
    Section("soak-32-axles-least-work.json", "32 axles for 3 minutes at the least work (1 kHz filter, 25 Hz)",
            "python benchmarks/soak.py --axles 32 --minutes 3 --filter-rate 1000 --estimate-rate 25 "
            "--json docs/benchmarks/soak-32-axles-least-work.json --plot docs/benchmarks/soak-32-axles-least-work.png",
            soak, "soak-32-axles-least-work.png"),
    Section("soak.json", "1 to 64 axles, a minute each",
            "python benchmarks/soak.py --axles 1 8 16 32 64 --minutes 1 --json docs/benchmarks/soak.json "
            "--scaling-plot docs/benchmarks/soak-scaling.png", soak, "soak-scaling.png"),
    Section("soak-64-axles-1min.json", "64 axles for a minute: more than two cores hold, the rest parked",
            "python benchmarks/soak.py --axles 64 --minutes 1 --json docs/benchmarks/soak-64-axles-1min.json "
            "--plot docs/benchmarks/soak-64-axles-parking.png", soak, "soak-64-axles-parking.png"),
    Section("soak-cost-per-axle.json", "The cost per axle at a fixed work (the ladder held)",
            "python benchmarks/soak.py --axles 1 2 4 8 16 32 --minutes 1 --min-filter-rate 0 --min-estimate-rate 0 "
            "--json docs/benchmarks/soak-cost-per-axle.json --scaling-plot docs/benchmarks/soak-cost-per-axle.png",
            cost_per_axle, "soak-cost-per-axle.png"),
    Section("soak-16-axles-3min.json", "16 axles for 3 minutes",
            "python benchmarks/soak.py --axles 16 --minutes 3 --json docs/benchmarks/soak-16-axles-3min.json "
            "--plot docs/benchmarks/soak-16-axles.png", soak, "soak-16-axles.png"),
    Section("bus-control.json", "Re-adhesion over the bus: live simulated axles under the estimator's commands",
            "python benchmarks/bus_control.py --axles 1 8 --json docs/benchmarks/bus-control.json", bus_control),
    Section("health-latency.json", "`/health` under client load",
            "python benchmarks/health_latency.py --out docs/benchmarks/health-latency.json", health_latency),
    Section("filter_rate.json", "The multi-rate filter: cost and accuracy by filter rate",
            "python benchmarks/filter_rate.py --rates 5000 2500 2000 1250 1000 --json docs/benchmarks/filter_rate.json",
            filter_rate),
)  # fmt: skip


def page() -> str:
    out = ["# Benchmark figures", "",
           "Written by `python scripts/benchmark_docs.py` from the JSON files in [benchmarks/](benchmarks/),",
           "each written by the command named under its title, on the machine and build it was run on",
           "(a 2-core virtual machine unless said). Run a command again to replace its table; what the",
           "figures mean, and how the estimator holds its axles, is in [capacity.md](capacity.md).", ""]  # fmt: skip
    for s in SECTIONS:
        data = json.loads((FOLDER / s.file).read_text())
        out += [f"## {s.title}", "", f"`{s.command}` ([{s.file}](benchmarks/{s.file}))", ""]
        out += s.render(data)
        if s.plot:
            out += ["", f"![{s.title}](benchmarks/{s.plot})"]
        out.append("")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if the page differs from what would be written")
    args = ap.parse_args()
    text = page()
    if args.check:
        if not PAGE.exists() or PAGE.read_text() != text:
            print(f"{PAGE.relative_to(ROOT)} is not what scripts/benchmark_docs.py writes: run it", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(text)
    print(f"wrote {PAGE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
