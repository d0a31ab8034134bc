"""The signals between the plant and the controller (``[scenario.plant]``, cbfsweep.core.plant):
control period, delay, measurement and torque noise, perceived obstacles, and ``ki``.

Each on both engines (the kernel held to the reference loop to 1e-9), the defaults that are the
nominal run bit for bit (also with the machinery of the signals switched on at zero), and an
invariant of each: the held torque, the controller's state d steps late recomputed with
Pinocchio, noise reproducible from its seed, a filter that keeps off the obstacle it sees, an
integral term that removes a payload's steady-state error; the uncertainty of integer and
vector keys, and the falsifier over them.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from same_run import assert_same_run
from typer.testing import CliRunner

from cbfsweep.cli import app
from cbfsweep.core.compiled import run_inputs, run_result
from cbfsweep.core.config import ObstacleSpec, RunSpec, Scenario, scenario_hash
from cbfsweep.core.kernel.run import filtered_run
from cbfsweep.core.plant import PlantSpec
from cbfsweep.core.reference import Signals, reference_run
from cbfsweep.core.simulate import Simulator
from cbfsweep.core.uncertainty import STREAMS, uncertainty_from_table
from cbfsweep.exceptions import ConfigError
from cbfsweep.pipeline.grids import feature_names, grid_from_dict, scenario_points
from cbfsweep.pipeline.scenario_features import scenario_feature_values
from cbfsweep.results.store import Store
from cbfsweep.search.falsify import FalsifySettings, falsify

SPEC = RunSpec(0.2, 15.0, 5.0)
#: The paper's motion in 6 s: the obstacle at mid-path, the filter acting.
SHORT = {"t_move": 5.0, "t_end": 6.0}
#: Every signal field at its default, given explicitly (noise_seed means nothing without noise).
ZERO = {
    "torque_noise": 0.0, "q_noise": 0.0, "v_noise": 0.0, "delay_steps": 0,
    "control_period_steps": 1, "obstacle_centre_error": [0.0, 0.0, 0.0],
    "obstacle_radius_error": 0.0, "noise_seed": 9,
}  # fmt: skip


def _columns(run, prefix: str, nv: int = 6) -> np.ndarray:
    cols = run.trajectory_columns()
    return np.column_stack([cols[f"{prefix}_{i}"] for i in range(nv)])


def test_signal_fields_at_their_defaults_leave_the_scenario_and_its_hash_alone():
    assert Scenario(plant=ZERO, ki=0.0) == Scenario()
    assert scenario_hash(Scenario(plant=ZERO, ki=0)) == scenario_hash(Scenario())
    assert PlantSpec(**ZERO).is_model and PlantSpec(**ZERO).noise_seed == 0
    assert "ki" not in Scenario().as_dict() and Scenario(ki=5).as_dict()["ki"] == 5.0
    noisy = PlantSpec(q_noise=1e-3, noise_seed=9)
    assert noisy.noise_seed == 9 and noisy.as_dict() == {"q_noise": 1e-3, "noise_seed": 9}
    assert scenario_hash(Scenario(plant={"delay_steps": 1})) != scenario_hash(Scenario())


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"delay_steps": -1}, "delay_steps must be in 0..10000"),
        ({"delay_steps": 1.5}, "delay_steps must be an integer"),
        ({"control_period_steps": 0}, "control_period_steps must be in 1..10000"),
        ({"q_noise": -0.1}, "q_noise must be finite and >= 0"),
        ({"torque_noise": "loud"}, "torque_noise must be a number"),
        ({"obstacle_centre_error": [0.0, 0.1]}, "obstacle_centre_error must be [x, y, z]"),
        ({"noise_seed": -3}, "noise_seed must be in 0.."),
    ],
)
def test_bad_signal_fields_are_refused(table: dict, message: str):
    with pytest.raises(ConfigError, match=re.escape(message)):
        Scenario(plant=table)


def test_a_perceived_radius_must_stay_positive():
    sim = Simulator(Scenario(plant={"obstacle_radius_error": -0.25}))
    with pytest.raises(ConfigError, match=r"obstacle 0 \(r_o\) \(radius 0.2 m\) seen with radius"):
        sim.check(RunSpec(0.2, 10.0, 10.0))
    sim.check(RunSpec(0.3, 10.0, 10.0))  # 0.05 m seen: allowed
    obstacles = [ObstacleSpec(phase=0.5), ObstacleSpec(radius=0.1, centre=(0.6, 0.6, 0.4))]
    with pytest.raises(ConfigError, match=r"makes obstacle 1 .* it must stay > 0"):
        Simulator(Scenario(obstacles=obstacles, plant={"obstacle_radius_error": -0.1}))


@pytest.mark.parametrize("engine", ["kernel", "reference"])
def test_the_signals_machinery_at_zero_is_the_nominal_run_bit_for_bit(engine: str):
    """The defaults are normalised away (the same scenario), so the paths of the signals are
    forced on here with zero values: the measured state, the true distances computed apart, a
    seen centre and a torque of the plant that equal the nominal ones give the nominal bits."""
    scenario = Scenario(**SHORT)
    nominal = Simulator(scenario, engine=engine).run(SPEC)
    sim = Simulator(scenario, engine=engine)
    nv, steps = sim.robot.nv, scenario.steps
    none = np.zeros((0, nv))
    obstacles = sim.obstacles(SPEC.r_o)
    if engine == "kernel":
        run = run_inputs(sim, SPEC, obstacles)
        scene = run.scene._replace(apart=True, seen_centre=run.scene.centre.copy())
        done = filtered_run(run.controller, run.plant, scene, run.work, run.out)
        forced = run_result(sim, nominal.run_id, SPEC, obstacles, run.out, done, 0.0)
    else:
        zero = Signals(
            ki=0.0, q_d=none, delay=0, period=1, noise=PlantSpec().noise(steps, nv),
            centre_error=np.zeros(3), radius_error=0.0, apart=True,
        )  # fmt: skip
        plant = dataclasses.replace(sim.plant, signals=zero)
        trace = reference_run(plant, obstacles, SPEC.k1, SPEC.k2)
        forced = sim._result(nominal.run_id, SPEC, obstacles, trace, 0.0)
    assert np.array_equal(forced.trajectory, nominal.trajectory)
    got, want = forced.metrics.as_dict(), nominal.metrics.as_dict()
    assert {k: v for k, v in got.items() if k != "wall_time_s"} == {
        k: v for k, v in want.items() if k != "wall_time_s"
    }


CASES = {
    "period": {"plant": {"control_period_steps": 4}},
    "delay": {"plant": {"delay_steps": 3}},
    "measurement-noise": {"plant": {"q_noise": 2e-4, "v_noise": 2e-3, "noise_seed": 4}},
    "torque-noise": {"plant": {"torque_noise": 1.0, "noise_seed": 4}},
    "perception": {"plant": {"obstacle_centre_error": [0.01, -0.02, 0.0],
                             "obstacle_radius_error": 0.01}},
    "ki": {"ki": 50.0, "plant": {"payload_mass": 1.0}},
    "all": {"ki": 20.0, "plant": {
        "payload_mass": 1.0, "friction_viscous": 0.2, "friction_coulomb": 0.3,
        "control_period_steps": 2, "delay_steps": 1, "q_noise": 1e-4, "v_noise": 1e-3,
        "torque_noise": 0.5, "obstacle_centre_error": [0.0, 0.01, 0.0],
        "obstacle_radius_error": -0.01, "noise_seed": 11}},
}  # fmt: skip


@pytest.mark.parametrize("case", CASES.values(), ids=CASES.keys())
def test_the_kernel_agrees_with_the_reference_loop_on_each_signal(case: dict):
    scenario = Scenario(**SHORT, **case)
    kernel = Simulator(scenario).run(SPEC)
    reference = Simulator(scenario, engine="reference").run(SPEC)
    assert kernel.engine == "kernel" and reference.engine == "reference"
    assert kernel.metrics.qp_active_fraction > 0.02  # the filter acted
    nominal = Simulator(Scenario(**SHORT)).run(SPEC)
    assert not np.array_equal(kernel.trajectory, nominal.trajectory)  # the signal did something
    assert_same_run(kernel, reference)


def test_the_engines_agree_on_the_whole_arm_with_a_moving_obstacle_seen_elsewhere():
    """Many pairs (26 spheres, 2 obstacles, one moving): the true distances of every pair in
    the kernel's order against the reference loop's, with a delay and a perception error."""
    obstacles = [
        ObstacleSpec(phase=0.5),
        ObstacleSpec(radius=0.08, phase=0.3, offset=(0.0, 0.3, 0.0), velocity=(0.0, -0.1, 0.0)),
    ]
    plant = {"delay_steps": 1, "obstacle_centre_error": [0.01, 0.0, -0.01],
             "obstacle_radius_error": 0.01}  # fmt: skip
    scenario = Scenario(t_move=3.0, t_end=3.5, bodies="arm", obstacles=obstacles, plant=plant)
    kernel = Simulator(scenario).run(SPEC)
    sim = Simulator(scenario, engine="reference")
    reference = sim.run(SPEC)
    assert kernel.metrics.qp_active_fraction > 0.02
    assert_same_run(kernel, reference)
    obstacles = sim.obstacles(SPEC.r_o)
    run = run_inputs(Simulator(scenario), SPEC, obstacles)  # every pair's clearance, in order
    filtered_run(*run)
    trace = reference_run(sim.plant, obstacles, SPEC.k1, SPEC.k2)
    assert np.allclose(run.out.clearance, trace.clearance, rtol=0, atol=1e-9)
    assert np.ptp(trace.clearance) > 0.1  # pairs that differ


def _controller_torque(sim: Simulator, q: np.ndarray, v: np.ndarray, k: int) -> np.ndarray:
    """τ_nom of step k at the state (q, v) the controller saw: RNEA(q, v, f_k − K_d v − K_p q)."""
    plant = sim.plant
    a_ref = plant.feedforward[k] - (plant.kd * v + plant.kp * q)
    model = sim.robot.model
    return np.asarray(pin.rnea(model, model.createData(), q, v, a_ref))


@pytest.mark.parametrize("engine", ["kernel", "reference"])
@pytest.mark.parametrize(("period", "delay"), [(4, 0), (1, 3), (3, 2)])
def test_the_controller_acts_every_period_on_the_state_d_steps_before(
    engine: str, period: int, delay: int
):
    """Every step logged, the obstacle out of the way (τ = τ_nom): the command is constant over
    each period, and at each evaluation e = k − k mod P it is the controller of step e at the
    plant's logged state of step max(e − d, 0) (for e < d, the initial state), to 1e-9."""
    scenario = Scenario(
        t_move=0.5, t_end=0.6, log_dt=1e-3, obstacle_offset=(0.0, 0.0, 5.0),
        plant={"control_period_steps": period, "delay_steps": delay},
    )  # fmt: skip
    sim = Simulator(scenario, engine=engine)
    run = sim.run(SPEC)
    tau, q, v = _columns(run, "tau"), _columns(run, "q"), _columns(run, "v")
    assert len(tau) == scenario.steps
    for k in range(scenario.steps):
        e = k - k % period
        assert np.array_equal(tau[k], tau[e])  # held
        if k == e:
            j = max(e - delay, 0)
            want = _controller_torque(sim, q[j], v[j], e)
            assert np.allclose(tau[k], want, rtol=1e-9, atol=1e-9), k
    assert not np.array_equal(tau[0], tau[period])  # the command does change between periods
    if delay:  # it is late: the controller of the plant's own state gives another torque
        late = [_controller_torque(sim, q[k], v[k], k) for k in range(1, 3 * delay)]
        assert not np.allclose(tau[1 : 3 * delay], late, rtol=1e-6)


