"""Control laws of the flexible-joint space robot controller (Zhou eqs 3, 6, 10-28).

Pure functions; no FMI import, and model-free: nothing here knows the plant's
M or C (``fmu_controller`` never imports ``fmu_plant``).

Conventions: joint 2-vectors (q, dq, e, s, tau, ...) are tuples of two floats
(the controller's hot path is cheaper on Python floats than on tiny numpy
arrays); network quantities are numpy arrays (see :mod:`fmu_controller.rbf`).
Units: angles [rad], rates [rad/s], accelerations [rad/s^2], torques [N m].

Control law (docs/design.md, section 3)::

    e     = q_d - q                                   (10)
    s     = e_d + Lambda e                            (11)
    qr_d  = q_d_d + Lambda e                          (12)
    qr_dd = q_d_dd + Lambda e_d                       (d/dt of 12, e_d from measured dq)
    tau_NN = W' phi(x, c, sigma), x = [q, dq, qr_d, qr_dd]          (20)
    tau_R = gamma ||W|| s / (||s|| + delta)           (25, boundary layer delta)
    tau_s = tau_NN + Kv s + tau_R                     (19)
    tau_f = K_f (dq - dtheta)                         (6)
    tau   = sat(tau_s + tau_f, tau_max)               (3, optional limit)

Sampled-data discretisation (what the FMU does per communication step
[t_k, t_k + h]): the outputs at t_k are computed from the measurements at t_k
(:func:`evaluate`, direct feedthrough, no delay); the network estimates W, c,
sigma are then advanced with the adaptation laws 26-28 by one explicit-Euler
step of length h with the measurements and q_d, s, x held at their t_k values
(:func:`adapt`, i.e. a digital controller sampling at 1/h with zero-order-hold
rates). The discretisation error is O(h).

``enable_nn = False`` leaves the baseline ``tau_s = Kv s`` (no network, no robust
term, no adaptation); ``enable_fast = False`` sets tau_f = 0.
"""
from __future__ import annotations

import math
from dataclasses import field, make_dataclass
from typing import NamedTuple

import numpy as np

from fmu_runtime.table import check_bounds

from . import interface as itf
from . import rbf
from .rbf import Network
from .trajectory import TRAJECTORIES, desired

_PY_TYPES = {"Real": float, "Integer": int, "Boolean": bool}


def _validate(self) -> ControllerParams:
    """Raise ValueError naming the first invalid parameter; return self.

    Each FMU parameter must have its table type (:data:`interface.PARAMETERS`)
    and lie within its bounds (:func:`fmu_runtime.table.check_bounds`); then the
    cross-parameter conditions are checked.
    """
    check_bounds(itf.PARAMETERS, lambda name: getattr(self, name))
    for name in ("x_lo", "x_hi"):
        v = getattr(self, name)
        if len(v) != rbf.N_INPUTS or not all(math.isfinite(a) for a in v):
            raise ValueError(f"parameter {name} must be {rbf.N_INPUTS} finite numbers, got {v!r}")
    if self.trajectory not in TRAJECTORIES:
        raise ValueError(f"parameter trajectory must be one of {sorted(TRAJECTORIES)}, "
                         f"got {self.trajectory!r}")
    if self.width_max < self.width_min:
        raise ValueError(f"parameter width_max must be >= width_min = {self.width_min!r}, "
                         f"got {self.width_max!r}")
    for k, (lo, hi) in enumerate(zip(self.x_lo, self.x_hi)):
        if not hi > lo:
            raise ValueError(f"parameter x_hi must exceed x_lo for input {k} "
                             f"({rbf.INPUT_NAMES[k]}), got [{lo!r}, {hi!r}]")
    return self


ControllerParams = make_dataclass(
    "ControllerParams",
    [(var["name"], _PY_TYPES[var["type"]], field(default=var["start"]))
     for var in itf.PARAMETERS]
    + [("x_lo", tuple, field(default=rbf.X_LO)), ("x_hi", tuple, field(default=rbf.X_HI))],
    frozen=True, namespace={"validate": _validate})
