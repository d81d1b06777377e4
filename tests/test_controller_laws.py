"""Tests of the controller's pure laws (fmu_controller.trajectory, .rbf, .laws), no FMU."""
from __future__ import annotations

import ast
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fmu_controller import laws, rbf, trajectory

REPO = Path(__file__).resolve().parent.parent
P = laws.ControllerParams()


# ----------------------------------------------------------------------------- trajectories
def _fd(fun, t, h=1e-5):
    a = np.array(fun(t + h))
    b = np.array(fun(t - h))
    return (a - b) / (2 * h)


TRAJ = {
    "paper": lambda t: trajectory.desired(t, trajectory.PAPER),
    "constant": lambda t: trajectory.desired(t, trajectory.CONSTANT, target=(0.7, -0.3)),
    "p2p": lambda t: trajectory.desired(t, trajectory.POINT_TO_POINT, start=(0.2, 1.4),
                                        target=(1.0, 0.5), move_time=4.0),
}


@pytest.mark.parametrize("kind", sorted(TRAJ))
@pytest.mark.parametrize("t", [0.3, 1.1, 2.0, 3.7, 7.9, 13.3, 19.5])
def test_trajectory_derivatives_match_finite_differences(kind, t):
    fun = TRAJ[kind]
    q, dq, ddq = (np.array(a) for a in fun(t))
    np.testing.assert_allclose(dq, _fd(lambda u: fun(u)[0], t), rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(ddq, _fd(lambda u: fun(u)[1], t), rtol=1e-7, atol=1e-9)


def test_paper_trajectory_values():
    q, dq, ddq = trajectory.paper(0.0)
    assert q == pytest.approx((0.0, math.pi / 2)) and dq == (0.0, -0.0) and ddq == (0.0, -0.0)
    q, dq, _ = trajectory.paper(20.0)          # end of the paper's 20 s run: (pi, -pi/2)
    assert q == pytest.approx((math.pi, -math.pi / 2), abs=1e-12)
    assert dq == pytest.approx((0.0, 0.0), abs=1e-12)


def test_point_to_point_is_rest_to_rest_and_holds():
    start, target, T = (0.2, 1.4), (1.0, 0.5), 4.0
    f = lambda t: trajectory.point_to_point(t, start, target, T)  # noqa: E731
    for t in (-1.0, 0.0):
        assert f(t) == (start, (0.0, 0.0), (0.0, 0.0))
    for t in (T, T + 3.0):
        q, dq, ddq = f(t)
        assert q == pytest.approx(target) and dq == (0.0, 0.0) and ddq == pytest.approx((0.0, 0.0))
    q, dq, _ = f(T / 2)                        # symmetric: half-way at half time, peak speed 1.875 d/T
    assert q == pytest.approx(tuple((a + b) / 2 for a, b in zip(start, target)))
    assert dq == pytest.approx(tuple(1.875 * (b - a) / T for a, b in zip(start, target)))


def test_unknown_trajectory_is_rejected():
    with pytest.raises(ValueError, match="trajectory"):
        trajectory.desired(0.0, 7)


# ----------------------------------------------------------------------------- sliding surface
def test_sliding_surface_eqs_10_12_and_reference_acceleration():
    # measured motion q(t) (smooth, known), desired paper trajectory, Lambda = diag(5, 3)
    lam = (5.0, 3.0)
    qm = lambda t: (0.2 + 0.1 * math.sin(t), 1.4 - 0.05 * t * t)      # noqa: E731
    dqm = lambda t: (0.1 * math.cos(t), -0.1 * t)                      # noqa: E731

    def at(t):
        qd, dqd, ddqd = trajectory.paper(t)
        return laws.sliding_surface(qd, dqd, ddqd, qm(t), dqm(t), lam)

    t = 1.3
    e, s, qr_d, qr_dd = at(t)
    qd, dqd, _ = trajectory.paper(t)
    for i in range(2):
        assert e[i] == pytest.approx(qd[i] - qm(t)[i])                              # (10)
        assert s[i] == pytest.approx(dqd[i] - dqm(t)[i] + lam[i] * e[i])           # (11)
        assert qr_d[i] == pytest.approx(dqd[i] + lam[i] * e[i])                    # (12)
        assert s[i] == pytest.approx(qr_d[i] - dqm(t)[i])                          # s = qr_d - dq
    # qr_dd is the time derivative of qr_d when dq is the derivative of q
    np.testing.assert_allclose(qr_dd, _fd(lambda u: at(u)[2], t), rtol=1e-7, atol=1e-9)


# ----------------------------------------------------------------------------- RBF network
def _random_point(seed=3, n=35):
    net = rbf.initial_network(n, seed)
    rng = np.random.default_rng(seed + 100)
    lo, hi = np.array(rbf.X_LO), np.array(rbf.X_HI)
    x = lo + (hi - lo) * rng.random(rbf.N_INPUTS)
    W = rng.normal(size=(n, 2))
    return x, rbf.Network(W, net.c, net.sigma)


def test_phi_formula_and_nn_output_eq_20():
    x, net = _random_point()
    expect = np.exp(-np.sum((x - net.c) ** 2 / (2 * net.sigma ** 2), axis=1))
    np.testing.assert_allclose(rbf.phi(x, net.c, net.sigma), expect, rtol=1e-14)
    np.testing.assert_allclose(rbf.nn_output(net.W, expect), net.W.T @ expect, rtol=1e-14)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_H_and_Q_match_finite_differences(seed):
    """H = d phi / d c and Q = d phi / d sigma (eq 22) against central differences, 1e-7 relative."""
    x, net = _random_point(seed, n=12)
    c, sigma = net.c, net.sigma
    H = rbf.H_matrix(x, c, sigma)
    Q = rbf.Q_matrix(x, c, sigma)
    n, m = c.shape
    assert H.shape == Q.shape == (n * m, n)
    H_fd = np.zeros_like(H)
    Q_fd = np.zeros_like(Q)
    for r in range(n * m):
        j, k = divmod(r, m)
        for arr, out in ((c, H_fd), (sigma, Q_fd)):
            eps = 1e-6 * max(1.0, abs(arr[j, k]))
            plus, minus = arr.copy(), arr.copy()
            plus[j, k] += eps
            minus[j, k] -= eps
            args_p = (plus, sigma) if arr is c else (c, plus)
            args_m = (minus, sigma) if arr is c else (c, minus)
            out[r] = (rbf.phi(x, *args_p) - rbf.phi(x, *args_m)) / (2 * eps)
    for A, A_fd in ((H, H_fd), (Q, Q_fd)):
        scale = np.abs(A).max()
        assert scale > 1e-3
        err = np.abs(A - A_fd).max() / scale
        assert err < 1e-7, err
        # only the block of node j is nonzero in column j (paper's layout)
        mask = np.repeat(np.eye(n, dtype=bool), m, axis=0)
        assert not A[~mask].any()


def test_taylor_expansion_eq_22():
    """phi(c + dc, sigma + ds) - phi(c, sigma) = H' dc + Q' ds + O(|d|^2)."""
    x, net = _random_point(5, n=10)
    rng = np.random.default_rng(0)
    dc0 = rng.normal(size=net.c.shape)
    ds0 = rng.normal(size=net.sigma.shape) * 0.1
    H = rbf.H_matrix(x, net.c, net.sigma)
    Q = rbf.Q_matrix(x, net.c, net.sigma)
    errs = []
    for eps in (1e-2, 5e-3):
        dc, ds = eps * dc0, eps * ds0
        d = rbf.phi(x, net.c + dc, net.sigma + ds) - rbf.phi(x, net.c, net.sigma)
        errs.append(np.linalg.norm(d - H.T @ dc.ravel() - Q.T @ ds.ravel()))
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.1)   # second-order remainder


