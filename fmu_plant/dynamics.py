"""Free-floating planar space robot with two flexible joints (Zhou eqs 1-2, 4, 8).

Pure functions of (state, inputs, parameters); no FMI import. Conventions are
those of ``docs/design.md``, section 2.

Model
-----
Bodies ``k``: base B0 (m0, J0), link 1 (m1, J1), link 2 (m2, J2) and an optional
point-mass payload at the tip of link 2 (m_payload). Generalised coordinates:
base centre of mass (x0, y0) [m], base attitude q0 [rad], relative joint angles
q1, q2 [rad] and rotor angles theta1, theta2 [rad]. Absolute body angles are
``phi = (q0, q0 + q1, q0 + q1 + q2)``.

Every body point is ``r_k = r0 + sum_i l[k, i] e(phi_i)`` with
``e(a) = (cos a, sin a)``, where ``l`` holds the geometric lever arms
(joint 1 at ``b0`` on the base x axis, link CoMs at ``a1``, ``a2`` from their
joints, link lengths ``L1``, ``L2``).

No external force or torque acts on the base, so the system centre of mass
moves uniformly (it is at rest here: the robot starts at rest). By Koenig's
theorem the translational coordinates then separate exactly, and the motion of
the angles obeys a 3-DOF chain with *barycentric* lever arms
``u[k, i] = l[k, i] - g_i`` (``g_i = sum_k m_k l[k, i] / m_tot``)::

    G(phi) phi_dd + c(phi, phi_d) = Q,                         (eq 2, barycentric)
    G_ij = W_ij cos(phi_i - phi_j) + delta_ij J_i,   W = u' diag(m) u,
    c_i  = sum_j W_ij sin(phi_i - phi_j) phi_d_j^2,
    Q    = (-zl_1, zl_1 - zl_2, zl_2),   zl = z + d            (joint torques on links)

with the joint (spring-damper) torque and the rotor equation (eq 1)::

    z = K (theta - q) + B (theta_d - q_d),     Jm theta_dd = tau - z.

The same chain formulas with the *geometric* arms ``l`` (``P = l' diag(m) l``)
give the full 5-DOF model in (x0, y0, q0, q1, q2) (:func:`mass_matrix_full`,
:func:`bias_full`), which the tests compare with an independent
``sympy.physics.mechanics`` derivation.

The state integrated by :func:`rk4_step` is the tuple
``y = (q0, q1, q2, p0, dq1, dq2, theta1, theta2, dtheta1, dtheta2)``.
q0 is a cyclic coordinate (the joint torques are internal, so its generalised
force is zero): its conjugate momentum ``p0 = dT/d(dq0)`` (the angular momentum
about the system CoM [kg m^2/s]) is a first integral, carried as a state with
zero derivative, and dq0 is recovered from it (:func:`base_rate`). This keeps the
angular momentum exact under any integrator, where integrating dq0 would let
RK4 drift it by about 1e-8 over 20 s. The base position follows algebraically
from the fixed centre of mass ``rc``.
The hot path (:func:`derivative`) is the barycentric chain written out in
scalars for speed; a test checks it against :func:`chain_inertia` /
:func:`chain_bias`.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, make_dataclass

import numpy as np

from fmu_runtime import native
from fmu_runtime.table import check_bounds

from . import interface as itf

_KERNEL = native.load(__package__, __file__)

N_STATE = 10
STATE_NAMES = ("q0", "q1", "q2", "p0", "dq1", "dq2", "theta1", "theta2", "dtheta1", "dtheta2")


def _validate(self) -> PlantParams:
    """Raise ValueError naming the first invalid parameter; return self.

    Every parameter must be a finite number within the bounds of its entry in
    :data:`fmu_plant.interface.PARAMETERS` (:func:`fmu_runtime.table.check_bounds`).
    """
    check_bounds(itf.PARAMETERS, lambda name: getattr(self, name))
    return self


PlantParams = make_dataclass(
    "PlantParams",
    [(var["name"], float, field(default=var["start"])) for var in itf.PARAMETERS],
    frozen=True, namespace={"validate": _validate})
PlantParams.__module__ = __name__
PlantParams.__doc__ = """All parameters of the plant (SI units), one field per FMU parameter.

