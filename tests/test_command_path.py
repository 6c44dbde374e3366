"""The command path and the codec, message by message: what a forger or a broken peer can send,
and that each is refused, counted, and never raises (the gate and the decoder in process; the
whole stack under attack is tests/test_attacks.py)."""

import json
import math

import pytest

from services import bus
from services.bus.auth import BusKey, write_key_file
from services.sources.base import CommandGate, SourceStats

KEY = BusKey(b"k" * 32)
DRIVE_LIMIT = 5.5  # N m
SAFE_LIMIT = 0.5  # N m: what the drive falls back to without a fresh command
CMD_KEY = "adhesion/rig/axle1/command"


class Clock:
    now = 100.0

    def __call__(self):
        return self.now


def gate(key=KEY, clock=None, events=None):
    g = CommandGate(
        "rig",
        "axle1",
        "estimator",
        SourceStats(),
        key,
        DRIVE_LIMIT,
        SAFE_LIMIT,
        timeout=0.5,
        clock=clock or Clock(),
        on_change=None if events is None else lambda *e: events.append(e),
    )
    g.published_t = 10.0
    return g


def command(t=10.0, limit=2.0, issuer="estimator", seq=0):
    return bus.encode_message("command", "rig", "axle1", seq, t=t, torque_limit=limit, status="estimate", issuer=issuer)


def raw(body: str) -> bytes:
    return body.encode()


def test_a_signed_fresh_command_is_applied():
    g = gate()
    payload = command()
    assert g.accept(CMD_KEY, payload, KEY.sign(CMD_KEY, payload))
    assert g.limit() == 2.0 and g.stats.commands == 1 and g.stats.commands_rejected == 0


@pytest.mark.parametrize(
    ("payload", "tag", "reason"),
    [
        (command(issuer="estimator"), None, "tag"),  # the issuer string is no identity
        (command(), b"hmac-sha256:" + b"0" * 64, "tag"),
        (command(limit=0.0), KEY.sign(CMD_KEY, command(limit=2.0)), "tag"),  # a tag of another payload
        (command(), BusKey(b"x" * 32).sign(CMD_KEY, command()), "tag"),  # another run's key
        (command(t=1e300), None, "tag"),
    ],
)
def test_commands_without_the_runs_tag_are_refused(payload, tag, reason):
    g = gate()
    assert not g.accept(CMD_KEY, payload, tag)
    assert g.refusals.counts[reason] == 1 and g.stats.commands == 0 and g.limit() == SAFE_LIMIT


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (command(t=1e300), "codec"),  # t far beyond any sample time
        (
            raw(
                '{"v":1,"kind":"command","vehicle":"rig","axle":"axle1","seq":0,"t":NaN,"torque_limit":1,'
                '"status":"e","issuer":"estimator"}'
            ),
            "codec",
        ),
        (
            raw(
                '{"v":1,"kind":"command","vehicle":"rig","axle":"axle1","seq":0,"t":10,"torque_limit":Infinity,'
                '"status":"e","issuer":"estimator"}'
            ),
            "codec",
        ),
        (command(limit=1e308), "codec"),
        (command(limit=50.0), "range"),  # above the drive's own limit
        (command(t=10.5), "time"),  # computed from samples this source has not sent
        (command(t=9.5), "stale"),  # computed from samples 0.5 s behind
        (command(issuer="mallory"), "issuer"),
    ],
)
def test_signed_commands_out_of_range_or_time_are_refused(payload, reason):
    g = gate()
    assert not g.accept(CMD_KEY, payload, KEY.sign(CMD_KEY, payload))  # signed: what a compromised peer could do
    assert g.refusals.counts[reason] == 1 and g.stats.commands == 0 and g.limit() == SAFE_LIMIT


def test_replays_and_other_keys_are_refused_and_null_means_the_drives_limit():
    g = gate()
    first, later = command(t=10.0), command(t=10.02, limit=3.0)
    g.published_t = 10.05
    assert g.accept(CMD_KEY, later, KEY.sign(CMD_KEY, later))
    assert not g.accept(CMD_KEY, first, KEY.sign(CMD_KEY, first))  # an older command, replayed
    assert g.refusals.counts["order"] == 1 and g.limit() == 3.0
    assert not g.accept("adhesion/rig/axle2/command", later, KEY.sign(CMD_KEY, later))
    none = command(t=10.04, limit=None)
    assert g.accept(CMD_KEY, none, KEY.sign(CMD_KEY, none)) and g.limit() == DRIVE_LIMIT


def test_a_command_is_bound_to_its_axle_by_its_tag_and_its_body():
    """A real command of axle2, re-published on axle1's key, is refused by its tag (it covers
    the key expression); one signed for axle1's key whose body names axle2 by its body check."""
    g = gate()
    axle2 = bus.encode_message(
        "command", "rig", "axle2", 0, t=10.0, torque_limit=0.0, status="estimate", issuer="estimator"
    )
    assert not g.accept(CMD_KEY, axle2, KEY.sign("adhesion/rig/axle2/command", axle2))
    assert g.refusals.counts["tag"] == 1
    assert not g.accept(CMD_KEY, axle2, KEY.sign(CMD_KEY, axle2))
    assert g.refusals.counts["axle"] == 1 and g.stats.commands == 0 and g.limit() == SAFE_LIMIT
    own = command(t=10.0, limit=3.0)
    assert g.accept(CMD_KEY, own, KEY.sign(CMD_KEY, own)) and g.limit() == 3.0  # the real one still passes


