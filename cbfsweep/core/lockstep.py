"""The control loop: runs of one scenario stepped in lockstep, with numpy across the batch.

Each control step k (t_k = k·dt) does, for every run of the batch still running, with the
torque held over the step (zero-order hold):

    a_ref = q̈_d − K_d(q̇ − q̇_d) − K_p(q − q_d) = f_k − (K_d q̇ + K_p q)   (controller)
    each body sphere's p_i, ṗ_i and p̈_i,nom = J_i a_ref + J̇_i q̇   (one forwardKinematics)
    rows (h, ḣ, b) of every body–obstacle pair            (barriers.pair_terms, ecbf_bounds)
    τ_qp = 0 if every b ≥ 0, else the QP (J_i, M⁻¹ only then)   (cbf.SafetyFilter.solve_batch)
    q̈ = a_ref − M⁻¹ τ_qp,   q̇ ← q̇ + q̈ dt,  q ← q + q̇ dt            (semi-implicit Euler)

Computed torque cancels the dynamics: with τ = τ_nom − τ_qp and τ_nom = M a_ref + C q̇ + G,
the plant's M⁻¹(τ − C q̇ − G) is exactly a_ref − M⁻¹ τ_qp. So a step whose filter is inactive
needs Pinocchio only for the kinematics that decide whether the filter wakes. The applied
torque τ = RNEA(q, q̇, a_ref) − τ_qp and the gravity torque G(q) = RNEA(q, 0, 0), which only
the metrics and the stored trajectory use, are computed after the loop for every step at once
(``rneaInParallel``). With RK4 or effort limits τ_nom is needed inside the step, and is.

Every run of a scenario is the nominal run (τ_qp = 0 throughout) until its filter first acts.
:class:`NominalRun` simulates that run once per scenario and keeps its kinematics; the first
step at which a run's bounds b = ḧ_nom + κ2 ḣ + κ1 h go negative is then a vectorised look-up,
and the run joins the batch at that step from the nominal state, with its arrays up to there
copied from the nominal run. Later, while no running run's filter acts, the batch steps ahead
in windows (:class:`_Window`): the controller's linear recurrence for up to
:data:`WINDOW_MAX` steps, the kinematics of each, and the pair terms of all of them at once,
kept up to the first step at which some filter wakes. All arithmetic is elementwise in a
fixed order, so a run gives the same bits alone, in any batch, with or without the nominal run
and with or without windows (tests/test_lockstep.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from .barriers import MovingSphere, constraint_rows, ecbf_bounds, matvec, pair_terms
from .cbf import CLOSED_FORM, QpStatus, SafetyFilter

Array = npt.NDArray[np.float64]

#: Most bytes of per-step arrays one batch may hold (sets the batch size of long scenarios).
BATCH_BYTES = 256 * 1024 * 1024


@dataclass(frozen=True)
class Plant:
    """Everything a batch needs that does not depend on (r_o, κ1, κ2).

    Attributes:
        model: The robot (with the body frames added).
        frame_ids: Each body sphere's frame; body 0 is the end-effector sphere.
        body_radii: r_i [m]. r_pad: Padding [m].
        obstacles: The obstacles (obstacle 0's radius is replaced by each run's r_o).
        q0: Start configuration. feedforward: f_k = q̈_d + K_d q̇_d + K_p q_d, (steps, nv).
        kp, kd: PD gains. dt: Step [s]. log_every: Steps between logged samples.
        rk4: RK4 plant (ABA at each stage) instead of semi-implicit Euler.
        qp: The safety filter (its solver path and effort limits).
    """

    model: pin.Model
    frame_ids: tuple[int, ...]
    body_radii: tuple[float, ...]
    obstacles: tuple[MovingSphere, ...]
    r_pad: float
    q0: Array
    feedforward: Array
    kp: float
    kd: float
    dt: float
    log_every: int
    rk4: bool
    qp: SafetyFilter

    @property
    def steps(self) -> int:
        return len(self.feedforward)

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    @property
    def n_pairs(self) -> int:
        return len(self.frame_ids) * len(self.obstacles)

    @property
    def skips_when_safe(self) -> bool:
        """τ_qp = 0 is the exact optimum when every b ≥ 0 (the closed-form path): no QP then."""
        return self.qp.solver == CLOSED_FORM

    @property
    def torque_in_loop(self) -> bool:
        """τ_nom is needed inside the step: RK4's plant, or the QP's effort limits."""
        return self.rk4 or self.qp.effort_limit is not None

    def centres(self, t: Array) -> Array:
        """Each obstacle's centre at each time of ``t`` [m], shape (len(t), obstacles, 3)."""
        return np.stack([o.centres(np.asarray(t, dtype=float)) for o in self.obstacles], axis=1)

    @property
    def velocities(self) -> Array:
        return np.array([o.velocity for o in self.obstacles], dtype=float)

    def pair_radii(self, r_o: float) -> tuple[Array, Array]:
        """(r_i + r_j + r_pad)² and r_i + r_j of every pair with obstacle 0 of radius r_o."""
        radii = [r_o, *(o.radius for o in self.obstacles[1:])]
        pairs = [(i, j) for j in range(len(radii)) for i in range(len(self.body_radii))]
        r_m = np.array([(self.body_radii[i] + radii[j]) + self.r_pad for i, j in pairs])
        return r_m * r_m, np.array([self.body_radii[i] + radii[j] for i, j in pairs])


