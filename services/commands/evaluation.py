"""`adhesion evaluate`: estimators and measurement sets over the thesis programmes, with the
tables and figures a paper would carry (thesis Tables 5-2, 5-3; Figures 4-11..4-14, 5-1..5-5)."""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np

from adhesion.estimators import EstimatorSettings, estimate_recording
from adhesion.estimators.kf import run_kf
from adhesion.evaluate import estimates_figure, markdown_table, rms_between, score
from adhesion.identify import fit_polach, identify_figure, rolling_speed_of
from adhesion.scenario import load_scenario
from adhesion.simulate import simulate

SETS = ("z1", "z2", "z3")


def _write_csv(path: Path, header, rows) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


def _save(fig, path: Path) -> str:
    fig.savefig(path, dpi=100)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path.name


def chapter4(out: Path, quick: bool, say) -> list[str]:
    lines = ["## Chapter 4 programmes (simulated)", ""]
    over = {"duration": 5.5} if quick else {}
    # KF of 4.3
    sc = load_scenario("ch4_3_vhz")
    rec = simulate(sc)
    _, fit = run_kf(rec, sc.rig)
    say("ch4_3 KF")
    lines += [
        "### Kalman filter, thesis 4.3 (volts/hertz start, contact at 1 s, true mu0 = 0.27)",
        "",
        *([f"    {x}" for x in fit.lines()] if fit is not None else ["    (no fit: too few excited samples)"]),
        "",
    ]
    # EKF of 4.4 with the motor's signals only (4-25)
    sc = load_scenario("ch4_4_ekf", over)
    rec = simulate(sc)
    ekf = EstimatorSettings(kind="ekf", formulation="thesis", measurements="motor", load_rate=0.0, load_prior_std=1e-3)
    est, _ = estimate_recording(rec, sc.rig, ekf)
    s = score(rec, est, sc, "EKF 4-24/4-25")
    say("ch4_4 EKF")
    lines += [
        "### Extended Kalman filter, thesis 4.4 (13-state layout without load, measurements 4-25)",
        "",
        markdown_table(
            ["estimator", "creepage RMS", "creep force RMS [N]", "T_e RMS [N m]", "mu0 RMS excited"],
            [[s.label, s.creepage_rms, s.creep_force_rms, s.t_e_rms, s.rms_excited]],
        ),
        "",
        f"![EKF 4.4]({_save(estimates_figure(rec, {'EKF': est}, 'Thesis 4.4: EKF'), out / 'fig_4_6_to_4_9_ekf.png')})",
        "",
    ]
    # UKF of 4.5 with z1, z2, z3, and counts against differenced speed
    sc = load_scenario("ch4_5_ukf", over)
    rec = simulate(sc)
    ests, scores = {}, []
    for ms in SETS:
        est, _ = estimate_recording(rec, sc.rig, EstimatorSettings(measurements=ms))
        ests[ms] = est
        scores.append(score(rec, est, sc, f"UKF {ms}"))
        say(f"ch4_5 UKF {ms}")
    est_nc, _ = estimate_recording(rec, sc.rig, EstimatorSettings(measurements="z1", use_counts=False))
    scores.append(score(rec, est_nc, sc, "UKF z1, speed from differenced counts"))
    fig45 = estimates_figure(rec, ests, "Thesis 4.5: UKF with z1, z2, z3 (Figures 4-11..4-14)")
    rows = []
    for s in scores:
        row = [s.label, s.rms_excited, s.creepage_rms, s.creep_force_rms, s.t_e_rms]
        for st in s.steps:
            row.append(f"{st.response:.3f} / {st.response_from_excitation:.3f}")
        rows.append(row)
    step_cols = [
        f"settle after {st.mu0_before:g}->{st.mu0_after:g} at {st.step_time:g} s [s]" for st in scores[0].steps
    ]
    lines += [
        "### Unscented Kalman filter, thesis 4.5 (gradient load), measurement sets z1, z2, z3",
        "",
        "Settling times: from the step / from the first excited instant after it (inf: not within the segment;"
        " nan: the contact was never excited in the segment).",
        "",
        markdown_table(
            ["estimator", "mu0 RMS excited", "creepage RMS", "creep force RMS [N]", "T_e RMS [N m]", *step_cols], rows
        ),
        "",
        f"![UKF 4.5]({_save(fig45, out / 'fig_4_11_to_4_14.png')})",
        "",
    ]
    _write_csv(
        out / "table_ch4_5.csv",
        ["estimator", "mu0_rms_excited", "creepage_rms", "creep_force_rms", "t_e_rms"],
        [r[:5] for r in rows],
    )
    return lines


