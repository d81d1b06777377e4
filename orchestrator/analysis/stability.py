"""Linearised stability of the closed loop (why the paper's tau_f-off case cannot work).

Composes the plant's and the controller's pure functions; it writes no new
physics beyond the per-joint characteristic polynomial of docs/design.md, section 3.

1. Per joint, decoupled and linearised about a configuration (link inertia D =
   diagonal entry of the paper's D(q0, q), eq 2), with tau = -Kv (s + Lambda) q
   + Kf s (q - theta) (eqs 6, 11, 19 with the network at W = 0) and the joint
   spring-damper K + B s (eqs 1, 2)::

       D Jm s^4 + (D Kf + (D + Jm) B) s^3 + ((D + Jm) K + B Kv) s^2
               + Kv (K + B Lambda) s + K Kv Lambda = 0

   With Kf = 0 and B = 0 the s^3 coefficient vanishes: the roots sum to zero
   while not all lie on the imaginary axis (the s^1 coefficient is not zero), so
   some root has a positive real part for every gain choice.
2. Frozen-time eigenvalues of the full nonlinear coupled closed loop (plant
   eqs 1-2 with the free base, controller eqs 6, 10-12, 19 with W = 0), by a
   central-difference Jacobian at a point of the desired trajectory.
"""
from __future__ import annotations

import numpy as np

from fmu_controller import laws
from fmu_plant import dynamics as dyn
from orchestrator.analysis.inprocess import MEASURED


def joint_polynomial(D: float, Jm: float, K: float, B: float, Kv: float, Lam: float,
                     Kf: float) -> np.ndarray:
    """Coefficients [a4, a3, a2, a1, a0] of the per-joint closed-loop polynomial (SI units)."""
    return np.array([D * Jm, D * Kf + (D + Jm) * B, (D + Jm) * K + B * Kv,
                     Kv * (K + B * Lam), K * Kv * Lam])


def hurwitz(a) -> tuple[bool, str]:
    """Routh-Hurwitz test of a quartic a4 s^4 + ... + a0; returns (stable, reason)."""
    a4, a3, a2, a1, a0 = (float(x) for x in a)
    if min(a) <= 0.0:
        names = ["s^4", "s^3", "s^2", "s^1", "s^0"]
        bad = [n for n, x in zip(names, a) if x <= 0.0]
        return False, (f"coefficient of {', '.join(bad)} is {'zero' if a3 == 0 else 'not > 0'}"
                       + ("; the roots sum to -a3/a4 = 0, so a root has Re >= 0 (and since "
                          "a1 != 0 not all roots are imaginary: Re > 0)" if a3 == 0 else ""))
    h2 = a3 * a2 - a4 * a1
    if h2 <= 0.0:
        return False, f"Hurwitz determinant a3 a2 - a4 a1 = {h2:.4g} <= 0"
    h3 = h2 * a1 - a3 * a3 * a0
    if h3 <= 0.0:
        return False, f"Hurwitz determinant (a3 a2 - a4 a1) a1 - a3^2 a0 = {h3:.4g} <= 0"
    return True, "all Hurwitz conditions hold"


def joint_analysis(plant: dyn.PlantParams, ctrl: laws.ControllerParams, q) -> list[dict]:
    """Per-joint polynomial, roots and verdict at configuration q (2,) [rad]."""
    D = dyn.joint_space_inertia(q, plant)
    Kf = (ctrl.Kf1, ctrl.Kf2) if ctrl.enable_fast else (0.0, 0.0)
    out = []
    for i in range(2):
        a = joint_polynomial(D[i, i], (plant.Jm1, plant.Jm2)[i], (plant.K1, plant.K2)[i],
                             (plant.B1, plant.B2)[i], (ctrl.Kv1, ctrl.Kv2)[i],
                             (ctrl.Lambda1, ctrl.Lambda2)[i], Kf[i])
        roots = np.roots(a)
        stable, reason = hurwitz(a)
        out.append(dict(joint=i + 1, D=float(D[i, i]), coefficients=a.tolist(),
                        roots=roots, max_real=float(roots.real.max()), stable=stable,
                        reason=reason))
    return out


_S = {name: i for i, name in enumerate(dyn.STATE_NAMES)}
# the states of the linearisation: all but q0 (cyclic) and p0 (conserved)
_IDX = [i for name, i in _S.items() if name not in ("q0", "p0")]


def frozen_time_eigenvalues(plant: dyn.PlantParams, ctrl: laws.ControllerParams, t: float,
                            eps: float = 1e-6) -> np.ndarray:
    """Eigenvalues of the closed loop linearised at the desired state at time t [s].

    The point: q = qd(t), dq = qd_d(t), theta = q + z/K with the rigid-model
    torque (so the springs carry the feed-forward), dtheta = dq, base at rest
    with zero momentum. The controller is evaluated with W = 0 (tau_NN = tau_R = 0),
    i.e. Kv s + tau_f. q0 (cyclic) and p0 (conserved) are left out: 8 eigenvalues.
    """
    mdl = dyn.make_model(plant)
    net = laws.initial_network(ctrl)
    net = net._replace(W=np.zeros_like(net.W))
    qd, dqd, ddqd = laws.desired_trajectory(t, ctrl)
    q, dq = np.array(qd), np.array(dqd)
    z = dyn.slow_inertia(q, plant) @ np.array(ddqd) + dyn.slow_bias(q, dq, plant)
    theta = q + z / np.array([plant.K1, plant.K2])
    x0 = np.zeros(len(dyn.STATE_NAMES))
    for name, value in (("q1", q[0]), ("q2", q[1]), ("dq1", dq[0]), ("dq2", dq[1]),
                        ("theta1", theta[0]), ("theta2", theta[1]),
                        ("dtheta1", dq[0]), ("dtheta2", dq[1])):
        x0[_S[name]] = value

    def F(x):
        meas = tuple(x[i] for i in MEASURED)
        out, _ = laws.evaluate(t, meas, net, ctrl)
        return np.array(dyn.derivative(tuple(x), out.tau[0], out.tau[1], 0.0, 0.0, mdl))

    J = np.zeros((len(_IDX), len(_IDX)))
    for j, k in enumerate(_IDX):
        dx = np.zeros(len(dyn.STATE_NAMES))
        dx[k] = eps
        J[:, j] = (F(x0 + dx) - F(x0 - dx))[_IDX] / (2 * eps)
    return np.linalg.eigvals(J)


def analyse(plant: dyn.PlantParams, ctrl: laws.ControllerParams,
            times=(0.0, 5.0, 10.0, 15.0)) -> dict:
    """Both analyses along the desired trajectory; 'stable' needs all to be stable."""
    per_t = []
    for t in times:
        qd, _, _ = laws.desired_trajectory(t, ctrl)
        joints = joint_analysis(plant, ctrl, qd)
        ev = frozen_time_eigenvalues(plant, ctrl, t)
        per_t.append(dict(t=t, joints=joints, eigenvalues=ev, max_real=float(ev.real.max())))
    stable = all(j["stable"] for p in per_t for j in p["joints"]) and \
        all(p["max_real"] < 0 for p in per_t)
    return dict(stable=stable, points=per_t)
