"""The bridge's boot: numba's kernels load without importing scipy.linalg (``cli._without_scipy_linalg``)."""

import subprocess
import sys

import pytest

pytest.importorskip("pybullet")

PROBE = """
import sys
from sim_px4_bridge.cli import _without_scipy_linalg
from sim_px4_bridge.px4 import kernels
from sim_px4_bridge.world import tether_chain
with _without_scipy_linalg():
    try:
        import scipy.linalg
    except ImportError:
        blocked = True
    else:
        blocked = False
    kernels.warm_up()
    tether_chain.warm_up()
loaded_inside = "scipy.linalg" in sys.modules and sys.modules["scipy.linalg"] is not None
import scipy.linalg  # importable again afterwards
print(blocked, loaded_inside, scipy.linalg.__name__)
"""


def test_kernels_load_without_scipy_linalg_which_stays_importable():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "False", "scipy.linalg"]


def test_it_changes_nothing_once_scipy_linalg_is_imported():
    import scipy.linalg  # noqa: F401

    from sim_px4_bridge.cli import _without_scipy_linalg

    before = sys.modules["scipy.linalg"]
    with _without_scipy_linalg():
        assert sys.modules["scipy.linalg"] is before
    assert sys.modules["scipy.linalg"] is before
