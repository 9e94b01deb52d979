"""The bridge's ground-truth records (``sim/truth``): the flight stack's codec, read back as ``json`` reads them."""

import json
import math


def test_the_bridges_truth_bytes_are_sim_clocks():
    from flightstack.core import sim_clock
    from sim_px4_bridge import cli

    assert cli.encode_truth is sim_clock.encode_truth


def test_truth_records_read_back_as_json_reads_them():
    import numpy as np

    from flightstack.core.sim_clock import decode_truth, encode_truth

    recs = [{"t": 1.2345678, "step": 296, "drone_pos": (2.0, 0, 3.3), "drone_vel": [np.float64(0.1), 0.2, -0.3],
             "drone_quat": (0.9, 0.1, 0.1, 0.4), "weight_pos": (math.nan, math.inf, -math.inf),
             "wraps": np.float64(0.123), "tether_contact": False, "armed": True, "mode": "OFFBOARD",
             "thrust": 0.27, "on_stand": False, "diverged": None},
            {"t": 0.1 + 0.2, "step": 7, "drone_pos": [1e-5, 1e22, -0.0], "wraps": np.float64(-2.5e-9),
             "armed": False, "mode": "HOLD", "diverged": False},
            {"t": 0.0}]
    for rec in recs:
        listed = {k: [float(x) for x in v] if isinstance(v, (list, tuple)) else v for k, v in rec.items()}
        want = json.loads(json.dumps(listed, separators=(",", ":")))
        got = decode_truth(encode_truth(rec))
        assert repr(got) == repr(want)  # every value, NaN and infinity included, and the key order
        assert [type(v) for v in got.values()] == [type(v) for v in want.values()]
