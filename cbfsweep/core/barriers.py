"""What "safe" means: spherical keep-out zones and their exponential CBF constraints.

Every protected sphere i on the robot (centre p_i, radius r_i) and every obstacle j (centre
c_j(t), radius r_j, constant velocity ċ_j, so c̈_j = 0) give one barrier
h_ij = |p_i − c_j|² − (r_i + r_j + r_pad)² (:class:`SphereBarriers`). The paper's single
end-effector sphere and static obstacle is the case of one pair, described first:

h(p) = |p − p_o|² − r_m², r_m = r_o + r_ee + r_pad, so h ≥ 0 keeps the end-effector
sphere of radius r_ee at least r_pad away from the obstacle of radius r_o.

With S = 2(p − p_o)ᵀ, ṗ = J q̇ and the nominal point acceleration
p̈_nom = J a_ref + J̇ q̇ (the robot's acceleration if the nominal torque were applied):

    ḣ      = S ṗ
    ḧ_nom  = 2|ṗ|² + S p̈_nom
    ḧ      = ḧ_nom − S J M⁻¹ τ_qp          (applied torque τ = τ_nom − τ_qp)

The exponential CBF condition ḧ + κ2 ḣ + κ1 h ≥ 0 is then the linear constraint
A τ_qp ≤ b with A = S J M⁻¹ and b = ḧ_nom + κ2 ḣ + κ1 h. Since M(q) is invertible,
J M⁻¹ (τ_nom − C q̇ − G) = J a_ref, which is why p̈_nom needs no extra solve.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

Vector = npt.NDArray[np.float64]
Matrix = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SphereObstacle:
    """A spherical obstacle and the clearance radii around it.

    Attributes:
        centre: Obstacle centre p_o in the world frame [m], shape (3,).
        r_o: Obstacle radius [m].
        r_ee: Radius of the sphere around the end-effector point [m].
        r_pad: Safety padding [m].
    """

    centre: Vector
    r_o: float
    r_ee: float
    r_pad: float

    @property
    def r_m(self) -> float:
        """Radius of the barrier sphere r_o + r_ee + r_pad [m]."""
        return self.r_o + self.r_ee + self.r_pad

    def barrier(self, p: Vector) -> float:
        """h(p) = |p − p_o|² − r_m² [m²]."""
        d = p - self.centre
        return float(d @ d - self.r_m * self.r_m)

    def clearance(self, p: Vector) -> float:
        """|p − p_o| − r_o − r_ee [m]; negative: the end-effector sphere is in the obstacle."""
        return float(np.linalg.norm(p - self.centre) - self.r_o - self.r_ee)


def ecbf_constraint(
    p: Vector,
    p_dot: Vector,
    p_ddot_nom: Vector,
    J: Matrix,
    M_inv: Matrix,
    centre: Vector,
    r_m: float,
    k1: float,
    k2: float,
) -> tuple[Vector, float, float]:
    """The ECBF row: returns (A, b, h) with A τ_qp ≤ b.

    Args:
        p: End-effector position [m], shape (3,).
        p_dot: End-effector velocity J q̇ [m/s], shape (3,).
        p_ddot_nom: Nominal point acceleration J a_ref + J̇ q̇ [m/s²], shape (3,).
        J: Translational Jacobian, world-aligned [m/rad], shape (3, nv).
        M_inv: Inverse joint-space inertia [1/(kg·m²)], shape (nv, nv).
        centre: Obstacle centre [m], shape (3,).
        r_m: Barrier radius [m].
        k1: Gain on h [1/s²].
        k2: Gain on ḣ [1/s].

    Returns:
        A [m²/(N·m·s²)], shape (nv,); b [m²/s²]; h [m²].
    """
    d = p - centre
    S = 2.0 * d
    h = float(d @ d) - r_m * r_m
    h_dot = float(S @ p_dot)
    h_ddot_nom = 2.0 * float(p_dot @ p_dot) + float(S @ p_ddot_nom)
    A = (S @ J) @ M_inv
    return A, h_ddot_nom + k2 * h_dot + k1 * h, h


@dataclass(frozen=True)
class MovingSphere:
    """An obstacle: a sphere whose centre moves at constant velocity.

    c(t) = centre + velocity · (t − t0): it is at ``centre`` at time ``t0``.

    Attributes:
        centre: Centre at ``t0`` [m], 3 floats.
        radius: Radius [m].
        velocity: Constant velocity [m/s], 3 floats; all zero for a static obstacle.
        t0: When the centre is at ``centre`` [s].
    """

    centre: tuple[float, float, float]
    radius: float
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    t0: float = 0.0

    @property
    def moving(self) -> bool:
        return any(self.velocity)

    def centre_at(self, t: float) -> tuple[float, float, float]:
        """c(t) [m]."""
        if not self.moving:
            return self.centre
        dt = t - self.t0
        c, w = self.centre, self.velocity
        return (c[0] + w[0] * dt, c[1] + w[1] * dt, c[2] + w[2] * dt)

    def centres(self, t: Vector) -> Matrix:
        """c(t) at each time of ``t`` [s], shape (len(t), 3) [m]."""
        return np.asarray(self.centre) + np.outer(np.asarray(t) - self.t0, self.velocity)


Point = tuple[float, float, float]


class BarrierRows(NamedTuple):
    """The barrier terms of every (body, obstacle) pair at one state, pair k = (i, j).

    Attributes:
        h: h_k [m²]. h_dot: ḣ_k [m²/s]. b: ḧ_nom + κ2 ḣ + κ1 h, the bound of row k [m²/s²].
        gradient: S_k = 2 (p_i − c_j), the row's gradient in the point's position [m].
        h_min: min_k h_k [m²].
        safe: Every b_k ≥ 0 (False if any is NaN): τ_qp = 0 satisfies every row.
    """

    h: list[float]
    h_dot: list[float]
    b: list[float]
    gradient: list[Point]
    h_min: float
    safe: bool


class PairTerms(NamedTuple):
    """The gain- and radius-free terms of every (body, obstacle) pair, pair k = j·n_bodies + i,
    over any leading shape (one state, a batch of runs, or every step of a run).

    Attributes:
        d: p_i − c_j [m], shape (..., pairs, 3).
        dd: |d|² [m²], shape (..., pairs); h = dd − (r_i + r_j + r_pad)².
        h_dot: ḣ = 2 dᵀ ḋ [m²/s]. h_ddot: ḧ_nom = 2 |ḋ|² + 2 dᵀ d̈_nom [m²/s²].
    """

    d: Matrix
    dd: Matrix
    h_dot: Matrix
    h_ddot: Matrix


def pair_terms(
    p: Matrix, p_dot: Matrix, p_acc: Matrix, centres: Matrix, velocities: Matrix
) -> PairTerms:
    """d, |d|², ḣ and ḧ_nom of every pair, elementwise (the one formula of the barrier rows).

    Args:
        p, p_dot, p_acc: Each body sphere's centre [m], velocity [m/s] and nominal
            acceleration p̈_i,nom = J_i a_ref + J̇_i q̇ [m/s²], shape (..., n_bodies, 3).
        centres: Each obstacle's centre c_j [m], shape (..., n_obstacles, 3).
        velocities: Each obstacle's constant velocity ċ_j [m/s], shape (n_obstacles, 3).

    Every value is a sum of products in a fixed order, so the same state gives bit-identical
    terms whatever the leading shape (a run gives the same bits alone and in a batch).
    """
    d4 = p[..., None, :, :] - centres[..., :, None, :]  # (..., obstacles, bodies, 3)
    w4 = p_dot[..., None, :, :]
    if np.any(velocities):
        w4 = w4 - velocities[:, None, :]
    a4 = p_acc[..., None, :, :]
    sq, dw, ww, da = d4 * d4, d4 * w4, w4 * w4, d4 * a4
    dd = sq[..., 0] + sq[..., 1] + sq[..., 2]
    h_dot = 2.0 * (dw[..., 0] + dw[..., 1] + dw[..., 2])
    h_ddot = 2.0 * ((ww[..., 0] + ww[..., 1] + ww[..., 2]) + (da[..., 0] + da[..., 1] + da[..., 2]))
    pairs = (*d4.shape[:-3], d4.shape[-3] * d4.shape[-2])
    d = d4.reshape(*pairs, 3)
    dd, h_dot, h_ddot = dd.reshape(pairs), h_dot.reshape(pairs), h_ddot.reshape(pairs)
    return PairTerms(d, dd, h_dot, h_ddot)


def constraint_rows(d: Matrix, J: Matrix, M_inv: Matrix) -> Matrix:
    """A_k = 2 d_kᵀ J_i M⁻¹ of every pair, for a batch of states: the row A τ_qp ≤ b.

    Args:
        d: p_i − c_j of every pair [m], shape (m, pairs, 3).
        J: The translational Jacobian of each pair's body sphere, world-aligned [m/rad],
            shape (m, pairs, 3, nv).
        M_inv: M(q)⁻¹ of each state [1/(kg·m²)], shape (m, nv, nv).

    Returns:
        A [m²/(N·m·s²)], shape (m, pairs, nv). The sums run in a fixed order (no BLAS), so a
        state's rows have the same bits in a batch of any size.
    """
    s = d + d
    SJ = s[..., 0, None] * J[..., 0, :] + s[..., 1, None] * J[..., 1, :]
    SJ = SJ + s[..., 2, None] * J[..., 2, :]
    M = M_inv[:, None, :, :]
    A = SJ[..., 0, None] * M[..., 0, :]
    for i in range(1, M_inv.shape[-1]):
        A = A + SJ[..., i, None] * M[..., i, :]
    return A


def matvec(M: Matrix, x: Matrix) -> Matrix:
    """M x over a leading batch axis, M (m, r, n) and x (m, n) → (m, r), summed in a fixed
    order (the same bits in a batch of any size)."""
    out = M[..., 0] * x[:, None, 0]
    for i in range(1, M.shape[-1]):
        out = out + M[..., i] * x[:, None, i]
    return out


def ecbf_bounds(terms: PairTerms, h: Matrix, k1: Matrix | float, k2: Matrix | float) -> Matrix:
    """b = ḧ_nom + κ2 ḣ + κ1 h of every pair (the row A τ_qp ≤ b) [m²/s²]."""
    return terms.h_ddot + k2 * terms.h_dot + k1 * h


class SphereBarriers:
    """One ECBF row for each (body sphere i, obstacle j) pair.

    With d = p_i − c_j, ḋ = ṗ_i − ċ_j and d̈_nom = p̈_i,nom − c̈_j (c̈_j = 0):

        h      = |d|² − (r_i + r_j + r_pad)²
        ḣ      = 2 dᵀ ḋ
        ḧ_nom  = 2 |ḋ|² + 2 dᵀ d̈_nom
        ḧ      = ḧ_nom − 2 dᵀ J_i M⁻¹ τ_qp

    so each pair is the row A_k τ_qp ≤ b_k with A_k = 2 dᵀ J_i M⁻¹ and
    b_k = ḧ_nom + κ2 ḣ + κ1 h. Pairs are ordered obstacle by obstacle, body by body
    (k = j · n_bodies + i). The arithmetic is on Python floats in the same order for one pair
    as :func:`ecbf_constraint`, which is the paper's single row.

    Args:
        body_radii: r_i of each body sphere [m].
        obstacles: The obstacles (their radii r_j; obstacle 0's is the run's r_o).
        r_pad: Padding [m].
        k1: Gain on h [1/s²]. k2: Gain on ḣ [1/s].
    """

    def __init__(
        self,
        body_radii: list[float],
        obstacles: list[MovingSphere],
        r_pad: float,
        k1: float,
        k2: float,
    ) -> None:
        self.obstacles = list(obstacles)
        self.n_bodies = len(body_radii)
        self.k1, self.k2 = float(k1), float(k2)
        self.pairs = [(i, j) for j in range(len(obstacles)) for i in range(len(body_radii))]
        radii = [(body_radii[i] + obstacles[j].radius) + r_pad for i, j in self.pairs]
        self.r_m2 = [r * r for r in radii]
        self.moving = any(o.moving for o in obstacles)

    def __len__(self) -> int:
        return len(self.pairs)

    def rows(
        self,
        t: float,
        p: list[Point],
        p_dot: list[Point],
        p_acc: list[Point],
        drift: list[Point],
    ) -> BarrierRows:
        """The terms of every pair at time t [s] (:func:`pair_terms` on one state).

        Args:
            p: Each body sphere's centre [m]. p_dot: Its velocity J_i q̇ [m/s].
            p_acc: J_i a_ref [m/s²]. drift: J̇_i q̇ [m/s²]; their sum is the sphere's nominal
                acceleration p̈_i,nom.
        """
        centres = np.array([o.centre_at(t) for o in self.obstacles], dtype=float)
        velocities = np.array([o.velocity for o in self.obstacles], dtype=float)
        acc = np.asarray(p_acc, dtype=float) + np.asarray(drift, dtype=float)
        terms = pair_terms(
            np.asarray(p, dtype=float), np.asarray(p_dot, dtype=float), acc, centres, velocities
        )
        h = terms.dd - np.asarray(self.r_m2)
        b = ecbf_bounds(terms, h, self.k1, self.k2)
        return BarrierRows(
            h.tolist(),
            terms.h_dot.tolist(),
            b.tolist(),
            [tuple(g) for g in (2.0 * terms.d).tolist()],
            float(h.min()),
            bool(np.all(b >= 0.0)),
        )
