"""The mocap ingest on real data: a Vicon recording replayed over Zenoh at its real timing.

Recording 17_20_43 (a full-wrap flight). Its rows come in bursts about every 9.4 ms (rosbag
delivery), several rows per burst; the drone's pose of a burst is its last row, which gives the
~100 Hz stream of the flight stack's mocap. The replayer publishes each burst's pose on
``mocap/drone/pose`` at the burst's time (relative to the replay start), stamped with the
monotonic clock both processes share; ``MocapIngest`` (a real Zenoh session, loopback only)
estimates it. The estimated velocity is compared with a smoothed finite difference of the
recording (Savitzky-Golay, 2nd order, 0.1 s window) over the fastest 4 s of the flight.
"""

from __future__ import annotations

import asyncio
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import savgol_filter

from flightstack.adapters.clock import MonotonicClock
from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.core.mocap_codec import MocapSample, encode
from flightstack.adapters.mocap_ingest import MocapIngest
from flightstack.core.zenoh_config import listen_config, open_session
from sim_px4_bridge.sitl.bridge_process import free_ports

REC = (Path(__file__).resolve().parents[2] / "sim_px4_bridge" / "training" / "data" / "recordings"
       / "rosbag2_2024_05_22-17_20_43_filtered_normalized.csv.gz")  # the repository's copy
pytestmark = [pytest.mark.integration]


def drone_stream(t_from: float, t_to: float) -> tuple[np.ndarray, np.ndarray]:
    d = np.loadtxt(REC, delimiter=",", skiprows=1)
    t, p = d[:, 10], d[:, 1:4] / 1000.0  # s, mm -> m (lab frame, z up)
    last_of_burst = np.concatenate([np.diff(t) > 0.002, [True]])
    t, p = t[last_of_burst], p[last_of_burst]
    keep = (t >= t_from) & (t <= t_to)
    return t[keep] - t_from, p[keep]


def test_replay_over_zenoh_velocity_matches_smoothed_difference():
    t_rec, p_rec = drone_stream(6.5, 10.5)
    assert 90 < len(t_rec) / (t_rec[-1] - t_rec[0]) < 120  # a ~100 Hz stream
    (zport,) = free_ports(1)
    endpoint = f"tcp/127.0.0.1:{zport}"
    cfg = load_config(CONFIG_DIR / "nominal.toml").replace(mocap={"zenoh_endpoint": endpoint})
    pub_session = open_session(listen_config(endpoint))
    pub = pub_session.declare_publisher(cfg.mocap.drone_key)
    clock = MonotonicClock()
    got: list[tuple[float, np.ndarray, np.ndarray]] = []

    async def main() -> None:
        ingest = MocapIngest(cfg, clock, bodies=("drone",))
        await ingest.start()
        await asyncio.sleep(0.3)  # let the subscription reach the publisher

        def on(body, est, ok, perf):
            if ok:
                e = est.estimate(clock.now())
                got.append((e.t, np.array(e.position), np.array(e.velocity)))

        ingest.listeners.append(on)
        t0 = clock.now() + 0.05
        lateness = []

        def replay() -> None:
            for k, (tr, p) in enumerate(zip(t_rec, p_rec)):
                target = t0 + tr
                while (d := target - clock.now()) > 0:
                    time.sleep(min(d, 0.002))
                lateness.append(clock.now() - target)
                pub.put(encode(MocapSample(t_capture=target, position=tuple(p), seq=k, t_publish=clock.now())))

        th = threading.Thread(target=replay)
        th.start()
        while th.is_alive():
            await asyncio.sleep(0.05)
        await asyncio.sleep(0.1)
        est = ingest.est["drone"]
        rate = est.rate(clock.now() - 0.1)
        await ingest.close()
        assert est.rejected["jump"] <= 2, est.rejected
        assert 85 <= rate <= 120, rate
        # the replay kept the recording's timing (p95 loose: 2 shared cores under load)
        assert np.median(lateness) < 0.005 and np.percentile(lateness, 95) < 0.05

    try:
        asyncio.run(main())
    finally:
        pub.undeclare()
        pub_session.close()

    assert len(got) >= 0.95 * len(t_rec), (len(got), len(t_rec))
    t_est = np.array([g[0] for g in got])
    v_est = np.array([g[2] for g in got])
    t_est -= t_est[0]
    # reference: smoothed finite difference of the recording, at the same sample times
    dt = np.median(np.diff(t_rec))
    v_ref = savgol_filter(p_rec, window_length=11, polyorder=2, deriv=1, delta=dt, axis=0)
    v_ref = np.stack([np.interp(t_est, t_rec - t_rec[0], v_ref[:, i]) for i in range(3)], axis=1)
    settle = t_est > 0.3  # the filter starts at rest
    err = np.linalg.norm(v_est[settle] - v_ref[settle], axis=1)
    speed_ref = np.linalg.norm(v_ref[settle], axis=1)
    rms = float(np.sqrt(np.mean(err ** 2)))
    print(f"velocity error rms {rms:.3f} m/s, p95 {np.percentile(err, 95):.3f} m/s, "
          f"peak speed ref {speed_ref.max():.2f} est {np.linalg.norm(v_est[settle], axis=1).max():.2f} m/s")
    assert speed_ref.max() > 1.5  # the segment holds the fast part of the flight
    assert rms < 0.25
    assert np.percentile(err, 95) < 0.5
