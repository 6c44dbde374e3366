"""docker/ is checked as far as it can be without an engine: YAML, commands, paths."""

from pathlib import Path

import yaml

from services.cli import SERVICE_MAINS, build_parser

ROOT = Path(__file__).resolve().parents[1]


def test_compose_parses_and_runs_real_commands():
    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    services = compose["services"]
    assert {"router", "estimator", "api", "acquisition"} <= set(services)
    for name in ("estimator", "api", "acquisition"):
        command = services[name]["command"]
        assert command[0] in SERVICE_MAINS, (name, command[0])
        # the options given are the service's own
        module = __import__(SERVICE_MAINS[command[0]][0], fromlist=["main"])
        src = Path(module.__file__).read_text()
        for opt in (c for c in command if isinstance(c, str) and c.startswith("--")):
            assert f'"{opt}"' in src, (name, opt)
    assert services["api"]["ports"][0].startswith("127.0.0.1:")
    assert (ROOT / "docker" / "zenoh-router.json5").exists()
    build_parser()  # the CLI the image's entry point runs


def test_dockerfile_copies_what_exists():
    text = (ROOT / "docker" / "Dockerfile").read_text()
    for line in text.splitlines():
        if line.startswith("COPY "):
            for src in line.split()[1:-1]:
                assert (ROOT / src).exists(), src
    assert 'ENTRYPOINT ["adhesion"]' in text
