"""Physics of the plant as pure functions: independent derivation and invariants.

docs/design.md, section 2: the full free-floating model (eqs 1-2), its reduction,
the paper's D(q0, q) and M = D + J_theta (eq 8), momentum and energy invariants,
RK4 order.
"""
import math

import numpy as np
import pytest

from fmu_plant import dynamics as dyn

RNG = np.random.default_rng(20261212)


# pytest-xdist (--dist loadgroup): the sympy derivation (module fixture) is built once.
pytestmark = pytest.mark.xdist_group("plant_physics")


def random_params(rng, payload=True):
    base = dyn.PlantParams()

    def scale(v):
        return float(v * rng.uniform(0.5, 1.5))

    kw = {f: scale(getattr(base, f)) for f in dyn.PlantParams._POSITIVE}
    kw["m_payload"] = float(rng.uniform(0.0, 20.0)) if payload else 0.0
    kw["B1"], kw["B2"] = (float(x) for x in rng.uniform(0.0, 5.0, 2))
    return dyn.PlantParams(**kw)


# ---------------------------------------------------------------- sympy derivation
@pytest.fixture(scope="module")
def sympy_model():
    """Mass matrix and velocity terms of the full 5-DOF model, derived in sympy.

    sympy.physics.mechanics builds the kinematics (frames, points, velocities) and the
    Lagrangian L = T of the free-floating chain; Lagrange's equations are then written out on
    plain symbols q, u = dq/dt:  d/dt(dL/du_i) - dL/dq_i = M a + b  with
    M = d2L/du2 and b_i = sum_j d2L/(du_i dq_j) u_j - dL/dq_i. That is what
    ``LagrangesMethod`` computes (it gives the same M and b to 5e-16, measured), without its
    differentiation and substitution on time functions, which took three times as long."""
    import sympy as sp
    from sympy.physics.mechanics import (
        Lagrangian,
        Particle,
        Point,
        ReferenceFrame,
        RigidBody,
        dynamicsymbols,
        inertia,
    )

    x0, y0, q0, q1, q2 = dynamicsymbols("x0 y0 q0 q1 q2")
    coords = [x0, y0, q0, q1, q2]
    names = ["m0", "J0", "m1", "m2", "J1", "J2", "b0", "L1", "L2", "a1", "a2", "m_payload"]
    P = dict(zip(names, sp.symbols(names, positive=True)))
    N = ReferenceFrame("N")
    O = Point("O")
    O.set_vel(N, 0)
    F0 = N.orientnew("F0", "Axis", [q0, N.z])
    F1 = F0.orientnew("F1", "Axis", [q1, F0.z])
    F2 = F1.orientnew("F2", "Axis", [q2, F1.z])
    base = O.locatenew("base", x0 * N.x + y0 * N.y)
    j1 = base.locatenew("j1", P["b0"] * F0.x)
    c1 = j1.locatenew("c1", P["a1"] * F1.x)
    j2 = j1.locatenew("j2", P["L1"] * F1.x)
    c2 = j2.locatenew("c2", P["a2"] * F2.x)
    tip = j2.locatenew("tip", P["L2"] * F2.x)
    for pt in (base, c1, c2, tip):
        pt.set_vel(N, pt.pos_from(O).dt(N))
    bodies = [
        RigidBody("B0", base, F0, P["m0"], (inertia(F0, 0, 0, P["J0"]), base)),
        RigidBody("B1", c1, F1, P["m1"], (inertia(F1, 0, 0, P["J1"]), c1)),
        RigidBody("B2", c2, F2, P["m2"], (inertia(F2, 0, 0, P["J2"]), c2)),
        Particle("payload", tip, P["m_payload"]),
    ]
    qs = sp.symbols("X0 Y0 Q0 Q1 Q2")
    us = sp.symbols("U0:5")
    L = (Lagrangian(N, *bodies).subs({c.diff(): u for c, u in zip(coords, us)})
         .subs(dict(zip(coords, qs))))
    M = sp.hessian(L, us)
    dL_du = [sp.diff(L, u) for u in us]
    bias = sp.Matrix([sum(sp.diff(dL_du[i], qs[j]) * us[j] for j in range(5))
                      - sp.diff(L, qs[i]) for i in range(5)])
    args = (list(P.values()), qs, us)
    return (sp.lambdify(args, M, "numpy"), sp.lambdify(args, bias, "numpy"), names)


