"""A plant that is not the controller's model (``[scenario.plant]``, cbfsweep.core.plant).

The plant's masses against Pinocchio's physics (a payload's gravity torque is Jᵀ m g at its
point; a mass scale scales M − armature and G), friction that only removes energy, a plant at
its defaults that is the model bit for bit, and a whole run of the kernel against an
independent Pinocchio loop (the textbook control terms, the closed form, ``aba`` of the
plant's model).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from same_run import assert_same_run

from cbfsweep.core.compiled import run_inputs
from cbfsweep.core.config import RunSpec, Scenario, load_scenario, scenario_hash
from cbfsweep.core.kernel.plant import COULOMB_EPSILON, plant_dynamics
from cbfsweep.core.plant import PlantSpec
from cbfsweep.core.robot import Robot
from cbfsweep.core.simulate import Simulator
from cbfsweep.exceptions import ConfigError

PAYLOAD = PlantSpec(payload_mass=2.0, payload_com=(0.01, -0.02, 0.05))


def test_a_plant_at_its_defaults_leaves_the_scenario_and_its_hash_alone():
    assert Scenario(plant=PlantSpec()) == Scenario()
    assert "plant" not in Scenario().as_dict()
    assert scenario_hash(Scenario(plant={})) == scenario_hash(Scenario())
    assert scenario_hash(Scenario(plant={"payload_mass": 0.5})) != scenario_hash(Scenario())
    assert PlantSpec(friction_viscous=(0.0,), link_mass_scale=1).is_model


def test_the_plant_table_reads_from_toml_and_refuses_bad_values(tmp_path: Path):
    path = tmp_path / "s.toml"
    path.write_text(
        "[scenario]\nt_end = 12.0\n[scenario.plant]\npayload_mass = 2.0\n"
        "payload_com = [0.0, 0.0, 0.05]\nfriction_viscous = [0.5, 0.5, 0.2, 0.1, 0.1, 0.1]\n"
    )
    plant = load_scenario(path).plant
    assert plant.payload_mass == 2.0 and plant.payload_com == (0.0, 0.0, 0.05)
    assert plant.friction(6)[0].tolist() == [0.5, 0.5, 0.2, 0.1, 0.1, 0.1]
    assert load_scenario(path).replace() == load_scenario(path)  # as_dict round trip
    for table, message in [
        ({"payload": 1.0}, "unknown key(s) payload; available: payload_mass"),
        ({"payload_mass": -1.0}, "payload_mass must be finite and >= 0"),
        ({"payload_mass": math.nan}, "payload_mass must be finite"),
        ({"link_mass_scale": 0.0}, "link_mass_scale must be > 0"),
        ({"payload_com": [0.0, 0.1]}, "payload_com must be [x, y, z]"),
        ({"friction_coulomb": "high"}, "friction_coulomb must be a number"),
    ]:
        with pytest.raises(ConfigError, match=re.escape(message)):
            Scenario(plant=table)
    with pytest.raises(ConfigError, match="has 2 values; give one, or one per joint"):
        PlantSpec(friction_viscous=(0.1, 0.2)).friction(6)


def test_a_payload_adds_its_weight_through_its_point_jacobian():
    """G_p(q) − G(q) = −J_p(q)ᵀ m g, J_p the linear Jacobian of the payload's point, and the
    plant's total mass is the model's plus the payload; link masses and the kinematics stay."""
    robot = Robot(Scenario())
    model = robot.model
    plant = robot.plant_model(PAYLOAD)
    assert sum(i.mass for i in plant.inertias) == pytest.approx(
        sum(i.mass for i in model.inertias) + 2.0, rel=1e-14
    )
    frame = model.frames[robot.frame_id]
    point = model.copy()
    point.addFrame(
        pin.Frame(
            "payload", frame.parentJoint, robot.frame_id,
            frame.placement * pin.SE3(np.eye(3), np.array(PAYLOAD.payload_com)), pin.OP_FRAME,
        )
    )  # fmt: skip
    fid = point.getFrameId("payload")
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(-math.pi, math.pi, model.nq)
        g_model = pin.computeGeneralizedGravity(model, model.createData(), q)
        g_plant = pin.computeGeneralizedGravity(plant, plant.createData(), q)
        data = point.createData()
        J = pin.computeFrameJacobian(point, data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        expected = -J.T @ (2.0 * np.asarray(model.gravity.linear))
        assert np.allclose(g_plant - g_model, expected, rtol=1e-12, atol=1e-12)


def test_a_mass_scale_scales_the_links_inertia_and_gravity():
    robot = Robot(Scenario())
    model = robot.model
    plant = robot.plant_model(PlantSpec(link_mass_scale=1.1))
    armature = np.diag(np.asarray(model.armature))
    q, v = np.full(model.nq, 0.3), np.full(model.nv, -0.4)
    M = pin.crba(model, model.createData(), q)
    M_p = pin.crba(plant, plant.createData(), q)
    assert np.allclose(M_p - armature, 1.1 * (M - armature), rtol=1e-13, atol=1e-13)
    nle = pin.nonLinearEffects(model, model.createData(), q, v)
    nle_p = pin.nonLinearEffects(plant, plant.createData(), q, v)
    assert np.allclose(nle_p, 1.1 * nle, rtol=1e-13, atol=1e-12)


def _plant_qdd(run, scene, q, v, tau, h):  # the kernel's plant q̈ at (q, v)
    work = run.work
    plant_dynamics(
        run.plant, q, v, tau, scene.friction_viscous, scene.friction_coulomb, h, work.ws_p,
        work.friction_matrix, work.friction_r, work.friction_step,
    )  # fmt: skip
    return work.ws_p.qdd.copy()


def _friction(b, c, w):
    return np.asarray(b) * w + np.asarray(c) * np.tanh(w / COULOMB_EPSILON)


def test_friction_only_removes_energy():
    """The kernel's plant q̈ with friction against without: M_p (q̈_f − q̈_0) = τ_f =
    −b v − c tanh(v / ε), so the power it adds, vᵀ τ_f, is never positive (0 at v = 0); with
    the friction at the step's end (h = dt), M_p q̈ + f(v + dt q̈) = τ − C_p v − G_p."""
    b, c = (0.4, 0.4, 0.3, 0.1, 0.1, 0.1), (2.0, 2.0, 1.0, 0.5, 0.5, 0.5)
    sim = Simulator(Scenario(plant={"friction_viscous": list(b), "friction_coulomb": list(c)}))
    run = run_inputs(sim, RunSpec(0.2, 10.0, 10.0), sim.obstacles(0.2))
    assert run.scene.own_plant
    frictionless = run.scene._replace(friction_viscous=np.zeros(6), friction_coulomb=np.zeros(6))
    model, dt = sim.robot.model, sim.scenario.dt
    rng = np.random.default_rng(5)
    for trial in range(6):
        q = rng.uniform(-2.0, 2.0, 6)
        v = np.zeros(6) if trial == 0 else rng.uniform(-2.0, 2.0, 6)
        tau = rng.uniform(-50.0, 50.0, 6)
        free = _plant_qdd(run, frictionless, q, v, tau, 0.0)
        assert np.allclose(free, pin.aba(model, model.createData(), q, v, tau), rtol=1e-11)
        M = pin.crba(model, model.createData(), q)
        tau_f = M @ (_plant_qdd(run, run.scene, q, v, tau, 0.0) - free)
        assert np.allclose(tau_f, -_friction(b, c, v), rtol=1e-9, atol=1e-9)
        assert v @ tau_f <= 1e-12 and (trial > 0 or np.all(tau_f == 0.0))
        implicit = _plant_qdd(run, run.scene, q, v, tau, dt)
        residual = M @ (implicit - free) + _friction(b, c, v + dt * implicit)
        assert np.abs(residual).max() < 1e-9 * (1.0 + np.abs(tau).max())