Fields, defaults (the paper's section V) and bounds come from the one table
:data:`fmu_plant.interface.PARAMETERS`: masses [kg], inertias about the own
centre of mass [kg m^2], lengths [m], stiffness [N m/rad], damping
[N m s/rad], rotor inertia Jm (= J_theta) [kg m^2], initial angles [rad] and
positions [m], and the largest RK4 sub-step ``max_substep`` [s]. The physics
functions read the physical fields; the initial-state and step fields are
read by whoever sets up a run (the FMU slave, the in-process runner).
"""
# names of the parameters that must be > 0 (used by tests that perturb them)
PlantParams._POSITIVE = tuple(v["name"] for v in itf.PARAMETERS if "gt" in v)


def lever_arms(p: PlantParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Geometric lever arms of the bodies.

    Returns ``(m, J, l)``: masses (4,) [kg], rotational inertias (4,) [kg m^2]
    and lever arms l (4, 3) [m] of base, link 1, link 2, payload, such that
    ``r_k = r0 + sum_i l[k, i] e(phi_i)``.
    """
    m = np.array([p.m0, p.m1, p.m2, p.m_payload])
    J = np.array([p.J0, p.J1, p.J2, 0.0])
    l = np.array([
        [0.0, 0.0, 0.0],
        [p.b0, p.a1, 0.0],
        [p.b0, p.L1, p.a2],
        [p.b0, p.L1, p.L2],
    ])
    return m, J, l


def barycentric_arms(p: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """CoM coefficients g (3,) [m] and barycentric arms u = l - g (4, 3) [m]."""
    m, _, l = lever_arms(p)
    g = m @ l / m.sum()
    return g, l - g


def chain_matrix(m: np.ndarray, arms: np.ndarray) -> np.ndarray:
    """Constant chain coefficients ``arms' diag(m) arms`` (3, 3) [kg m^2]."""
    return arms.T @ (m[:, None] * arms)


def absolute_angles(q0: float, q: np.ndarray) -> np.ndarray:
    """Absolute body angles phi = T (q0, q1, q2) (3,) [rad]."""
    return np.array([q0, q0 + q[0], q0 + q[0] + q[1]])


T_REL = np.array([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
"""phi = T_REL @ (q0, q1, q2); generalised forces map as Q_rel = T_REL' Q_abs."""


def chain_inertia(C: np.ndarray, J: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Chain inertia in absolute angles, G_ij = C_ij cos(phi_i - phi_j) + delta_ij J_i (3, 3)."""
    d = phi[:, None] - phi[None, :]
    return C * np.cos(d) + np.diag(J[:3])


def chain_bias(C: np.ndarray, phi: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Centrifugal/Coriolis terms in absolute angles, c_i = sum_j C_ij sin(phi_i - phi_j) w_j^2 (3,)."""
    d = phi[:, None] - phi[None, :]
    return (C * np.sin(d)) @ (w * w)


# --------------------------------------------------------------------------------------
# Full 5-DOF model (x0, y0, q0, q1, q2): for verification and for users who want it.
# --------------------------------------------------------------------------------------
def _full_abs(p: PlantParams, qfull: np.ndarray, dqfull: np.ndarray):
    m, J, l = lever_arms(p)
    S = m @ l                                        # (3,) first moments [kg m]
    P = chain_matrix(m, l)
    phi = absolute_angles(qfull[2], qfull[3:5])
    w = T_REL @ dqfull[2:5]
    ep = np.stack([-np.sin(phi), np.cos(phi)])      # (2, 3) columns e_perp(phi_i)
    e = np.stack([np.cos(phi), np.sin(phi)])
    M = np.zeros((5, 5))
    M[0, 0] = M[1, 1] = m.sum()
    M[0:2, 2:5] = ep * S
    M[2:5, 0:2] = M[0:2, 2:5].T
    M[2:5, 2:5] = chain_inertia(P, J, phi)
    b = np.concatenate([-(e * S) @ (w * w), chain_bias(P, phi, w)])
    return M, b


_T5 = np.eye(5)
_T5[2:5, 2:5] = T_REL


def mass_matrix_full(p: PlantParams, qfull) -> np.ndarray:
    """Mass matrix (5, 5) of the links+base in (x0, y0, q0, q1, q2), eq 2 before reduction.

    ``qfull`` = (x0 [m], y0 [m], q0, q1, q2 [rad]); (x0, y0) is the base CoM.
    The rotors add ``diag(Jm)`` on their own coordinates only (no coupling).
    """
    qfull = np.asarray(qfull, float)
    M, _ = _full_abs(p, qfull, np.zeros(5))
    return _T5.T @ M @ _T5


def bias_full(p: PlantParams, qfull, dqfull) -> np.ndarray:
    """Velocity terms (5,) of the full model: M(q) q_dd + bias(q, q_d) = Q."""
    qfull = np.asarray(qfull, float)
    _, b = _full_abs(p, qfull, np.asarray(dqfull, float))
    return _T5.T @ b


# --------------------------------------------------------------------------------------
# Reduced (barycentric) 3-DOF chain and the paper's joint-space quantities (eqs 2, 4, 8).
# --------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=32)
def _reduced_chain(p: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """Constants ``(W, J)`` of the reduced chain, ``W = u' diag(m) u``: a pure function of
    p (a frozen, hashable dataclass), so computed once per parameter set; read-only arrays."""
    m, J, _ = lever_arms(p)
    _, u = barycentric_arms(p)
    W = chain_matrix(m, u)
    W.flags.writeable = J.flags.writeable = False
    return W, J


def reduced_inertia(p: PlantParams, q: np.ndarray) -> np.ndarray:
    """Inertia H (3, 3) of the angles (q0, q1, q2) with the CoM eliminated [kg m^2]."""
    W, J = _reduced_chain(p)
    phi = absolute_angles(0.0, np.asarray(q, float))
    return T_REL.T @ chain_inertia(W, J, phi) @ T_REL


def reduced_bias(p: PlantParams, q: np.ndarray, dq_rel: np.ndarray) -> np.ndarray:
    """Velocity terms (3,) of the reduced chain in (q0, q1, q2); dq_rel = (dq0, dq1, dq2)."""
    W, _ = _reduced_chain(p)
    phi = absolute_angles(0.0, np.asarray(q, float))
    return T_REL.T @ chain_bias(W, phi, T_REL @ np.asarray(dq_rel, float))


def base_rate_zero_momentum(p: PlantParams, q, dq) -> float:
    """Base angular rate dq0 [rad/s] that keeps the angular momentum zero: -H_0q dq / H_00."""
    H = reduced_inertia(p, q)
    return float(-(H[0, 1:] @ np.asarray(dq, float)) / H[0, 0])


def joint_space_inertia(q, p: PlantParams | None = None) -> np.ndarray:
    """The paper's D(q0, q) (2, 2) [kg m^2] for zero angular momentum (eq 2).

    Schur complement D = H_qq - H_q0 H_0q / H_00 of the reduced chain; by
    rotational symmetry it does not depend on q0. Symmetric positive definite.
    """
    p = p or PlantParams()
    return _schur_inertia(reduced_inertia(p, q))


def joint_space_bias(q, dq, p: PlantParams | None = None) -> np.ndarray:
    """The paper's N(q0, q, dq) (2,) [N m] for zero angular momentum: D q_dd + N = z (eq 4).

    N = c_q - H_q0 c_0 / H_00 with c the reduced-chain velocity terms evaluated
    at dq0 = :func:`base_rate_zero_momentum`.
    """
    p = p or PlantParams()
    return _schur_bias(p, reduced_inertia(p, q), q, dq)


def _schur_inertia(H: np.ndarray) -> np.ndarray:
    """D (2, 2) from the reduced inertia H (3, 3): see :func:`joint_space_inertia`."""
    return H[1:, 1:] - np.outer(H[1:, 0], H[0, 1:]) / H[0, 0]


def _schur_bias(p: PlantParams, H: np.ndarray, q, dq) -> np.ndarray:
    """N (2,) from the reduced inertia H (3, 3) at q: see :func:`joint_space_bias`."""
    dq = np.asarray(dq, float)
    dq0 = -(H[0, 1:] @ dq) / H[0, 0]
    c = reduced_bias(p, q, np.concatenate([[dq0], dq]))
    return c[1:] - H[1:, 0] * c[0] / H[0, 0]


@functools.lru_cache(maxsize=32)
def _rotor_inertia(p: PlantParams) -> np.ndarray:
    """J_theta = diag(Jm1, Jm2) (2, 2) [kg m^2], read-only, once per parameter set."""
    J = np.diag([p.Jm1, p.Jm2])
    J.flags.writeable = False
    return J


def slow_inertia(q, p: PlantParams | None = None) -> np.ndarray:
    """M(q0, q) = D(q0, q) + J_theta (2, 2) [kg m^2] of the slow (rigid) subsystem, eq 8."""
    p = p or PlantParams()
    return joint_space_inertia(q, p) + _rotor_inertia(p)


def slow_bias(q, dq, p: PlantParams | None = None) -> np.ndarray:
    """C_s(q0, q, dq) (2,) [N m] of eq 8: N of eq 2 with theta_d = q_d; M q_dd + C_s = tau_s."""
    return joint_space_bias(q, dq, p)


def slow_dynamics(q, dq, p: PlantParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(M, C_s)`` of eq 8 at one (q [rad] (2,), dq [rad/s] (2,)): :func:`slow_inertia` and
    :func:`slow_bias` with the reduced inertia computed once; the same values, bit for bit."""
    p = p or PlantParams()
    H = reduced_inertia(p, q)
    return _schur_inertia(H) + _rotor_inertia(p), _schur_bias(p, H, q, dq)


# --------------------------------------------------------------------------------------
# Hot path: constants, derivative, RK4.
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Model:
    """Constants of the hot path, precomputed from PlantParams (see :func:`make_model`)."""

    p: PlantParams
    G00: float
    G11: float
    G22: float
    W01: float
    W02: float
    W12: float
    g: tuple            # CoM coefficients (3,) [m]
    m: tuple            # body masses (4,)
    J: tuple            # body rotational inertias (4,)
    l: tuple            # lever arms (4, 3)
    kernel_constants: tuple = ()    # the constants of the compiled kernel (KERNEL_CONSTANTS)


KERNEL_CONSTANTS = ("G00", "G11", "G22", "W01", "W02", "W12", "K1", "K2", "B1", "B2", "Jm1", "Jm2")
"""Order of the model constants passed to the compiled kernel (``_kernel.c``, enum)."""


@functools.lru_cache(maxsize=32)
def make_model(p: PlantParams) -> Model:
    """Validate p and precompute the scalar constants used by :func:`derivative`.

    A pure function of p (a frozen, hashable dataclass) with an immutable result, so
    computed once per parameter set: every instance and fmi2Reset of the FMU starts from
    the table's defaults. An invalid p raises ValueError each time (not cached)."""
    p.validate()
    m, J, l = lever_arms(p)
    g, u = barycentric_arms(p)
    W = chain_matrix(m, u)
    # plain Python floats: numpy scalars would slow the scalar hot path down
    chain = dict(G00=float(W[0, 0] + J[0]), G11=float(W[1, 1] + J[1]),
                 G22=float(W[2, 2] + J[2]), W01=float(W[0, 1]), W02=float(W[0, 2]),
                 W12=float(W[1, 2]))
    consts = {**chain, **{n: float(getattr(p, n)) for n in KERNEL_CONSTANTS if n not in chain}}
    return Model(p=p, **chain, g=tuple(g.tolist()), m=tuple(m.tolist()),
                 J=tuple(J.tolist()), l=tuple(map(tuple, l.tolist())),
                 kernel_constants=tuple(consts[n] for n in KERNEL_CONSTANTS))


def joint_torques(y, p: PlantParams) -> tuple[float, float]:
    """Joint spring-damper torques z = K (theta - q) + B (theta_d - q_d) [N m] (eqs 1-2)."""
    return (p.K1 * (y[6] - y[1]) + p.B1 * (y[8] - y[4]),
            p.K2 * (y[7] - y[2]) + p.B2 * (y[9] - y[5]))


def derivative(y, tau1, tau2, d1, d2, mdl: Model):
    """State derivative dy/dt (10-tuple) of eqs 1-2 for inputs held constant.

    y = (q0, q1, q2, p0, dq1, dq2, theta1, theta2, dtheta1, dtheta2) [rad, kg m^2/s, rad/s];
    tau = motor torques [N m] (eq 1), d = disturbance torques at the joints [N m].
    """
    q0, q1, q2, p0, v1, v2, t1, t2, dt1, dt2 = y
    p = mdl.p
    s1 = math.sin(q1)
    c1 = math.cos(q1)
    s2 = math.sin(q2)
    c2 = math.cos(q2)
    s12 = math.sin(q1 + q2)
    c12 = math.cos(q1 + q2)
    W01 = mdl.W01
    W02 = mdl.W02
    W12 = mdl.W12
    B = W01 * c1
    C = W02 * c12
    E = W12 * c2
    # dq0 from p0 = sum_ab G_ab w_b (row 0 of T' G T), w = (w0, w0 + v1, w0 + v1 + v2)
    col1 = B + mdl.G11 + E
    col2 = C + E + mdl.G22
    w0 = (p0 - v1 * (col1 + col2) - v2 * col2) / (mdl.G00 + B + C + col1 + col2)
    w1 = w0 + v1
    w2 = w1 + v2
    z1, z2 = joint_torques(y, p)
    zl1 = z1 + d1
    zl2 = z2 + d2
    w0s = w0 * w0
    w1s = w1 * w1
    w2s = w2 * w2
    r0 = -zl1 + W01 * s1 * w1s + W02 * s12 * w2s
    r1 = zl1 - zl2 - W01 * s1 * w0s + W12 * s2 * w2s
    r2 = zl2 - W02 * s12 * w0s - W12 * s2 * w1s
    A = mdl.G00
    D = mdl.G11
    F = mdl.G22
    i00 = D * F - E * E
    i01 = C * E - B * F
    i02 = B * E - C * D
    i11 = A * F - C * C
    i12 = B * C - A * E
    i22 = A * D - B * B
    inv = 1.0 / (A * i00 + B * i01 + C * i02)
    a0 = (i00 * r0 + i01 * r1 + i02 * r2) * inv
    a1 = (i01 * r0 + i11 * r1 + i12 * r2) * inv
    a2 = (i02 * r0 + i12 * r1 + i22 * r2) * inv
    return (w0, v1, v2, 0.0, a1 - a0, a2 - a1, dt1, dt2,
            (tau1 - z1) / p.Jm1, (tau2 - z2) / p.Jm2)


def rk4_step(y, h, tau1, tau2, d1, d2, mdl: Model):
    """One classical RK4 step of length h [s] with the inputs held; returns the new state tuple."""
    f = derivative
    k1 = f(y, tau1, tau2, d1, d2, mdl)
    hh = 0.5 * h
    k2 = f(tuple([a + hh * b for a, b in zip(y, k1)]), tau1, tau2, d1, d2, mdl)
    k3 = f(tuple([a + hh * b for a, b in zip(y, k2)]), tau1, tau2, d1, d2, mdl)
    k4 = f(tuple([a + h * b for a, b in zip(y, k3)]), tau1, tau2, d1, d2, mdl)
    h6 = h / 6.0
    return tuple([a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
                  for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4)])


def substeps(dt: float, max_substep: float) -> tuple[int, float]:
    """Number n and length dt/n [s] of equal RK4 sub-steps covering dt with dt/n <= max_substep."""
    n = max(1, math.ceil(dt / max_substep - 1e-9))
    return n, dt / n


def integrate(y, n, h, tau1, tau2, d1, d2, mdl: Model, kernel=True):
    """n RK4 steps of length h [s] with the inputs held; returns the new state tuple.

    Runs in the compiled kernel when it is loaded (:mod:`fmu_plant.native`) and
    ``kernel`` is true: the same operations in the same order, bit-identical results;
    otherwise (or with ``kernel=False``) :func:`rk4_step` in Python.
    """
    if kernel and _KERNEL is not None and mdl.kernel_constants:
        return _KERNEL.advance(y, n, h, tau1, tau2, d1, d2, mdl.kernel_constants)
    for _ in range(n):
        y = rk4_step(y, h, tau1, tau2, d1, d2, mdl)
    return y


def advance(y, dt, max_substep, tau1, tau2, d1, d2, mdl: Model, kernel=True):
    """Integrate over a communication step dt [s] with inputs held, in equal RK4 sub-steps
    (:func:`substeps`, :func:`integrate`)."""
    n, h = substeps(dt, max_substep)
    return integrate(y, n, h, tau1, tau2, d1, d2, mdl, kernel)


# --------------------------------------------------------------------------------------
# Initial state and outputs.
# --------------------------------------------------------------------------------------
def base_rate(y, mdl: Model) -> float:
    """Base angular rate dq0 [rad/s] of state y, from its momentum p0 (see :func:`derivative`)."""
    q1, q2, p0, v1, v2 = y[1], y[2], y[3], y[4], y[5]
    B = mdl.W01 * math.cos(q1)
    C = mdl.W02 * math.cos(q1 + q2)
    E = mdl.W12 * math.cos(q2)
    col1 = B + mdl.G11 + E
    col2 = C + E + mdl.G22
    return (p0 - v1 * (col1 + col2) - v2 * col2) / (mdl.G00 + B + C + col1 + col2)


def initial_state(q=(0.2, 1.4), theta=(0.2, 1.4), q0=0.0):
    """State tuple at rest (p0 = 0) with the given joint, rotor and base angles [rad]."""
    return (float(q0), float(q[0]), float(q[1]), 0.0, 0.0, 0.0,
            float(theta[0]), float(theta[1]), 0.0, 0.0)


def centre_of_mass(y, base_xy, mdl: Model) -> tuple[float, float]:
    """System centre of mass [m] for state y and base CoM position base_xy [m]."""
    q0, q1, q2 = y[0], y[1], y[2]
    ph = (q0, q0 + q1, q0 + q1 + q2)
    g = mdl.g
    return (base_xy[0] + sum(gi * math.cos(a) for gi, a in zip(g, ph)),
            base_xy[1] + sum(gi * math.sin(a) for gi, a in zip(g, ph)))


OUTPUT_NAMES = ("q1", "q2", "dq1", "dq2", "theta1", "theta2", "dtheta1", "dtheta2", "z1", "z2",
                "x0", "y0", "q0", "dx0", "dy0", "dq0", "xe", "ye", "px", "py", "Lz", "energy")


def output_values(y, rc, mdl: Model) -> tuple:
    """All outputs (docs/design.md, section 4) in the order of OUTPUT_NAMES, for state y and fixed CoM rc [m].

    Base position/velocity follow from the CoM at rest: r0 = rc - sum_i g_i e(phi_i).
    Momentum, angular momentum (about the origin) and kinetic energy are recomputed
    body by body from positions and velocities, independently of the reduction, so
    they are a real check of the model, not an identity. Units: rad, rad/s, N m, m,
    m/s, kg m/s, kg m^2/s, J.
    """
    q0, q1, q2, _, v1, v2, t1, t2, dt1, dt2 = y
    w0 = base_rate(y, mdl)
    w1 = w0 + v1
    w2 = w1 + v2
    p = mdl.p
    a1 = q0 + q1
    a2 = a1 + q2
    c0, s0 = math.cos(q0), math.sin(q0)
    c1, s1 = math.cos(a1), math.sin(a1)
    c2, s2 = math.cos(a2), math.sin(a2)
    g0, g1, g2 = mdl.g
    x0 = rc[0] - g0 * c0 - g1 * c1 - g2 * c2
    y0 = rc[1] - g0 * s0 - g1 * s1 - g2 * s2
    dx0 = g0 * w0 * s0 + g1 * w1 * s1 + g2 * w2 * s2
    dy0 = -(g0 * w0 * c0 + g1 * w1 * c1 + g2 * w2 * c2)
    px = py = Lz = ke = 0.0
    om = (w0, w1, w2, 0.0)
    for k in range(4):
        l0, l1, l2 = mdl.l[k]
        mk = mdl.m[k]
        xk = x0 + l0 * c0 + l1 * c1 + l2 * c2
        yk = y0 + l0 * s0 + l1 * s1 + l2 * s2
        vx = dx0 - l0 * w0 * s0 - l1 * w1 * s1 - l2 * w2 * s2
        vy = dy0 + l0 * w0 * c0 + l1 * w1 * c1 + l2 * w2 * c2
        Jw = mdl.J[k] * om[k]
        px += mk * vx
        py += mk * vy
        Lz += mk * (xk * vy - yk * vx) + Jw
        ke += 0.5 * (mk * (vx * vx + vy * vy) + Jw * om[k])
    # xk, yk of the last body (the payload point) is the tip of link 2
    e1 = t1 - q1
    e2 = t2 - q2
    ke += 0.5 * (p.Jm1 * dt1 * dt1 + p.Jm2 * dt2 * dt2)
    energy = ke + 0.5 * (p.K1 * e1 * e1 + p.K2 * e2 * e2)
    return (q1, q2, v1, v2, t1, t2, dt1, dt2,
            *joint_torques(y, p),
            x0, y0, q0, dx0, dy0, w0, xk, yk, px, py, Lz, energy)


def outputs(y, rc, mdl: Model) -> dict:
    """:func:`output_values` as a dict keyed by OUTPUT_NAMES."""
    return dict(zip(OUTPUT_NAMES, output_values(y, rc, mdl)))
