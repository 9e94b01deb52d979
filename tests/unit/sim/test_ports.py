"""Loopback ports for parallel missions: drawn below the kernel's ephemeral range, free when drawn."""

from __future__ import annotations

import socket

import pytest

from sim_px4_bridge.sitl.ports import free_ports, unassigned_port_range


def test_ports_are_distinct_free_and_below_the_ephemeral_range():
    low, high = unassigned_port_range()
    ports = free_ports(5)
    assert len(set(ports)) == 5 and all(low <= p < high for p in ports)
    for p in ports:
        for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
            s = socket.socket(socket.AF_INET, kind)
            s.bind(("127.0.0.1", p))
            s.close()


def test_the_range_ends_where_the_kernel_s_ephemeral_range_starts(tmp_path):
    f = tmp_path / "ip_local_port_range"
    f.write_text("40000\t60999\n")
    assert unassigned_port_range(f) == (20000, 40000)
    assert unassigned_port_range(tmp_path / "missing") == (20000, 32768)


def test_a_taken_port_is_not_handed_out(monkeypatch):
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    import random

    import sim_px4_bridge.sitl.ports as ports_mod
    real, calls = random.Random(0), []

    def draw(lo, hi):  # the taken port twice, then ordinary draws
        calls.append(lo)
        return port if len(calls) <= 2 else real.randrange(lo, hi)

    monkeypatch.setattr(ports_mod, "unassigned_port_range", lambda: (1024, 65536))
    monkeypatch.setattr(ports_mod._RNG, "randrange", draw)
    try:
        assert free_ports(1) != [port] and len(calls) >= 3
    finally:
        taken.close()


def test_no_free_port_is_an_error_naming_the_range(monkeypatch):
    import sim_px4_bridge.sitl.ports as ports_mod
    monkeypatch.setattr(ports_mod, "_free", lambda p: False)
    with pytest.raises(OSError, match="found 0 of 2 free loopback ports"):
        free_ports(2)