def test_coulomb_friction_stops_a_light_joint_and_holds_it():
    """The UR10's last wrist (M_66 ≈ 5.3e-4 kg·m²) turning at 0.5 rad/s with 1 N·m of Coulomb
    friction and no torque beyond C v + G: it decelerates at about c / M_66 ≈ 1900 rad/s²,
    stops within 0.3 ms and stays stopped (|v| within a few ε), where friction taken at the
    step's start would flip its velocity between −1.4 and 0.5 rad/s at every step."""
    sim = Simulator(Scenario(plant={"friction_coulomb": [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]}))
    run = run_inputs(sim, RunSpec(0.2, 10.0, 10.0), sim.obstacles(0.2))
    model, dt = sim.robot.model, sim.scenario.dt
    q, v = np.array(sim.scenario.q0, dtype=float), np.array([0.0, 0, 0, 0, 0, 0.5])
    speeds = []
    for _ in range(20):
        tau = pin.nonLinearEffects(model, model.createData(), q, v)  # C v + G cancelled
        v = v + dt * _plant_qdd(run, run.scene, q, v, tau, dt)
        speeds.append(v[5])
    assert abs(speeds[0]) < 5 * COULOMB_EPSILON  # stopped within the first step
    assert max(abs(x) for x in speeds) < 5 * COULOMB_EPSILON