def test_adaptation_rates_eqs_26_28_against_paper_matrices():
    x, net = _random_point(7, n=9)
    s = np.array([0.3, -0.7])
    sn = float(np.linalg.norm(s))
    K1, K2, K3, lam = 6.0, 0.1, 0.2, 0.3
    phi_, Z = rbf.gaussian(x, net.c, net.sigma)
    W_d, c_d, s_d = rbf.adaptation_rates(net, phi_, Z, s, sn, K1, K2, K3, lam)
    H = rbf.H_matrix(x, net.c, net.sigma)
    Q = rbf.Q_matrix(x, net.c, net.sigma)
    np.testing.assert_allclose(W_d, K1 * (np.outer(phi_, s) - lam * sn * net.W), rtol=1e-13)
    np.testing.assert_allclose(c_d.ravel(), K2 * (H @ net.W @ s - lam * sn * net.c.ravel()),
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(s_d.ravel(), K3 * (Q @ net.W @ s - lam * sn * net.sigma.ravel()),
                               rtol=1e-12, atol=1e-15)
    # the Euler step is X + h X_d
    h = 1e-3
    new = rbf.euler_step(net, phi_, Z, s, sn, h, K1, K2, K3, lam, sigma_min=1e-9)
    for X, Xd, Xn in zip(net, (W_d, c_d, s_d), new):
        np.testing.assert_allclose(Xn, X + h * Xd, rtol=1e-14, atol=1e-16)
    # switches
    off = rbf.euler_step(net, phi_, Z, s, sn, h, K1, K2, K3, lam, adapt_centres=False, adapt_widths=False)
    assert off.c is net.c and off.sigma is net.sigma
    np.testing.assert_allclose(off.W, new.W, rtol=0, atol=0)
    only_c = rbf.euler_step(net, phi_, Z, s, sn, h, K1, K2, K3, lam, adapt_widths=False)
    assert only_c.sigma is net.sigma and np.array_equal(only_c.c, new.c)
    only_s = rbf.euler_step(net, phi_, Z, s, sn, h, K1, K2, K3, lam, adapt_centres=False)
    assert only_s.c is net.c and np.array_equal(only_s.sigma, new.sigma)


def test_initial_network_domain_and_seed():
    a = rbf.initial_network(35, 4)
    b = rbf.initial_network(35, 4)
    c = rbf.initial_network(35, 5)
    assert all(np.array_equal(u, v) for u, v in zip(a, b))
    assert not np.array_equal(a.c, c.c)
    assert a.W.shape == (35, 2) and not a.W.any()
    lo, hi = np.array(rbf.X_LO), np.array(rbf.X_HI)
    assert a.c.shape == a.sigma.shape == (35, 8)
    assert (a.c >= lo).all() and (a.c <= hi).all()
    assert (a.sigma >= 0.5 * (hi - lo)).all() and (a.sigma <= 1.5 * (hi - lo)).all()


# ----------------------------------------------------------------------------- adaptation behaviour
_LO, _HI = np.array(rbf.X_LO), np.array(rbf.X_HI)
_W8 = 2 * np.pi / 10 * np.array([1, 2, 1, 3, 2, 1, 1, 2])


def _x_path(t):
    """A fixed smooth periodic (10 s) path through the network's input domain."""
    return (_LO + _HI) / 2 + 0.3 * (_HI - _LO) * np.sin(_W8 * t + 0.7 * np.arange(8))


def _f_known(x):
    """A known smooth 'unknown model' f(x) (2,) [N m]."""
    return np.array([2 * np.sin(x[0]) + 1.5 * x[2] * x[4] - x[6],
                     1.0 + np.cos(x[1]) * x[5] + 0.5 * x[7] + x[3]])


def test_adaptation_drives_approximation_error_down():
    """Driven by the approximation error (s := f - tau_NN), the laws make tau_NN follow f."""
    net = rbf.initial_network(35, 1)
    h, n = 2e-3, 5000                      # 10 s periods
    rms = []
    for period in range(4):
        acc = 0.0
        for k in range(n):
            x = _x_path((period * n + k) * h)
            phi_, Z = rbf.gaussian(x, net.c, net.sigma)
            err = _f_known(x) - rbf.nn_output(net.W, phi_)
            acc += float(err @ err)
            net = rbf.euler_step(net, phi_, Z, err, float(np.linalg.norm(err)), h,
                                 P.K1, P.K2, P.K3, P.lam)
        rms.append(math.sqrt(acc / (2 * n)))
    f_rms = math.sqrt(np.mean([_f_known(_x_path(t)) ** 2 for t in np.arange(0, 10, 0.01)]))
    assert f_rms > 1.0                     # the error of the untrained network (W = 0)
    assert rms[-1] < 0.02 * f_rms, (f_rms, rms)
    assert rms[-1] < rms[0] and rms[-1] < 1.1 * rms[1]
    assert np.isfinite(net.c).all() and (net.sigma > 0).all()


def test_leakage_keeps_weights_bounded():
    """With lam > 0: ||W|| <= sqrt(N)/lam under any s (Euler step with h K1 lam ||s|| < 1)."""
    rng = np.random.default_rng(11)
    n_hidden, h = 35, 1e-3
    bound = math.sqrt(n_hidden) / P.lam
    norms = {}
    for lam in (P.lam, 0.0):
        net = rbf.initial_network(n_hidden, 2)
        peak = 0.0
        for _ in range(20000):
            x = _LO + (_HI - _LO) * rng.random(8)
            s = np.array([20.0, -10.0]) + 30.0 * rng.normal(size=2)      # biased, persistent
            phi_, Z = rbf.gaussian(x, net.c, net.sigma)
            net = rbf.euler_step(net, phi_, Z, s, float(np.linalg.norm(s)), h,
                                 P.K1, P.K2, P.K3, lam)
            peak = max(peak, float(np.linalg.norm(net.W)))
        norms[lam] = peak
        assert np.isfinite(net.c).all() and np.isfinite(net.sigma).all()
    assert norms[P.lam] <= bound, norms
    assert norms[0.0] > 3 * bound, norms   # without leakage the same signal makes W drift


# ----------------------------------------------------------------------------- torques and switches
def _meas():
    return (0.25, 1.3, 0.05, -0.02, 0.07, -0.05)


def _trained_net(p=P):
    net = laws.initial_network(p)
    rng = np.random.default_rng(0)
    return rbf.Network(rng.normal(size=net.W.shape), net.c, net.sigma)


def test_evaluate_composes_eqs_3_6_19_20_25():
    net = _trained_net()
    t = 1.7
    out, smp = laws.evaluate(t, _meas(), net, P)
    q, dq, dth = _meas()[:2], _meas()[2:4], _meas()[4:]
    qd, dqd, ddqd = trajectory.paper(t)
    e, s, qr_d, qr_dd = laws.sliding_surface(qd, dqd, ddqd, q, dq, (P.Lambda1, P.Lambda2))
    x = np.array([*q, *dq, *qr_d, *qr_dd])
    tau_nn = net.W.T @ rbf.phi(x, net.c, net.sigma)
    wn = np.linalg.norm(net.W)
    sn = np.linalg.norm(s)
    tau_r = P.gamma * wn * np.array(s) / (sn + P.delta)
    tau_s = tau_nn + P.Kv1 * np.array(s) + tau_r
    tau_f = P.Kf1 * (np.array(dq) - np.array(dth))
    np.testing.assert_allclose(out.tau_nn, tau_nn, rtol=1e-13)
    np.testing.assert_allclose(out.tau_r, tau_r, rtol=1e-13)
    np.testing.assert_allclose(out.tau_s, tau_s, rtol=1e-13)
    np.testing.assert_allclose(out.tau_f, tau_f, rtol=1e-13)
    np.testing.assert_allclose(out.tau, tau_s + tau_f, rtol=1e-13)
    assert out.w_norm == pytest.approx(wn, rel=1e-14)
    assert out.e == e and out.s == s and out.qd == qd
    np.testing.assert_array_equal(smp.x, x)


def test_robust_term_boundary_layer():
    s0 = (0.0, 0.0)
    assert laws.robust_term(s0, 0.0, 3.0, 45.0, 1.0) == (0.0, 0.0)       # no 0/0 at s = 0
    for mag in (1e-3, 0.1, 1.0, 10.0, 1e4):
        s = (0.6 * mag, -0.8 * mag)
        r = laws.robust_term(s, mag, 2.0, 45.0, 1.0)
        assert math.hypot(*r) <= 45.0 * 2.0                               # |tau_R| < gamma ||W||
    r = laws.robust_term((6e3, -8e3), 1e4, 2.0, 45.0, 1.0)                # -> gamma ||W|| s/||s||
    assert r == pytest.approx((0.6 * 90.0, -0.8 * 90.0), rel=1e-3)


def test_switches_and_torque_limit():
    net = _trained_net()
    t = 0.9
    base, _ = laws.evaluate(t, _meas(), net, replace(P, enable_nn=False))
    assert base.tau_nn == (0.0, 0.0) and base.tau_r == (0.0, 0.0)
    assert base.tau_s == pytest.approx(tuple(P.Kv1 * s for s in base.s))
    smp = laws.evaluate(t, _meas(), net, replace(P, enable_nn=False))[1]
    assert laws.adapt(net, smp, replace(P, enable_nn=False), 1e-3) is net
    slow, _ = laws.evaluate(t, _meas(), net, replace(P, enable_fast=False))
    assert slow.tau_f == (0.0, 0.0) and slow.tau == slow.tau_s
    full, _ = laws.evaluate(t, _meas(), net, P)
    lim = 0.5 * max(abs(full.tau[0]), abs(full.tau[1]))
    limited, _ = laws.evaluate(t, _meas(), net, replace(P, tau_max=lim))
    assert max(abs(limited.tau[0]), abs(limited.tau[1])) == pytest.approx(lim)
    assert limited.tau_s == full.tau_s                                   # parts are unlimited
    for full_i, lim_i in zip(full.tau, limited.tau):
        assert lim_i == pytest.approx(max(-lim, min(lim, full_i)))


# ----------------------------------------------------------------------------- parameters
@pytest.mark.parametrize("name, value", [
    ("Kv1", -1.0), ("Kv2", -0.1), ("Lambda1", 0.0), ("Lambda2", -5.0), ("lam", -0.3),
    ("gamma", -45.0), ("n_hidden", 0), ("n_hidden", -3), ("K1", -6.0), ("K2", -0.1), ("K3", -1.0),
    ("delta", 0.0), ("delta", -1.0), ("Kf1", -10.0), ("Kf2", -1.0), ("seed", -1), ("tau_max", -1.0),
    ("trajectory", 3), ("move_time", 0.0), ("width_min", 0.0), ("width_max", -1.0),
    ("sigma_min", 0.0), ("Kv1", float("nan")), ("gamma", float("inf")),
])
def test_invalid_parameters_are_named(name, value):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        replace(P, **{name: value}).validate()


def test_defaults_are_paper_values():
    p = laws.ControllerParams().validate()
    assert (p.Kv1, p.Kv2, p.Lambda1, p.Lambda2, p.lam, p.gamma, p.n_hidden) == (25, 25, 5, 5, 0.3, 45, 35)
    # K1 = 3, not the reference set's 6: deliberate, measured (docs/design.md, section 8)
    assert (p.K1, p.K2, p.K3, p.delta, p.Kf1, p.Kf2) == (3, 0.1, 0.1, 1, 10, 10)
    assert p.enable_fast and p.enable_nn and p.adapt_centres and p.adapt_widths and p.tau_max == 0


# ----------------------------------------------------------------------------- model-free
def test_controller_package_never_imports_the_plant():
    for path in (REPO / "fmu_controller").glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            assert not any(n.split(".")[0] == "fmu_plant" for n in names), (path, names)
    code = ("import sys; import fmu_controller.laws, fmu_controller.rbf, fmu_controller.trajectory, "
            "fmu_controller.interface, fmu_controller.FlexJointController; "
            "assert 'fmu_plant' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)


def test_flattened_outputs_follow_the_fmu_interface_order():
    from fmu_controller import interface, laws

    assert laws.OUTPUT_NAMES == tuple(v["name"] for v in interface.OUTPUTS)
