"""Recorded mocap as frames: the Vicon recordings' bursts, occlusions and upsampling points, the
bar from the other flights, flight logs; and the offline wrap count on the frames."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flightstack.adapters.flightlog import FlightLog
from flightstack.adapters.mocap_recording import Frame, load_recording
from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.mission.replay_check import offline_wraps

REC_DIR = Path(__file__).resolve().parents[3] / "sim_px4_bridge" / "training" / "data" / "recordings"
HEADER = "Timestamp,drone_x,drone_y,drone_z,payload_x,payload_y,payload_z,round_bar_x,round_bar_y,round_bar_z," \
         "Normalized Timestamp\n"


def _csv(path: Path, rows) -> Path:
    path.write_text(HEADER + "".join(",".join(str(v) for v in (int(t * 1e9), *d, *w, *b, t)) + "\n"
                                     for t, d, w, b in rows))
    return path


def test_a_burst_gives_one_frame_per_body_and_zeros_are_untracked(tmp_path):
    bar = (-705.0, 52.0, 1576.0)
    rows = []
    for k in range(4):  # four bursts 10 ms apart, three rows each (the interpolated ones first)
        for j in range(3):
            t = 0.01 * k + 2e-5 * j
            d = (1000.0 + 10 * k + 3 * j, 0.0, 2000.0)
            w = (0.0, 0.0, 0.0) if k == 2 else (900.0 + 10 * k + 3 * j, 0.0, 1000.0)
            rows.append((t, d, w, bar))
    rec = load_recording(_csv(tmp_path / "r.csv", rows))
    drone, weight, branch = rec.of("drone"), rec.of("weight"), rec.of("branch")
    assert [f.t for f in drone] == pytest.approx([0.00004, 0.01004, 0.02004, 0.03004])
    assert drone[1].position == pytest.approx((1.016, 0.0, 2.0))  # the burst's last row, mm -> m
    # the zeros: one untracked frame (they repeat unchanged), then the body is back
    assert [f.position is None for f in weight] == [False, False, True, False]
    assert rec.branch_from == "tracked" and branch[0].position == pytest.approx((-0.705, 0.052, 1.576))
    assert len(branch) == 1  # a constant bar: no change, no new frame (the real bar's noise gives 100 Hz)
    assert [f.body for f in rec.frames if f.t == drone[0].t] == ["drone", "weight"]  # same row: drone first


def test_upsampling_points_into_an_occlusion_are_untracked(tmp_path):
    # after an untracked frame, a frame at a quarter of the next one (on the origin's line) is the
    # recording's interpolation, not a measurement (18_10_51 at 8.918 s)
    bar = (-705.0, 52.0, 1576.0)
    w = [(-620.0, 219.0, 1299.0), (0.0, 0.0, 0.0), (-201.75, 59.75, 428.75), (-807.0, 239.0, 1715.0),
         (-794.0, 242.0, 1713.0)]
    rows = [(0.01 * k, (-900.0 + k, 200.0, 2200.0), wk, bar) for k, wk in enumerate(w)]
    rec = load_recording(_csv(tmp_path / "r.csv", rows))
    assert [f.position is None for f in rec.of("weight")] == [False, True, True, False, False]


def test_real_recordings_stream_at_100_hz_and_the_untracked_bar_comes_from_the_others():
    first = load_recording(REC_DIR / "rosbag2_2024_05_22-17_00_56_filtered_normalized.csv.gz")
    assert first.branch_from == "other recordings"
    bar = np.asarray(first.of("branch")[0].position)
    assert np.allclose(bar, [-0.705, 0.052, 1.576], atol=0.002)
    for body in ("drone", "weight", "branch"):
        assert len(first.of(body)) / first.duration == pytest.approx(100.0, abs=1.5)
    given = load_recording(REC_DIR / "rosbag2_2024_05_22-17_00_56_filtered_normalized.csv.gz", branch=(0.0, 0.0, 2.7))
    assert given.branch_from == "given" and given.of("branch")[0].position == (0.0, 0.0, 2.7)
    win = first.window(10.0, 11.0)
    assert all(10.0 <= f.t <= 11.0 for f in win.frames) and len(win.of("drone")) == pytest.approx(100, abs=3)


def test_flight_log_mocap_replays(tmp_path):
    log = FlightLog(tmp_path / "f.mcap")
    for k in range(5):
        log.log("/mocap/drone", 10.0 + 0.01 * k, {"accepted": True, "seq": k, "t_capture": 9.99 + 0.01 * k,
                                                  "position": [1.0, 0.0, 2.0 + k], "quat": [1.0, 0.0, 0.0, 0.0]})
    log.log("/mocap/weight", 10.0, {"accepted": False, "seq": 0, "t_capture": 9.995, "position": [math.nan] * 3,
                                    "quat": [1.0, 0.0, 0.0, 0.0]})
    log.log("/estimate/drone", 10.0, {"position": [0, 0, 0]})
    log.close()
    rec = load_recording(tmp_path / "f.mcap")
    assert [f.body for f in rec.frames] == ["drone", "weight", "drone", "drone", "drone", "drone"]
    assert rec.frames[0].t == 0.0 and rec.frames[1].position is None
    assert rec.frames[-1].position == (1.0, 0.0, 6.0) and rec.frames[-1].t == pytest.approx(0.04)


def test_bad_recordings_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.csv"):
        load_recording(tmp_path / "nope.csv")
    (tmp_path / "x.txt").write_text("a")
    with pytest.raises(ValueError, match="x.txt"):
        load_recording(tmp_path / "x.txt")
    (tmp_path / "y.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="no column"):
        load_recording(tmp_path / "y.csv")


def test_offline_count_of_a_synthetic_wrap():
    # the weight circles the branch (0.3 m) 1.5 times; the drone is off to the side for the first
    # 0.1 s (the tether line misses the bar), then opposite the weight's position at 0.1 s (the
    # line through the bar): the count starts at that contact, in the sense the weight itself
    # turns (positive, whichever way round it goes), and goes on whatever the line does after
    cfg = load_config(CONFIG_DIR / "nominal.toml")
    bx, bz = 0.0, 2.7
    for sign in (1.0, -1.0):
        frames = []
        a10 = -math.pi / 2 + sign * 2 * math.pi * 1.5 * 10 / 150
        above = (bx - 0.5 * math.cos(a10), 0.0, bz - 0.5 * math.sin(a10))
        for k in range(151):
            a = -math.pi / 2 + sign * 2 * math.pi * 1.5 * k / 150
            t = 0.01 * k
            frames.append(Frame(t, "drone", (bx + 2.0, 0.0, bz + 0.5) if k < 10 else above))
            frames.append(Frame(t, "weight", (bx + 0.3 * math.cos(a), 0.0, bz + 0.3 * math.sin(a))))
        c = offline_wraps(frames, cfg)
        assert c.started and c.contact_time == pytest.approx(0.10)
        assert c.wraps == pytest.approx(1.5 * 140 / 150, abs=0.01)