@dataclass
class Trace:
    """What one run logged at every step (the metrics and the trajectory read it).

    Attributes:
        q, v, a_ref: State and reference acceleration at each step, (steps, nv).
        tau_qp: The filter's torque, (steps, nv). tau: Applied torque, (steps, nv).
        gravity: G(q), (steps, nv). p: End-effector sphere centre at each step and after the
            last, (steps + 1, 3). h_min: min over pairs of h, (steps,). status: QpStatus.
        clearance: min over steps of each pair's sphere clearance |d| − r_i − r_j, (pairs,).
        done: Steps simulated (less than ``steps`` when the state diverged). finite: The
            state stayed finite. start: First step simulated (before it: the nominal run).
    """

    q: Array
    v: Array
    a_ref: Array
    tau_qp: Array
    tau: Array
    gravity: Array
    p: Array
    h_min: Array
    status: npt.NDArray[np.int8]
    clearance: Array
    done: int
    finite: bool
    start: int


@dataclass
class NominalRun:
    """The run with the filter off, kept with every body sphere's kinematics at every step.

    Attributes:
        trace: Its :class:`Trace` (clearances against obstacle 0 of radius 0).
        q_end, v_end: The state after the last step.
        dd, h_dot, h_ddot: :func:`~cbfsweep.core.barriers.pair_terms` at every step,
            (steps, pairs): the bounds of any run are b = h_ddot + κ2 h_dot + κ1 (dd − r_m²).
        dist: |d| of every pair at every step and after the last, (steps + 1, pairs).
    """

    trace: Trace
    q_end: Array
    v_end: Array
    dd: Array
    h_dot: Array
    h_ddot: Array
    dist: Array

    def wake_step(self, r_m2: Array, k1: float, k2: float) -> int:
        """The first step at which some b < 0 (or NaN) for these radii and gains; ``steps``
        if the filter never wakes. Elementwise as in the loop, hence the same decisions."""
        h = self.dd - r_m2
        b = self.h_ddot + k2 * self.h_dot + k1 * h
        unsafe = ~np.all(b >= 0.0, axis=1)
        first = np.flatnonzero(unsafe)
        return int(first[0]) if len(first) else len(unsafe)


def _kinematics(
    model: pin.Model,
    data: pin.Data,
    frame_ids: tuple[int, ...],
    q: Array,
    v: Array,
    a: Array,
    out_p: Array,
    out_v: Array,
    out_a: Array,
) -> None:
    """p_i, ṗ_i, p̈_i (classical, world-aligned) of each body frame for states (m, nv), into
    out_* (m, bodies, 3): one forwardKinematics and three frame calls per body and state,
    collected in lists and copied once."""
    fk = pin.forwardKinematics
    world = pin.LOCAL_WORLD_ALIGNED
    place, velocity, accel = (
        pin.updateFramePlacement,
        pin.getFrameVelocity,
        pin.getFrameClassicalAcceleration,
    )
    ps, vs, accs = [], [], []
    for i in range(len(q)):
        fk(model, data, q[i], v[i], a[i])
        for frame_id in frame_ids:
            ps.append(place(model, data, frame_id).translation)
            vs.append(velocity(model, data, frame_id, world).linear)
            accs.append(accel(model, data, frame_id, world).linear)
    shape = out_p.shape
    out_p[...] = np.reshape(ps, shape)
    out_v[...] = np.reshape(vs, shape)
    out_a[...] = np.reshape(accs, shape)


