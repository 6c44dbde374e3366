"""Authenticated commands: an HMAC-SHA256 of the payload, with a per-run key, carried in the
Zenoh attachment of every command.

The issuer field of a command is a string its sender writes; the tag is what proves it. A
key is 32 random bytes in a file only its owner may read (``adhesion up`` makes one per run
and hands its path to the estimator and the sources it starts); a service is given it with
``--command-key-file`` or ``$ADHESION_COMMAND_KEY_FILE``. The tag is ``b"hmac-sha256:" +
hex digest`` of the exact payload bytes, so any change to them (a limit, a time, the issuer)
is refused. A secure router (docker/secure) keeps forgers off the key altogether; the tag
holds also where it does not.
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
    """A command without the tag of the run's key, or with a wrong one."""


class CommandKey:
    """The shared secret of the estimator (which signs) and the sources (which verify)."""

    def __init__(self, secret: bytes):
        if len(secret) < 16:
            raise ValueError("a command key needs at least 16 bytes")
        self._secret = bytes(secret)

    def sign(self, payload: bytes) -> bytes:
        # hmac.digest: OpenSSL's one-shot HMAC, a third of hmac.new's cost (a command a batch and axle)
        return PREFIX + hmac.digest(self._secret, payload, "sha256").hex().encode()

    def verify(self, payload: bytes, tag: bytes | None) -> None:
        """TagError unless ``tag`` is this key's tag of ``payload``."""
        if not tag:
            raise TagError("command without an authentication tag")
        if not hmac.compare_digest(bytes(tag), self.sign(payload)):
            raise TagError("command with a wrong authentication tag")

    @classmethod
    def from_file(cls, path: str | Path) -> CommandKey:
        path = Path(path)
        try:
            text = path.read_text().strip()
        except OSError as exc:
            raise ValueError(f"command key file {path}: {exc.strerror}") from None
        if path.stat().st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise ValueError(f"command key file {path}: readable by others; chmod 600 it")
        try:
            return cls(bytes.fromhex(text))
        except ValueError:
            raise ValueError(f"command key file {path}: expected {2 * KEY_BYTES} hex digits") from None


def write_key_file(path: str | Path) -> Path:
    """A new random key in a file only its owner can read."""
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(secrets.token_hex(KEY_BYTES) + "\n")
    return path


def key_from(path: str | None) -> CommandKey | None:
    """The key of ``--command-key-file`` or of $ADHESION_COMMAND_KEY_FILE; None without either."""
    path = path or os.environ.get(KEY_ENV)
    return CommandKey.from_file(path) if path else None
