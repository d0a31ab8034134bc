"""The lockstep loop: a run gives the same bits alone, in any batch, and from the nominal run.

Computed torque cancels the dynamics, so the plant's q̈ = a_ref − M⁻¹ τ_qp is the textbook
M⁻¹(τ − C q̇ − G) (held here to rounding); RNEA after the loop gives the applied torque.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from cbfsweep.core import lockstep
from cbfsweep.core.config import ObstacleSpec, RunSpec, Scenario
from cbfsweep.core.simulate import Simulator

SHORT = Scenario(t_end=6.0, t_move=5.0)
SPECS = [
    RunSpec(0.2, 10.0, 10.0),  # good
    RunSpec(0.3, 1.0, 1.0),  # collides
    RunSpec(0.3, 1.0, 100.0),  # stalls
    RunSpec(0.05, 100.0, 100.0),  # the filter wakes late
    RunSpec(0.2, 30.0, 10.0),
]


@pytest.fixture(scope="module")
def simulator() -> Simulator:
    return Simulator(SHORT)


@pytest.fixture(scope="module")
def alone(simulator: Simulator) -> list:
    return [simulator.run_batch([spec], share_nominal=False)[0] for spec in SPECS]


def _same(a, b) -> None:
    assert a.run_id == b.run_id
    assert np.array_equal(a.trajectory, b.trajectory, equal_nan=True)
    ma, mb = a.metrics.__dict__.copy(), b.metrics.__dict__.copy()
    ma.pop("wall_time_s"), mb.pop("wall_time_s")
    assert ma.keys() == mb.keys()
    for key, value in ma.items():
        other = mb[key]
        if isinstance(value, float) and np.isnan(value):
            assert np.isnan(other), key
        else:
            assert value == other, key


def test_a_batch_gives_each_run_the_bits_it_has_alone(simulator: Simulator, alone: list):
    batch = simulator.run_batch(SPECS, share_nominal=False)
    for a, b in zip(alone, batch, strict=True):
        _same(a, b)


def test_starting_from_the_nominal_run_changes_no_bit(simulator: Simulator, alone: list):
    shared = simulator.run_batch(list(reversed(SPECS)), share_nominal=True)
    for a, b in zip(alone, reversed(shared), strict=True):
        _same(a, b)
    starts = [simulator.nominal.wake_step(simulator.plant.pair_radii(s.r_o)[0], s.k1, s.k2)
              for s in SPECS]  # fmt: skip
    assert all(0 < s < SHORT.steps for s in starts)  # each run skipped a real prefix
    assert starts[3] > starts[0]  # a smaller obstacle and stiffer gains wake later


def test_the_nominal_run_never_filters_and_tracks_the_reference(simulator: Simulator):
    nominal = simulator.nominal.trace
    assert not nominal.tau_qp.any() and not nominal.status.any()
    q_d = simulator.reference[1]
    assert np.abs(nominal.q - q_d).max() < 1e-3  # PD tracking of a smooth reference


def test_the_plant_is_computed_torque_cancelling_the_dynamics(simulator: Simulator, alone: list):
    """q̈ = (v_{k+1} − v_k)/dt equals M⁻¹(τ − C q̇ − G) from the stored τ at logged steps."""
    result = alone[0]
    every = Simulator(Scenario(t_end=6.0, t_move=5.0, log_dt=SHORT.dt))
    run = every.run(SPECS[0])
    cols = run.trajectory_columns()
    nv = every.robot.nv
    q = np.column_stack([cols[f"q_{i}"] for i in range(nv)])
    v = np.column_stack([cols[f"v_{i}"] for i in range(nv)])
    tau = np.column_stack([cols[f"tau_{i}"] for i in range(nv)])
    model, data = every.robot.model, every.robot.model.createData()
    worst = 0.0
    for k in range(0, len(q) - 1, 97):
        pin.computeAllTerms(model, data, q[k], v[k])
        a = np.linalg.solve(data.M, tau[k] - data.nle)
        fd = (v[k + 1] - v[k]) / SHORT.dt
        worst = max(worst, float(np.abs(a - fd).max() / (1.0 + np.abs(a).max())))
    assert worst < 1e-7
    assert result.metrics.good_run


def test_a_diverging_run_does_not_disturb_the_others_of_its_batch(simulator: Simulator, alone):
    """A run frozen at its last finite sample leaves its neighbours' bits alone."""
    wild = RunSpec(0.5, 1e8, 1e-6)  # κ1 ≫ κ2²/4 at dt = 1 ms: the filter's poles are unstable
    batch = simulator.run_batch([SPECS[0], wild, SPECS[1]], share_nominal=True)
    _same(alone[0], batch[0])
    _same(alone[1], batch[2])
    diverged = batch[1].metrics
    assert not diverged.finite and diverged.steps < SHORT.steps
    _same(simulator.run_batch([wild], share_nominal=False)[0], batch[1])


