"""Free loopback ports for the bridge, the flight stack and their tests (several runs share one machine)."""

from __future__ import annotations

import socket


def free_ports(n: int, kind: int = socket.SOCK_DGRAM) -> list[int]:
    """``n`` distinct ports that were free on 127.0.0.1 a moment ago (UDP and TCP both)."""
    out: list[int] = []
    socks = []
    while len(out) < n:
        s = socket.socket(socket.AF_INET, kind)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        other = socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == socket.SOCK_DGRAM else socket.SOCK_DGRAM)
        try:
            other.bind(("127.0.0.1", port))
        except OSError:
            s.close()
            continue
        finally:
            other.close()
        socks.append(s)
        out.append(port)
    for s in socks:
        s.close()
    return out