@pytest.mark.parametrize("engine", ["kernel", "reference"])
def test_the_controller_sees_measurement_noise_and_the_plant_feels_torque_noise(engine: str):
    """Every step logged, the obstacle out of the way, delay 1: the command of step k is the
    controller at the measurement of step k − 1, (q + n_q, v + n_v) with the noise drawn from
    ``noise_seed``; the plant's acceleration (v_{k+1} − v_k) / dt is ABA at τ_k + n_τ[k]."""
    plant = {"q_noise": 1e-3, "v_noise": 1e-2, "torque_noise": 2.0, "delay_steps": 1,
             "noise_seed": 8}  # fmt: skip
    scenario = Scenario(
        t_move=0.5, t_end=0.6, log_dt=1e-3, obstacle_offset=(0.0, 0.0, 5.0), plant=plant
    )
    sim = Simulator(scenario, engine=engine)
    run = sim.run(SPEC)
    tau, q, v = _columns(run, "tau"), _columns(run, "q"), _columns(run, "v")
    noise = scenario.plant.noise(scenario.steps, 6)
    model, dt = sim.robot.model, scenario.dt
    data = model.createData()
    for k in range(1, scenario.steps - 1):
        j = k - 1
        want = _controller_torque(sim, q[j] + noise.q[j], v[j] + noise.v[j], k)
        assert np.allclose(tau[k], want, rtol=1e-9, atol=1e-9), k
        felt = pin.aba(model, data, q[k], v[k], tau[k] + noise.torque[k])
        assert np.allclose((v[k + 1] - v[k]) / dt, felt, rtol=1e-6, atol=1e-6), k
        assert not np.allclose((v[k + 1] - v[k]) / dt, pin.aba(model, data, q[k], v[k], tau[k]))


