"""Session reports: one HTML file a lab would file after a test day, plots inside it.

From the API's store (a session id) or from a recording with its estimates (or estimates made
here by replay): programme, rig and conditions; mu0 over time with the condition bands; the
creepage-creep force points with the fitted Polach curve and mu0 with its 95 % interval
(thesis Figure 5-5); the alarms; the estimators compared where several were run (thesis
Tables 5-2, 5-3); the events. What cannot be shown is said, never silently left out.

The file is self-contained (PNG images as data URIs, inline CSS): it opens offline and can be
mailed.
"""

from __future__ import annotations

import base64
import datetime
import html
import io
import math
import re
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from adhesion.detect import BANDS, CONDITIONS, bands_of, low_adhesion_events, resolved
from adhesion.params import ParameterError, Rig
from adhesion.recording import Recording

CONDITION_COLOURS = {"dry": "#0072B2", "wet": "#56B4E9", "low": "#E69F00", "very_low": "#D55E00", "unknown": "#BBBBBB"}
CONDITIONS_ALL = set(CONDITIONS)
_PLOT_LOCK = threading.Lock()  # pyplot is not thread-safe; the API renders reports in a thread pool


@dataclass
class AxleData:
    axle: str
    estimates: Recording  # docs/recording.md estimate columns
    samples: Recording | None = None  # the recording the estimates came from (truth where simulated)


@dataclass
class SessionData:
    title: str
    source: str  # where the data came from, for the reader
    programme: str
    rig: Rig
    axles: list[AxleData]
    alarms: list[dict] = field(default_factory=list)  # axle, t, event, condition
    events: list[dict] = field(default_factory=list)  # axle, t, event, detail
    comparison: dict[str, Recording] = field(default_factory=dict)  # label -> estimates, where several ran
    missing: list[str] = field(default_factory=list)


# --- gathering ------------------------------------------------------------------------------------


def session_from_store(store, session_id: int, rig: Rig) -> SessionData | None:
    """A session of the API's store; None if there is no such session."""
    from services.store import ESTIMATE_FIELDS

    s = store.session(session_id)
    if s is None:
        return None
    axles = []
    for axle in s["axles"]:
        rows = store.session_estimates(session_id, axle)
        words = ("condition", "certainty")
        cols = {
            name: np.array([math.nan if r[i] is None else r[i] for r in rows], float)
            for i, name in enumerate(ESTIMATE_FIELDS)
            if name not in words
        }
        for name in words:
            at = ESTIMATE_FIELDS.index(name)
            # rows stored before certainty was recorded claimed what their word said
            default = "unknown" if name == "condition" else "definite"
            cols[name] = np.array([r[at] or default for r in rows], dtype=str)
        axles.append(AxleData(axle, Recording(cols)))
    events = store.between("events", s["vehicle"], s["started"] - 5.0, s["last"] + 5.0)
    for a in axles:  # a simulated source announces its programme's contact with the truth
        a.samples = truth_from_programme(events, a.axle, np.asarray(a.estimates["t"], float))
    when = datetime.datetime.fromtimestamp(s["started"], datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    data = SessionData(
        title=f"Session {session_id}: vehicle {s['vehicle']}, {when}",
        source=f"the API's store {store.path}, session {session_id}",
        programme="live session",
        rig=rig,
        axles=axles,
        alarms=store.between("alarms", s["vehicle"], s["started"] - 5.0, s["last"] + 5.0),
        events=[e for e in events if e["event"] != "programme"],
    )
    if not axles:
        data.missing.append("This session holds no estimates: nothing was estimated while it was open.")
    return data


PROGRAMME_EVENT = re.compile(r"mu0 (?P<mu0>[0-9.]+), D (?P<d>[0-9.]+) from (?P<t>-?[0-9.]+) s")


def truth_from_programme(events: list[dict], axle: str, t: np.ndarray) -> Recording | None:
    """The true mu0 at the estimates' times from a simulated source's ``programme`` events (each
    contact change with its mu0 and D); None where the source announced none (a real rig)."""
    steps = sorted(
        (float(m["t"]), float(m["mu0"]))
        for e in events
        if e["axle"] == axle and e["event"] == "programme"
        for m in [PROGRAMME_EVENT.search(e.get("detail") or "")]
        if m
    )
    if not steps or len(t) == 0:
        return None
    times, values = np.array([x for x, _ in steps]), np.array([v for _, v in steps])
    idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1)
    return Recording({"t": t, "true_mu0": np.where(t >= times[0], values[idx], np.nan)})


