"""Loopback-only Zenoh configurations built from the mission's ``[mocap]`` section.

Why: Zenoh's default config scouts by UDP multicast and listens on every interface, so two
people's simulations on one network would see each other's mocap, and a lab Vicon stream could
leak into a test. The bridge (and on the rig, the mocap relay) *listens* on
``MocapConfig.zenoh_endpoint`` (``tcp/127.0.0.1:7447`` by default); every consumer (the flight
stack) *connects* to it. Both sides are peers with multicast and gossip scouting off, so the
only link is the explicit one. ``connect/timeout_ms`` makes a consumer fail instead of hanging
when nobody listens (measured: with ``exit_on_failure`` and no timeout, ``zenoh.open`` hung).
A lockstep flight stack and the bridge use Zenoh's low-latency transport (``_low_latency``).

``listen_config``/``connect_config`` return plain dicts (pure, testable); ``to_zenoh`` builds a
``zenoh.Config`` from one and ``in_order`` wraps a subscriber callback (zenoh is imported only in
those two).
"""

from __future__ import annotations

import json
from typing import Any

__all__ = ["listen_config", "connect_config", "to_zenoh", "open_session", "check_loopback", "in_order"]


def check_loopback(endpoint: str) -> str:
    """Refuse an endpoint that is not on loopback (``tcp/127.0.0.1:PORT`` or ``tcp/[::1]:PORT``)."""
    proto, _, addr = endpoint.partition("/")
    host = addr.rsplit(":", 1)[0]
    if proto not in ("tcp", "udp") or host not in ("127.0.0.1", "[::1]", "localhost"):
        raise ValueError(f"zenoh endpoint {endpoint!r} is not a loopback tcp/udp endpoint "
                         "(expected e.g. tcp/127.0.0.1:7447)")
    return endpoint


def _base() -> dict[str, Any]:
    return {
        "mode": "peer",
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
    }


def _low_latency(cfg: dict[str, Any]) -> dict[str, Any]:
    """Zenoh's low-latency unicast transport (no QoS priorities, which nothing here uses; no
    fragmentation, which messages of a few hundred bytes never need). Why: in a lockstep mission
    every frame waits for one message each way, and the default transport's batching and priority
    queues add to each (``benchmarks/mission_speed.py``). Only where the connecting side asks for
    it (the stack on the bridge's frames): onboard, at 100 Hz, it cost the receiving thread more
    CPU than it saved (``benchmarks/flightstack_latency.py``). A peer without it still connects,
    either way round (tested with Zenoh 1.10)."""
    cfg["transport/unicast/lowlatency"] = True
    cfg["transport/unicast/qos/enabled"] = False
    return cfg


def listen_config(endpoint: str) -> dict[str, Any]:
    """The publisher side (the bridge): listen on the one loopback endpoint, connect nowhere
    (the low-latency transport offered to whoever asks for it)."""
    cfg = _low_latency(_base())
    cfg["listen/endpoints"] = [check_loopback(endpoint)]
    cfg["connect/endpoints"] = []
    return cfg


def connect_config(endpoint: str, timeout_ms: int = 5000, low_latency: bool = False) -> dict[str, Any]:
    """The consumer side (the flight stack): connect to the endpoint, listen nowhere;
    ``low_latency``: Zenoh's low-latency transport (``_low_latency``)."""
    cfg = _low_latency(_base()) if low_latency else _base()
    cfg["listen/endpoints"] = []
    cfg["connect/endpoints"] = [check_loopback(endpoint)]
    cfg["connect/timeout_ms"] = int(timeout_ms)
    cfg["connect/exit_on_failure"] = True
    return cfg


def to_zenoh(cfg: dict[str, Any]) -> Any:
    """A ``zenoh.Config`` with each key inserted as JSON5 (imports zenoh)."""
    import zenoh

    conf = zenoh.Config()
    for key, value in cfg.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def open_session(cfg: dict[str, Any]) -> Any:
    """``zenoh.open`` of a dict from ``listen_config``/``connect_config``."""
    import zenoh

    return zenoh.open(to_zenoh(cfg))


def in_order(callback: Any) -> Any:
    """``callback`` as a Zenoh handler that runs on Zenoh's receiving thread, in arrival order.

    Why: zenoh-python (1.x) by default runs each subscriber's callback on a thread of its own
    (``zenoh.handlers.Callback(..., indirect=True)``), so samples of different keys reach Python in
    an order that differs from the wire's: measured here, a frame's ``sim/clock`` tick overtook
    that frame's mocap sample in most runs, which breaks the lockstep contract (a tick follows the
    samples of its frame) and adds a thread hop to every sample. A direct callback keeps the
    order; it must stay short (copy the payload and hand it over, e.g. ``call_soon_threadsafe``).
    """
    import zenoh

    return zenoh.handlers.Callback(callback, indirect=False)
