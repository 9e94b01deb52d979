"""``python -m sim_px4_bridge.training.sweep``: the same as ``perch-sweep``."""

import sys

from sim_px4_bridge.training.sweep.cli import main

raise SystemExit(main(sys.argv[1:]))