ControllerParams.__module__ = __name__
ControllerParams.__doc__ = """Controller parameters: one field per FMU parameter, plus the network's input domain.

Fields, defaults and bounds come from the one table :data:`fmu_controller.interface.PARAMETERS`.
Gains: Kv [N m s/rad] (eq 19), Lambda [1/s] (eq 11), lam [-] leakage (eqs 26-28),
gamma [-] robust gain (eq 25), K1, K2, K3 [-] adaptation gains (eqs 26-28),
delta [rad/s] boundary layer (eq 25), Kf [N m s/rad] VDFC gain (eq 6),
tau_max [N m] torque limit (0 = none).
Network: n_hidden nodes, seed of the random centres/widths, centres in
[x_lo, x_hi] (8 inputs, see :data:`rbf.INPUT_NAMES`; not an FMU parameter),
widths in [width_min, width_max] x (x_hi - x_lo), widths projected onto >= sigma_min.
Trajectory: 0 paper, 1 constant set-point (q*_target), 2 minimum-jerk
point-to-point from q*_start to q*_target in move_time [s].
K1 defaults to 3, not the reference set's 6: with 6, ||W|| grows until the
robust term's small-signal gain gamma ||W|| / delta destabilises the joint-2
mode (docs/design.md, section 8).
"""


def initial_network(p: ControllerParams) -> Network:
    """W = 0 and random centres/widths for parameters p (see :func:`rbf.initial_network`)."""
    return rbf.initial_network(p.n_hidden, p.seed, p.x_lo, p.x_hi, p.width_min, p.width_max)


def desired_trajectory(t: float, p: ControllerParams):
    """(q_d, q_d_d, q_d_dd) at time t [s] for the trajectory selected by p.trajectory."""
    return desired(t, p.trajectory, (p.q1_start, p.q2_start), (p.q1_target, p.q2_target), p.move_time)


def sliding_surface(qd, dqd, ddqd, q, dq, Lam):
    """Tracking error, sliding variable and reference trajectory (eqs 10-12).

    All arguments are 2-tuples [rad, rad/s, rad/s^2]; Lam = diag(Lambda) [1/s].
    Returns ``(e, s, qr_d, qr_dd)``: e = q_d - q [rad] (10), s = e_d + Lambda e
    [rad/s] (11), qr_d = q_d_d + Lambda e [rad/s] (12), qr_dd = q_d_dd + Lambda e_d
    [rad/s^2] (its derivative, with e_d = q_d_d - dq from the measured dq).
    """
    e1 = qd[0] - q[0]
    e2 = qd[1] - q[1]
    de1 = dqd[0] - dq[0]
    de2 = dqd[1] - dq[1]
    return ((e1, e2),
            (de1 + Lam[0] * e1, de2 + Lam[1] * e2),
            (dqd[0] + Lam[0] * e1, dqd[1] + Lam[1] * e2),
            (ddqd[0] + Lam[0] * de1, ddqd[1] + Lam[1] * de2))


def nn_input(q, dq, qr_d, qr_dd) -> tuple:
    """Network input x = [q1, q2, dq1, dq2, qr_d1, qr_d2, qr_dd1, qr_dd2], 8 floats, unscaled.

    A tuple (the kernel reads it directly; numpy takes it wherever an (8,) array is used).
    """
    return (q[0], q[1], dq[0], dq[1], qr_d[0], qr_d[1], qr_dd[0], qr_dd[1])


def robust_term(s, s_norm: float, w_norm: float, gamma: float, delta: float):
    """Robust torque tau_R = gamma ||W|| s / (||s|| + delta) [N m] (eq 25 with boundary layer delta)."""
    k = gamma * w_norm / (s_norm + delta)
    return (k * s[0], k * s[1])


def slow_torque(tau_nn, s, Kv, tau_r):
    """Slow-subsystem torque tau_s = tau_NN + Kv s + tau_R [N m] (eq 19), Kv = diag gains."""
    return (tau_nn[0] + Kv[0] * s[0] + tau_r[0], tau_nn[1] + Kv[1] * s[1] + tau_r[1])


def fast_torque(dq, dtheta, Kf):
    """VDFC torque tau_f = K_f (dq - dtheta) [N m] (eq 6), Kf = diag gains [N m s/rad]."""
    return (Kf[0] * (dq[0] - dtheta[0]), Kf[1] * (dq[1] - dtheta[1]))


