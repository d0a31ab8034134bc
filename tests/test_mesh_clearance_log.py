"""The stored mesh clearance is the minimum over every step, not over the logged samples.

The logged trajectory is a sample (``log_dt``); the mesh clearance is measured at each of the
run's states (``MeshClearance.min_clearance_path``), exactly, so it does not depend on
``log_dt``. (The compiled branch and bound that makes that cheap: tests/test_kernel_mesh.py.)
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from cbfsweep.core.bodies import PROTECTED_LINKS, builtin_urdf
from cbfsweep.core.config import RunSpec, Scenario
from cbfsweep.core.meshes import MeshClearance
from cbfsweep.core.simulate import Simulator


@pytest.fixture(scope="module")
def ur10() -> MeshClearance:
    urdf = builtin_urdf("ur10")
    return MeshClearance(pin.buildModelFromUrdf(str(urdf)), urdf, PROTECTED_LINKS["ur10"])


def dense_line(n: int) -> np.ndarray:
    """n configurations along a joint-space line from the default start pose q0, (n, 6)."""
    start = np.array([0.0, -0.3, 0.3, 0.0, np.pi / 2, 0.0])
    end = np.array([1.6, -0.6, 0.9, -1.2, -1.57, 0.4])
    return start + np.linspace(0, 1, n)[:, None] * (end - start)


@pytest.mark.slow
def test_the_mesh_clearance_does_not_depend_on_log_dt(robot) -> None:
    """r_o = 0.6 m, κ = (5, 3): the upper arm enters the obstacle between the 0.25 s samples
    deeper than at any of them; logged at 10 ms or at 250 ms, the run stores the same value."""
    spec = RunSpec(0.6, 5.0, 3.0)
    fine = Simulator(Scenario(log_dt=0.01), "auto", robot).run(spec).metrics
    coarse = Simulator(Scenario(log_dt=0.25), "auto", robot).run(spec).metrics
    assert fine.min_clearance_mesh < -0.04  # 4 cm deep: a silent collision if missed
    assert coarse.min_clearance_mesh == pytest.approx(fine.min_clearance_mesh, abs=1e-3)
    # Everything else of the run is the same too (only the stored samples differ).
    assert coarse.min_clearance == fine.min_clearance
    assert coarse.outcome == fine.outcome


@pytest.mark.slow
def test_path_clearance_equals_the_brute_force_over_every_sample(ur10: MeshClearance) -> None:
    """Heads, motion bounds and sphere bounds only choose where the distance is computed: the
    minimum over every sample of a dense path (a fixed and a moving obstacle) is coal's at
    every sample, for any head stride."""
    qs = dense_line(300)
    rng = np.random.default_rng(17)
    for _ in range(2):
        fixed = rng.uniform([-0.7, -0.7, 0.1], [0.7, 0.7, 1.0])
        moving = fixed + np.linspace([-0.3, 0.0, 0.0], [0.3, 0.2, 0.1], 300)
        centres = np.stack([np.broadcast_to(fixed, (300, 3)), moving], axis=1)
        radii = rng.uniform(0.1, 0.4, size=2)
        brute = ur10.min_clearance(qs, centres, radii, exhaustive=True)
        for stride in (1, 7, 32, 50, 1000):
            path = ur10.min_clearance_path(qs, centres, radii, stride=stride)
            assert path.distance == pytest.approx(brute.distance, abs=1e-12), stride
            assert path[1:4] == brute[1:4], stride
            assert path.evaluated < brute.evaluated
        assert ur10.min_clearance(qs, centres, radii)[:4] == brute[:4]


def test_heads_alone_miss_the_minimum_of_a_dense_path(ur10: MeshClearance) -> None:
    """The case the motion bounds exist for: samples every 50th state see less than every
    state, and a head stride of 50 still gives the minimum over every state."""
    qs = dense_line(300)
    fixed = np.array([0.45, 0.35, 0.55])
    centres = np.broadcast_to(fixed, (300, 1, 3))
    radii = np.array([0.3])
    brute = ur10.min_clearance(qs, centres, radii, exhaustive=True)
    heads = ur10.min_clearance(qs[::50], centres[::50], radii)
    assert heads.distance > brute.distance
    path = ur10.min_clearance_path(qs, centres, radii, stride=50)
    assert path.distance == pytest.approx(brute.distance, abs=1e-12)
    assert path.sample == brute.sample
