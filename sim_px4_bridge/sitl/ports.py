"""Free loopback ports for the bridge, the flight stack and their tests (several runs share one machine).

Why not the kernel's port 0: it hands out a port of the ephemeral range, the same range every
outgoing connection on the machine takes its local port from (Zenoh's TCP links, MAVSDK's
sockets), so between this check and the bind a neighbouring mission's connection can take it
(measured: a nominal family, two missions at once, failed one preflight with ``cannot open
udpin://127.0.0.1:41184: [Errno 98] Address already in use``). The ports here are drawn at
random below that range, where nothing takes a port unasked, and each is checked free for UDP
and TCP both.
"""

from __future__ import annotations

import random
import socket
from pathlib import Path

__all__ = ["free_ports", "unassigned_port_range"]

_LOWEST = 20000
_RNG = random.SystemRandom()  # not the seeded generators: two missions of one seed draw apart


def unassigned_port_range(path: Path = Path("/proc/sys/net/ipv4/ip_local_port_range")) -> tuple[int, int]:
    """[low, high) of the ports below the kernel's ephemeral range (Linux's default 32768 where
    the file is missing or unreadable)."""
    try:
        low = int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        low = 32768
    return _LOWEST, max(_LOWEST + 1000, low)


def _free(port: int) -> bool:
    for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
        s = socket.socket(socket.AF_INET, kind)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        finally:
            s.close()
    return True


def free_ports(n: int, kind: int = socket.SOCK_DGRAM) -> list[int]:
    """``n`` distinct ports that were free on 127.0.0.1 a moment ago (UDP and TCP both), drawn
    below the ephemeral range. ``kind`` is kept for callers that name it; both kinds are checked."""
    del kind
    low, high = unassigned_port_range()
    out: list[int] = []
    for _ in range(100 * n + 100):
        if len(out) == n:
            return out
        port = _RNG.randrange(low, high)
        if port not in out and _free(port):
            out.append(port)
    if len(out) == n:
        return out
    raise OSError(f"free_ports: found {len(out)} of {n} free loopback ports in {low}..{high - 1}")
