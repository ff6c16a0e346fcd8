"""Loading a MAVLink 2 signing key file, the same on the SITL and the GCS side.

The file holds 32 raw bytes, or else a passphrase whose SHA-256 is the key (as MAVProxy's
`signing setup PASSPHRASE` does); the derivation itself is pure and lives in
`protocol.signing.signing_key_from_bytes`. This module only adds the file I/O and one
error type whose message names the file and says what is wrong.
"""

from __future__ import annotations

from pathlib import Path

from protocol.signing import SIGNING_KEY_BYTES, SigningKeyError, signing_key_from_bytes

__all__ = ["SIGNING_KEY_BYTES", "SigningKeyFileError", "load_signing_key"]


class SigningKeyFileError(ValueError):
    """A signing key file that cannot be read or gives no key; the message names the file and the reason."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"signing key file {path}: {reason}")
        self.path = path
        self.reason = reason


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte signing key in the file at `path`; SigningKeyFileError when there is none."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningKeyFileError(p, f"cannot read: {exc.strerror or exc}") from None
    try:
        return signing_key_from_bytes(data)
    except SigningKeyError as exc:
        raise SigningKeyFileError(p, str(exc)) from None
