import hashlib
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# one numba cache per state of the library's sources, as the Makefile keys it: numba notices a
# change to a kernel's own file, not to the kernels it inlines from another
_SOURCES = hashlib.sha1(b"".join(p.read_bytes() for p in sorted((ROOT / "adhesion").rglob("*.py")))).hexdigest()
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache" / _SOURCES[:12]))
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402

from adhesion.params import load_rig  # noqa: E402

# the modules that start whole stacks, browsers or long programmes: `make test-fast` leaves them
# out (`pytest -m "not slow"`, a few minutes); `make test` and CI run everything
SLOW_MODULES = {
    "test_attacks.py", "test_calibration.py", "test_demo.py", "test_docs_browser.py", "test_faults_services.py",
    "test_hour_browser.py", "test_overload.py", "test_overview_browser.py", "test_restarts.py", "test_scale_out.py",
    "test_secure_bus.py", "test_soak.py", "test_up.py", "test_vehicle_live.py", "test_viewer_browser.py",
}  # fmt: skip


# and the tests elsewhere that take 6 s and more each (`pytest --durations`): whole programmes
# simulated and replayed, a command run end to end, an OPC UA round trip, the vehicle's hard runs
SLOW_TESTS = {
    "test_cli.py": ("test_evaluate_quick", "test_vehicle_simulate_and_replay", "test_replay_without_the_roller_speed",
                    "test_replay_and_identify_commands", "test_replay_refuses_a_recording_without_the_signal"),
    "test_readhesion.py": ("test_compare_control_json_of_a_programme_that_never_slips", "test_compare_control_command",
                           "test_oil_patch_at_full_torque_with_late_commands",
                           "test_longer_delays_move_only_the_set_point", "test_water_and_oil_programmes"),
    "test_estimators.py": ("test_stepping_equals_the_batch", "test_chapter_5_programmes"),
    "test_multirate.py": ("test_columns_of_any_layout_and_number_type", "test_a_replay_by_default_gives_the_estimator"),
    "test_bus.py": ("test_truncated_batches_are_refused",),
    "test_opcua.py": ("test_a_source_started_before_the_gateway_retries", "test_opcua_path_gives_the_estimates",
                      "test_the_limit_tag_is_written_by_the_source_alone"),
    # every user of the hard runs' fixture: the first would pay its 25 s
    "test_vehicle.py": ("test_the_plant_locks_every_wheel", "test_the_plant_holds_spinning_wheels",
                        "test_a_pulse_sensor_is_silent_from_standstill", "test_the_speed_holds_through_slides",
                        "test_no_sigma_shrinks_while_no_sensor", "test_a_standing_start_claims_no_slip",
                        "test_condition_words_are_the_vehicle_files", "test_a_train_log_with_only_speeds"),
}  # fmt: skip


# the modules whose tests start real services (Zenoh sessions and routers, uvicorn, an OPC UA
# server, the stack): `pytest -m services`, or `-m "not services"` for the library alone; the
# browser tests (Chromium through playwright) are `-m browser`
SERVICE_MODULES = {
    "test_api.py", "test_api_schema.py", "test_attacks.py", "test_dashboard.py", "test_faults_services.py",
    "test_opcua.py", "test_overload.py", "test_report.py", "test_restarts.py", "test_scale_out.py",
    "test_secure_bus.py", "test_services_bus.py", "test_soak.py", "test_up.py", "test_vehicle_live.py",
}  # fmt: skip


def _browser(item) -> bool:
    return item.path.name.endswith("_browser.py")


def _services(item) -> bool:
    return item.path.name in SERVICE_MODULES or _browser(item)


def _slow(item) -> bool:
    return item.path.name in SLOW_MODULES or item.name.startswith(SLOW_TESTS.get(item.path.name, ()))


def pytest_collection_modifyitems(config, items):
    for item in items:
        if _slow(item):
            item.add_marker(pytest.mark.slow)
        if _services(item):
            item.add_marker(pytest.mark.services)
        if _browser(item):
            item.add_marker(pytest.mark.browser)
    config.stash[_STACKS] = any(item.path.name in SLOW_MODULES for item in items)


_STACKS = pytest.StashKey[bool]()


