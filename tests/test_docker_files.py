"""docker/ is checked as far as it can be without an engine: YAML, commands, paths."""

import importlib
import re
from pathlib import Path

import yaml

from services.commands.cli import SERVICE_MAINS, build_parser

ROOT = Path(__file__).resolve().parents[1]


def test_compose_parses_and_runs_real_commands():
    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    services = compose["services"]
    assert {"router", "estimator", "api", "acquisition"} <= set(services)
    for name in ("estimator", "api", "acquisition"):
        command = services[name]["command"]
        assert command[0] in SERVICE_MAINS, (name, command[0])
        # the service's own parser takes the command, with compose's ${VAR:-default} at its default
        args = [re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", str(c)) for c in command[1:]]
        module = importlib.import_module(SERVICE_MAINS[command[0]][0])
        module.build_parser().parse_args(args)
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


def test_the_zenoh_files_load_and_bound_a_message_as_the_embedded_defaults_do():
    """zenoh itself reads each JSON5 file; each drops a message over the sessions' own bound."""
    import json

    import zenoh

    from services.bus.sessions import MAX_MESSAGE_BYTES

    for name in ("zenoh-router.json5", "secure/router.json5", "secure/client.json5"):
        conf = zenoh.Config.from_file(str(ROOT / "docker" / name))
        assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == MAX_MESSAGE_BYTES, name
