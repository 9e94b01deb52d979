"""Software in the loop: the one bridge launcher, the ``sim-mission`` harness that flies the real
flight stack against the bridge in lockstep, and helpers for loopback tests."""
