"""The mocap estimator: validation (version, finite, stale, jumps), the filter, rate and age."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.adapters.clock import ManualClock
from flightstack.adapters.estimator import BodyEstimator, EstimatorSettings
from flightstack.core.mocap_codec import MocapSample, encode


def feed(est, f, n=200, hz=100.0, noise=0.0, seed=0, t0=0.0):
    rng = np.random.default_rng(seed)
    for k in range(n):
        t = t0 + k / hz
        p = np.asarray(f(t)) + rng.normal(0, noise, 3)
        est.ingest(MocapSample(t, tuple(p), seq=k), now=t)
    return t


def test_constant_velocity_is_estimated():
    est = BodyEstimator("drone", EstimatorSettings(noise_std_m=0.0005))
    v = np.array([-2.0, 0.1, -0.3])
    t = feed(est, lambda t: np.array([2.0, 0, 3.15]) + v * t, noise=0.0005)
    e = est.estimate(t)
    assert np.allclose(e.velocity, v, atol=0.15)  # ~0.04 m/s std at 0.5 mm noise
    assert np.allclose(e.position, np.array([2.0, 0, 3.15]) + v * t, atol=0.003)
    assert est.rate(t) == pytest.approx(100.0, abs=1.5) and est.rate_ok(t)
    assert e.age_s == 0.0 and est.accepted == 200


def test_rejects_nan_occluded_stale_and_bad_version():
    est = BodyEstimator("weight")
    feed(est, lambda t: (0, 0, 2), n=10)
    assert not est.ingest(MocapSample(0.2, (math.nan, 0, 2)), 0.2)
    assert not est.ingest(MocapSample(0.21, (0, 0, 2), valid=False), 0.21)
    assert not est.ingest(MocapSample(0.05, (0, 0, 2)), 0.22)  # older than the last
    raw = bytearray(encode(MocapSample(0.3, (0, 0, 2))))
    raw[2] = 9  # version byte
    assert not est.ingest_bytes(bytes(raw), 0.3)
    assert est.rejected == {"decode": 1, "not_finite": 2, "stale": 1, "jump": 0, "frozen": 0}
    assert "version 9" in est.last_reject
    assert est.ingest_bytes(encode(MocapSample(0.3, (0, 0, 2))), 0.3)


def test_jump_rejected_then_reinit_after_persistent_jump():
    est = BodyEstimator("drone", EstimatorSettings(max_speed_mps=10.0, reinit_after=5))
    t = feed(est, lambda t: (1.0, 0, 3.0), n=50)
    assert not est.ingest(MocapSample(t + 0.01, (1.5, 0, 3.0)), t + 0.01)  # 0.5 m in 10 ms
    assert est.rejected["jump"] == 1
    assert est.ingest(MocapSample(t + 0.02, (1.0, 0, 3.0)), t + 0.02)
    # the marker really moved: after 5 rejections the filter restarts there
    res = [est.ingest(MocapSample(t + 0.03 + 0.01 * k, (2.0, 0, 3.0)), t + 0.03 + 0.01 * k) for k in range(6)]
    assert res[:4] == [False] * 4 and res[4]
    assert est.estimate(t + 0.1).position[0] == pytest.approx(2.0, abs=1e-3)


def test_rate_watch_flags_halved_rate_and_age_grows():
    clock = ManualClock()
    est = BodyEstimator("drone")
    t = feed(est, lambda t: (0, 0, 3), n=300, hz=50.0)
    assert est.rate(t) == pytest.approx(50.0, abs=1.5) and not est.rate_ok(t)
    clock.set(t + 0.25)
    assert est.age(clock.now()) == pytest.approx(0.25)
    assert est.rate(t + 2.0) == 0.0
    assert BodyEstimator("x").age(1.0) == math.inf and BodyEstimator("x").estimate(0) is None


def test_estimate_dict_is_json_ready():
    import json
    est = BodyEstimator("drone")
    t = feed(est, lambda t: (t, 0, 3), n=20)
    d = est.estimate(t).as_dict()
    json.dumps(d)
    assert d["body"] == "drone" and len(d["velocity"]) == 3


@pytest.mark.parametrize("check", [True, False])
def test_a_pose_repeated_bit_for_bit_in_flight_is_a_frozen_tracker(check):
    """A tracker that lost the body and repeats its last pose with fresh stamps: with the check
    on (the vehicle has left the stand) the repeats are rejected after ``frozen_after_s`` and the
    stream ages as a stopped one does; off (on the stand, where a noise-free simulated body is
    still to the bit) they are accepted. Real noise never repeats a pose."""
    est = BodyEstimator("drone", EstimatorSettings(noise_std_m=0.0005))
    est.freeze_check = check
    t = feed(est, lambda t: np.array([2.0, 0.0, 3.15]) + np.array([1.0, 0.0, 0.0]) * t, n=50, noise=0.0005)
    frozen = est.last_sample
    for k in range(1, 31):  # 0.3 s of the same pose, fresh capture times and sequence numbers
        tk = t + k / 100.0
        est.ingest(MocapSample(tk, frozen.position, frozen.quat, seq=frozen.seq + k), now=tk)
    end = t + 0.3
    if check:
        limit = est.settings.frozen_after_s
        assert est.rejected["frozen"] == 30 - round(limit * 100)  # the first 50 ms pass
        assert est.age(end) == pytest.approx(0.3 - limit, abs=1e-9)  # ageing: the stale check fires
        assert "frozen tracker" in est.last_reject
    else:
        assert est.rejected["frozen"] == 0 and est.age(end) == 0.0
    # the tracker recovers: a moving pose is accepted again
    est.ingest(MocapSample(end + 0.01, (2.6, 0.0, 3.15), frozen.quat, seq=frozen.seq + 40), now=end + 0.01)
    assert est.age(end + 0.01) == 0.0 or est.rejected["jump"] > 0