@pytest.mark.parametrize("trial", range(6))
def test_full_model_matches_sympy(sympy_model, trial):
    M_fn, b_fn, names = sympy_model
    rng = np.random.default_rng(trial)
    p = random_params(rng)
    q = rng.uniform(-math.pi, math.pi, 5)
    dq = rng.uniform(-2.0, 2.0, 5)
    pv = [getattr(p, n) for n in names]
    M_ref = np.array(M_fn(pv, q, dq), float)
    b_ref = np.array(b_fn(pv, q, dq), float).ravel()
    M = dyn.mass_matrix_full(p, q)
    b = dyn.bias_full(p, q, dq)
    assert np.linalg.norm(M - M_ref) <= 1e-12 * np.linalg.norm(M_ref)
    assert np.linalg.norm(b - b_ref) <= 1e-12 * np.linalg.norm(b_ref)


def _full_accelerations(p, y, tau_link):
    """Angular accelerations from the full 5-DOF model with the CoM at rest."""
    q0, q1, q2, _, v1, v2 = y[:6]
    mdl = dyn.make_model(p)
    w0 = dyn.base_rate(y, mdl)
    rc = (0.3, -0.2)
    out = dyn.outputs(y, rc, mdl)
    qf = np.array([out["x0"], out["y0"], q0, q1, q2])
    dqf = np.array([out["dx0"], out["dy0"], w0, v1, v2])
    M = dyn.mass_matrix_full(p, qf)
    b = dyn.bias_full(p, qf, dqf)
    acc = np.linalg.solve(M, np.array([0.0, 0.0, 0.0, *tau_link]) - b)
    return acc


@pytest.mark.parametrize("trial", range(5))
def test_reduced_hot_path_equals_full_model(trial):
    """The CoM-eliminated scalar derivative gives the full model's accelerations."""
    rng = np.random.default_rng(100 + trial)
    p = random_params(rng)
    mdl = dyn.make_model(p)
    y = tuple(rng.uniform(-1.5, 1.5, 10))
    tau1, tau2, d1, d2 = rng.uniform(-30, 30, 4)
    f = dyn.derivative(y, tau1, tau2, d1, d2, mdl)
    z1 = p.K1 * (y[6] - y[1]) + p.B1 * (y[8] - y[4])
    z2 = p.K2 * (y[7] - y[2]) + p.B2 * (y[9] - y[5])
    acc = _full_accelerations(p, y, (z1 + d1, z2 + d2))
    # translational accelerations of the base follow from the CoM; compare the joints
    np.testing.assert_allclose(f[4:6], acc[3:5], rtol=1e-10, atol=1e-10)
    # rotor equation (eq 1): Jm theta_dd = tau - z
    assert f[8] == pytest.approx((tau1 - z1) / p.Jm1, rel=1e-14)
    assert f[9] == pytest.approx((tau2 - z2) / p.Jm2, rel=1e-14)
    # the numpy forms of the reduced chain agree with the scalar hot path
    H = dyn.reduced_inertia(p, y[1:3])
    w0 = dyn.base_rate(y, mdl)
    assert f[3] == 0.0                                  # p0 is a first integral
    c = dyn.reduced_bias(p, y[1:3], (w0, y[4], y[5]))
    ddq = np.array(f[4:6])
    ddq0 = -(H[0, 1:] @ ddq + c[0]) / H[0, 0]           # row 0: dp0/dt = 0
    np.testing.assert_allclose(H[1:] @ np.array([ddq0, *ddq]) + c[1:], [z1 + d1, z2 + d2],
                               rtol=1e-10, atol=1e-9)
    # p0 is the angular momentum about the CoM: row 0 of H times the rates
    assert y[3] == pytest.approx(H[0] @ np.array([w0, y[4], y[5]]), rel=1e-12)


