"""Link-loss and mocap-latency monitors (pure logic, flightstack/mission/health.py)."""

from __future__ import annotations

import random

import pytest

from flightstack.mission.health import LatencyMonitor, StreamLossMonitor, link_problem


def feed(mon: StreamLossMonitor, hz: float, seconds: float, loss: float = 0.0, seed: int = 0, t0: float = 0.0) -> None:
    rng = random.Random(seed)
    for i in range(int(round(seconds * hz))):
        if rng.random() >= loss:
            mon.on_message(t0 + i / hz)


def test_no_verdict_before_a_whole_window():
    m = StreamLossMonitor(50.0, 1.0)
    feed(m, 50.0, 0.9)
    assert m.loss() is None
    feed(m, 50.0, 0.2, t0=0.9)
    assert m.loss() == pytest.approx(0.0, abs=0.021)


def test_a_clean_stream_never_reads_above_the_limit_and_20_percent_loss_does():
    clean = StreamLossMonitor(50.0, 1.0)
    worst_clean, trips = 0.0, 0
    for k in range(200):  # 4 s of sender time, judged after every message
        clean.on_message(k / 50.0)
        if clean.loss() is not None:
            worst_clean = max(worst_clean, clean.loss())
    assert worst_clean <= 0.021  # one message of quantisation at the window's edge
    windows = 0
    for seed in range(200):  # 200 independent 1 s windows at 20 % loss
        m = StreamLossMonitor(50.0, 1.0)
        feed(m, 50.0, 1.02, loss=0.2, seed=seed)
        m.on_message(1.02 + 1e-3)
        if m.loss() is not None:
            windows += 1
            trips += m.loss() > 0.10
    assert windows > 190 and trips / windows > 0.85  # binomial: 95 % expected


def test_duplicates_and_reordering_are_not_new_samples_and_a_reboot_starts_over():
    m = StreamLossMonitor(50.0, 1.0)
    feed(m, 50.0, 1.1)
    n = m.received
    m.on_message(0.5)  # late duplicate
    assert m.received == n
    m.on_message(0.1 - 5.0)  # sender clock went back by seconds: rebooted
    assert m.loss() is None


def test_link_problem_names_the_stream_the_loss_and_the_limit():
    m = StreamLossMonitor(50.0, 1.0)
    feed(m, 50.0, 1.2, loss=0.3, seed=1)
    loss, text = link_problem(m, 0.10)
    assert loss > 0.1 and "MAVLink link lossy" in text and "ATTITUDE_QUATERNION" in text and "limit 10 %" in text
    assert link_problem(None, 0.1) == (None, None)


def test_latency_is_the_freshest_age_over_the_window():
    m = LatencyMonitor(0.2)
    t = 0.0
    for k in range(30):  # a 100 Hz stream 50 ms late, observed at 50 Hz steps
        t = k * 0.02
        m.on_step(t, 0.05 + (0.01 if k % 3 == 0 else 0.0))
    assert m.latency(t) == pytest.approx(0.05)


def test_a_gap_or_one_late_sample_is_not_latency():
    m = LatencyMonitor(0.2)
    ages = [0.0] * 10 + [0.02, 0.04, 0.06, 0.08] + [0.0] * 3 + [0.09] + [0.0] * 5
    for k, a in enumerate(ages):
        m.on_step(k * 0.02, a)
        if k * 0.02 >= 0.2:
            assert m.latency(k * 0.02) == pytest.approx(0.0)


def test_no_latency_verdict_before_a_window_or_without_samples():
    m = LatencyMonitor(0.2)
    m.on_step(0.0, float("inf"))
    m.on_step(0.1, 0.05)
    assert m.latency(0.1) is None
    m.on_step(0.31, 0.05)
    assert m.latency(0.31) == pytest.approx(0.05)