def test_noise_is_drawn_from_its_seed_one_stream_per_signal_and_only_when_asked():
    nv, steps = 6, 50
    q_only = PlantSpec(q_noise=1e-3, noise_seed=3).noise(steps, nv)
    assert q_only.torque.shape == q_only.v.shape == (0, nv) and q_only.q.shape == (steps, nv)
    every = PlantSpec(q_noise=1e-3, v_noise=0.1, torque_noise=2.0, noise_seed=3).noise(steps, nv)
    assert np.array_equal(every.q, q_only.q)  # a stream does not depend on the others
    assert np.array_equal(
        PlantSpec(q_noise=1e-3, noise_seed=3).noise(steps, nv).q, q_only.q
    )  # reproducible
    assert not np.array_equal(PlantSpec(q_noise=1e-3, noise_seed=4).noise(steps, nv).q, q_only.q)
    child = np.random.SeedSequence(3).spawn(3)[1]  # stream 1: n_q
    assert np.array_equal(q_only.q, np.random.default_rng(child).normal(0.0, 1e-3, (steps, nv)))
    assert abs(every.torque.std() - 2.0) < 0.3 and abs(every.v.mean()) < 0.03


def test_a_noisy_run_is_reproducible_from_its_seed_and_another_seed_differs():
    plant = {"q_noise": 2e-4, "v_noise": 2e-3, "torque_noise": 1.0}
    one = Simulator(Scenario(**SHORT, plant={**plant, "noise_seed": 1})).run(SPEC)
    again = Simulator(Scenario(**SHORT, plant={**plant, "noise_seed": 1})).run(SPEC)
    other = Simulator(Scenario(**SHORT, plant={**plant, "noise_seed": 2})).run(SPEC)
    assert one.run_id == again.run_id != other.run_id
    assert np.array_equal(one.trajectory, again.trajectory)
    assert not np.array_equal(one.trajectory, other.trajectory)
    assert one.metrics.min_clearance != other.metrics.min_clearance