@pytest.fixture(scope="session", autouse=True)
def _kernels_compiled_once(request):
    """Before a run that starts stacks, the kernels the services load are compiled here, once,
    into the cache they share: a service's readiness then waits for a cache load, not for a
    compiler racing the other tests on a busy machine (a stack's fixture gave up after 300 s)."""
    if request.config.stash.get(_STACKS, False):
        from adhesion.scenario import load_scenario
        from adhesion.simulate import Simulator
        from adhesion.vehicle_sim import VehicleSimulator, load_vehicle_scenario
        from services.estimator.config import EstimatorServiceConfig
        from services.estimator.service import load_kernels

        load_kernels(load_rig(), EstimatorServiceConfig())  # the estimator's
        Simulator(load_scenario("ch5_water", {"duration": 0.01})).step(10)  # a simulated rig's
        VehicleSimulator(load_vehicle_scenario("vehicle_autumn", {"duration": 0.05})).step(10)  # a car's
    yield


@pytest.fixture(scope="session")
def rig():
    return load_rig()


@pytest.fixture(scope="session")
def rig_text():
    from adhesion.params import default_rig_path

    return default_rig_path().read_text()


def stop_process(proc, grace: float = 10.0) -> None:
    """Ctrl-C a started service (or `up`), and kill it if it has not gone within ``grace`` s."""
    import signal
    import subprocess

    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=grace)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def wait_for(what: str, check, timeout: float, poll: float = 0.05, hint: str = ""):
    """check()'s first true value, polled until ``timeout`` s; AssertionError naming ``what`` after."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out waiting for {what}{hint}")


def _postgres_bin() -> Path | None:
    """The folder of the distribution's initdb and pg_ctl (PATH, or Debian's /usr/lib/postgresql/N/bin)."""
    import shutil

    found = shutil.which("initdb")
    if found and shutil.which("pg_ctl"):
        return Path(found).resolve().parent
    for candidate in sorted(Path("/usr/lib/postgresql").glob("*/bin"), reverse=True):
        if (candidate / "initdb").exists() and (candidate / "pg_ctl").exists():
            return candidate
    return None


@pytest.fixture(scope="session")
def postgres_server():
    """A throw-away PostgreSQL server on 127.0.0.1 and an ephemeral port, in a temporary folder
    (initdb, pg_ctl), stopped at the end; its URL without a database. Skipped, saying why, where
    the distribution's server is not installed (`make postgres` installs it)."""
    import subprocess

    from services.bus.sessions import free_port

    bin_dir = _postgres_bin()
    if bin_dir is None:
        pytest.skip("PostgreSQL's initdb and pg_ctl are not installed (make postgres): the store tests ran on SQLite")
    pytest.importorskip("psycopg", reason="psycopg is not installed (make install)")
    import shutil
    import tempfile

    # a folder of its own under the system's temporary folder: the server's user must reach it
    # (pytest's are private to the user running the tests)
    folder = Path(tempfile.mkdtemp(prefix="adhesion-postgres-"))
    data, sockets = folder / "data", folder / "sockets"
    sockets.mkdir()
    run_as = []
    if os.geteuid() == 0:  # initdb refuses root: the server runs as the distribution's postgres user
        import pwd

        try:
            pw = pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root without a postgres user: initdb cannot run")
        os.chown(folder, pw.pw_uid, pw.pw_gid)
        os.chown(sockets, pw.pw_uid, pw.pw_gid)
        run_as = ["runuser", "-u", "postgres", "--"]
    port = free_port()

    def run(*args):
        done = subprocess.run([*run_as, *map(str, args)], capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            raise RuntimeError(f"{args[0]} failed: {done.stderr[-2000:]}")

    run(bin_dir / "initdb", "-D", data, "-A", "trust", "-U", "adhesion", "--no-sync")
    options = f"-p {port} -k {sockets} -c listen_addresses=127.0.0.1 -c fsync=off"
    run(bin_dir / "pg_ctl", "-D", data, "-o", options, "-l", folder / "server.log", "-w", "-t", "60", "start")
    try:
        yield f"postgresql://adhesion@127.0.0.1:{port}"
    finally:
        subprocess.run(
            [*run_as, str(bin_dir / "pg_ctl"), "-D", str(data), "-m", "fast", "-w", "stop"],
            capture_output=True,
            timeout=60,
        )
        shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture()
def postgres_url(postgres_server, request):
    """A new, empty database on the throw-away server for one test."""
    import uuid

    import psycopg

    name = f"t_{uuid.uuid4().hex[:12]}"
    with psycopg.connect(f"{postgres_server}/postgres", autocommit=True) as con:
        con.execute(f"CREATE DATABASE {name}")
    return f"{postgres_server}/{name}"
