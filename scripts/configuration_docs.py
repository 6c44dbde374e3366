"""Write docs/configuration.md from the fields of the parameter dataclasses, so that the page
cannot drift from the code: each key's type, default, unit and range come from its
``tables.spec`` field, its meaning from the comment beside it in the source.

    python scripts/configuration_docs.py            # writes docs/configuration.md
    python scripts/configuration_docs.py --check    # exit 1 if the page is not what it writes
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import math
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
PAGE = ROOT / "docs" / "configuration.md"

# (file, TOML section, module, dataclass): every table a user writes
TABLES = [
    ("rig file", "[geometry]", "adhesion.params", "Geometry"),
    ("rig file", "[mass]", "adhesion.params", "Mass"),
    ("rig file", "[material]", "adhesion.params", "Material"),
    ("rig file", "[motor] (and [motor_b] ... variants)", "adhesion.params", "Motor"),
    ("rig file", "[load]", "adhesion.params", "Load"),
    ("rig file", "[conditions.<name>]", "adhesion.params", "Condition"),
    ("rig file", "[creep]", "adhesion.params", "Creep"),
    ("rig file", "[sensors]", "adhesion.params", "Sensors"),
    ("rig file", "[sampling]", "adhesion.params", "Sampling"),
    ("scenario file", "[control]", "adhesion.control", "ControlSettings"),
    ("scenario file", "[sensors]", "adhesion.scenario", "SensorSettings"),
    ("scenario file", "[slip]", "adhesion.slip", "SlipLoopSettings"),
    (
        "scenario file",
        "[plant] (how the simulated plant departs from the rig file)",
        "adhesion.departures",
        "PlantDeparture",
    ),
    ("estimator file (--config)", "[estimator]", "adhesion.estimators.filters", "EstimatorSettings"),
    ("estimator file (--config)", "[condition]", "adhesion.detect", "ConditionSettings"),
    ("the estimator service", "re-adhesion", "adhesion.readhesion", "ReadhesionSettings"),
    ("vehicle file", "[body]", "adhesion.vehicle", "Body"),
    ("vehicle file", "[resistance]", "adhesion.vehicle", "Resistance"),
    ("vehicle file", "[axle]", "adhesion.vehicle", "Axle"),
    ("vehicle file", "[drive]", "adhesion.vehicle", "Drive"),
    ("vehicle file", "[sensors]", "adhesion.vehicle", "OnboardSensors"),
    (
        "vehicle file",
        "[condition] (rail under a train; defaults dry 0.25, wet 0.08, low 0.03)",
        "adhesion.detect",
        "ConditionSettings",
    ),
]


def comments(cls) -> dict[str, str]:
    """What the source says of each field: the comment lines just above it, then the comment
    beside it."""
    out: dict[str, str] = {}
    above: list[str] = []
    for line in inspect.getsource(cls).splitlines():
        text = line.strip()
        if text.startswith("# ") and line.startswith("    ") and not line.startswith("     "):
            above.append(text[2:].strip())
            continue
        m = re.match(r"^    (\w+)\s*:\s*[^=]+?(\s*=.*)?$", line.split("  # ")[0])
        if m and not text.startswith(("def ", "return ", '"""', "@")):
            beside = line.split("  # ", 1)[1].strip() if "  # " in line else ""
            out[m.group(1)] = " ".join([*above, beside]).strip().replace("# fmt: skip", "").strip()
        above = []
    return out


def bounds(meta) -> str:
    parts = []
    for key, sign in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")):
        v = meta.get(key)
        if v is not None:
            parts.append(f"{sign} {v:g}")
    if meta.get("choices"):
        parts.append("one of " + ", ".join(f"`{c}`" for c in meta["choices"]))
    return ", ".join(parts)


def default(field) -> str:
    if field.default is not dataclasses.MISSING:
        v = field.default
    elif field.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        v = field.default_factory()  # type: ignore[misc]
    else:
        return "required"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    if dataclasses.is_dataclass(v):
        return "(table)"
    return f"`{v!r}`" if not isinstance(v, float) else f"{v:g}"


def page() -> str:
    lines = [
        "# Configuration",
        "",
        "Every key of the files a user writes, with its unit and the range it must lie in. A value",
        "out of range is refused with a message naming the file, the section and the key. Written by",
        "`python scripts/configuration_docs.py` from the fields themselves (`tests/test_codebase.py`",
        "holds this page equal to what it writes), so it cannot drift from the code.",
        "",
    ]
    last_file = None
    for file, section, module, name in TABLES:
        cls = getattr(importlib.import_module(module), name)
        notes = comments(cls)
        if file != last_file:
            lines += [f"## The {file}", ""]
            last_file = file
        doc = (inspect.getdoc(cls) or "").split("\n\n")[0].replace("\n", " ")
        if doc.startswith(f"{name}("):  # the signature dataclasses write where there is no docstring
            doc = ""
        lines += [
            f"### {section}",
            "",
            f"`{module}.{name}`" + (f": {doc}" if doc else ""),
            "",
            "| key | unit | default | range | meaning |",
            "| --- | --- | --- | --- | --- |",
        ]
        for f in dataclasses.fields(cls):
            if not f.init or f.name.startswith("_"):
                continue
            meta = f.metadata
            note = notes.get(f.name, "").replace("|", "\\|")
            lines.append(f"| `{f.name}` | {meta.get('unit', '') or ''} | {default(f)} | {bounds(meta)} | {note} |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if docs/configuration.md differs")
    args = ap.parse_args()
    text = page()
    if args.check:
        same = PAGE.exists() and PAGE.read_text() == text
        print("docs/configuration.md is " + ("up to date" if same else "stale: run scripts/configuration_docs.py"))
        return 0 if same else 1
    PAGE.write_text(text)
    print(f"wrote {PAGE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
