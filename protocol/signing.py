"""MAVLink 2 signing, one place for both sides: the keys (derived as MAVProxy does), the frame's
signing constants, and the check of incoming signatures (the SITL's endpoint and the GCS's link
both use `SignatureChecker`). Pure."""

from __future__ import annotations

import hashlib

SIGNING_KEY_BYTES = 32
#: MAVLink 2 incompatibility flag of a signed frame
IFLAG_SIGNED = 0x01
#: bytes a signature adds to a MAVLink 2 frame: link id (1), timestamp (6), digest (6)
SIGNATURE_BYTES = 13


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


# --- checking incoming signatures (the SITL's endpoint and the GCS's link share this one) ---------

#: MAVLink signing timestamps count 10 us units from 2015-01-01 00:00:00 UTC
SIGNING_EPOCH_UNIX_S = 1_420_070_400
#: a new signed stream may start at most this far (10 us units) behind our timestamp: one minute
SIGNING_NEW_STREAM_WINDOW = 6_000_000
#: bytes of a MAVLink 2 frame around its payload: header (10), CRC (2), signature (13)
_MIN_SIGNED_FRAME = 10 + 2 + SIGNATURE_BYTES


def signing_timestamp_now(unix_s: float) -> int:
    """MAVLink signing timestamp (10 us units since 2015) of a Unix time in s."""
    return int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000)


class SignatureChecker:
    """Incoming MAVLink 2 signatures with one key: the digest (SHA-256 of key + frame up to the
    signature's digest, first 6 bytes), and a timestamp per (link id, sysid, compid) stream that
    only moves on a good signature (so a forged frame can never make the sender's next frames
    look like replays); a new stream may start at most SIGNING_NEW_STREAM_WINDOW behind our time."""

    OK = "ok"
    BAD = "bad signature"
    REPLAY = "replay"
    STALE_STREAM = "stale new stream"

    def __init__(self, key: bytes) -> None:
        if len(key) != SIGNING_KEY_BYTES:
            raise ValueError(f"signing key must be {SIGNING_KEY_BYTES} bytes")
        self.key = bytes(key)
        self.streams: dict[tuple[int, int, int], int] = {}

    def check(self, frame: bytes | bytearray, sysid: int, compid: int, our_timestamp: int) -> tuple[str, int]:
        """(verdict, frame timestamp) of a signed frame; the stream's timestamp moves only on OK.
        A frame too short to hold a signature is BAD (timestamp 0)."""
        if len(frame) < _MIN_SIGNED_FRAME:
            return self.BAD, 0
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        digest = hashlib.sha256(self.key + bytes(frame[:-6])).digest()[:6]
        if digest != bytes(frame[-6:]):
            return self.BAD, ts
        key = (link_id, sysid, compid)
        last = self.streams.get(key)
        if last is not None:
            if ts <= last:
                return self.REPLAY, ts
        elif ts + SIGNING_NEW_STREAM_WINDOW < our_timestamp:
            return self.STALE_STREAM, ts
        self.streams[key] = ts
        return self.OK, ts