@pytest.mark.parametrize(
    "plant",
    [
        {"friction_viscous": 5.0},
        {"friction_coulomb": 5.0},
        {"friction_viscous": 1.2, "friction_coulomb": 4.2},
    ],
    ids=["viscous", "coulomb", "both"],
)
def test_friction_stiffer_than_a_light_joint_stays_stable(plant: dict):
    """The UR10's last wrist has M_66 ≈ 5.3e-4 kg·m²: b = 5 N·m·s/rad gives b dt / M_66 ≈ 9,
    past explicit Euler's limit of 2, and 5 N·m of Coulomb friction taken explicitly flips that
    joint's velocity by ±9 rad/s at every step. Taken at the step's end, friction keeps the
    run finite and that joint, which the motion does not move, within 0.1 rad/s; it slows the
    arm down: more tracking error than without it."""
    spec = RunSpec(0.2, 15.0, 5.0)
    run = Simulator(Scenario(plant=plant)).run(spec)
    stiff, nominal = run.metrics, Simulator(Scenario()).run(spec).metrics
    assert stiff.finite and not stiff.diverged and stiff.steps == nominal.steps
    assert np.abs(run.trajectory_columns()["v_5"]).max() < 0.1
    assert stiff.track_sep > nominal.track_sep


def test_a_plant_at_its_defaults_is_the_model_bit_for_bit():
    spec = RunSpec(0.2, 10.0, 10.0)
    nominal = Simulator(Scenario()).run(spec)
    explicit = Simulator(Scenario(plant={"friction_viscous": 0.0, "payload_mass": 0.0})).run(spec)
    assert explicit.run_id == nominal.run_id
    assert np.array_equal(explicit.trajectory, nominal.trajectory)


def _pinocchio_run(sim: Simulator, plant: pin.Model, spec: RunSpec) -> tuple[np.ndarray, float]:
    """An independent loop: the textbook terms of ``Simulator.control_terms`` (nominal model),
    the closed form on the unlocked joints, ``aba`` of ``plant``, semi-implicit Euler. Returns
    the end-effector positions and the minimum end-effector clearance [m]."""
    sc, data = sim.scenario, plant.createData()
    free = np.ones(sim.robot.nv, dtype=bool)
    free[list(sim.locked)] = False
    q, v = np.array(sc.q0, dtype=float), np.zeros(sim.robot.nv)
    obstacle = sim.obstacle(spec.r_o)
    positions = []
    for k in range(sc.steps):
        tau_nom, A, b, _ = sim.control_terms(k * sc.dt, q, v, spec)
        a = np.where(free, A, 0.0)
        tau_qp = a * (b / (a @ a)) if b < 0.0 else np.zeros_like(a)
        positions.append(sim.robot.position(q))
        qdd = pin.aba(plant, data, q, v, tau_nom - tau_qp)
        v = v + qdd * sc.dt
        q = q + v * sc.dt
    p = np.array(positions)
    clearance = np.linalg.norm(p - obstacle.centre, axis=1).min() - spec.r_o - sc.r_ee
    return p, float(clearance)


