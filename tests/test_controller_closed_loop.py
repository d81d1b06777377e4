"""Closed loops in-process: the controller's pure laws with the plant's own models.

The test imports both packages; the controller code does not import the plant.
The controller is run as the FMU runs it: a sampled-data law at h = 1 ms
(outputs from the sample at t_k, explicit-Euler adaptation over [t_k, t_k + h]),
with the torque held over each step while the plant is integrated by RK4.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fmu_controller import laws
from fmu_plant import dynamics as dyn

H = 1e-3
T_END = 20.0


def _rms_error(ts, es, t_from=2.0):
    ts = np.asarray(ts)
    es = np.asarray(es)
    m = ts >= t_from - 1e-12
    return math.sqrt(float(np.mean(es[m] ** 2)))


def run_rigid(p: laws.ControllerParams, t_end=T_END, h=H):
    """Slow (rigid, eq 8) model M(q) q_dd + C_s(q, dq) = tau_s under the controller's tau_s."""
    pp = dyn.PlantParams()

    def acc(q, dq, tau):
        # q_dd = M^-1 (tau - C_s), the 2 x 2 inverse written out (np.linalg.solve costs
        # as much as eq 8's terms themselves for a matrix this small)
        M, c_s = dyn.slow_dynamics(q, dq, pp)
        (m00, m01), (m10, m11) = M.tolist()
        r0, r1 = (tau - c_s).tolist()
        det = m00 * m11 - m01 * m10
        return np.array([(m11 * r0 - m01 * r1) / det, (m00 * r1 - m10 * r0) / det])

    net = laws.initial_network(p)
    q, dq = np.array([0.2, 1.4]), np.zeros(2)
    ts, es = [], []
    for k in range(int(round(t_end / h))):
        t = k * h
        out, sample = laws.evaluate(t, (q[0], q[1], dq[0], dq[1], dq[0], dq[1]), net, p)
        ts.append(t)
        es.append(out.e)
        net = laws.adapt(net, sample, p, h)
        tau = np.array(out.tau_s)
        k1q, k1v = dq, acc(q, dq, tau)
        k2q, k2v = dq + 0.5 * h * k1v, acc(q + 0.5 * h * k1q, dq + 0.5 * h * k1v, tau)
        k3q, k3v = dq + 0.5 * h * k2v, acc(q + 0.5 * h * k2q, dq + 0.5 * h * k2v, tau)
        k4q, k4v = dq + h * k3v, acc(q + h * k3q, dq + h * k3v, tau)
        q = q + h / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        dq = dq + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
    return np.array(ts), np.array(es), net


def run_flexible(p: laws.ControllerParams, pp=None, t_end=T_END, h=H):
    """Full flexible-joint free-floating model (eqs 1-2) under tau = tau_s + tau_f."""
    mdl = dyn.make_model(pp or dyn.PlantParams())
    net = laws.initial_network(p)
    y = dyn.initial_state()
    ts, es, lag = [], [], []
    for k in range(int(round(t_end / h))):
        t = k * h
        out, sample = laws.evaluate(t, (y[1], y[2], y[4], y[5], y[8], y[9]), net, p)
        ts.append(t)
        es.append(out.e)
        lag.append((y[6] - y[1], y[7] - y[2]))
        net = laws.adapt(net, sample, p, h)
        y = dyn.advance(y, h, 1e-3, out.tau[0], out.tau[1], 0.0, 0.0, mdl)
        if not all(map(math.isfinite, y)) or abs(y[1]) > 50:
            break
    return np.array(ts), np.array(es), np.array(lag), net


def test_rigid_closed_loop_tracks_the_paper_trajectory():
    p = laws.ControllerParams()
    ts, es, net = run_rigid(p)
    rms = _rms_error(ts, es)
    assert rms < 0.01, rms
    assert np.isfinite(net.W).all() and np.linalg.norm(net.W) < math.sqrt(p.n_hidden) / p.lam


def test_flexible_closed_loop_with_vdfc_tracks_and_nn_helps():
    p = laws.ControllerParams()
    ts, es, lag, _ = run_flexible(p)
    assert ts[-1] == pytest.approx(T_END - H)
    rms_nn = _rms_error(ts, es)
    assert rms_nn < 0.01, rms_nn
    # rotor follows the link after the transient (VDFC, Fig. 4)
    assert np.abs(lag[ts >= 5.0]).max() < 0.05
    ts_b, es_b, _, _ = run_flexible(replace(p, enable_nn=False))
    rms_base = _rms_error(ts_b, es_b)
    assert rms_nn < 0.7 * rms_base, (rms_nn, rms_base)


def test_flexible_closed_loop_without_vdfc_and_without_damping_diverges():
    """docs/design.md, section 3: with tau_f off and B = 0 the loop is unstable; with B = 5 it
    tracks again."""
    p = replace(laws.ControllerParams(), enable_fast=False)
    ts, es, _, _ = run_flexible(p, t_end=10.0)
    assert ts[-1] < 9.9 or np.abs(es[-1]).max() > 1.0
    ts, es, _, _ = run_flexible(p, dyn.PlantParams(B1=5.0, B2=5.0))
    assert ts[-1] == pytest.approx(T_END - H)
    assert _rms_error(ts, es) < 0.05