def session_from_recording(
    path: str | Path, rig: Rig, estimates: str | Path | None = None, compare: bool = False, axle: str = "axle1"
) -> SessionData:
    """A recording and its estimates; without an estimates file the UKF (z1, and with ``compare``
    also z2 and the EKF) is run here on the recording."""
    from adhesion.estimators import EstimatorSettings
    from adhesion.estimators.replay import estimate_recording
    from adhesion.recording import ESTIMATE_COLUMNS, read_recording

    rec = read_recording(path)
    comparison: dict[str, Recording] = {}
    missing: list[str] = []
    if estimates is not None:
        est = read_recording(estimates, required=ESTIMATE_COLUMNS)
        label = f"estimates from {Path(estimates).name}"
        comparison[label] = est
        if compare:
            missing.append("--compare runs the estimators on the recording; with --estimates only that file is shown.")
    else:
        runs = [("UKF z1", EstimatorSettings(measurements="z1"))]
        if compare:
            runs += [
                ("UKF z2", EstimatorSettings(measurements="z2")),
                ("EKF z1", EstimatorSettings(kind="ekf", measurements="z1")),
            ]
        for label, settings in runs:
            try:
                comparison[label], _ = estimate_recording(rec, rig, settings, every=max(1, int(rec.rate // 100)))
            except (ParameterError, ValueError) as exc:
                missing.append(f"{label}: not run ({exc})")
        if not comparison:
            raise ParameterError(f"{path}: no estimator could run on this recording: " + "; ".join(missing))
    main = next(iter(comparison.values()))
    t = np.asarray(main["t"], float)
    certainty = np.asarray(main["certainty"]) if "certainty" in main else np.full(len(t), "definite")
    alarms = [
        {
            "axle": axle,
            "t": e.t,
            "event": e.kind,
            "condition": e.condition,
            "certainty": str(certainty[min(int(np.searchsorted(t, e.t)), len(t) - 1)]),
        }
        for e in low_adhesion_events(t, main["condition"])
    ]
    meta = rec.metadata
    return SessionData(
        title=f"Recording {Path(path).name}",
        source=str(path) + (f" with estimates {estimates}" if estimates else ""),
        programme=meta.get("scenario", "not recorded in the file"),
        rig=rig,
        axles=[AxleData(axle, main, rec)],
        alarms=alarms,
        comparison=comparison if len(comparison) > 1 else {},
        missing=missing,
    )


# --- figures ---------------------------------------------------------------------------------------


def _png(fig) -> str:
    from adhesion.plotting import _plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    _plt().close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def condition_runs(t: np.ndarray, words: np.ndarray) -> list[tuple[float, float, str]]:
    """(start, end, condition) of each run of one condition word."""
    if len(t) == 0:
        return []
    change = np.flatnonzero(words[1:] != words[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(t)]])
    return [(float(t[a]), float(t[min(b, len(t) - 1)]), str(words[a])) for a, b in zip(starts, ends, strict=True)]


def mu0_figure(axles: list[AxleData]):
    from adhesion.plotting import _plt

    plt = _plt()
    fig, axs = plt.subplots(len(axles), 1, figsize=(9, 2.8 * len(axles) + 0.6), squeeze=False, constrained_layout=True)
    for ax, a in zip(axs[:, 0], axles, strict=True):
        e = a.estimates
        t, mu0 = (np.asarray(e[c], float) for c in ("t", "mu0"))
        words = np.asarray(e["condition"]).astype(str)
        # a range of bands ("wet or dry") in a paler shade of the lowest band's colour
        for start, end, word in condition_runs(t, words):
            bands = bands_of(word) if word in CONDITIONS_ALL else ("unknown",)
            one = len(bands) == 1 or word == "unknown"
            ax.axvspan(
                start,
                end,
                color=CONDITION_COLOURS.get(word if one else bands[-1], "#BBBBBB"),
                alpha=0.18 if one else 0.07,
                lw=0,
            )
        if "mu0_low" in e and "mu0_high" in e:
            low, high = np.asarray(e["mu0_low"], float), np.asarray(e["mu0_high"], float)
            top = max(0.7, float(np.nanpercentile(low, 99)) * 1.5 if np.isfinite(low).any() else 0.7)
            ax.fill_between(
                t,
                low,
                np.where(np.isfinite(high), high, top),
                where=np.isfinite(low),
                color="#0072B2",
                alpha=0.25,
                lw=0,
                label="μ0 interval (2σ; to the top: unbounded)",
            )
        if "mu_used" in e:
            ax.plot(t, np.abs(np.asarray(e["mu_used"], float)), color="#0072B2", lw=1.0, label="adhesion in use")
        else:
            ax.plot(t, mu0, color="k", lw=1.3, label="estimated μ0")
        if a.samples is not None and "true_mu0" in a.samples:
            ax.plot(a.samples["t"], a.samples["true_mu0"], color="#CC79A7", lw=1.2, ls="--", label="true μ0")
        ax.set_ylim(0, 0.7 if not np.isfinite(mu0).any() else max(0.7, float(np.nanpercentile(mu0, 99)) * 1.2))
        ax.set_ylabel("μ0")
        ax.set_title(f"axle {a.axle}: shaded by condition (pale: a range of bands)", loc="left", fontsize=10)
        ax.grid(alpha=0.3)
        handles, labels = ax.get_legend_handles_labels()
        import matplotlib.patches as mpatches

        present = [w for w in (*BANDS, "unknown") if w in set(words)]
        handles += [mpatches.Patch(color=CONDITION_COLOURS[w], alpha=0.4) for w in present]
        labels += [w.replace("_", " ") for w in present]
        ax.legend(handles, labels, fontsize=8, ncol=4, loc="upper right")
    axs[-1, 0].set_xlabel("time [s]")
    return fig


# --- the page --------------------------------------------------------------------------------------


def _table(header: list[str], rows: list[list]) -> str:
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _f(x, digits=3) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def alarm_rows(alarms: list[dict]) -> list[list]:
    """One row per low-adhesion episode: axle, onset, clearance, duration, condition."""
    rows, open_ = [], {}
    for a in alarms:
        if a["event"] == "onset":
            open_[a["axle"]] = a
        elif a["axle"] in open_:
            o = open_.pop(a["axle"])
            rows.append([a["axle"], _f(o["t"], 2), _f(a["t"], 2), _f(a["t"] - o["t"], 2), _shown(o)])
    rows += [[o["axle"], _f(o["t"], 2), "not cleared", "–", _shown(o)] for o in open_.values()]
    return rows


def _shown(alarm: dict) -> str:
    from adhesion.detect import shown

    return shown(alarm["condition"])


def comparison_rows(data: SessionData) -> list[list]:
    """Thesis Tables 5-2 / 5-3: per estimator, the final mu0 and, against the truth, the errors."""
    truth = data.axles[0].samples if data.axles else None
    rows = []
    for label, est in data.comparison.items():
        t = np.asarray(est["t"], float)
        mu0 = np.asarray(est["mu0"], float)
        # resolved: one band, or within low adhesion (the words the re-adhesion controller acts on;
        # a wider range says where mu0 is not, not a value to score)
        known = np.array([resolved(w) for w in np.asarray(est["condition"]).astype(str)], dtype=bool)
        last_known = mu0[known][-1] if known.any() else math.nan
        row = [label, _f(last_known), f"{100 * known.mean():.0f} %" if len(known) else "–"]
        if truth is not None and "true_mu0" in truth:
            tt = np.asarray(truth["t"], float)

            def at(col, tt=tt, t=t):
                return np.interp(t, tt, np.asarray(truth[col], float))

            err_mu0 = (mu0 - at("true_mu0"))[known]
            err_g = np.asarray(est["creepage"], float) - at("true_creepage")
            err_f = np.asarray(est["creep_force"], float) - at("true_creep_force")
            rms_mu0 = float(np.sqrt(np.nanmean(err_mu0**2))) if err_mu0.size else math.nan
            row += [
                _f(rms_mu0, 4),
                _f(100 * float(np.sqrt(np.nanmean(err_g**2))), 3),
                _f(float(np.sqrt(np.nanmean(err_f**2))), 2),
            ]
        rows.append(row)
    return rows


MIN_FIT_POINTS = 20
NOTABLE_SHARE = 0.02  # a condition named for less of a session than this gets no "could not show" line


def _by_condition(est: Recording) -> list[tuple[str | None, Recording]]:
    """The estimates split by their definite condition words; (None, all) if none has enough points."""
    words = np.asarray(est["condition"]).astype(str)
    groups: list[tuple[str | None, Recording]] = []
    for w in CONDITIONS[:4]:
        keep = words == w
        if keep.sum() >= MIN_FIT_POINTS:
            groups.append((w, Recording({k: np.asarray(v)[keep] for k, v in est.columns.items()})))
    return groups or [(None, est)]


def _estimate_sections(data: SessionData, missing: list[str]) -> list[str]:
    """The report's conditions, friction over time and creep curves (one Polach fit per
    condition named); what cannot be shown goes to ``missing``."""
    if not (data.axles and any(len(a.estimates) for a in data.axles)):
        missing.append("No estimates: no conditions, friction plot or creep curve can be shown.")
        return []
    rows = []
    for a in data.axles:
        words = np.asarray(a.estimates["condition"]).astype(str)
        n = max(1, len(words))
        rows.append([a.axle, len(words)] + [f"{100 * np.count_nonzero(words == w) / n:.0f} %" for w in CONDITIONS])
    parts = ["<h2 id='conditions'>Conditions</h2>",
             _table(["axle", "estimates", *[w.replace("_", " ") for w in CONDITIONS]], rows),
             "<h2 id='friction'>Friction over time</h2>",
             f"<img alt='mu0 over time with the condition bands' src='{_png(mu0_figure(data.axles))}'>",
             "<h2 id='creep-curve'>Creep curve (thesis Figure 5-5)</h2>",
             "<p>One fit per condition the estimator named, to the points it named so; a session "
             "without definite conditions is fitted as a whole.</p>"]  # fmt: skip
    for a in data.axles:
        for word, part in _by_condition(a.estimates):
            parts += _creep_curve(a, word, part, data, missing)
    return parts


def _creep_curve(a, word: str | None, part, data: SessionData, missing: list[str]) -> list[str]:
    """One condition's Polach fit on an axle: its figure and the fit's mu0, interval and D."""
    from adhesion.identify import fit_polach, identify_figure, rolling_speed_of

    what = f"axle {a.axle}, " + (f"{word.replace('_', ' ')} points" if word else "all points")
    try:
        fit = fit_polach(part["creepage"], part["creep_force"], rolling_speed_of(part, data.rig), data.rig)
    except (ParameterError, KeyError) as exc:
        if len(part["t"]) >= NOTABLE_SHARE * max(1, len(a.estimates["t"])):
            missing.append(f"{what}: no Polach fit ({exc})")  # not for a trace of a condition
        return []
    interval = (
        f"{fit.mu0_low:.3f} .. {fit.mu0_high:.3f} (95 %)"
        if fit.identifiable
        else "not identifiable: the points stay in the near-linear part"
    )
    fig = identify_figure(part, fit, data.rig, title=what)
    return [
        f"<p>{html.escape(what)}: μ0 = {fit.mu0:.3f}, interval {interval}; "
        f"D = {html.escape(fit.d_text())}; {fit.n_points} points.</p>",
        f"<img alt='creepage-creep force points and Polach fit, {html.escape(what)}' src='{_png(fig)}'>",
    ]


def render(data: SessionData) -> str:
    """The report as one HTML document."""
    missing = list(data.missing)
    parts = [
        f"<h1>{html.escape(data.title)}</h1>",
        f"<p class='meta'>From {html.escape(data.source)}. Written "
        f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC by adhesion.</p>",
    ]
    g, m = data.rig.geometry, data.rig.motor
    parts.append("<h2 id='programme'>Programme and rig</h2>")
    parts.append(
        _table(
            ["", ""],
            [
                ["programme", data.programme],
                ["rig", data.rig.name],
                ["normal force per contact", f"{data.rig.mass.normal_force:g} N"],
                ["wheel / roller radius", f"{g.wheel_radius:g} / {g.roller_radius:g} m"],
                ["motor", f"{m.rated_power:g} W, {m.rated_torque:g} N m, {m.pole_pairs} pole pairs"],
                ["axles", ", ".join(a.axle for a in data.axles) or "none"],
            ],
        )
    )
    with _PLOT_LOCK:
        parts += _estimate_sections(data, missing)
    parts.append("<h2 id='alarms'>Low-adhesion alarms</h2>")
    rows = alarm_rows(data.alarms)
    parts.append(
        _table(["axle", "onset [s]", "clearance [s]", "duration [s]", "condition"], rows)
        if rows
        else "<p>No low-adhesion alarm in this session.</p>"
    )
    if data.comparison:
        parts.append("<h2 id='estimators'>Estimators compared (thesis Tables 5-2, 5-3)</h2>")
        header = ["estimator", "last resolved μ0", "time resolved"]
        if data.axles and data.axles[0].samples is not None and "true_mu0" in data.axles[0].samples:
            header += ["μ0 RMS error (resolved)", "creepage RMS error [%]", "creep force RMS error [N]"]
        parts.append(_table(header, comparison_rows(data)))
    if data.events:
        parts.append("<h2 id='events'>Events</h2>")
        rows = [[e["axle"], _f(e["t"], 3), e["event"], e.get("detail") or ""] for e in data.events]
        parts.append(_table(["axle", "t [s]", "event", "detail"], rows))
    if missing:
        parts.append(
            "<h2 id='missing'>What this report could not show</h2><ul>"
            + "".join(f"<li>{html.escape(x)}</li>" for x in missing)
            + "</ul>"
        )
    style = (
        "body{font:15px/1.45 system-ui,sans-serif;max-width:60rem;margin:2rem auto;padding:0 1rem;color:#1b1b1b}"
        "table{border-collapse:collapse;margin:.5rem 0}td,th{border-bottom:1px solid #ddd;padding:.25rem .6rem;"
        "text-align:left}img{max-width:100%}.meta{color:#555}"
    )
    head = f"<meta charset='utf-8'><link rel='icon' href='data:,'><title>{html.escape(data.title)}</title>"
    return (
        f"<!doctype html><html lang='en'><head>{head}<style>{style}</style></head><body>{''.join(parts)}</body></html>"
    )