def _ee_path(run) -> np.ndarray:
    cols = run.trajectory_columns()
    return np.column_stack([cols[f"p_ee_{c}"] for c in "xyz"])


def test_the_filter_keeps_off_the_obstacle_it_sees_and_clearance_is_measured_on_the_true_one():
    """(15, 5) at r_o = 0.2 m grazes the obstacle (0.2 cm): with the perceived centre moved
    by δ = 2 cm away from the arm along the direction of closest approach and its radius seen
    ε = 5 mm larger, the arm keeps its clearance from the obstacle it sees (within 3 mm) and
    comes δ − ε closer to the true one (within 20 %); moved towards the arm, the true
    clearance grows. The filter's own barrier
    min_h is on the perceived obstacle: every logged h is |p − ĉ|² − r̂_m² to 1e-12."""
    scenario = Scenario(log_dt=1e-3)
    sim = Simulator(scenario)
    nominal = sim.run(SPEC)
    c = sim.obstacle_centre
    p = _ee_path(nominal)
    k = np.argmin(np.linalg.norm(p - c, axis=1))
    n = (c - p[k]) / np.linalg.norm(c - p[k])  # from the arm towards the obstacle
    delta, radius_error = 0.02, 0.005
    for sign in (1.0, -1.0):
        plant = {"obstacle_centre_error": list(sign * delta * n)}
        if sign > 0:
            plant["obstacle_radius_error"] = radius_error
        run = Simulator(Scenario(log_dt=1e-3, plant=plant)).run(SPEC)
        seen_c = c + sign * delta * n
        seen_r = SPEC.r_o + (radius_error if sign > 0 else 0.0)
        p = _ee_path(run)
        seen = np.linalg.norm(p - seen_c, axis=1).min() - seen_r - scenario.r_ee
        true = np.linalg.norm(p - c, axis=1).min() - SPEC.r_o - scenario.r_ee
        assert run.metrics.min_clearance == pytest.approx(true, abs=1e-12)
        if sign > 0:
            assert abs(seen - nominal.metrics.min_clearance) < 3e-3
            assert true - seen == pytest.approx(-delta + radius_error, rel=0.2)
            assert run.metrics.collided  # the true obstacle is entered
            r_m = seen_r + scenario.r_ee + scenario.r_pad
            h = ((p - seen_c) ** 2).sum(axis=1) - r_m**2
            assert np.allclose(run.trajectory_columns()["h"], h, rtol=0, atol=1e-12)
            assert run.metrics.min_h == pytest.approx(h.min(), abs=1e-12)
        else:
            assert true > nominal.metrics.min_clearance + 0.3 * delta