def test_whole_arm_spheres_from_their_joints_match_pinocchio_frames():
    """p, ṗ, p̈ and the Jacobian of each of the 26 arm spheres, computed in numpy from the
    carrying joints (the batch path for many bodies), equal Pinocchio's frame calls."""
    from cbfsweep.core.lockstep import JointKinematics

    sim = Simulator(Scenario(bodies="arm"))
    model, data = sim.robot.model, sim.robot.model.createData()
    frames = sim.plant.frame_ids
    kin = JointKinematics(model, frames, 2)
    rng = np.random.default_rng(7)
    world = pin.LOCAL_WORLD_ALIGNED
    for slot in range(2):
        q, v, a = (rng.uniform(-1.0, 1.0, model.nv) for _ in range(3))
        pin.forwardKinematics(model, data, q, v, a)
        kin.read(data, slot)
        p, pd, pa = (np.empty((2, len(frames), 3)) for _ in range(3))
        kin.spheres(slot + 1, p, pd, pa)
        for i, f in enumerate(frames):
            assert np.allclose(p[slot, i], pin.updateFramePlacement(model, data, f).translation)
            assert np.allclose(pd[slot, i], pin.getFrameVelocity(model, data, f, world).linear)
            accel = pin.getFrameClassicalAcceleration(model, data, f, world).linear
            assert np.allclose(pa[slot, i], accel, atol=1e-12)
        J = kin.jacobians(model, data, q, p[slot])
        pin.computeJointJacobians(model, data, q)
        for i, f in enumerate(frames):
            assert np.allclose(J[i], pin.getFrameJacobian(model, data, f, world)[:3], atol=1e-14)
        # and ṗ = J q̇ (the Jacobian is the velocity's)
        assert np.allclose(np.einsum("bcn,n->bc", J, v), pd[slot], atol=1e-12)


def test_sphere_jacobians_of_many_states_have_the_bits_of_each_alone():
    """jacobians_of (the batch path of the woken runs) equals jacobians state by state."""
    from cbfsweep.core.lockstep import JointKinematics

    sim = Simulator(Scenario(bodies="arm"))
    model, data = sim.robot.model, sim.robot.model.createData()
    kin = JointKinematics(model, sim.plant.frame_ids, 1)
    rng = np.random.default_rng(11)
    qs = rng.uniform(-2.0, 2.0, (9, model.nv))
    ps = rng.normal(size=(9, len(sim.plant.frame_ids), 3))
    batch = kin.jacobians_of(model, data, qs, ps)
    for i in range(len(qs)):
        assert np.array_equal(batch[i], kin.jacobians(model, data, qs[i], ps[i]))
    assert np.array_equal(kin.jacobians_of(model, data, qs[::-1], ps[::-1]), batch[::-1])


def _traces_equal(a, b) -> None:
    for x, y in zip(a, b, strict=True):
        for name in ("q", "v", "a_ref", "tau_qp", "tau", "gravity", "p", "h_min", "clearance"):
            assert np.array_equal(getattr(x, name), getattr(y, name), equal_nan=True), name
        assert np.array_equal(x.status, y.status)
        assert (x.done, x.finite, x.start) == (y.done, y.finite, y.start)


@pytest.mark.parametrize(
    "scenario",
    [
        SHORT,
        Scenario(
            t_end=4.0,
            t_move=3.5,
            bodies="arm",
            obstacles=(
                ObstacleSpec(phase=0.5),
                ObstacleSpec(radius=0.08, phase=0.7, velocity=(0.0, 0.3, 0.0)),
            ),
        ),
    ],
    ids=["paper", "arm-moving"],
)
def test_windows_of_quiet_steps_change_no_bit(scenario: Scenario, monkeypatch):
    """Stepping ahead while no filter acts gives the bits of stepping every step in full: for
    runs that collide, stall, pass, diverge, start from the nominal run, and the nominal run."""
    sim = Simulator(scenario)
    plant, nominal = sim.plant, sim.nominal
    specs = [*SPECS, RunSpec(0.5, 1e8, 1e-6)]
    args = ([s.r_o for s in specs], [s.k1 for s in specs], [s.k2 for s in specs])
    calls = []
    step = lockstep._Window.step

    def counted(self, *a, **kw):
        out = step(self, *a, **kw)
        calls.append(out.kept)
        return out

    monkeypatch.setattr(lockstep._Window, "step", counted)
    with np.errstate(over="ignore", invalid="ignore"):
        for start in (None, nominal):
            full, _ = lockstep.step_batch(plant, *args, start, windows=False)
            assert not calls
            windowed, _ = lockstep.step_batch(plant, *args, start)
            _traces_equal(full, windowed)
            calls.clear()  # a stalling run keeps its batch out of windows once it wakes
        one = ([0.2], [10.0], [10.0])  # alone, a run spends most of its quiet steps in windows
        full, _ = lockstep.step_batch(plant, *one, None, windows=False)
        windowed, _ = lockstep.step_batch(plant, *one, None)
        _traces_equal(full, windowed)
        assert sum(calls) > int((windowed[0].status == 0).sum()) // 2
        off = [
            lockstep.step_batch(
                plant, [1.0], [1.0], [1.0], None, filter_on=False, keep_kinematics=True, windows=w
            )
            for w in (False, True)
        ]
        _traces_equal(off[0][0], off[1][0])
        for key in ("p", "p_dot", "p_acc", "q_end", "v_end"):
            assert np.array_equal(off[0][1][key], off[1][1][key]), key


def test_joint_kinematics_of_many_states_at_once_equal_one_by_one():
    """read_states (Pinocchio's matrices collected in lists) gives the bits of read, state by
    state: Pinocchio's Motion.vector is a view into its data, which the next fk overwrites."""
    sim = Simulator(Scenario(bodies="arm"))
    model, plant = sim.plant.model, sim.plant
    data = model.createData()
    rng = np.random.default_rng(0)
    q, v, a = (rng.normal(size=(5, model.nv)) for _ in range(3))
    one = lockstep.JointKinematics(model, plant.frame_ids, 5)
    many = lockstep.JointKinematics(model, plant.frame_ids, 5)
    for i in range(5):
        pin.forwardKinematics(model, data, q[i], v[i], a[i])
        one.read(data, i)
    many.read_states(model, data, q, v, a)
    assert np.array_equal(one.pose, many.pose) and np.array_equal(one.motion, many.motion)