def chapter5(out: Path, conditions, cases, quick: bool, say) -> list[str]:
    over = {"duration": 10.0} if quick else {}
    lines = ["## Chapter 5 programmes (simulated rig tests)", ""]
    t52, t53, truth_rows, ident_rows = [], [], [], []
    for cond in conditions:
        per_case_52, per_case_53 = [], []
        pooled: dict[str, list[np.ndarray]] = {"creepage": [], "creep_force": [], "speed": []}
        mu0_fig = {}
        rec_for_fig = None
        for case in cases:
            sc = load_scenario(f"ch5_{cond}", {"load": {"case": case}, **over})
            rec = simulate(sc)
            ests = {ms: estimate_recording(rec, sc.rig, EstimatorSettings(measurements=ms))[0] for ms in SETS}
            say(f"ch5 {cond} case {case}")
            per_case_52.append(rms_between(ests["z2"], ests["z1"]))
            per_case_53.append(rms_between(ests["z3"], ests["z1"]))
            for ms in SETS:
                s = score(rec, ests[ms], sc, ms)
                truth_rows.append(
                    [cond, case, ms, s.rms_excited, s.excited_fraction, s.known_fraction, s.median_mu0_known]
                )
            e1 = ests["z1"]
            pooled["creepage"].append(e1["creepage"][rec["t"] > 0.5])
            pooled["creep_force"].append(e1["creep_force"][rec["t"] > 0.5])
            pooled["speed"].append(rolling_speed_of(e1, sc.rig)[rec["t"] > 0.5])
            mu0_fig[f"case {case}"] = e1
            rec_for_fig = (rec, sc)
        t52.append([cond, *per_case_52])
        t53.append([cond, *per_case_53])
        assert rec_for_fig is not None, "no load case given"
        rec, sc = rec_for_fig
        true_mu0 = float(sc.friction.values[0, 0])
        row, name = _identify_condition(cond, pooled, sc, true_mu0, out)
        ident_rows.append(row)
        fig = _mu0_cases_figure(mu0_fig, true_mu0, cond)
        lines += [f"![{cond} mu0 by load case]({_save(fig, out / f'fig_5_1_to_5_3_{cond}.png')})", ""]
        if name:
            lines += [f"![{cond} creep curve]({name})", ""]
    return lines + _chapter5_tables(out, cases, t52, t53, truth_rows, ident_rows)


def _identify_condition(cond: str, pooled: dict, sc, true_mu0: float, out: Path) -> tuple[list, str | None]:
    """mu0 fitted to the pooled points of estimator 1 (thesis Figure 5-5): a table row and the figure."""
    from adhesion.recording import Recording

    g, f, v = (np.concatenate(pooled[k]) for k in ("creepage", "creep_force", "speed"))
    try:
        fit = fit_polach(g, f, v, sc.rig)
    except Exception as exc:  # a condition without usable points is reported, not fatal
        return [cond, true_mu0, math.nan, math.nan, math.nan, math.nan, f"no fit: {exc}"], None
    pts = Recording({"creepage": g, "creep_force": f, "omega_roller": v / sc.rig.geometry.roller_radius})
    title = f"{cond}: mu0 = {fit.mu0:.3f} ({fit.mu0_low:.3f} .. {fit.mu0_high:.3f})"
    name = _save(identify_figure(pts, fit, sc.rig, title), out / f"fig_5_5_{cond}.png")
    return [cond, true_mu0, fit.mu0, fit.mu0_low, fit.mu0_high, fit.residual_ratio, fit.identifiable], name


def _chapter5_tables(out: Path, cases, t52, t53, truth_rows, ident_rows) -> list[str]:
    """Tables 5-2 and 5-3, the errors against the truth and the identification, as markdown and CSV."""
    lines: list[str] = []
    head = ["condition", *[f"case {c}" for c in cases]]
    lines += [
        "### Table 5-2: RMS of mu0, estimator 2 (z2) against estimator 1 (z1)",
        "",
        markdown_table(head, t52),
        "",
        "### Table 5-3: RMS of mu0, estimator 3 (z3) against estimator 1 (z1)",
        "",
        markdown_table(head, t53),
        "",
        "### Errors against the simulator's truth",
        "",
        markdown_table(
            ["condition", "case", "set", "mu0 RMS excited", "excited share", "known share", "median mu0 known"],
            truth_rows,
        ),
        "",
        "### mu0 identified by fitting Polach's curve to the points of estimator 1 (Figure 5-5)",
        "",
        markdown_table(["condition", "true mu0", "mu0", "95 % low", "95 % high", "D", "identifiable"], ident_rows),
        "",
    ]
    _write_csv(out / "table_5_2.csv", head, t52)
    _write_csv(out / "table_5_3.csv", head, t53)
    _write_csv(
        out / "errors_ch5.csv",
        ["condition", "case", "set", "mu0_rms_excited", "excited_share", "known_share", "median_mu0_known"],
        truth_rows,
    )
    _write_csv(
        out / "identify_ch5.csv", ["condition", "true_mu0", "mu0", "low", "high", "D", "identifiable"], ident_rows
    )
    return lines