def test_an_integral_term_removes_the_steady_state_error_of_an_unknown_payload():
    """2 kg at the tool the controller does not know leave 9 cm of end error under computed
    torque (the obstacle out of the way); ki = 100 1/s³ brings it under 2 cm, and on the
    model, where only the discretisation's error (< 2e-5 rad) is integrated, the end moves by
    under 0.1 mm."""
    away = {"t_move": 3.0, "t_end": 6.0, "obstacle_offset": (0.0, 0.0, 5.0)}
    payload = {"payload_mass": 2.0}
    without = Simulator(Scenario(**away, plant=payload)).run(SPEC).metrics
    with_ki = Simulator(Scenario(**away, ki=100.0, plant=payload)).run(SPEC).metrics
    assert without.end_error > 0.08 and not without.reached
    assert with_ki.end_error < 0.2 * without.end_error and with_ki.reached
    model = Simulator(Scenario(**away)).run(SPEC).metrics
    model_ki = Simulator(Scenario(**away, ki=100.0)).run(SPEC).metrics
    assert model_ki.end_error == pytest.approx(model.end_error, abs=1e-4)


def test_integer_keys_are_uniform_over_their_integers():
    box = uncertainty_from_table({"delay_steps": [0, 2], "control_period_steps": [1, 4]})
    draws = [box.sample(5, i) for i in range(300)]
    delays = [d["delay_steps"] for d in draws]
    periods = [d["control_period_steps"] for d in draws]
    assert all(isinstance(x, int) for x in delays + periods)
    assert set(delays) == {0, 1, 2} and set(periods) == {1, 2, 3, 4}
    assert all(60 < delays.count(x) < 140 for x in (0, 1, 2))
    assert box.as_dict() == {"delay_steps": [0, 2], "control_period_steps": [1, 4]}
    plant = box.plant(PlantSpec(), draws[0])
    assert plant.delay_steps == draws[0]["delay_steps"]
    for table, message in [
        ({"delay_steps": [0.5, 2]}, "delay_steps must be an integer"),
        ({"delay_steps": {"mean": 1, "std": 1, "low": 0, "high": 2}}, "is an integer"),
        ({"control_period_steps": [0, 2]}, "control_period_steps must be in 1.."),
    ]:
        with pytest.raises(ConfigError, match=re.escape(message)):
            uncertainty_from_table(table)