@pytest.mark.parametrize("trial", range(20))
def test_mass_matrices_symmetric_positive_definite(trial):
    rng = np.random.default_rng(200 + trial)
    p = random_params(rng)
    qf = rng.uniform(-math.pi, math.pi, 5)
    for M in (dyn.mass_matrix_full(p, qf), dyn.reduced_inertia(p, qf[3:]),
              dyn.joint_space_inertia(qf[3:], p), dyn.slow_inertia(qf[3:], p)):
        np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-12 * np.abs(M).max())
        assert np.linalg.eigvalsh(M).min() > 0.0


def test_joint_space_inertia_is_zero_momentum_kinetic_energy():
    """1/2 dq' D dq equals the body-by-body kinetic energy when the angular momentum is zero."""
    rng = np.random.default_rng(7)
    p = random_params(rng)
    mdl = dyn.make_model(p)
    q = rng.uniform(-2, 2, 2)
    dq = rng.uniform(-1, 1, 2)
    dq0 = dyn.base_rate_zero_momentum(p, q, dq)
    y = (0.4, q[0], q[1], 0.0, dq[0], dq[1], q[0], q[1], 0.0, 0.0)
    out = dyn.outputs(y, (0.0, 0.0), mdl)
    assert abs(out["Lz"]) < 1e-12
    assert out["dq0"] == pytest.approx(dq0, rel=1e-12)
    D = dyn.joint_space_inertia(q, p)
    assert out["energy"] == pytest.approx(0.5 * dq @ D @ dq, rel=1e-12)


def test_slow_model_is_rigid_limit_of_reduced_chain():
    """M q_dd + C_s = tau_s (eq 8) equals the reduced chain with theta = q (rigid joints)."""
    rng = np.random.default_rng(11)
    p = random_params(rng)
    q = rng.uniform(-2, 2, 2)
    dq = rng.uniform(-1, 1, 2)
    tau = rng.uniform(-20, 20, 2)
    dq0 = dyn.base_rate_zero_momentum(p, q, dq)
    H = dyn.reduced_inertia(p, q) + np.diag([0.0, p.Jm1, p.Jm2])
    c = dyn.reduced_bias(p, q, np.array([dq0, *dq]))
    acc = np.linalg.solve(H, np.array([0.0, *tau]) - c)
    acc_slow = np.linalg.solve(dyn.slow_inertia(q, p), tau - dyn.slow_bias(q, dq, p))
    np.testing.assert_allclose(acc_slow, acc[1:], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("trial", range(5))
def test_slow_dynamics_equals_slow_inertia_and_bias_bit_for_bit(trial):
    """slow_dynamics shares one reduced inertia between M and C_s and changes no bit."""
    rng = np.random.default_rng(300 + trial)
    p = random_params(rng)
    q, dq = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)
    M, c_s = dyn.slow_dynamics(q, dq, p)
    assert np.array_equal(M, dyn.slow_inertia(q, p)) and M.flags.writeable
    assert np.array_equal(c_s, dyn.slow_bias(q, dq, p))


# ---------------------------------------------------------------- invariants
def _simulate(p, y, T, h, torques=None, rc=(0.0, 0.0)):
    """RK4 steps of h with the outputs after each: dyn.integrate, i.e. the compiled kernel the
    FMU runs when it is loaded (bit-identical to dyn.rk4_step, tests/test_native_kernels.py),
    else rk4_step itself."""
    mdl = dyn.make_model(p)
    outs = [dyn.outputs(y, rc, mdl)]
    n = round(T / h)
    for k in range(n):
        u = torques[k] if torques is not None else (0.0, 0.0, 0.0, 0.0)
        y = dyn.integrate(y, 1, h, *u, mdl)
        outs.append(dyn.outputs(y, rc, mdl))
    return y, outs