def _mu0_cases_figure(ests: dict, true_mu0: float, cond: str):
    from adhesion.plotting import _plt

    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.5), constrained_layout=True)
    for name, est in ests.items():
        t = est["t"]
        step = max(1, len(t) // 4000)
        ax.plot(t[::step], est["mu0"][::step], lw=0.8, label=name)
    ax.axhline(true_mu0, color="k", ls="--", lw=1, label=f"true mu0 = {true_mu0:g}")
    ax.set_ylim(0, max(0.6, 2 * true_mu0))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("mu0 (estimator 1, z1)")
    ax.set_title(f"{cond}: mu0 by load case (thesis Figures 5-1..5-3 (d))")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def mismatch(out: Path, quick: bool, say) -> list[str]:
    """The calibration of the UKF on plants off their rig file (adhesion.calibration)."""
    from adhesion.calibration import (
        HEADER,
        INTERVAL_HEADER,
        MISMATCH_SUITE,
        family_rows,
        interval_score,
        reliability,
        reliability_figure,
        run_suite,
    )

    cases = MISMATCH_SUITE
    if quick:
        import dataclasses

        cases = tuple(dataclasses.replace(c, overrides={**c.overrides, "duration": 4.0}) for c in cases)
    results, pairs = run_suite(cases, progress=say)
    rows = [r.row() for r in results]
    families = family_rows(results)
    _write_csv(out / "calibration.csv", HEADER, rows)
    _write_csv(out / "calibration_families.csv", HEADER, families)
    intervals = [
        interval_score(rec, est, sc, r.label, r.family).row() for r, (rec, est, sc) in zip(results, pairs, strict=True)
    ]
    _write_csv(out / "intervals.csv", INTERVAL_HEADER, intervals)
    fig = _save(
        reliability_figure(reliability(pairs), "mu0_std against the actual error, mismatch suite"),
        out / "reliability.png",
    )
    return [
        "## Off the model: the mismatch suite (the plant departs from the rig file the UKF is given)",
        "",
        "Scored after 0.5 s, leaving out 0.5 s after each friction step. Coverage: of the time a definite",
        "condition is claimed, the share with the true mu0 within mu0 +- 2 sigma (goal >= 0.90); wrong",
        "definite: of that time, the share whose word is not the truth's (goal <= 0.05).",
        "",
        markdown_table(HEADER, rows),
        "",
        "By family (shares weighted by each recording's definite time):",
        "",
        markdown_table(HEADER, families),
        "",
        f"![reliability]({fig})",
        "",
        "Interval-first (docs/estimation.md): information of the published interval (0 says nothing, 1 is",
        "exact) over the settled and the excited time, misses (the truth outside it), the shares of",
        "definite, one-sided and unknown words, and wrong words (the word excludes the true band).",
        "",
        markdown_table(INTERVAL_HEADER, intervals),
        "",
    ]


def run_evaluation(args) -> int:
    from tqdm import tqdm

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    conditions = [c.strip() for c in args.conditions.split(",") if c.strip()]
    cases = [int(c) for c in args.cases.split(",") if c.strip()]
    bad = [c for c in conditions if c not in ("base", "water", "oil")]
    if bad:
        print(f"adhesion: error: --conditions: unknown condition {bad[0]!r} (base, water, oil)", file=sys.stderr)
        return 2
    from adhesion.calibration import MISMATCH_SUITE

    total = 5 + len(conditions) * len(cases) + len(MISMATCH_SUITE)
    bar = tqdm(total=total, desc="evaluate", unit="run", disable=args.quiet, file=sys.stderr)

    def say(label: str) -> None:
        bar.set_postfix_str(label)
        bar.update(1)

    with bar:
        lines = ["# Evaluation of the estimators on simulated programmes", ""]
        lines += chapter4(out, args.quick, say)
        lines += chapter5(out, conditions, cases, args.quick, say)
        lines += mismatch(out, args.quick, say)
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    print(f"report              {report}")
    return 0