def test_a_run_without_control_refuses_commands_and_leaves_the_drive_its_own_limit():
    g = CommandGate("rig", "axle1", "estimator", SourceStats(), KEY, DRIVE_LIMIT, SAFE_LIMIT, commanded=False)
    g.published_t = 10.0
    payload = command()
    assert not g.accept(CMD_KEY, payload, KEY.sign(CMD_KEY, payload))
    assert g.refusals.counts["unauthenticated"] == 1 and g.limit() == math.inf


def test_without_a_key_every_command_is_refused():
    g = gate(key=None)
    payload = command()
    assert not g.accept(CMD_KEY, payload, KEY.sign(CMD_KEY, payload))
    # no command path configured: the drive runs on its own limits, as without re-adhesion control
    assert g.refusals.counts["unauthenticated"] == 1 and math.isinf(g.limit())


def test_commands_that_stop_lapse_to_the_safe_limit_never_to_none():
    clock, events = Clock(), []
    g = gate(clock=clock, events=events)
    assert g.limit() == SAFE_LIMIT and not events  # before the first command: safe, not "none"
    payload = command(limit=3.0)
    assert g.accept(CMD_KEY, payload, KEY.sign(CMD_KEY, payload)) and g.limit() == 3.0
    clock.now += 0.4
    assert g.limit() == 3.0
    clock.now += 0.2  # 0.6 s after the last command, past the 0.5 s timeout
    assert g.limit() == SAFE_LIMIT and g.stats.lapses == 1
    assert g.limit() == SAFE_LIMIT and g.stats.lapses == 1  # one lapse, one event
    assert [e[0] for e in events] == ["command_lapse"] and "0.5 N m" in events[0][1]
    g.published_t = 10.2
    payload = command(t=10.2, limit=2.5)
    assert g.accept(CMD_KEY, payload, KEY.sign(CMD_KEY, payload)) and g.limit() == 2.5
    assert [e[0] for e in events] == ["command_lapse", "command_resumed"]


def test_the_subscriber_callback_never_raises():
    class Sample:
        key_expr = CMD_KEY
        attachment = None

        class payload:
            @staticmethod
            def to_bytes():
                raise RuntimeError("a broken payload")

    g = gate()
    g.on_sample(Sample())
    assert g.refusals.counts["error"] == 1 and g.stats.commands_rejected == 1


@pytest.mark.parametrize(
    ("payload", "message"),
    [
        (b"[" * 30_000 + b"]" * 30_000, "depth limit exceeded"),
        (raw('{"v":1,"kind":"estimate","seq":' + "9" * 5000 + "}"), "number is infinity"),
        (raw('{"v":1,"kind":"estimate","vehicle":"a","axle":"b","seq":' + str(2**64) + ',"t":1}'), "not a count"),
        (raw(json.dumps({"v": 1, "kind": "estimate", "vehicle": "a", "axle": "b", "seq": 1, "t": 1.0, "mu0": 2**70,
                         "mu0_std": 0.1, "mu": 0.1, "creepage": 0.0, "creep_force": 0.0, "t_e": 0.0, "t_load": 0.0,
                         "omega_roller": 1.0, "condition": "dry"})), "'mu0' = 1.18059e\\+21 is outside"),
        (raw('{"v":1,"kind":"alarm","vehicle":"a","axle":"b","seq":1,"t":1e26,"event":"onset","condition":"low"}'),
         "'t' = 1e\\+26 is outside"),
        (raw('{"v":1,"kind":"alarm","vehicle":"a","axle":"b","seq":1,"t":-Infinity,"event":"onset",'
             '"condition":"low"}'), "not UTF-8 JSON: no digit after sign"),
    ],
)  # fmt: skip
def test_hostile_json_is_a_codec_error_not_a_crash(payload, message):
    with pytest.raises(bus.CodecError, match=message):
        bus.decode_message(payload)


def test_unknown_fields_are_dropped_and_known_extras_checked():
    body = json.loads(bus.encode_message("estimate", "a", "b", 1, t=1.0, mu0=0.3, mu0_std=0.01, mu=0.29,
                                         creepage=0.01, creep_force=100.0, t_e=1.0, t_load=0.5, omega_roller=60.0,
                                         condition="dry", degraded=False, faults=["nan"]))  # fmt: skip
    body["payload"] = {"nested": [1, 2, 3]}
    msg = bus.decode_message(json.dumps(body).encode())
    assert "payload" not in msg and msg["faults"] == ["nan"] and msg["degraded"] is False
    body["faults"] = [{"deep": 1}]
    with pytest.raises(bus.CodecError, match="'faults' is not a short list of names"):
        bus.decode_message(json.dumps(body).encode())


