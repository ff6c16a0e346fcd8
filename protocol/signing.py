"""MAVLink 2 signing keys, derived the same way on both sides (and as MAVProxy does). Pure."""

from __future__ import annotations

import hashlib

SIGNING_KEY_BYTES = 32


class SigningKeyError(ValueError):
    """Key material that gives no key; the message says why."""


def signing_key_from_bytes(data: bytes) -> bytes:
    """The 32-byte secret key: `data` itself if exactly 32 bytes, else SHA-256 of its text.

    The passphrase is the text without surrounding whitespace, as MAVProxy's
    `signing setup PASSPHRASE` hashes it.
    """
    if len(data) == SIGNING_KEY_BYTES:
        return bytes(data)
    try:
        passphrase = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise SigningKeyError(f"neither {SIGNING_KEY_BYTES} raw bytes nor a UTF-8 passphrase "
                              f"({len(data)} bytes)") from None
    if not passphrase:
        raise SigningKeyError("the key file is empty")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()