class JointKinematics:
    """Many body spheres' p, ṗ, p̈ from the joints that carry them (the whole-arm models).

    For a sphere at offset r in the frame of joint j (pose R, t; spatial velocity (v, ω) and
    acceleration (a, α) in the joint frame, from ``forwardKinematics`` with a = a_ref):

        p = R r + t,   ṗ = R (v + ω × r),   p̈ = R (a + α × r + ω × (v + ω × r))

    which is ``getFrameClassicalAcceleration`` (world-aligned) of a frame at r. The per-run part
    reads three arrays per joint; the sphere arithmetic runs once per step for the whole batch.
    """

    def __init__(self, model: pin.Model, frame_ids: tuple[int, ...], n_runs: int) -> None:
        parents = [int(model.frames[f].parentJoint) for f in frame_ids]
        self.joints = sorted(set(parents))
        index = {j: i for i, j in enumerate(self.joints)}
        self.of_body = np.array([index[j] for j in parents])
        self.offset = np.array([model.frames[f].placement.translation for f in frame_ids])
        nj = len(self.joints)
        self.pose = np.empty((n_runs, nj, 4, 4))
        self.motion = np.empty((n_runs, nj, 2, 6))  # [spatial velocity, spatial acceleration]

    def read(self, data: pin.Data, slot: int) -> None:
        """Copy the joints' poses, velocities and accelerations of one run (after fk)."""
        pose, motion = self.pose[slot], self.motion[slot]
        for i, j in enumerate(self.joints):
            pose[i] = data.oMi[j].homogeneous
            motion[i, 0] = data.v[j].vector
            motion[i, 1] = data.a[j].vector

    def read_states(self, model: pin.Model, data: pin.Data, q: Array, v: Array, a: Array) -> None:
        """``forwardKinematics`` of each state (m, nv) and :meth:`read` of it into slot i,
        Pinocchio's matrices collected in lists and copied once (the same values)."""
        fk, joints = pin.forwardKinematics, self.joints
        poses, motions = [], []
        for i in range(len(q)):
            fk(model, data, q[i], v[i], a[i])
            for j in joints:  # .homogeneous is a new array, .vector a view into data
                poses.append(data.oMi[j].homogeneous)
                motions.append(data.v[j].vector.copy())
                motions.append(data.a[j].vector.copy())
        m = len(q)
        self.pose[:m] = np.reshape(poses, (m, len(joints), 4, 4))
        self.motion[:m] = np.reshape(motions, (m, len(joints), 2, 6))

    def spheres(self, n: int, out_p: Array, out_v: Array, out_a: Array) -> None:
        """p, ṗ, p̈ of every sphere of the runs in slots [0, n), into out_* (n, bodies, 3)."""
        pose = self.pose[:n, self.of_body]  # (n, bodies, 4, 4)
        R, t = pose[..., :3, :3], pose[..., :3, 3]
        m = self.motion[:n, self.of_body]  # (n, bodies, 2, 6)
        v, w, a, alpha = m[..., 0, :3], m[..., 0, 3:], m[..., 1, :3], m[..., 1, 3:]
        r = self.offset
        v_r = v + _cross(w, r)
        a_r = a + _cross(alpha, r) + _cross(w, v_r)
        out_p[:n] = np.einsum("nbij,bj->nbi", R, r) + t
        out_v[:n] = np.einsum("nbij,nbj->nbi", R, v_r)
        out_a[:n] = np.einsum("nbij,nbj->nbi", R, a_r)

    def jacobians(self, model: pin.Model, data: pin.Data, q: Array, p: Array) -> Array:
        """Each sphere's translational Jacobian, world-aligned, (bodies, 3, nv), at q:
        :meth:`jacobians_of` one state."""
        return self.jacobians_of(model, data, q[None], p[None])[0]

    def jacobians_of(self, model: pin.Model, data: pin.Data, qs: Array, ps: Array) -> Array:
        """The spheres' translational Jacobians, world-aligned, (m, bodies, 3, nv), of states
        qs (m, nv) with sphere centres ps (m, bodies, 3).

        J_p = J_v − [p − t]× J_ω from the carrying joint's Jacobian: one
        ``computeJointJacobians`` and one call per joint for each state, collected in lists;
        the cross products run once for all states (elementwise, so each state's bits are
        those it has alone).
        """
        world, joints = pin.LOCAL_WORLD_ALIGNED, self.joints
        compute, joint_jacobian = pin.computeJointJacobians, pin.getJointJacobian
        jacobians, origins = [], []
        for q in qs:
            compute(model, data, q)
            jacobians += [joint_jacobian(model, data, j, world) for j in joints]
            origins += [data.oMi[j].translation.copy() for j in joints]  # a view into data
        m, nj = len(qs), len(joints)
        joint = np.reshape(jacobians, (m, nj, 6, model.nv))
        J = joint[:, self.of_body]  # (m, bodies, 6, nv)
        s = ps - np.reshape(origins, (m, nj, 3))[:, self.of_body]
        Jw = J[:, :, 3:, :]
        s0, s1, s2 = s[:, :, 0, None], s[:, :, 1, None], s[:, :, 2, None]
        w0, w1, w2 = Jw[:, :, 0], Jw[:, :, 1], Jw[:, :, 2]
        cross = np.stack([s1 * w2 - s2 * w1, s2 * w0 - s0 * w2, s0 * w1 - s1 * w0], axis=2)
        return np.asarray(J[:, :, :3, :] - cross)


def _cross(x: Array, y: Array) -> Array:
    """x × y over the last axis (broadcast), faster than np.cross on small arrays."""
    x0, x1, x2 = x[..., 0], x[..., 1], x[..., 2]
    y0, y1, y2 = y[..., 0], y[..., 1], y[..., 2]
    return np.stack([x1 * y2 - x2 * y1, x2 * y0 - x0 * y2, x0 * y1 - x1 * y0], axis=-1)


#: Bodies above which a batch reads joints and computes its spheres in numpy
#: (:class:`JointKinematics`) instead of three Pinocchio frame calls per sphere.
JOINT_KINEMATICS_BODIES = 3