def test_momentum_conserved_under_random_torques():
    p = dyn.PlantParams(m_payload=5.0)
    y = dyn.initial_state()
    mdl = dyn.make_model(p)
    rc = dyn.centre_of_mass(y, (0.0, 0.0), mdl)
    rng = np.random.default_rng(3)
    n = 20000
    # random torques, piecewise constant per 1 ms step, low-passed so the arm moves a lot
    raw = rng.normal(0.0, 20.0, (n, 4))
    torques = np.zeros_like(raw)
    for k in range(1, n):
        torques[k] = 0.995 * torques[k - 1] + 0.1 * raw[k]
    _, outs = _simulate(p, y, 20.0, 1e-3, torques.tolist(), rc)
    px = np.array([o["px"] for o in outs])
    py = np.array([o["py"] for o in outs])
    Lz = np.array([o["Lz"] for o in outs])
    q1 = np.array([o["q1"] for o in outs])
    q0 = np.array([o["q0"] for o in outs])
    assert np.ptp(q1) > 0.5 and np.ptp(q0) > 1e-3      # the robot really moved
    assert np.abs(px).max() < 1e-9
    assert np.abs(py).max() < 1e-9
    assert np.abs(Lz).max() < 1e-9


def test_energy_conserved_without_damping_or_torque():
    """Energy is a model invariant; what is left is RK4's O(h^4) error, shown by its order.

    With springs deflected by 0.3/0.4 rad (joint mode ~25 rad/s) the relative
    drift over 20 s is about 2e-8 at h = 1 ms, 6e-10 at 0.5 ms, 2e-11 at 0.25 ms.
    """
    p = dyn.PlantParams(m_payload=2.0)
    y = dyn.initial_state(q=(0.2, 1.4), theta=(0.5, 1.0))   # deflected springs
    drift = []
    for h in (1e-3, 5e-4):
        _, outs = _simulate(p, y, 20.0, h)
        E = np.array([o["energy"] for o in outs])
        assert E[0] > 1.0
        drift.append(np.abs(E - E[0]).max() / E[0])
    assert drift[1] <= 1e-8
    assert drift[0] / drift[1] > 16.0                   # integration error, not model error


def test_energy_never_increases_with_damping():
    p = dyn.PlantParams(B1=5.0, B2=5.0)
    y = dyn.initial_state(q=(0.2, 1.4), theta=(0.5, 1.0))
    _, outs = _simulate(p, y, 10.0, 1e-3)
    E = np.array([o["energy"] for o in outs])
    assert E[-1] < 0.5 * E[0]                           # damping really dissipates
    assert np.diff(E).max() <= 1e-13 * E[0]


def test_rk4_converges_at_fourth_order():
    p = dyn.PlantParams()
    y0 = dyn.initial_state(q=(0.2, 1.4), theta=(0.6, 0.9))
    mdl = dyn.make_model(p)
    u = (3.0, -2.0, 0.5, 0.0)
    T = 2.0
    ref = dyn.advance(y0, T, 1e-4 / 2, *u, mdl)
    errs = []
    for h in (8e-3, 4e-3, 2e-3):
        y = dyn.advance(y0, T, h, *u, mdl)
        errs.append(np.abs(np.subtract(y, ref)).max())
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    for r in ratios:
        assert 13.0 < r < 19.0, (errs, ratios)


def test_substeps_cover_any_step():
    assert dyn.substeps(1e-3, 1e-3) == (1, 1e-3)
    n, h = dyn.substeps(2.5e-3, 1e-3)
    assert n == 3 and h == pytest.approx(2.5e-3 / 3)
    n, h = dyn.substeps(0.0123, 1e-3)
    assert n == 13 and n * h == pytest.approx(0.0123, rel=1e-15)


@pytest.mark.parametrize("name,value", [("m0", 0.0), ("J1", -1.0), ("K2", 0.0), ("L1", -4.5),
                                        ("B1", -0.1), ("m_payload", -1.0), ("Jm2", 0.0),
                                        ("a2", float("nan"))])
def test_invalid_parameters_name_the_parameter(name, value):
    with pytest.raises(ValueError, match=name):
        dyn.PlantParams(**{name: value}).validate()
