"""The bridge's ground-truth records (``sim/truth``): the bytes the flight stack's codec writes."""

import math


def test_the_bridges_truth_bytes_are_sim_clocks():
    import numpy as np

    from flightstack.core.sim_clock import decode_truth, encode_truth as reference
    from sim_px4_bridge.cli import encode_truth

    recs = [{"t": 1.2345678, "step": 296, "drone_pos": (2.0, 0, 3.3), "drone_vel": [np.float64(0.1), 0.2, -0.3],
             "drone_quat": (0.9, 0.1, 0.1, 0.4), "weight_pos": (math.nan, math.inf, -math.inf),
             "wraps": np.float64(0.123), "tether_contact": False, "armed": True, "mode": "OFFBOARD",
             "thrust": 0.27, "on_stand": False, "diverged": None}, {"t": 0.0}]
    for rec in recs:
        assert encode_truth(rec) == reference(rec)
        assert decode_truth(encode_truth(rec))["t"] == rec["t"]
