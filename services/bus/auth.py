"""Authenticated messages: an HMAC-SHA256 over the key expression and the payload, with a key
of the signer's role, carried in the Zenoh attachment of every message that can change what the
product says or does (sample batches, estimates, alarms, statuses, events, commands).

A field such as a command's issuer or an estimate's axle is a string its sender writes; the tag
is what proves it. It covers the key expression as well as the bytes, so a real command
re-published on another axle's key, or a real estimate on another vehicle's, is refused.

**Roles.** The run's key (32 random bytes in a file only its owner may read; ``adhesion up``
makes one per run) is not handed to the services. Each role's key is derived from it,
K_role = HMAC(run key, "adhesion bus role" NUL role), and a service is given a file with the
keys of the roles it signs as and those it checks (``SERVICE_ROLES``), nothing else. A message
of each kind may be signed by the roles of ``SIGNERS`` alone, and its tag names its role, so a
process that holds a role's key can sign as that role only: the API, the part a network
reaches, holds no key of the sample batches or the commands, and so can neither feed the
estimator nor command a drive. With HMAC a checker can also sign, so each role a service checks
is a role it could forge: the sources check commands (and could sign them), the dashboard
checks sample batches. A file of the run's key itself (as ``adhesion command-key`` writes)
holds every role, as a lone service outside ``up`` needs.

The tag is ``b"hmac-sha256:" + role + b":" + hex digest`` of ``role NUL key expression NUL
payload``; a service is given its file with ``--key-file`` (also ``--command-key-file``) or
``$ADHESION_COMMAND_KEY_FILE``. Which of the run's processes may put on which keys at all is
the secure router's access control (docker/secure).
"""

from __future__ import annotations

import hmac
import os
import secrets
import stat
from pathlib import Path

from services.bus.keys import CodecError

KEY_ENV = "ADHESION_COMMAND_KEY_FILE"
KEY_BYTES = 32
PREFIX = b"hmac-sha256:"
ROLES = ("samples", "source", "command", "estimator", "api", "stack")
# who may sign a message of each kind (its key expression's last segment)
SIGNERS = {
    "samples": ("samples",),
    "command": ("command",),
    "estimate": ("estimator",),
    "alarm": ("estimator",),
    "status": ("source", "estimator"),
    "event": ("source", "estimator", "api", "stack"),
}
# the role a message of each kind is signed as; a status or an event: the process's own
SIGNED_AS = {"samples": "samples", "command": "command", "estimate": "estimator", "alarm": "estimator"}
# the roles whose keys each service of `adhesion up` is given: what it signs and what it checks
SERVICE_ROLES = {
    "estimator": ("samples", "source", "command", "estimator"),  # checks batches; signs commands, estimates
    "source": ("samples", "source", "command"),  # signs batches and its status; checks commands
    "api": ("source", "estimator", "api", "stack"),  # checks estimates, alarms, events; signs its events
    "dashboard": ("samples", "source", "estimator", "api", "stack"),  # checks what it logs; signs nothing
}


class TagError(CodecError):
    """A message without the tag of the run's key, or with a wrong one."""


def role_secret(run_secret: bytes, role: str) -> bytes:
    """A role's key, derived from the run's: HMAC(run key, "adhesion bus role" NUL role)."""
    return hmac.digest(run_secret, b"adhesion bus role\0" + role.encode(), "sha256")