def total_torque(tau_s, tau_f, tau_max: float = 0.0):
    """Motor torque tau = tau_s + tau_f (eq 3), each component clipped to [-tau_max, tau_max] if tau_max > 0."""
    t1 = tau_s[0] + tau_f[0]
    t2 = tau_s[1] + tau_f[1]
    if tau_max > 0.0:
        t1 = min(max(t1, -tau_max), tau_max)
        t2 = min(max(t2, -tau_max), tau_max)
    return (t1, t2)


class ControlOutput(NamedTuple):
    """All controller outputs at one sample (2-tuples [N m] / [rad] / [rad/s]; w_norm [N m])."""

    tau: tuple
    tau_s: tuple
    tau_f: tuple
    tau_nn: tuple
    tau_r: tuple
    qd: tuple
    e: tuple
    s: tuple
    w_norm: float


OUTPUT_NAMES = ("tau1", "tau2", "tau_s1", "tau_s2", "tau_f1", "tau_f2", "tau_nn1", "tau_nn2",
                "tau_r1", "tau_r2", "qd1", "qd2", "e1", "e2", "s1", "s2", "w_norm")


def flatten(out: ControlOutput) -> list:
    """ControlOutput -> list of floats in the order of OUTPUT_NAMES (the FMU's outputs)."""
    return [*out.tau, *out.tau_s, *out.tau_f, *out.tau_nn, *out.tau_r, *out.qd, *out.e, *out.s,
            out.w_norm]


class Sample(NamedTuple):
    """Quantities of one sample that the adaptation step reuses: s (2 floats) [rad/s],
    ||s||, network input x (8 floats), phi (N,), Z (N, m); phi/Z/x are None with the NN off."""

    s: tuple
    s_norm: float
    x: tuple
    phi: np.ndarray
    Z: np.ndarray


_ZERO2 = (0.0, 0.0)


def evaluate(t: float, meas, net: Network, p: ControllerParams):
    """Controller outputs at time t [s] from the measurements and the current estimates.

    ``meas`` = (q1, q2 [rad], dq1, dq2, dtheta1, dtheta2 [rad/s]).
    Returns ``(ControlOutput, Sample)``.
    """
    q = (meas[0], meas[1])
    dq = (meas[2], meas[3])
    qd, dqd, ddqd = desired_trajectory(t, p)
    e, s, qr_d, qr_dd = sliding_surface(qd, dqd, ddqd, q, dq, (p.Lambda1, p.Lambda2))
    s_norm = math.hypot(s[0], s[1])
    if p.enable_nn:
        x = nn_input(q, dq, qr_d, qr_dd)
        phi, Z, tau_nn, w_sq = rbf.hidden_layer(x, net.c, net.sigma, net.W)
        w_norm = math.sqrt(w_sq)
        tau_r = robust_term(s, s_norm, w_norm, p.gamma, p.delta)
    else:
        w_norm = math.sqrt(float(np.vdot(net.W, net.W)))
        x = phi = Z = None
        tau_nn = tau_r = _ZERO2
    tau_s = slow_torque(tau_nn, s, (p.Kv1, p.Kv2), tau_r)
    tau_f = fast_torque(dq, (meas[4], meas[5]), (p.Kf1, p.Kf2)) if p.enable_fast else _ZERO2
    tau = total_torque(tau_s, tau_f, p.tau_max)
    out = ControlOutput(tau, tau_s, tau_f, tau_nn, tau_r, qd, e, s, w_norm)
    return out, Sample(s, s_norm, x, phi, Z)


def adapt(net: Network, sample: Sample, p: ControllerParams, h: float) -> Network:
    """Advance W, c, sigma over one sampling period h [s] (eqs 26-28, explicit Euler, inputs held).

    Returns ``net`` itself when the network is disabled (enable_nn = False).
    """
    if not p.enable_nn:
        return net
    return rbf.euler_step(net, sample.phi, sample.Z, sample.s, sample.s_norm, h,
                          p.K1, p.K2, p.K3, p.lam, p.adapt_centres, p.adapt_widths, p.sigma_min)
