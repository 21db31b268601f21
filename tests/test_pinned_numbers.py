"""The numbers stay: every model on the shipped data equals the pinned values to 1e-9.

The pins (`tests/pinned/numbers.npz`, written by `tests/pinned/pins.py`) were made before the
compiled engine replaced the numpy paths, so a redesign cannot change a prediction unseen. A
change of numbers on purpose (a protocol fix) re-pins in a commit of its own that says why.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
PINS = HERE / "pinned" / "numbers.npz"

EXACT = 1e-9


@pytest.fixture(scope="module")
def pinned() -> dict[str, np.ndarray]:
    with np.load(PINS) as f:
        return {k: f[k] for k in f.files}


@pytest.fixture(scope="module")
def now(tmp_path_factory) -> dict[str, np.ndarray]:
    # a fresh process: what other tests left in highway-env's module state cannot leak in
    out = tmp_path_factory.mktemp("pins") / "now.npz"
    subprocess.run([sys.executable, str(HERE / "pinned" / "pins.py"), str(out)], check=True,
                   cwd=HERE.parent, capture_output=True)
    with np.load(out) as f:
        return {k: f[k] for k in f.files}


def test_the_same_arrays_are_computed(pinned, now):
    assert sorted(now) == sorted(pinned)


@pytest.mark.parametrize("part", ["bench/default", "bench/av2", "online/highway-fast",
                                  "online/replay"])
def test_numbers_equal_the_pins(pinned, now, part):
    keys = [k for k in pinned if k.startswith(part + "/")]
    assert keys, f"no pinned arrays under {part}"
    for key in keys:
        want, got = pinned[key], now[key]
        assert got.shape == want.shape, f"{key}: shape {got.shape}, pinned {want.shape}"
        np.testing.assert_allclose(got, want, rtol=0.0, atol=EXACT, equal_nan=True,
                                   err_msg=key)
