"""Authenticated messages: an HMAC-SHA256 over the key expression and the payload, with a
per-run key, carried in the Zenoh attachment of every message that can change what the product
says or does (sample batches, estimates, alarms, statuses, events, commands).

A field such as a command's issuer or an estimate's axle is a string its sender writes; the tag
is what proves it. It covers the key expression as well as the bytes, so a real command
re-published on another axle's key, or a real estimate on another vehicle's, is refused. A key
is 32 random bytes in a file only its owner may read (``adhesion up`` makes one per run and
hands its path to every service it starts); a service is given it with ``--key-file`` (also
``--command-key-file``) or ``$ADHESION_COMMAND_KEY_FILE``. The tag is ``b"hmac-sha256:" + hex
digest`` of ``key expression + NUL + payload``, so any change to either is refused. One key
serves the whole run: it keeps out every process that does not hold it. Keeping the run's own
processes to their roles (only a source may put samples, only the estimator commands) is the
secure router's access control (docker/secure).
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


class TagError(CodecError):
    """A message without the tag of the run's key, or with a wrong one."""


class BusKey:
    """The run's shared secret: whoever publishes signs with it, whoever subscribes verifies."""

    def __init__(self, secret: bytes):
        if len(secret) < 16:
            raise ValueError("a bus key needs at least 16 bytes")
        self._secret = bytes(secret)

    def sign(self, key_expr: str, payload: bytes) -> bytes:
        """The tag of ``payload`` put on ``key_expr``."""
        # hmac.digest: OpenSSL's one-shot HMAC, a third of hmac.new's cost (a message a batch and axle)
        return PREFIX + hmac.digest(self._secret, key_expr.encode() + b"\0" + payload, "sha256").hex().encode()

    def verify(self, key_expr: str, payload: bytes, tag: bytes | None) -> None:
        """TagError unless ``tag`` is this key's tag of ``payload`` on ``key_expr``."""
        if not tag:
            raise TagError(f"on {key_expr}: no authentication tag")
        if not hmac.compare_digest(bytes(tag), self.sign(key_expr, payload)):
            raise TagError(f"on {key_expr}: a wrong authentication tag (another key, key expression or payload)")

    def verify_sample(self, sample) -> bytes:
        """The payload of a zenoh sample whose attachment is this key's tag of it; TagError if not."""
        payload = sample.payload.to_bytes()
        tag = sample.attachment.to_bytes() if sample.attachment is not None else None
        self.verify(str(sample.key_expr), payload, tag)
        return payload

    @classmethod
    def from_file(cls, path: str | Path) -> BusKey:
        path = Path(path)
        text = read_private_file(path, "key file")
        try:
            return cls(bytes.fromhex(text))
        except ValueError:
            raise ValueError(f"key file {path}: expected {2 * KEY_BYTES} hex digits") from None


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


def key_from(path: str | None) -> BusKey | None:
    """The key of ``--key-file`` or of $ADHESION_COMMAND_KEY_FILE; None without either."""
    path = path or os.environ.get(KEY_ENV)
    return BusKey.from_file(path) if path else None
