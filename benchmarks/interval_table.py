"""The interval-first measures of the UKF on the mismatch suite and the model-plant programmes,
written to docs/ (machine-written: they change with each build).

    python benchmarks/interval_table.py [--before before.json] [--out docs/intervals]
        [--filter-rate 2000 --measurements z2]   (the estimator service's own work)

Per recording: information (1 - ln(high / low) / ln 100 of the published 2-sigma interval of
mu0, clipped to [0.01, 1]) over the settled time and its excited part, misses (the truth
outside the interval by over 0.005), the shares of definite, one-sided (a range of bands) and
unknown words, and wrong words (the word excludes the true band). ``--before`` takes the JSON
of another build (the same command run there) and prints both side by side.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from adhesion.calibration import INTERVAL_HEADER, detuned_drive, loaded, run_interval_suite  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/intervals", help="path stem of the .json and .md written")
    ap.add_argument("--before", help="JSON of another build's run, shown beside this one")
    ap.add_argument("--before-name", default="the build before", help="what to call it (a commit)")
    ap.add_argument("--filter-rate", type=float, help="steps of the filter [Hz] (default: every sample)")
    ap.add_argument("--measurements", default="z1", choices=("z1", "z2", "z3"), help="the channels the filter takes")
    args = ap.parse_args()
    from tqdm import tqdm

    from adhesion.calibration import MISMATCH_SUITE, MODEL_PROGRAMMES
    from adhesion.estimators import EstimatorSettings

    cases = MISMATCH_SUITE + MODEL_PROGRAMMES
    with tqdm(total=len(cases), desc="recordings", file=sys.stderr) as bar:
        work = EstimatorSettings(filter_rate=args.filter_rate, measurements=args.measurements)
        scores = run_interval_suite(
            cases, estimator=work, progress=lambda label: (bar.set_postfix_str(label[:30]), bar.update(1))
        )
    rows = [dataclasses.asdict(s) for s in scores]
    before = {r["label"]: r for r in json.load(open(args.before))} if args.before else {}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(rows, indent=1) + "\n")

    def cell(r, name):
        v = r.get(name)
        return "–" if v is None or v != v else f"{v:.3f}"

    names = ["information", "information_excited", "misses", "definite", "bounded", "unknown", "wrong_word"]
    lines = ["| " + " | ".join(INTERVAL_HEADER) + " |", "|" + "---|" * len(INTERVAL_HEADER)]
    for r in rows:
        b = before.get(r["label"])
        cells = [cell(r, n) + (f" ({cell(b, n)})" if b else "") for n in names]
        lines.append(f"| {r['label']} | {r['family']} | " + " | ".join(cells) + " |")
    said = [s for s in scores if loaded(s)]
    summary = [
        "",
        f"- misses at most {max(s.misses for s in scores):.3f} (target 0.02); wrong words at most "
        f"{max(s.wrong_word for s in scores):.3f} (target 0.01)",
        f"- on the loaded recordings whose model the filter found consistent ({len(said)} of {len(scores)}), "
        f"a word other than unknown at least "
        f"{min(1 - s.unknown for s in said):.3f} of the settled time (target 0.80); information over the "
        f"excited time at least {min(s.information_excited for s in said if s.excited_s > 0):.3f} (target 0.75)",
    ]
    detuned_std = EstimatorSettings().detuned_torque_rel_std
    for s in scores:
        if detuned_drive(s):
            summary.append(
                f"- {s.label}: the currents misfit the motor model {s.detuned:.0%} of the settled time "
                f"(detuned: the torque trusted to {detuned_std:.0%}); a word other than unknown "
                f"{1 - s.unknown:.3f}, information {s.information:.3f}, misses {s.misses:.3f}"
            )
    head = [
        "Interval-first measures of this build"
        + (f" (in brackets: {args.before_name})" if before else "")
        + f", the filter taking {args.measurements} "
        + (f"at {args.filter_rate:g} Hz" if args.filter_rate else "at every sample")
        + ", written by `python benchmarks/interval_table.py"
        + (f" --filter-rate {args.filter_rate:g}" if args.filter_rate else "")
        + (f" --measurements {args.measurements}" if args.measurements != "z1" else "")
        + "`.",
        "",
    ]
    out.with_suffix(".md").write_text("\n".join(head + lines + summary) + "\n")
    print("\n".join(lines + summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
