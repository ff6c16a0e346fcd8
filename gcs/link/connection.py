"""Connection strings and opening the pymavlink connection (gcs.link's first job).

`validate_connection_string` says what is wrong with a --connect value before anything is
opened; `open_connection` opens it speaking MAVLink 2 with the common dialect.
"""

from __future__ import annotations

import os
import socket

from protocol.link import GCS_COMPID, GCS_SYSID
from runtime.mavlink_env import mavlink2_environment, mavutil

__all__ = ["DEFAULT_CONNECTION", "LinkConfigError", "open_connection", "validate_connection_string"]

DEFAULT_CONNECTION = "udpout:127.0.0.1:14560"

_UDP_PREFIXES = ("udp:", "udpin:", "udpout:", "udpbcast:")
_TCP_PREFIXES = ("tcp:", "tcpin:")
_OUTGOING = ("udpout:", "udpbcast:", "tcp:")


class LinkConfigError(ValueError):
    """A connection string that cannot be used; the message says why.

    (A signing key file that cannot be used raises runtime.signing_key.SigningKeyFileError,
    re-exported by gcs.link with `load_signing_key`.)"""



def validate_connection_string(conn: str) -> None:
    """Check a pymavlink connection string before opening it; LinkConfigError says what is wrong.

    udp:/udpin:/udpout:/udpbcast:/tcp:/tcpin: need HOST:PORT with a numeric port (an
    outgoing one a resolvable host and a port above 0); anything else is taken as a serial
    device or file (DEVICE[,BAUD]) and must exist.
    """
    if not conn or conn != conn.strip():
        raise LinkConfigError(f"--connect {conn!r}: empty or padded with spaces")
    low = conn.lower()
    prefix = next((p for p in _UDP_PREFIXES + _TCP_PREFIXES if low.startswith(p)), None)
    if prefix is None:
        if low.startswith(("mcast:", "udpmcast:")):
            return
        device = conn.split(",", 1)[0]
        if not os.path.exists(device):
            raise LinkConfigError(
                f"--connect {conn!r}: not a udp:/udpin:/udpout:/tcp:/tcpin: HOST:PORT string, and no device or "
                f"file {device!r} exists (example: udpout:127.0.0.1:14560)")
        return
    rest = conn[len(prefix):]
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host:
        raise LinkConfigError(f"--connect {conn!r}: expected {prefix}HOST:PORT (example: udpout:127.0.0.1:14560)")
    try:
        port = int(port_text)
    except ValueError:
        raise LinkConfigError(f"--connect {conn!r}: port {port_text!r} is not a number") from None
    outgoing = prefix in _OUTGOING
    if not (0 <= port <= 65535) or (outgoing and port == 0):
        raise LinkConfigError(f"--connect {conn!r}: port {port} is out of range (1-65535)")
    try:
        socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM if prefix in _UDP_PREFIXES else socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise LinkConfigError(f"--connect {conn!r}: host {host!r} does not resolve ({exc})") from None


def open_connection(conn: str, source_system: int = GCS_SYSID, source_component: int = GCS_COMPID):
    """A pymavlink connection speaking MAVLink 2 with the common dialect; LinkConfigError if it fails."""
    validate_connection_string(conn)
    # mavutil picks the MAVLink 2 dialect module by MAVLINK20 when the dialect is set: in this block
    # only, the process's environment is left as it was (runtime.mavlink_env)
    try:
        with mavlink2_environment():
            c = mavutil().mavlink_connection(conn, source_system=source_system, source_component=source_component,
                                             dialect="common", autoreconnect=False)
    except (OSError, ValueError) as exc:
        raise LinkConfigError(f"--connect {conn!r}: cannot open: {exc}") from None
    if getattr(c, "WIRE_PROTOCOL_VERSION", "2.0") != "2.0":
        c.close()
        raise LinkConfigError(f"--connect {conn!r}: pymavlink did not select MAVLink 2")
    return c

