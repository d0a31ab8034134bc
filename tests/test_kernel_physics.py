"""The compiled kernel (cbfsweep.core.kernel) against Pinocchio, quantity by quantity.

For the UR10, UR5 and Panda of example-robot-data (with their whole-arm sphere frames, built
by the same ``Robot``/``body_frames`` the simulator uses, and the tool frame) on 50 seeded
random states each, and for a made-up tree that uses every supported joint type, armature and a
branch. Tolerances are relative to the largest entry of Pinocchio's array of the state
(``close``): entries that are zero in exact arithmetic (a Jacobian column of a joint that does
not move the frame along an axis, the drift of a frame on a joint axis) differ by rounding
around 0, where an entrywise relative error means nothing. M⁻¹ goes through a Cholesky factor
here and through Pinocchio's own algorithm there (and q̈ against ``aba``), so the two differ by
about κ(M)·ε: the worst state seen has κ(M) = 2.4e4 and differs by 1.6e-13, inside 1e-12.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from numba.core.caching import NullCache
from numba.core.dispatcher import Dispatcher

from cbfsweep.core.body_frames import body_frames
from cbfsweep.core.config import Scenario
from cbfsweep.core.kernel import ChainModel, FrameSet, Workspace, chain_model, frame_set, workspace
from cbfsweep.core.kernel.cache import STAMP, drop_stale_cache, sources_digest
from cbfsweep.core.kernel.dynamics import (
    cholesky,
    cholesky_inverse,
    cholesky_solve,
    inverse_dynamics,
    mass_matrix,
)
from cbfsweep.core.kernel.jit import ALLOCATING, JIT
from cbfsweep.core.kernel.terms import state_terms
from cbfsweep.core.kernel.tracking import forward_dynamics, tracking_run
from cbfsweep.core.reference import reference_run
from cbfsweep.core.robot import Robot
from cbfsweep.core.simulate import Simulator
from cbfsweep.exceptions import ConfigError

#: The first run on a machine compiles the kernel (tens of seconds); later runs load numba's cache.
pytestmark = pytest.mark.slow

RTOL = 1e-12
STATES = 50

#: robot -> (tool frame, q0 of the right length)
ARMS = {
    "ur10": ("tool0", None),
    "ur5": ("tool0", None),
    "panda": ("panda_hand", (0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, 0.0, 0.0)),
}


class Arm:
    """A Pinocchio model with its kernel twin, frames and work arrays."""

    def __init__(self, model: pin.Model, frame_ids: list[int]) -> None:
        self.model = model
        self.data = model.createData()
        self.frame_ids = frame_ids
        self.chain: ChainModel = chain_model(model)
        self.frames: FrameSet = frame_set(model, frame_ids)
        self.ws: Workspace = workspace(self.chain, self.frames)


def robot_arm(name: str) -> Arm:
    frame, q0 = ARMS[name]
    kwargs = {"q0": q0} if q0 is not None else {}
    scenario = Scenario(robot=name, frame=frame, bodies="arm", **kwargs)
    robot = Robot(scenario)
    bodies = body_frames(robot, scenario)
    ids = [b.frame_id for b in bodies]
    for name_ in ("tool0", "panda_hand_tcp", "panda_leftfinger", "panda_rightfinger"):
        if robot.model.existFrame(name_):
            ids.append(robot.model.getFrameId(name_))
    return Arm(robot.model, ids)


def tree_model() -> pin.Model:
    """Every supported joint type on a tree with a branch, random placements and inertias."""
    rng = np.random.default_rng(7)
    model = pin.Model()
    joints = [
        (0, pin.JointModelRZ()),
        (1, pin.JointModelRevoluteUnaligned(*(rng.normal(size=3)))),
        (2, pin.JointModelPX()),
        (3, pin.JointModelRY()),
        (4, pin.JointModelPrismaticUnaligned(*(rng.normal(size=3)))),
        (3, pin.JointModelRX()),  # a branch: joints 5 and 6 both hang from joint 3
        (6, pin.JointModelPZ()),
        (7, pin.JointModelPY()),
    ]
    for k, (parent, joint) in enumerate(joints):
        placement = pin.SE3(pin.exp3(rng.normal(size=3)), rng.uniform(-0.4, 0.4, 3))
        j = model.addJoint(parent, joint, placement, f"j{k}")
        A = rng.normal(size=(3, 3))
        inertia = pin.Inertia(rng.uniform(0.5, 5.0), rng.uniform(-0.2, 0.2, 3), A @ A.T + np.eye(3))
        model.appendBodyToJoint(j, inertia, pin.SE3.Identity())
        model.addFrame(
            pin.Frame(
                f"f{k}",
                j,
                0,
                pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3) * 0.3),
                pin.FrameType.OP_FRAME,
            )
        )
    model.armature = rng.uniform(0.0, 0.5, model.nv)
    model.gravity.linear = np.array([0.3, -0.2, -9.81])
    return model


@pytest.fixture(scope="module", params=[*ARMS, "tree"])
def arm(request: pytest.FixtureRequest) -> Arm:
    if request.param == "tree":
        model = tree_model()
        ids = [model.getFrameId(f"f{k}") for k in range(model.njoints - 1)]
        return Arm(model, ids)
    return robot_arm(request.param)


def states(arm: Arm, seed: int = 20231213) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    nv = arm.model.nv
    return [
        (rng.uniform(-np.pi, np.pi, nv), rng.uniform(-3.0, 3.0, nv), rng.uniform(-10, 10, nv))
        for _ in range(STATES)
    ]


def close(kernel: np.ndarray, reference: np.ndarray, rtol: float = RTOL) -> float:
    """Largest difference relative to the largest reference entry; asserts it is ≤ rtol."""
    kernel, reference = np.asarray(kernel), np.asarray(reference)
    assert kernel.shape == reference.shape
    error = float(np.max(np.abs(kernel - reference)) / np.max(np.abs(reference)))
    assert error <= rtol, f"relative difference {error:.3e} > {rtol:g}"
    return error


def test_frame_positions_jacobians_and_drifts(arm: Arm) -> None:
    m, d, ws = arm.model, arm.data, arm.ws
    assert len(arm.frame_ids) > 1
    for q, v, _ in states(arm):
        assert state_terms(arm.chain, arm.frames, q, v, ws)
        pin.forwardKinematics(m, d, q, v, np.zeros(m.nv))
        pin.updateFramePlacements(m, d)
        pin.computeJointJacobians(m, d, q)
        positions = np.array([d.oMf[f].translation for f in arm.frame_ids])
        jacobians = np.array(
            [pin.getFrameJacobian(m, d, f, pin.LOCAL_WORLD_ALIGNED) for f in arm.frame_ids]
        )
        drifts = np.array(
            [
                pin.getFrameClassicalAcceleration(m, d, f, pin.LOCAL_WORLD_ALIGNED).linear
                for f in arm.frame_ids
            ]
        )
        close(ws.frame_p, positions)
        close(ws.J, jacobians)
        close(ws.drift, drifts)


def test_mass_matrix_nonlinear_effects_and_gravity(arm: Arm) -> None:
    m, d, ws = arm.model, arm.data, arm.ws
    gravity = np.zeros(m.nv)
    for q, v, _ in states(arm):
        assert state_terms(arm.chain, arm.frames, q, v, ws)
        M = pin.crba(m, d, q)
        close(ws.M, np.triu(M) + np.triu(M, 1).T)
        close(ws.nle, pin.nonLinearEffects(m, d, q, v))
        inverse_dynamics(arm.chain, q, ws.zeros, ws.zeros, ws, gravity)
        close(gravity, pin.computeGeneralizedGravity(m, d, q))
        assert np.array_equal(ws.M, ws.M.T)
        assert np.all(np.linalg.eigvalsh(ws.M) > 0)


def test_inverse_dynamics_equals_rnea(arm: Arm) -> None:
    m, d, ws = arm.model, arm.data, arm.ws
    tau = np.zeros(m.nv)
    for q, v, a in states(arm):
        inverse_dynamics(arm.chain, q, v, a, ws, tau)
        close(tau, pin.rnea(m, d, q, v, a))
        # τ = M a + (C v + G): the two algorithms agree with each other as well
        state_terms(arm.chain, arm.frames, q, v, ws)
        close(tau, ws.M @ a + ws.nle)


def test_cholesky_inverse_and_solve(arm: Arm) -> None:
    m, d, ws = arm.model, arm.data, arm.ws
    Minv = np.zeros((m.nv, m.nv))
    x = np.zeros(m.nv)
    for q, _, a in states(arm):
        mass_matrix(arm.chain, q, ws, ws.M)
        assert cholesky(ws.M, ws.L)
        assert np.array_equal(np.triu(ws.L, 1), np.zeros_like(ws.L))
        close(ws.L @ ws.L.T, ws.M)
        cholesky_inverse(ws.L, Minv)
        reference = pin.computeMinverse(m, d, q)
        close(Minv, np.triu(reference) + np.triu(reference, 1).T)
        cholesky_solve(ws.L, a, x)
        close(x, np.linalg.solve(ws.M, a))


def test_forward_dynamics_equals_aba(arm: Arm) -> None:
    """q̈ = M⁻¹(τ − C v − G) through CRBA and Cholesky against the articulated-body algorithm."""
    m, d, ws = arm.model, arm.data, arm.ws
    rng = np.random.default_rng(5)
    for q, v, _ in states(arm):
        tau = rng.uniform(-50.0, 50.0, m.nv)
        assert forward_dynamics(arm.chain, q, v, tau, ws)
        close(ws.qdd, pin.aba(m, d, q, v, tau))


def test_cholesky_refuses_an_indefinite_matrix() -> None:
    L = np.zeros((2, 2))
    assert not cholesky(np.array([[1.0, 2.0], [2.0, 1.0]]), L)
    assert cholesky(np.array([[4.0, 2.0], [2.0, 2.0]]), L)
    assert np.array_equal(L, np.array([[2.0, 0.0], [1.0, 1.0]]))


def test_drift_is_the_time_derivative_of_the_jacobian(arm: Arm) -> None:
    """J̇v ≈ (J(q + εv) − J(q − εv)) v / 2ε, the central difference along the motion."""
    ws, eps = arm.ws, 1e-6
    J_plus, J_minus = np.zeros_like(ws.J), np.zeros_like(ws.J)
    for q, v, _ in states(arm)[:10]:
        state_terms(arm.chain, arm.frames, q + eps * v, v, ws)
        J_plus[:] = ws.J
        state_terms(arm.chain, arm.frames, q - eps * v, v, ws)
        J_minus[:] = ws.J
        state_terms(arm.chain, arm.frames, q, v, ws)
        difference = (J_plus[:, :3] - J_minus[:, :3]) @ v / (2 * eps)
        close(ws.drift, difference, rtol=1e-7)


def test_unit_axes_of_unaligned_joints_are_normalised() -> None:
    model = tree_model()
    chain = chain_model(model)
    assert np.allclose(np.linalg.norm(chain.axis, axis=1), 1.0, rtol=0, atol=1e-15)
    assert chain.parent.tolist() == [-1, 0, 1, 2, 3, 2, 5, 6]
    assert chain.kind.tolist() == [0, 0, 1, 0, 1, 0, 1, 1]


@pytest.mark.parametrize(
    ("joint", "kind"),
    [
        (pin.JointModelFreeFlyer(), "JointModelFreeFlyer"),
        (pin.JointModelSpherical(), "JointModelSpherical"),
        (pin.JointModelRUBZ(), "JointModelRUBZ"),
        (pin.JointModelPlanar(), "JointModelPlanar"),
    ],
)
def test_other_joint_types_are_refused_naming_the_joint(joint: object, kind: str) -> None:
    model = pin.Model()
    first = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "shoulder")
    model.addJoint(first, joint, pin.SE3.Identity(), "odd_joint")
    with pytest.raises(ConfigError, match=f"joint 'odd_joint' is {kind}") as error:
        chain_model(model)
    assert "\n" not in str(error.value)


def test_unknown_frames_are_refused() -> None:
    model = tree_model()
    with pytest.raises(ConfigError, match="frame 'nope' is not a frame"):
        frame_set(model, ["f0", "nope"])
    with pytest.raises(ConfigError, match="frame id 999"):
        frame_set(model, [999])


@pytest.mark.parametrize("robot", ["ur10", "panda"])
def test_tracking_run_matches_the_simulator_with_the_filter_off(robot: str) -> None:
    """The compiled computed-torque run against the reference loop's run with the filter off.

    The reference loop integrates q̈ = a_ref; the kernel computes τ from the controller's model and
    q̈ = M⁻¹(τ − C v − G) from the plant's (the same model here), so they differ by rounding.
    """
    if robot == "ur10":
        scenario = Scenario()  # the paper's scenario, 12 000 steps
    else:
        scenario = Scenario(
            robot="panda", frame="panda_hand", q0=ARMS["panda"][1], t_end=2.0, t_move=1.5
        )
    sim = Simulator(scenario)
    plant = sim.plant
    trace = reference_run(plant, sim.obstacles(0.2), 1.0, 1.0, filter_on=False)
    chain = chain_model(plant.model)
    frames = frame_set(plant.model, [plant.frame_ids[0]])
    steps, nv = plant.steps, plant.nv
    Q, V, A_REF, TAU = (np.full((steps, nv), np.nan) for _ in range(4))
    P = np.full((steps + 1, 3), np.nan)
    q_end, v_end = np.zeros(nv), np.zeros(nv)
    done = tracking_run(
        chain, chain, frames, plant.q0, plant.feedforward, plant.kp, plant.kd, plant.dt,
        workspace(chain, frames), workspace(chain, frames), Q, V, A_REF, TAU, P, q_end, v_end,
    )  # fmt: skip
    assert done == steps == trace.done
    for kernel, reference in [
        (np.vstack([Q, q_end]), np.vstack([trace.q, trace.q_end])),
        (np.vstack([V, v_end]), np.vstack([trace.v, trace.v_end])),  # v_end alone is ~1e-12
        (A_REF, trace.a_ref), (TAU, trace.tau), (P, trace.p),
    ]:  # fmt: skip
        close(kernel, reference, rtol=1e-9)
    # the run really moves: the swept joint turns by the scenario's angle
    assert abs(Q[-1, scenario.sweep_joint] - Q[0, scenario.sweep_joint]) > 1.0


KERNEL = Path(__file__).resolve().parents[1] / "cbfsweep" / "core" / "kernel"
#: numpy calls that would allocate or call BLAS/LAPACK inside a compiled function
FORBIDDEN_CALLS = {"zeros", "empty", "ones", "full", "array", "copy", "dot", "matmul", "linalg"}


def _compiled_functions() -> list[tuple[str, ast.FunctionDef]]:
    out = []
    for path in sorted(KERNEL.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef) and any(
                "njit" in ast.unparse(d) for d in node.decorator_list
            ):
                out.append((f"{path.name}:{node.name}", node))
    return out


def test_compiled_functions_are_short_documented_and_allocate_nothing() -> None:
    """Each @njit function: under 80 lines, a docstring, no `@`, no numpy allocation or BLAS."""
    functions = _compiled_functions()
    assert len(functions) >= 15
    for name, node in functions:
        assert node.end_lineno is not None
        assert node.end_lineno - node.lineno + 1 < 80, name
        assert ast.get_docstring(node), name
        for inner in ast.walk(node):
            assert not (isinstance(inner, ast.BinOp) and isinstance(inner.op, ast.MatMult)), name
            if isinstance(inner, ast.Attribute) and isinstance(inner.value, ast.Name):
                assert not (inner.value.id == "np" and inner.attr in FORBIDDEN_CALLS), name


def test_the_cache_is_dropped_when_any_kernel_source_changes(tmp_path: Path) -> None:
    """numba checks only a function's own file; the kernel's cache follows all its sources."""
    package = tmp_path / "kernel"
    cache = package / "__pycache__"
    cache.mkdir(parents=True)
    (package / "kinematics.py").write_text("x = 1\n")
    (package / "terms.py").write_text("y = 2\n")
    compiled = [
        cache / "terms.state_terms-23.py311.nbi",
        cache / "terms.state_terms-23.py311.1.nbc",
    ]
    for path in compiled:
        path.write_bytes(b"machine code")
    assert drop_stale_cache(package)  # no stamp yet: dropped
    assert not any(p.exists() for p in compiled)
    for path in compiled:
        path.write_bytes(b"machine code")
    assert not drop_stale_cache(package)  # same sources: kept
    assert all(p.exists() for p in compiled)
    (package / "kinematics.py").write_text("x = 3\n")  # a callee's file changes
    assert drop_stale_cache(package)
    assert not any(p.exists() for p in compiled)
    assert (cache / STAMP).read_text() == sources_digest(package)


#: The kernel functions that allocate, compiled with numba's runtime (``ALLOCATING``).
ALLOCATES = {"mesh.py:path_minimum"}


def test_every_compiled_function_takes_the_kernels_options() -> None:
    """Every @njit function of the kernel compiles with ``JIT``: cached, numpy's error model,
    and without numba's runtime (no reference counts: two thirds of a filtered step's time
    when they are on), but those of :data:`ALLOCATES` (``ALLOCATING``, with it); one that
    missed ``**JIT`` would silently count them again."""
    names = {name for name, _ in _compiled_functions()}
    seen = set()
    for path in sorted(KERNEL.glob("*.py")):
        module = importlib.import_module(f"cbfsweep.core.kernel.{path.stem}")
        for attr, value in vars(module).items():
            if isinstance(value, Dispatcher) and value.py_func.__module__ == module.__name__:
                name = f"{path.name}:{attr}"
                seen.add(name)
                want = ALLOCATING if name in ALLOCATES else JIT
                options = {k: value.targetoptions.get(k) for k in JIT if k != "cache"}
                assert options == {k: want.get(k) for k in JIT if k != "cache"}, name
                assert not isinstance(value._cache, NullCache), attr  # cache=True
    assert seen == names
