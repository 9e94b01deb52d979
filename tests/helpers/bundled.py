"""The bundled policy the main job flies (``./run mission``), named once for the tests.

Why one place: the e2e and integration tests fly the policy a user's first command flies; when a
retrained one replaces it, this line and ``run`` change, not every test."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
#: relative to the repository root, as a user types it
BUNDLED_POLICY = "policies/sacfd_AA-_path_nominal_s0.onnx"