def test_a_vector_key_draws_its_three_axes_independently():
    box = uncertainty_from_table({"obstacle_centre_error": [-0.01, 0.01]})
    draws = np.array([box.sample(2, i)["obstacle_centre_error"] for i in range(400)])
    assert draws.shape == (400, 3) and draws.min() >= -0.01 and draws.max() <= 0.01
    corr = np.corrcoef(draws.T)
    assert np.abs(corr[np.triu_indices(3, 1)]).max() < 0.15  # independent axes
    assert [p.name for p in box.parameters] == [
        "obstacle_centre_error_x", "obstacle_centre_error_y", "obstacle_centre_error_z",
    ]  # fmt: skip
    point = box.values({"obstacle_centre_error_x": 0.1, "obstacle_centre_error_y": 0.2,
                        "obstacle_centre_error_z": 0.3})  # fmt: skip
    assert point == {"obstacle_centre_error": (0.1, 0.2, 0.3)}
    assert box.plant(PlantSpec(), point).obstacle_centre_error == (0.1, 0.2, 0.3)


def test_adding_keys_does_not_move_the_samples_of_the_others():
    """The first four keys keep their streams 0–3 (the samples drawn before the signal keys
    existed); new keys and the axes take streams of their own."""
    old = uncertainty_from_table({"payload_mass": [0.0, 3.0], "friction_coulomb": [0.0, 5.0]})
    new = uncertainty_from_table(
        {"payload_mass": [0.0, 3.0], "friction_coulomb": [0.0, 5.0], "delay_steps": [0, 2],
         "obstacle_centre_error": [-0.01, 0.01], "q_noise": [0.0, 1e-3]}
    )  # fmt: skip
    for i in range(40):
        a, b = old.sample(7, i), new.sample(7, i)
        assert a["payload_mass"] == b["payload_mass"] and a["noise_seed"] == b["noise_seed"]
        assert a["friction_coulomb"] == b["friction_coulomb"]
        u = np.random.default_rng([7, i, 0]).random()  # the stream of payload_mass since
        assert a["payload_mass"] == 3.0 * u
    streams = [s for key in STREAMS for s in STREAMS[key]]
    assert len(set(streams)) == len(streams) and STREAMS["friction_coulomb"] == (3,)
    seeds = {new.sample(7, i)["noise_seed"] for i in range(40)}
    assert len(seeds) == 40  # a noise of its own per sample
    case = new.scenario(Scenario(), new.sample(7, 0))
    assert case.plant.noise_seed == new.sample(7, 0)["noise_seed"]  # noise: the seed is kept
    assert old.scenario(Scenario(), old.sample(7, 0)).plant.noise_seed == 0  # none: dropped


