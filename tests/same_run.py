"""One run on two engines held equal: every metric to 1e-9 relative, the same outcome and
trajectory (``tests/test_kernel_run.py``, ``tests/test_plant.py``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cbfsweep.core.metrics import RunResult

RTOL = 1e-9
ATOL = 1e-12


def assert_same_run(kernel: RunResult, reference: RunResult) -> None:
    """Every metric but the wall time to RTOL (ATOL floor), the same outcome, and the logged
    trajectory: q to 1e-9 rad, every other column to RTOL of its scale (a joint group's: all
    its joints')."""
    got, want = kernel.metrics.as_dict(), reference.metrics.as_dict()
    assert kernel.metrics.outcome == reference.metrics.outcome
    for name, value in want.items():
        if name == "wall_time_s":
            continue
        if isinstance(value, float):
            if math.isnan(value):
                assert math.isnan(got[name]), name
            else:
                assert got[name] == pytest.approx(value, rel=RTOL, abs=ATOL), name
        else:
            assert got[name] == value, name
    assert kernel.columns == reference.columns
    assert kernel.trajectory.shape == reference.trajectory.shape
    nv = (len(kernel.columns) - 8) // 4
    q_k, q_r = kernel.trajectory[:, 1 : 1 + nv], reference.trajectory[:, 1 : 1 + nv]
    assert np.abs(q_k - q_r).max() <= 1e-9
    # a joint group's scale is its largest entry: daqp holds the locked wrists' τ_qp at
    # ~1e-12 N·m where the kernel's is exactly 0 (whole arm: 1.8e-12 against 450 N·m)
    scale = np.abs(reference.trajectory).max(axis=0)
    for g in range(4):
        group = slice(1 + g * nv, 1 + (g + 1) * nv)
        scale[group] = scale[group].max()
    assert (np.abs(kernel.trajectory - reference.trajectory) <= RTOL * scale + ATOL).all()