def test_key_files_are_private_and_checked(tmp_path):
    path = write_key_file(tmp_path / "k")
    assert path.stat().st_mode & 0o777 == 0o600
    key = BusKey.from_file(path)
    assert key.sign(CMD_KEY, b"x") == BusKey.from_file(path).sign(CMD_KEY, b"x")
    path.chmod(0o644)
    with pytest.raises(ValueError, match="readable by others"):
        BusKey.from_file(path)
    (tmp_path / "bad").write_text("not hex")
    (tmp_path / "bad").chmod(0o600)
    with pytest.raises(ValueError, match="hex digits"):
        BusKey.from_file(tmp_path / "bad")


def test_a_commanded_set_point_is_in_force_until_the_commands_stop():
    clock = Clock()
    g = gate(clock=clock)
    assert g.in_force() == (SAFE_LIMIT, None)  # no command yet: the slip loop's own fallback
    payload = bus.encode_message("command", "rig", "axle1", 0, t=10.0, torque_limit=3.0, creepage_setpoint=0.018,
                                 status="estimate", issuer="estimator")  # fmt: skip
    assert g.accept(CMD_KEY, payload, KEY.sign(CMD_KEY, payload))
    assert g.in_force() == (3.0, 0.018)
    clock.now += 0.6
    assert g.in_force() == (SAFE_LIMIT, None)  # lapsed: the fallback again, never the old set point


@pytest.mark.parametrize("setpoint", [0.0, -0.01, 0.9, "0.02", 1e300])
def test_a_set_point_out_of_range_or_not_a_number_is_refused(setpoint):
    g = gate()
    body = json.loads(command())
    body["creepage_setpoint"] = setpoint
    payload = json.dumps(body).encode()
    assert not g.accept(CMD_KEY, payload, KEY.sign(CMD_KEY, payload))
    assert g.refusals.counts["codec"] == 1 and g.in_force() == (SAFE_LIMIT, None)


def test_each_role_signs_its_own_kinds_and_the_api_can_command_no_drive(tmp_path):
    """Every service of a run holds the keys of its roles alone (auth.SERVICE_ROLES), derived from
    the run's key: a tag names its role, a role may sign only its kinds, and a process without a
    role's key can neither sign as it nor be fooled by a tag relabelled to it."""
    from services.bus.auth import SERVICE_ROLES, TagError, write_role_key_file

    run_file = write_key_file(tmp_path / "run.key")
    run = BusKey.from_file(run_file)
    held = {}
    for service, roles in SERVICE_ROLES.items():
        path = write_role_key_file(tmp_path / f"{service}.key", run_file, roles)
        assert path.stat().st_mode & 0o777 == 0o600
        held[service] = BusKey.from_file(path, "source" if service == "source" else service)
        assert held[service].roles == tuple(r for r in run.roles if r in roles)
    api, source, estimator = held["api"], held["source"], held["estimator"]
    samples_key = "adhesion/rig/axle1/samples"
    # the API, the part a network reaches, signs neither a command nor a sample batch
    for key_expr in (CMD_KEY, samples_key):
        with pytest.raises(TagError, match="holds no key to sign as"):
            api.sign(key_expr, b"x")
    # what the estimator signs, the source and the API check, each what it takes in
    command = b'{"kind": "command"}'
    source.verify(CMD_KEY, command, estimator.sign(CMD_KEY, command))
    estimate_key = "adhesion/rig/axle1/estimate"
    api.verify(estimate_key, b"e", estimator.sign(estimate_key, b"e"))
    # the source's own status, signed as its identity, passes the estimator's check
    status_key = "adhesion/rig/axle1/status"
    assert source.sign(status_key, b"s").startswith(b"hmac-sha256:source:")
    estimator.verify(status_key, b"s", source.sign(status_key, b"s"))
    # a role that may not sign a kind is refused, whatever key signed it: a source's status tag
    # put on an estimate's key, and the run's own samples tag relabelled as a command
    with pytest.raises(TagError, match="role 'source', which may not sign a 'estimate'"):
        api.verify(estimate_key, b"e", source.sign(status_key, b"e"))
    relabelled = run.sign(samples_key, b"x").replace(b":samples:", b":command:")
    with pytest.raises(TagError, match="a wrong authentication tag"):
        source.verify(CMD_KEY, b"x", relabelled)
    # a holder without the role's key cannot check it (and so cannot be fooled into taking it)
    with pytest.raises(TagError, match="holds no key of role 'samples'"):
        api.verify(samples_key, b"x", run.sign(samples_key, b"x"))
    # the tags of the run's key and of a role's file are the same; a tag of no role is refused
    assert run.sign(estimate_key, b"e") == estimator.sign(estimate_key, b"e")
    with pytest.raises(TagError, match="names no signer's role"):
        source.verify(CMD_KEY, b"x", b"hmac-sha256:" + b"0" * 64)
    (tmp_path / "odd.key").write_text("pilot " + "00" * 32 + "\n")
    (tmp_path / "odd.key").chmod(0o600)
    with pytest.raises(ValueError, match="pilot"):
        BusKey.from_file(tmp_path / "odd.key")
