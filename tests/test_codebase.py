"""The rules of ARCHITECTURE.md that the code can be held to: the library imports no service,
no function grows past about 80 lines (numba kernels that are one formula excepted, by name),
and adding an estimator kind takes its registry entry alone on the Python side."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("adhesion", "services", "dashboard")
MAX_LINES = 80
# compiled kernels whose length is one formula: the filters' process integration (one RK4/Heun
# of the plant for both formulations) and the simulator's sample (sensors, control ticks,
# sub-steps); split in two, the simulator ran 5-10 % slower (bench_simulate), so it stays whole
LONG_KERNELS = {"adhesion/estimators/model.py:process", "adhesion/simulate.py:_advance"}


def functions():
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    yield path.relative_to(ROOT).as_posix(), node


def test_no_function_is_longer_than_80_lines():
    long = []
    for where, node in functions():
        lines = node.end_lineno - node.lineno + 1
        compiled = any("njit" in ast.unparse(d) for d in node.decorator_list)
        if lines > MAX_LINES and not (compiled and f"{where}:{node.name}" in LONG_KERNELS):
            long.append(f"{where}:{node.name} ({lines} lines)")
    assert not long, long


def test_the_library_imports_no_service():
    for path in (ROOT / "adhesion").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            bad = [n for n in names if n.split(".")[0] in ("services", "dashboard")]
            assert not bad, (path, bad)


def test_estimator_kinds_come_from_one_registry():
    from adhesion.estimators import ESTIMATOR_KINDS, EstimatorSettings, KalmanEstimator
    from adhesion.params import load_rig
    from services.commands.cli import build_parser

    assert set(ESTIMATOR_KINDS) == {"ukf", "ekf"}
    # the settings, the CLI and the filter read the registry, not lists of their own
    fields = {f.name: f for f in __import__("dataclasses").fields(EstimatorSettings)}
    assert fields["kind"].metadata["choices"] == tuple(ESTIMATOR_KINDS)
    replay = build_parser()._subparsers._group_actions[0].choices["replay"]
    choice = next(a for a in replay._actions if a.dest == "estimator").choices
    assert tuple(choice) == ("kf", *ESTIMATOR_KINDS)
    rig = load_rig()
    for name, kind in ESTIMATOR_KINDS.items():
        assert KalmanEstimator(rig, EstimatorSettings(kind=name)).kind == kind.code
    with pytest.raises(ValueError, match="is not one of"):
        EstimatorSettings(kind="particle")


DOCS = (
    ROOT / "README.md",
    ROOT / "CHANGELOG.md",
    ROOT / "CONTRIBUTING.md",
    ROOT / "ARCHITECTURE.md",
    *sorted((ROOT / "docs").glob("*.md")),
)


def test_the_docs_stand_alone_and_their_links_resolve():
    """A clone holds all it cites: no path outside the repository (the project's working notes
    are not part of it), every relative link of the README and docs/ names a file that exists,
    and the README stays a five-minute read."""
    import re

    outside, broken = [], []
    sources = [*DOCS, *(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))]
    for path in sources:
        text = path.read_text()
        if "../shared" in text or "shared/reference" in text:
            outside.append(path.relative_to(ROOT).as_posix())
        if path.suffix == ".md":
            for target in re.findall(r"\]\(([^)#\s]+)", text):
                if not target.startswith(("http://", "https://")) and not (path.parent / target).exists():
                    broken.append(f"{path.relative_to(ROOT).as_posix()}: {target}")
    assert outside == [] and broken == [], (outside, broken)
    assert len((ROOT / "README.md").read_text().splitlines()) <= 200


def test_the_configuration_page_is_what_the_fields_say():
    """docs/configuration.md is written from the parameter dataclasses' fields: a key added,
    renamed or given another range without running scripts/configuration_docs.py fails here."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("configuration_docs", ROOT / "scripts" / "configuration_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert (ROOT / "docs" / "configuration.md").read_text() == module.page(), "run scripts/configuration_docs.py"


def test_the_benchmark_page_is_what_its_json_says():
    """docs/benchmarks.md is laid out from docs/benchmarks/*.json by scripts/benchmark_docs.py:
    a figure edited by hand, or a benchmark's JSON added or run again without the page written,
    fails here; so does a JSON file no section shows."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("benchmark_docs", ROOT / "scripts" / "benchmark_docs.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert (ROOT / "docs" / "benchmarks.md").read_text() == module.page(), "run scripts/benchmark_docs.py"
    shown = {s.file for s in module.SECTIONS}
    assert {p.name for p in (ROOT / "docs" / "benchmarks").glob("*.json")} == shown


def test_every_module_is_named_in_the_architecture():
    """ARCHITECTURE.md names every module of the packages (by its file's stem), so a module
    added without a line there fails here."""
    import re

    text = (ROOT / "ARCHITECTURE.md").read_text()
    unnamed = [
        path.relative_to(ROOT).as_posix()
        for pkg in PACKAGES
        for path in sorted((ROOT / pkg).rglob("*.py"))
        if path.stem not in ("__init__", "__main__") and not re.search(rf"\b{re.escape(path.stem)}\b", text)
    ]
    assert unnamed == [], unnamed