def _filter_torques(
    plant: Plant,
    data: pin.Data,
    q: Array,
    d: Array,
    b: Array,
    tau_nom: Array | None,
    joints: JointKinematics | None = None,
    p: Array | None = None,
) -> tuple[Array, npt.NDArray[np.int8], Array]:
    """τ_qp of the runs whose filter wakes at one step, their statuses and M⁻¹.

    Pinocchio gives each run's body Jacobians J_i and M⁻¹; the rows
    A_k = 2 d_kᵀ J_i M⁻¹ (:func:`~cbfsweep.core.barriers.constraint_rows`) and the QP
    (:meth:`~cbfsweep.core.cbf.SafetyFilter.solve_batch`) then run across these runs at once.

    Args:
        q: Their configurations, (m, nv). d: p_i − c_j of every pair, (m, pairs, 3).
        b: The bounds, (m, pairs). tau_nom: τ_nom, (m, nv), or None.
        joints, p: The whole-arm path: joint kinematics and the sphere centres (m, bodies, 3).
    """
    model, nv = plant.model, plant.nv
    m, n_pairs = b.shape
    n_bodies = len(plant.frame_ids)
    J = np.empty((m, n_bodies, 3, nv))
    M_inv = np.empty((m, nv, nv))
    world = pin.LOCAL_WORLD_ALIGNED
    if joints is None:
        for i in range(m):
            pin.computeJointJacobians(model, data, q[i])
            for body, frame_id in enumerate(plant.frame_ids):
                J[i, body] = pin.getFrameJacobian(model, data, frame_id, world).reshape(6, nv)[:3]
    else:
        assert p is not None
        J[...] = joints.jacobians_of(model, data, q, p)
    for i in range(m):  # M⁻¹ from q alone: independent of the Jacobian calls before
        M_inv[i] = pin.computeMinverse(model, data, q[i])
    J_pairs = J if n_pairs == n_bodies else np.tile(J, (1, n_pairs // n_bodies, 1, 1))
    A = constraint_rows(d, J_pairs, M_inv)
    tau_qp, status = plant.qp.solve_batch(A, b, tau_nom)
    return tau_qp, status, M_inv


def _rk4_step(
    model: pin.Model, data: pin.Data, q: Array, v: Array, tau: Array, dt: float
) -> tuple[Array, Array]:
    """One RK4 step of q̈ = ABA(q, q̇, τ) with τ held constant.

    a1 = ABA(q, v),                  (q2, v2) = (q + dt/2 v,  v + dt/2 a1)
    a2 = ABA(q2, v2),                (q3, v3) = (q + dt/2 v2, v + dt/2 a2)
    a3 = ABA(q3, v3),                (q4, v4) = (q + dt v3,   v + dt a3)
    a4 = ABA(q4, v4)
    q ← q + dt/6 (v + 2 v2 + 2 v3 + v4),   v ← v + dt/6 (a1 + 2 a2 + 2 a3 + a4)
    """
    aba = pin.aba
    n = len(v)
    half, full, sixth = np.full(n, 0.5 * dt), np.full(n, dt), np.full(n, dt / 6.0)
    a1 = aba(model, data, q, v, tau)
    q2, v2 = q + half * v, v + half * a1
    a2 = aba(model, data, q2, v2, tau)
    q3, v3 = q + half * v2, v + half * a2
    a3 = aba(model, data, q3, v3, tau)
    q4, v4 = q + full * v3, v + full * a3
    a4 = aba(model, data, q4, v4, tau)
    q_next = q + sixth * (v + (v2 + v2) + (v3 + v3) + v4)
    v_next = v + sixth * (a1 + (a2 + a2) + (a3 + a3) + a4)
    return q_next, v_next


#: Steps of a batch's first window, and the most one window holds: a window that keeps all its
#: steps is followed by one twice as long (see :class:`_Window`).
WINDOW_MIN = 8
WINDOW_MAX = 128


@dataclass
class WindowSteps:
    """The steps a window computed; its first ``kept`` steps are the batch's next steps.

    Attributes:
        kept: Steps before the first at which some running run's filter wakes.
        q, v, a_ref: Each run's state and reference acceleration, (n, length, nv).
        p, p_dot, p_acc: Each body sphere's kinematics, (n, length, bodies, 3).
        h, dd: Each pair's h and |d|², (n, length, pairs).
    """

    kept: int
    q: Array
    v: Array
    a_ref: Array
    p: Array
    p_dot: Array
    p_acc: Array
    h: Array
    dd: Array


class _Window:
    """Steps a batch ahead while no filter acts, with the arithmetic of a full step.

    While every b ≥ 0, τ_qp = 0 and the closed loop is the controller's linear recurrence
    (q̈ = a_ref). A window runs that recurrence for ``length`` steps, computes every body's
    kinematics at each (Pinocchio, per run and step, as a full step does), then the pair terms
    and bounds of all its steps in one call of :func:`~cbfsweep.core.barriers.pair_terms`. It
    keeps the steps before the first at which some running run has a bound b < 0 (or NaN) or a
    state that is not finite; the loop takes that step in full. Every value comes from the same
    elementwise operations as in a full step, so a run's bits do not depend on windows.

    A window that keeps no step costs about one full step; after one, the loop waits for twice
    as many quiet full steps (at most :data:`WINDOW_MAX`) before it tries again.
    """

    def __init__(self, plant: Plant, n_runs: int, joint_kinematics: bool) -> None:
        nv, nb, w = plant.nv, len(plant.frame_ids), WINDOW_MAX
        self.size = WINDOW_MIN
        self.cooldown = 0  # quiet full steps to wait before the next window
        self.quiet_steps = 0
        self.q, self.v, self.a_ref = (np.empty((n_runs, w, nv)) for _ in range(3))
        self.flat = [np.empty((n_runs * w, nb, 3)) for _ in range(3)]
        self.joints = (
            JointKinematics(plant.model, plant.frame_ids, n_runs * w) if joint_kinematics else None
        )
        self.dt_ = np.full(nv, plant.dt)
        self.kp_, self.kd_ = np.full(nv, plant.kp), np.full(nv, plant.kd)

    def ready(self) -> bool:
        return self.quiet_steps >= self.cooldown

    def step(
        self,
        plant: Plant,
        data: pin.Data,
        k: int,
        length: int,
        q: Array,
        v: Array,
        alive: npt.NDArray[np.bool_],
        rm2: Array,
        k1: Array,
        k2: Array,
        filter_on: bool,
        centres: Array,
    ) -> WindowSteps:
        """Steps k … k + length − 1 of the running runs, whose state (q, v) at step k is
        replaced by the state after the kept steps. rm2, k1, k2: the runs' (r_m², κ1, κ2);
        centres: the obstacles' centres at these steps (or the static ones)."""
        model, frame_ids = plant.model, plant.frame_ids
        n = len(q)
        qw, vw, aw = self.q[:n, :length], self.v[:n, :length], self.a_ref[:n, :length]
        ff, dt_, kp_, kd_ = plant.feedforward, self.dt_, self.kp_, self.kd_
        q_j, v_j = q.copy(), v.copy()
        for j in range(length):  # the full step's arithmetic with q̈ = a_ref
            a_ref = ff[k + j] - (kd_ * v_j + kp_ * q_j)
            qw[:, j], vw[:, j], aw[:, j] = q_j, v_j, a_ref
            v_j = v_j + a_ref * dt_
            q_j = q_j + v_j * dt_
        fp, fv, fa = (f[: n * length] for f in self.flat)
        if self.joints is None:
            flat = (n * length, self.q.shape[2])
            _kinematics(
                model, data, frame_ids, qw.reshape(flat), vw.reshape(flat), aw.reshape(flat), fp,
                fv, fa,
            )  # fmt: skip
        else:
            flat = (n * length, self.q.shape[2])
            self.joints.read_states(
                model, data, qw.reshape(flat), vw.reshape(flat), aw.reshape(flat)
            )
            self.joints.spheres(n * length, fp, fv, fa)
        shape = (n, length, len(frame_ids), 3)
        p, p_dot, p_acc = fp.reshape(shape), fv.reshape(shape), fa.reshape(shape)
        terms = pair_terms(p, p_dot, p_acc, centres, plant.velocities)
        h = terms.dd - rm2[:, None, :]
        unsafe = ~(np.isfinite(qw).all(axis=2) & np.isfinite(vw).all(axis=2))
        if filter_on:
            bounds = ecbf_bounds(terms, h, k1[:, None], k2[:, None])
            unsafe |= ~(bounds.min(axis=2) >= 0.0)
        unsafe &= alive[:, None]
        woken = np.flatnonzero(unsafe.any(axis=0))
        kept = int(woken[0]) if len(woken) else length
        if kept < length:
            q[...], v[...] = qw[:, kept], vw[:, kept]
        else:
            q[...], v[...] = q_j, v_j
        self.quiet_steps = 0
        self.cooldown = 0 if kept else min(2 * self.cooldown + 1, WINDOW_MAX)
        return WindowSteps(kept, qw, vw, aw, p, p_dot, p_acc, h, terms.dd)


def batch_size(plant: Plant) -> int:
    """Runs per batch: as many as :data:`BATCH_BYTES` of per-step arrays allow, at most 64."""
    per_run = plant.steps * (8 * (6 * plant.nv + 3 + 1) + 1)
    return max(1, min(64, BATCH_BYTES // max(per_run, 1)))


def step_batch(
    plant: Plant,
    radii: Sequence[float],
    k1s: Sequence[float],
    k2s: Sequence[float],
    nominal: NominalRun | None,
    *,
    filter_on: bool = True,
    keep_kinematics: bool = False,
    windows: bool = True,
) -> tuple[list[Trace], dict[str, Array]]:
    """Step the runs (r_o, κ1, κ2) of one scenario in lockstep.

    Args:
        plant: The scenario's constants.
        radii, k1s, k2s: Each run's obstacle-0 radius [m] and gains.
        nominal: The nominal run; each run then starts at its wake step from the nominal
            state. None: every run starts at step 0.
        filter_on: False: the nominal run (no row ever binds).
        keep_kinematics: Also return each body's p, ṗ, p̈_nom at every step (of slot 0).
        windows: Step ahead in windows while no filter acts (:class:`_Window`); False: every
            step in full (the same bits, slower; for tests and benchmarks).

    Returns:
        One :class:`Trace` per run (in the order given), and ``q_end``, ``v_end`` (and, with
        ``keep_kinematics``, ``p``, ``p_dot``, ``p_acc`` of shape (steps, bodies, 3)).

    Runs are kept in slots ordered by start step, so the running ones are always the slots
    ``[0, n)`` and every per-step read and write is a slice. A run whose state stops being
    finite (checked at each logged step) is frozen: its slot keeps stepping a finite dummy
    state, and what it logs after it stopped is cut off.
    """
    model, nv, steps = plant.model, plant.nv, plant.steps
    n_runs, n_bodies, n_pairs = len(radii), len(plant.frame_ids), plant.n_pairs
    data = model.createData()
    dt_ = np.full(nv, plant.dt)
    kp_, kd_ = np.full(nv, plant.kp), np.full(nv, plant.kd)
    ff = plant.feedforward
    centres_all = plant.centres(np.arange(steps + 1, dtype=float) * plant.dt)
    velocities = plant.velocities
    moving = any(o.moving for o in plant.obstacles)
    log_every = plant.log_every
    frame_ids = plant.frame_ids

    pair_radii = [plant.pair_radii(r) for r in radii]
    rm2_of_run = np.array([r[0] for r in pair_radii])  # (B, pairs)
    if nominal is not None:
        starts_of_run = np.array(
            [nominal.wake_step(rm2_of_run[b], float(k1s[b]), float(k2s[b])) for b in range(n_runs)],
            dtype=int,
        )
    else:
        starts_of_run = np.zeros(n_runs, dtype=int)
    order = np.argsort(starts_of_run, kind="stable")  # slot -> run
    starts = starts_of_run[order]
    RM2 = rm2_of_run[order]
    RSUM = np.array([pair_radii[b][1] for b in order])
    K1 = np.asarray(k1s, dtype=float)[order][:, None]
    K2 = np.asarray(k2s, dtype=float)[order][:, None]

    Q = np.empty((n_runs, steps, nv))
    V = np.empty((n_runs, steps, nv))
    AREF = np.empty((n_runs, steps, nv))
    TAU_QP = np.zeros((n_runs, steps, nv))
    TAU_LOOP = np.empty((n_runs, steps, nv)) if plant.torque_in_loop else None
    P = np.empty((n_runs, steps + 1, 3))
    H = np.empty((n_runs, steps))
    STATUS = np.zeros((n_runs, steps), dtype=np.int8)
    track_bodies = n_bodies > 1  # one body: its clearance comes from P after the loop
    clearance = np.full((n_runs, n_pairs), np.inf)
    done = np.full(n_runs, steps)
    alive = np.ones(n_runs, dtype=bool)
    kin = (
        {k: np.empty((steps, n_bodies, 3)) for k in ("p", "p_dot", "p_acc")}
        if keep_kinematics
        else None
    )
    q_end = np.empty((n_runs, nv))
    v_end = np.empty((n_runs, nv))
    if nominal is not None:  # the nominal prefix, and runs whose filter never wakes
        nt = nominal.trace
        for slot in range(n_runs):
            s = starts[slot]
            Q[slot, :s], V[slot, :s], AREF[slot, :s] = nt.q[:s], nt.v[:s], nt.a_ref[:s]
            P[slot, :s] = nt.p[:s]
            h = nominal.dd[:s] - RM2[slot]
            H[slot, :s] = h[:, 0] if n_pairs == 1 else h.min(axis=1)
            if TAU_LOOP is not None:
                TAU_LOOP[slot, :s] = nt.tau[:s]
            if track_bodies and s > 0:
                clearance[slot] = (nominal.dist[:s] - RSUM[slot]).min(axis=0)
            if s == steps:
                q_end[slot], v_end[slot] = nominal.q_end, nominal.v_end

    n = 0  # running slots [0, n)
    q = np.empty((n_runs, nv))
    v = np.empty((n_runs, nv))
    pos = np.empty((n_runs, n_bodies, 3))
    vel = np.empty((n_runs, n_bodies, 3))
    acc = np.empty((n_runs, n_bodies, 3))
    frozen: dict[int, Array] = {}  # slot -> its clearance when it stopped
    joint_kinematics = (
        JointKinematics(model, frame_ids, n_runs) if n_bodies > JOINT_KINEMATICS_BODIES else None
    )
    first = int(starts[0]) if n_runs else steps
    c_static = centres_all[0]
    # Windows of steps while no filter acts (see _Window): allowed when an inactive step is
    # kinematics only and τ_qp = 0 needs no solver.
    window = (
        _Window(plant, n_runs, joint_kinematics is not None)
        if windows and not plant.torque_in_loop and (plant.skips_when_safe or not filter_on)
        else None
    )
    quiet = nominal is None  # runs that join from the nominal run join at their wake step
    k = first
    while k < steps:
        if n < n_runs and starts[n] == k:
            m = n
            while m < n_runs and starts[m] == k:
                m += 1
            if nominal is not None and k > 0:
                q[n:m], v[n:m] = nominal.trace.q[k], nominal.trace.v[k]
            else:
                q[n:m], v[n:m] = plant.q0, 0.0
            n = m
            quiet = nominal is None
        if n == 0:
            k += 1
            continue
        if window is not None and quiet and window.ready():
            end = int(starts[n]) if n < n_runs else steps
            length = min(window.size, end - k)
            if length >= WINDOW_MIN:
                w = window.step(
                    plant, data, k, length, q[:n], v[:n], alive[:n], RM2[:n], K1[:n], K2[:n],
                    filter_on, centres_all[k : k + length] if moving else c_static,
                )  # fmt: skip
                j = w.kept
                if j:
                    Q[:n, k : k + j] = w.q[:, :j]
                    V[:n, k : k + j] = w.v[:, :j]
                    AREF[:n, k : k + j] = w.a_ref[:, :j]
                    P[:n, k : k + j] = w.p[:, :j, 0]
                    h_w = w.h[:, :j]
                    H[:n, k : k + j] = h_w[..., 0] if n_pairs == 1 else h_w.min(axis=2)
                    if track_bodies:
                        gap = np.fmin.reduce(np.sqrt(w.dd[:, :j]) - RSUM[:n, None, :], axis=1)
                        np.fmin(clearance[:n], gap, out=clearance[:n])
                    if kin is not None:
                        kin["p"][k : k + j] = w.p[0, :j]
                        kin["p_dot"][k : k + j] = w.p_dot[0, :j]
                        kin["p_acc"][k : k + j] = w.p_acc[0, :j]
                    k += j
                if j == length:  # every step of the window kept: try a longer one
                    window.size = min(2 * window.size, WINDOW_MAX)
                    continue
                window.size = WINDOW_MIN  # a filter wakes at step k: a full step
        qn, vn = q[:n], v[:n]
        a_ref = ff[k] - (kd_ * vn + kp_ * qn)
        if joint_kinematics is None:
            _kinematics(model, data, frame_ids, qn, vn, a_ref, pos[:n], vel[:n], acc[:n])
        else:
            joint_kinematics.read_states(model, data, qn, vn, a_ref)
            joint_kinematics.spheres(n, pos, vel, acc)
        terms = pair_terms(
            pos[:n], vel[:n], acc[:n], centres_all[k] if moving else c_static, velocities
        )
        h = terms.dd - RM2[:n]
        bounds = ecbf_bounds(terms, h, K1[:n], K2[:n])
        qdd = a_ref
        tau_nom = None
        if plant.torque_in_loop:
            tau_nom = np.array([pin.rnea(model, data, qn[i], vn[i], a_ref[i]) for i in range(n)])
            TAU_LOOP[:n, k] = tau_nom  # type: ignore[index]
        if filter_on:
            if plant.skips_when_safe:
                need = np.flatnonzero(~(bounds.min(axis=1) >= 0.0))
            else:
                need = np.arange(n)
            if len(need):
                qdd = a_ref.copy()
                woken = need[alive[need]]
                if len(woken):
                    x, status, M_inv = _filter_torques(
                        plant,
                        data,
                        qn[woken],
                        terms.d[woken],
                        bounds[woken],
                        tau_nom[woken] if tau_nom is not None else None,
                        joint_kinematics,
                        pos[woken],
                    )
                    STATUS[woken, k] = status
                    acting = status == QpStatus.ACTIVE
                    if acting.any():
                        slots, x_on = woken[acting], x[acting]
                        TAU_QP[slots, k] = x_on
                        if not plant.rk4:
                            qdd[slots] = a_ref[slots] - matvec(M_inv[acting], x_on)
        Q[:n, k] = qn
        V[:n, k] = vn
        AREF[:n, k] = a_ref
        P[:n, k] = pos[:n, 0]
        H[:n, k] = h[:, 0] if n_pairs == 1 else h.min(axis=1)
        if track_bodies:
            np.fmin(clearance[:n], np.sqrt(terms.dd) - RSUM[:n], out=clearance[:n])
        if kin is not None:
            kin["p"][k], kin["p_dot"][k], kin["p_acc"][k] = pos[0], vel[0], acc[0]

        if not plant.rk4 and k % log_every == 0:
            ok = np.isfinite(qn).all(axis=1) & np.isfinite(vn).all(axis=1)
            for slot in np.flatnonzero(~ok & alive[:n]).tolist():
                alive[slot] = False
                done[slot] = k + 1
                frozen[int(slot)] = clearance[slot].copy()
            if not alive[:n].all():  # frozen slots step a finite dummy
                dead = ~alive[:n]
                qn[dead], vn[dead] = plant.q0, 0.0
                qdd = qdd.copy() if qdd is a_ref else qdd
                qdd[dead] = 0.0
        if plant.rk4:
            assert tau_nom is not None
            for slot in range(n):
                tau_slot = tau_nom[slot] - TAU_QP[slot, k]
                q[slot], v[slot] = _rk4_step(model, data, qn[slot], vn[slot], tau_slot, plant.dt)
        else:
            v[:n] = vn + qdd * dt_
            q[:n] = qn + v[:n] * dt_
        quiet = qdd is a_ref  # no running slot's filter acted at this step
        if window is not None:
            window.quiet_steps = window.quiet_steps + 1 if quiet else 0
        k += 1
    for slot in range(n):
        if alive[slot]:
            q_end[slot], v_end[slot] = q[slot], v[slot]
    for slot, value in frozen.items():
        clearance[slot] = value

    # after the loop: the last sample, the applied and gravity torques of every step
    pool = pin.ModelPool(model, 1)
    zeros = np.zeros((nv, steps), order="F")
    traces: list[Trace | None] = [None] * n_runs
    for slot in range(n_runs):
        n_done = int(done[slot])
        finite_run = bool(
            alive[slot] and np.isfinite(q_end[slot]).all() and np.isfinite(v_end[slot]).all()
        )
        if finite_run:
            pin.framesForwardKinematics(model, data, q_end[slot])
            last = np.array([data.oMf[f].translation for f in frame_ids])
            P[slot, steps] = last[0]
            if track_bodies:
                d_last = last[None, :, :] - centres_all[steps][:, None, :]
                dist = np.sqrt((d_last * d_last).sum(axis=2)).reshape(-1)
                np.fmin(clearance[slot], dist - RSUM[slot], out=clearance[slot])
        else:
            P[slot, n_done] = np.nan
        if not track_bodies:
            d = P[slot, : n_done + 1, None, :] - centres_all[: n_done + 1]
            with np.errstate(invalid="ignore"):
                gap = np.sqrt((d * d).sum(axis=2)) - RSUM[slot]
            clearance[slot] = np.nanmin(gap, axis=0) if not np.isnan(gap).all() else np.nan
        s = int(min(starts[slot], n_done))
        tau = np.empty((n_done, nv))
        gravity = np.empty((n_done, nv))
        if s > 0 and nominal is not None:
            tau[:s] = nominal.trace.tau[:s] if TAU_LOOP is None else TAU_LOOP[slot, :s]
            gravity[:s] = nominal.trace.gravity[:s]
        if n_done > s:
            qs = Q[slot, s:n_done].T
            vs = V[slot, s:n_done].T
            if TAU_LOOP is None:
                out = np.empty((nv, n_done - s), order="F")
                pin.rneaInParallel(1, pool, qs, vs, AREF[slot, s:n_done].T, out)
                tau[s:] = out.T
            else:
                tau[s:] = TAU_LOOP[slot, s:n_done]
            out_g = np.empty((nv, n_done - s), order="F")
            pin.rneaInParallel(1, pool, qs, zeros[:, : n_done - s], zeros[:, : n_done - s], out_g)
            gravity[s:] = out_g.T
        traces[int(order[slot])] = Trace(
            q=Q[slot, :n_done],
            v=V[slot, :n_done],
            a_ref=AREF[slot, :n_done],
            tau_qp=TAU_QP[slot, :n_done],
            tau=tau - TAU_QP[slot, :n_done],
            gravity=gravity,
            p=P[slot, : n_done + 1],
            h_min=H[slot, :n_done],
            status=STATUS[slot, :n_done],
            clearance=clearance[slot],
            done=n_done,
            finite=finite_run,
            start=int(starts[slot]),
        )
    extra: dict[str, Array] = {"q_end": q_end[np.argsort(order)], "v_end": v_end[np.argsort(order)]}
    if kin is not None:
        extra.update(kin)
    return [t for t in traces if t is not None], extra


def nominal_run(plant: Plant) -> NominalRun:
    """The scenario's run with the filter off, and its pair terms at every step."""
    (trace,), extra = step_batch(
        plant, [1.0], [1.0], [1.0], None, filter_on=False, keep_kinematics=True
    )
    steps = plant.steps
    centres = plant.centres(np.arange(steps + 1, dtype=float) * plant.dt)
    terms = pair_terms(
        extra["p"], extra["p_dot"], extra["p_acc"], centres[:steps], plant.velocities
    )
    last = np.empty((1, len(plant.frame_ids), 3))
    pin_data = plant.model.createData()
    pin.framesForwardKinematics(plant.model, pin_data, extra["q_end"][0])
    last[0] = [pin_data.oMf[f].translation for f in plant.frame_ids]
    last_d = last[:, None, :, :] - centres[steps][None, :, None, :]
    dist = np.vstack([np.sqrt(terms.dd), np.sqrt((last_d * last_d).sum(axis=-1)).reshape(1, -1)])
    return NominalRun(
        trace=trace,
        q_end=extra["q_end"][0],
        v_end=extra["v_end"][0],
        dd=terms.dd,
        h_dot=terms.h_dot,
        h_ddot=terms.h_ddot,
        dist=dist,
    )
