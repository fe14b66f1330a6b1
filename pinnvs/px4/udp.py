"""Loopback UDP helpers shared by the MAVLink link and the camera link (one place, no cycle).

Everything in :mod:`pinnvs.px4` talks over UDP on 127.0.0.1 only: :func:`check_loopback`
refuses any other address, :func:`datagrams_from` drains a socket of one peer's datagrams.
"""
from __future__ import annotations

import select

__all__ = ["LOOPBACK", "check_loopback", "datagrams_from"]

#: The only address the MAVLink link binds to or talks to.
LOOPBACK = "127.0.0.1"


def check_loopback(host: str) -> str:
    """Refuse any address but 127.0.0.1 (this link is for a simulator on this machine)."""
    if host not in (LOOPBACK, "localhost"):
        raise ValueError(f"the MAVLink link binds to and talks to {LOOPBACK} only, got {host!r}")
    return LOOPBACK


def datagrams_from(sock, peer, timeout_s: float = 0.0):
    """Yield every datagram waiting on ``sock`` that came from ``peer`` (others are skipped),
    waiting up to ``timeout_s`` [s] for the first; stops when the socket is drained, or when
    the far end is not (yet) listening (ICMP port unreachable on loopback)."""
    try:
        ready, _, _ = select.select([sock], [], [], max(timeout_s, 0.0))
    except InterruptedError:
        return
    if not ready:
        return
    while True:
        try:
            data, addr = sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError, ConnectionError):
            return
        if addr == peer:
            yield data