@pytest.mark.slow
def test_an_unknown_payload_run_matches_an_independent_pinocchio_loop():
    """0.5 kg the controller does not know make the paper's (15, 5) at r_o = 0.2 m enter the
    obstacle (they clear it on the model); the kernel's run equals a plain Pinocchio loop
    with ``aba`` of the plant's model, and the shortened runs keep the test fast."""
    spec = RunSpec(0.2, 15.0, 5.0)
    scenario = Scenario(plant={"payload_mass": 0.5})
    sim = Simulator(scenario)
    run = sim.run(spec)
    assert run.engine == "kernel"
    assert Simulator(Scenario()).run(spec).metrics.min_clearance > 0.0
    assert run.metrics.collided and run.metrics.min_clearance < -0.01
    p, clearance = _pinocchio_run(sim, sim.robot.plant_model(scenario.plant), spec)
    assert run.metrics.min_clearance == pytest.approx(clearance, rel=1e-7, abs=1e-9)
    logged = p[:: scenario.log_every]
    kernel_p = np.column_stack([run.trajectory_columns()[f"p_ee_{c}"] for c in "xyz"])
    assert np.abs(kernel_p - logged).max() < 1e-8


@pytest.mark.slow
@pytest.mark.parametrize(
    "scenario",
    [
        Scenario(t_move=5.0, t_end=6.0, plant={"payload_mass": 1.5, "friction_viscous": 0.8,
                                               "friction_coulomb": [0.5, 0.5, 0.3, 0.2, 0.2, 0.2]}),
        Scenario(t_move=3.0, t_end=3.0, integrator="rk4",
                 plant={"payload_mass": 1.0, "link_mass_scale": 1.05, "friction_viscous": 0.05}),
    ],
    ids=["euler-payload-friction", "rk4-payload"],
)  # fmt: skip
def test_the_kernel_plant_agrees_with_the_reference_loop(scenario: Scenario):
    """The same plant on both engines: the kernel (CRBA, Cholesky, its Newton solve) against
    the reference loop (Pinocchio's crba, nonLinearEffects and aba, numpy's solve): the same
    outcome, every metric within 1e-9 relative."""
    spec = RunSpec(0.2, 15.0, 5.0)
    kernel = Simulator(scenario).run(spec)
    reference = Simulator(scenario, engine="reference").run(spec)
    assert kernel.engine == "kernel" and reference.engine == "reference"
    assert kernel.metrics.qp_active_fraction > 0.02  # the filter acted
    assert_same_run(kernel, reference)


def test_a_plant_runs_with_a_named_solver_on_the_reference_loop():
    scenario = Scenario(t_move=2.0, t_end=2.0, plant={"payload_mass": 1.0})
    sim = Simulator(scenario, solver="daqp")
    assert sim.engine == "reference" and sim.plant.true_plant is not None


def test_a_bad_plant_is_refused_before_the_database_is_written(tmp_path: Path):
    from cbfsweep.pipeline.sweep import evaluate
    from cbfsweep.results.store import Store

    with Store.create_or_open(tmp_path / "p.sqlite") as store:
        for solver in ("auto", "daqp"):
            with pytest.raises(ConfigError, match="has 2 values; give one, or one per joint"):
                evaluate(store, Scenario(plant={"friction_viscous": [0.1, 0.2]}),
                         [RunSpec(0.2, 10.0, 10.0)], solver)  # fmt: skip
        assert store.sweeps_frame().empty