def test_the_falsifier_searches_integer_and_vector_keys(tmp_path: Path):
    pytest.importorskip("optuna")
    box = uncertainty_from_table(
        {"delay_steps": [0, 2], "obstacle_centre_error": [-0.01, 0.01], "payload_mass": [0, 1]}
    )
    with Store.create_or_open(tmp_path / "f.sqlite") as store:
        found = falsify(
            store, Scenario(**SHORT), SPEC, box, FalsifySettings(4, seed=1, strategy="random")
        )
    assert found.simulations == 4
    for trial in found.trials:
        assert (
            isinstance(trial.values["delay_steps"], int) and 0 <= trial.values["delay_steps"] <= 2
        )
        error = trial.values["obstacle_centre_error"]
        assert len(error) == 3 and all(-0.01 <= x <= 0.01 for x in error)
    worst = found.scenario.plant
    assert worst.delay_steps == found.worst.values["delay_steps"]
    assert worst.obstacle_centre_error == found.worst.values["obstacle_centre_error"]
    replay = Simulator(found.scenario).run(SPEC)
    assert replay.run_id == found.worst.run_id


PLANT_FAMILY = """
[grid]
name = "payload-family"
r_o = [0.2]
k1 = [15]
k2 = [5]

[grid.scenario.plant]
payload_mass = [0.0, 1.0, 2.0]
delay_steps = [0, 2]

[scenario]
t_move = 5.0
t_end = 6.0
"""


def test_plant_fields_are_scenario_axes_with_features_read_back():
    table = {
        "r_o": [0.2], "k1": [15], "k2": [5],
        "scenario": {"plant": {"payload_mass": [0.0, 2.0],
                               "obstacle_centre_error": [[0, 0, 0], [0, 0.01, 0]]},
                     "zip": [["plant.payload_mass", "plant.obstacle_centre_error"]]},
    }  # fmt: skip
    grid = grid_from_dict(table, name="g")
    assert feature_names(grid) == (
        "payload_mass", "obstacle_centre_error_x", "obstacle_centre_error_y",
        "obstacle_centre_error_z",
    )  # fmt: skip
    base = Scenario(**SHORT)
    points = scenario_points(grid, base)
    assert points[0].scenario == base  # the plant at its defaults: the base, its hash
    assert points[1].scenario.plant == PlantSpec(
        payload_mass=2.0, obstacle_centre_error=(0.0, 0.01, 0.0)
    )
    assert scenario_feature_values(points[1].scenario, feature_names(grid)) == points[1].features
    assert grid.as_dict()["scenario_axes"][0] == {
        "field": "payload_mass", "values": [0.0, 2.0], "plant": True,
    }  # fmt: skip
    with pytest.raises(ConfigError, match="cannot sweep payload; available: payload_mass"):
        grid_from_dict({**table, "scenario": {"plant": {"payload": [1.0]}}}, name="g")
    with pytest.raises(ConfigError, match="delay_steps must be an integer"):
        scenario_points(
            grid_from_dict({**table, "scenario": {"plant": {"delay_steps": [0.5]}}}, name="g"),
            base,
        )


def test_a_family_over_the_payload_sweeps_distinct_plants(tmp_path: Path):
    grid = tmp_path / "family.toml"
    grid.write_text(PLANT_FAMILY, encoding="utf-8")
    db = tmp_path / "f.sqlite"
    result = CliRunner().invoke(app, ["run", "--grid", str(grid), "--db", str(db), "--json"])
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout.strip().splitlines()[-1])
    assert payload["points"] == 6 and payload["simulated"] == 6
    hashes = payload["scenario_hashes"]
    assert len(set(hashes)) == 6
    with Store.open(db) as store:
        plants = [store.scenario(h).plant for h in hashes]
        rows = store.runs_frame()
    assert {(p.payload_mass, p.delay_steps) for p in plants} == {
        (m, d) for m in (0.0, 1.0, 2.0) for d in (0, 2)
    }
    assert rows["min_clearance"].nunique() == 6  # six plants, six different runs
    nominal = Simulator(Scenario(**SHORT)).run(SPEC)
    assert nominal.metrics.min_clearance in set(rows["min_clearance"])  # the (0, 0) point
