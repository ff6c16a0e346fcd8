"""Signing on the GCS's side: incoming signatures checked with the one checker both sides use
(protocol.signing), and what the GCS says when a vehicle signs and the GCS has no key."""

from __future__ import annotations

from protocol.signing import SignatureChecker

__all__ = ["SIGNED_VEHICLE_HINT", "SignatureCheck"]

#: what the GCS says when a vehicle signs its frames and the GCS has no key
SIGNED_VEHICLE_HINT = "the vehicle signs its frames: give --signing-key FILE"


class SignatureCheck:
    """Incoming MAVLink 2 signatures with one key: protocol.signing.SignatureChecker (the SITL's
    endpoint checks with the same one: digest, and a timestamp per (link id, sysid, compid)
    stream that only moves on a good signature), its verdict as True (good) or False."""

    def __init__(self, key: bytes) -> None:
        self._checker = SignatureChecker(key)

    def check(self, frame: bytes, sysid: int, compid: int, our_timestamp: int) -> bool:
        return self._checker.check(frame, sysid, compid, our_timestamp)[0] == SignatureChecker.OK