class BusKey:
    """The keys a process holds, by role: it signs each message as the role of its kind (a status
    or an event as its own ``identity``), and checks a message's tag with the key of the role the
    tag names, where that role may sign that kind.

    ``BusKey(run_secret)`` holds every role; ``BusKey(roles={role: key})`` some of them."""

    def __init__(self, secret: bytes | None = None, identity: str = "estimator", roles: dict[str, bytes] | None = None):
        if roles is None:
            if secret is None or len(secret) < 16:
                raise ValueError("a bus key needs at least 16 bytes")
            roles = {role: role_secret(bytes(secret), role) for role in ROLES}
        unknown = set(roles) - set(ROLES)
        if unknown:
            raise ValueError(f"bus key roles {sorted(unknown)}: expected some of {', '.join(ROLES)}")
        self._keys = {role: bytes(k) for role, k in roles.items()}
        self.identity = identity

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(r for r in ROLES if r in self._keys)

    def _tag(self, role: str, key_expr: str, payload: bytes) -> bytes:
        # hmac.digest: OpenSSL's one-shot HMAC, a third of hmac.new's cost (a message a batch and axle)
        message = role.encode() + b"\0" + key_expr.encode() + b"\0" + payload
        return PREFIX + role.encode() + b":" + hmac.digest(self._keys[role], message, "sha256").hex().encode()

    def sign(self, key_expr: str, payload: bytes) -> bytes:
        """The tag of ``payload`` put on ``key_expr``, as the role of its kind; TagError where this
        process holds no key of that role."""
        kind = key_expr.rsplit("/", 1)[-1]
        role = SIGNED_AS.get(kind, self.identity)
        if role not in self._keys:
            raise TagError(f"on {key_expr}: this process holds no key to sign as {role!r}")
        return self._tag(role, key_expr, payload)

    def verify(self, key_expr: str, payload: bytes, tag: bytes | None) -> None:
        """TagError unless ``tag`` is the tag of ``payload`` on ``key_expr`` by a role that may sign
        its kind and whose key this process holds."""
        if not tag:
            raise TagError(f"on {key_expr}: no authentication tag")
        tag = bytes(tag)
        role = tag[len(PREFIX) :].split(b":", 1)[0].decode("ascii", "replace") if tag.startswith(PREFIX) else ""
        kind = key_expr.rsplit("/", 1)[-1]
        if role not in ROLES:
            raise TagError(f"on {key_expr}: a tag that names no signer's role (an older or a forged one)")
        if role not in SIGNERS.get(kind, ()):
            raise TagError(f"on {key_expr}: a tag of role {role!r}, which may not sign a {kind!r} message")
        if role not in self._keys:
            raise TagError(f"on {key_expr}: this process holds no key of role {role!r} to check it")
        if not hmac.compare_digest(tag, self._tag(role, key_expr, payload)):
            raise TagError(f"on {key_expr}: a wrong authentication tag (another key, key expression or payload)")

    def verify_sample(self, sample) -> bytes:
        """The payload of a zenoh sample whose attachment is a valid tag of it; TagError if not."""
        payload = sample.payload.to_bytes()
        tag = sample.attachment.to_bytes() if sample.attachment is not None else None
        self.verify(str(sample.key_expr), payload, tag)
        return payload

    @classmethod
    def from_file(cls, path: str | Path, identity: str = "estimator") -> BusKey:
        """The run's key (one line of hex: every role), or a service's file of role keys (a line
        ``role hex`` each, :func:`write_role_key_file`)."""
        path = Path(path)
        lines = [line.split() for line in read_private_file(path, "key file").splitlines() if line.strip()]
        try:
            if len(lines) == 1 and len(lines[0]) == 1:
                return cls(bytes.fromhex(lines[0][0]), identity=identity)
            return cls(roles={role: bytes.fromhex(k) for role, k in lines}, identity=identity)
        except ValueError as exc:
            raise ValueError(
                f"key file {path}: expected {2 * KEY_BYTES} hex digits, or lines of a role and its key ({exc})"
            ) from None


def read_private_file(path: str | Path, what: str, error: type[ValueError] = ValueError) -> str:
    """The stripped text of a secret's file (a key, a login), refused with ``error`` naming
    ``what`` and the path where it cannot be read or others may read it."""
    path = Path(path)
    try:
        text = path.read_text().strip()
    except OSError as exc:
        raise error(f"{what} {path}: {exc.strerror}") from None
    if path.stat().st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise error(f"{what} {path}: readable by others; chmod 600 it")
    return text


def write_key_file(path: str | Path) -> Path:
    """A new random key in a file only its owner can read."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(secrets.token_hex(KEY_BYTES) + "\n")
    return path


def write_role_key_file(path: str | Path, run_key_file: str | Path, roles: tuple[str, ...]) -> Path:
    """A file of the keys of ``roles`` (a line ``role hex`` each), derived from the run's key in
    ``run_key_file``, that only its owner can read: what one service of a run is given."""
    run = bytes.fromhex(read_private_file(run_key_file, "key file"))
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.writelines(f"{role} {role_secret(run, role).hex()}\n" for role in roles)
    return path


class SignedPublisher:
    """A zenoh publisher (or an Outbox's) whose every put carries the key's tag; with no key it
    puts plain messages (a bus without authentication, as outside `adhesion up`)."""

    def __init__(self, publisher, key_expr: str, key: BusKey | None):
        self._publisher, self.key_expr, self.key = publisher, str(key_expr), key

    def put(self, payload: bytes) -> None:
        tag = self.key.sign(self.key_expr, payload) if self.key is not None else None
        self._publisher.put(payload, attachment=tag)

    def undeclare(self) -> None:
        self._publisher.undeclare()


def signed_publisher(session, key_expr: str, key: BusKey | None, **options) -> SignedPublisher:
    """A publisher on ``key_expr`` of a session (or an Outbox) that signs with ``key``."""
    return SignedPublisher(session.declare_publisher(key_expr, **options), key_expr, key)


def payload_of(sample, key: BusKey | None) -> bytes:
    """A received sample's payload, its tag checked where a key is configured (TagError)."""
    return key.verify_sample(sample) if key is not None else sample.payload.to_bytes()


def key_from(path: str | None, identity: str = "estimator") -> BusKey | None:
    """The keys of ``--key-file`` or of $ADHESION_COMMAND_KEY_FILE, signing a status or an event
    as ``identity``; None without either."""
    path = path or os.environ.get(KEY_ENV)
    return BusKey.from_file(path, identity) if path else None
