"""Radial-basis-function network of the slow-subsystem controller (Zhou eqs 17-28).

Pure functions on numpy arrays; no FMI import.

Shapes and symbols (N hidden nodes, m = 8 inputs, 2 outputs):

* ``x``      (m,)   network input, see :data:`INPUT_NAMES`: ``x = [q, dq, qr_d, qr_dd]``
  (units rad, rad/s, rad/s, rad/s^2 -- the inputs are used unscaled; the
  centres and widths carry the units of their input).
* ``c``      (N, m) centres c_jk, one per node j and input k.
* ``sigma``  (N, m) widths sigma_jk > 0, one per node and input.
* ``W``      (N, 2) output weights [N m], ``tau_NN = W' phi`` (eq 20).
* ``phi``    (N,)   Gaussian hidden layer
  ``phi_j = exp(-sum_k (x_k - c_jk)^2 / (2 sigma_jk^2))`` (docs/design.md, section 3).
* ``Z``      (N, m) normalised distances ``(x_k - c_jk) / sigma_jk``.

The paper's H and Q (eq 22) are ``(N m, N)`` matrices whose column j is
``d phi_j / d c`` (resp. ``d sigma``) over all ``N m`` centres (row index
``j m + k``, row-major flattening of c); only the block of node j is nonzero.
:func:`hidden_jacobians` returns those nonzero blocks in compact ``(N, m)``
form::

    d phi_j / d c_jk     = phi_j (x_k - c_jk) / sigma_jk^2   = phi_j Z_jk / sigma_jk
    d phi_j / d sigma_jk = phi_j (x_k - c_jk)^2 / sigma_jk^3 = (d phi_j / d c_jk) Z_jk

and :func:`H_matrix` / :func:`Q_matrix` expand them to the paper's layout.

Adaptation laws (eqs 26-28 with the typos corrected as in docs/design.md, section 3: they are
the time derivatives of the estimates, with sigma-modification leakage)::

    W_d     = K1 (phi s' - lam ||s|| W)          (26)
    c_d     = K2 (H W s - lam ||s|| c)           (27)
    sigma_d = K3 (Q W s - lam ||s|| sigma)       (28)

with scalar gains K1, K2, K3 (the paper's diagonal gain matrices with equal
entries) and ``H W s`` reshaped to (N, m): ``(H W s)_jk = (d phi_j/d c_jk) (W s)_j``.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from fmu_runtime import native

_KERNEL = native.load(__package__, __file__)

N_INPUTS = 8
N_OUTPUTS = 2
INPUT_NAMES = ("q1", "q2", "dq1", "dq2", "qr_d1", "qr_d2", "qr_dd1", "qr_dd2")
"""Order of the network input vector x (units rad, rad, rad/s x4, rad/s^2 x2)."""

X_LO = (0.0, -0.5 * np.pi, -0.4, -0.4, -1.0, -1.0, -2.0, -2.0)
X_HI = (np.pi, 0.5 * np.pi, 0.4, 0.4, 1.0, 1.0, 2.0, 2.0)
"""Default input domain (docs/design.md, section 3): centres are drawn uniformly in [X_LO, X_HI];
widths uniformly in [width_min, width_max] x (X_HI - X_LO) per input."""


class Network(NamedTuple):
    """Adapted parameters of the RBF network: W (N, 2) [N m], c (N, m), sigma (N, m)."""

    W: np.ndarray
    c: np.ndarray
    sigma: np.ndarray


def initial_network(n_hidden: int, seed: int, x_lo=X_LO, x_hi=X_HI,
                    width_min: float = 0.5, width_max: float = 1.5) -> Network:
    """W(0) = 0 (paper), centres and widths drawn at random in the input domain.

    ``c_jk ~ U[x_lo_k, x_hi_k]``, ``sigma_jk ~ U[width_min, width_max] * (x_hi_k - x_lo_k)``,
    from ``numpy.random.default_rng(seed)`` (centres first, then widths), so a seed
    reproduces the network exactly. Returns a :class:`Network` of fresh arrays.
    """
    lo = np.asarray(x_lo, dtype=float)
    span = np.asarray(x_hi, dtype=float) - lo
    rng = np.random.default_rng(seed)
    c = lo + span * rng.random((n_hidden, lo.size))
    sigma = span * (width_min + (width_max - width_min) * rng.random((n_hidden, lo.size)))
    return Network(np.zeros((n_hidden, N_OUTPUTS)), c, sigma)


_NEG_HALF = np.full(N_INPUTS, -0.5)


def gaussian(x: np.ndarray, c: np.ndarray, sigma: np.ndarray):
    """Hidden layer: returns ``(phi, Z)``, phi (N,) the Gaussians and Z (N, m) = (x - c) / sigma."""
    Z = (x - c) / sigma
    neg_half = _NEG_HALF if Z.shape[1] == N_INPUTS else np.full(Z.shape[1], -0.5)
    return np.exp((Z * Z) @ neg_half), Z


def phi(x: np.ndarray, c: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Gaussian hidden-layer vector phi(x, c, sigma) (N,), dimensionless in (0, 1]."""
    return gaussian(x, c, sigma)[0]


def nn_output(W: np.ndarray, phi_: np.ndarray) -> np.ndarray:
    """Network output tau_NN = W' phi (2,) [N m] (eq 20)."""
    return phi_ @ W


def hidden_layer(x: np.ndarray, c: np.ndarray, sigma: np.ndarray, W: np.ndarray, kernel=True):
    """One evaluation of the network: ``(phi, Z, tau_NN, ||W||^2)`` (eq 20, :func:`gaussian`).

    ``x``: the 8 inputs, a tuple or an (8,) array.

    tau_NN = W' phi is a tuple of 2 floats [N m]. Runs in the compiled kernel when it
    is loaded (:mod:`fmu_controller.native`) and ``kernel`` is true: the same element-wise
    operations, with the sums in index order instead of numpy's BLAS order and libm's
    exp, so the results agree with numpy's to a few units in the last place.
    """
    if kernel and _KERNEL is not None:
        try:
            phi_, Z, t1, t2, w_sq = _KERNEL.hidden(x, c, sigma, W)
        except ValueError:                   # not float64 / C-contiguous: numpy below
            pass
        else:
            return phi_, Z, (t1, t2), w_sq
    phi_, Z = gaussian(x, c, sigma)
    return phi_, Z, tuple(nn_output(W, phi_).tolist()), float(np.vdot(W, W))


def hidden_jacobians(phi_: np.ndarray, Z: np.ndarray, sigma: np.ndarray):
    """Nonzero blocks of H and Q (eq 22) in compact (N, m) form: (d phi_j/d c_jk, d phi_j/d sigma_jk).

    The blocks are linear in phi_: passing ``phi_ * u`` for a per-node factor u (N,)
    gives the blocks scaled row by row, e.g. u = W s for H W s and Q W s.
    """
    Jc = phi_[:, None] * (Z / sigma)
    return Jc, Jc * Z


def _expand(J: np.ndarray) -> np.ndarray:
    n, m = J.shape
    out = np.zeros((n * m, n))
    out[np.arange(n * m), np.repeat(np.arange(n), m)] = J.ravel()
    return out


def H_matrix(x: np.ndarray, c: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """The paper's H = [d phi_1/d c ... d phi_N/d c] (N m, N) (eq 22), rows in row-major c order."""
    p, Z = gaussian(x, c, sigma)
    return _expand(hidden_jacobians(p, Z, sigma)[0])


def Q_matrix(x: np.ndarray, c: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """The paper's Q = [d phi_1/d sigma ... d phi_N/d sigma] (N m, N) (eq 22)."""
    p, Z = gaussian(x, c, sigma)
    return _expand(hidden_jacobians(p, Z, sigma)[1])


def adaptation_forcing(net: Network, phi_: np.ndarray, Z: np.ndarray, s: np.ndarray,
                       adapt_centres: bool = True, adapt_widths: bool = True):
    """Gradient ("forcing") terms of the adaptation laws 26-28: ``(phi s', H W s, Q W s)``.

    Shapes (N, 2), (N, m), (N, m); ``s`` (2,) [rad/s]; H W s and Q W s in the
    compact layout of :func:`hidden_jacobians`, ``(H W s)_jk = (d phi_j/d c_jk) (W s)_j``
    and ``(Q W s)_jk = (d phi_j/d sigma_jk) (W s)_j``. A disabled law gives None.
    """
    W, c, sigma = net
    F_W = phi_[:, None] * s
    if not (adapt_centres or adapt_widths):
        return F_W, None, None
    F_c, F_s = hidden_jacobians(phi_ * (W @ s), Z, sigma)      # H W s, Q W s
    return F_W, (F_c if adapt_centres else None), (F_s if adapt_widths else None)


def leaky_rate(X: np.ndarray, F: np.ndarray, K: float, leak: float) -> np.ndarray:
    """The common form of laws 26-28: ``X_d = K (F - leak X)`` with ``leak = lam ||s||``."""
    return K * (F - leak * X)


def leaky_euler(X: np.ndarray, F: np.ndarray, K: float, leak: float, h: float) -> np.ndarray:
    """One explicit-Euler step of :func:`leaky_rate`: ``X + h K (F - leak X)``.

    Computed in place in the temporary ``F`` (which is overwritten and returned);
    ``X`` is not modified.
    """
    F *= h * K
    F += X * (1.0 - h * K * leak)
    return F


def adaptation_rates(net: Network, phi_: np.ndarray, Z: np.ndarray, s: np.ndarray, s_norm: float,
                     K1: float, K2: float, K3: float, lam: float,
                     adapt_centres: bool = True, adapt_widths: bool = True):
    """Time derivatives (W_d, c_d, sigma_d) of the estimates, eqs 26-28 (corrected, docs/design.md, section 3).

    ``s`` (2,) is the sliding variable [rad/s], ``s_norm`` = ||s||; phi_ and Z come
    from :func:`gaussian` at the current x, c, sigma. A disabled law returns None.
    """
    leak = lam * s_norm
    F = adaptation_forcing(net, phi_, Z, s, adapt_centres, adapt_widths)
    return tuple(None if f is None else leaky_rate(X, f, K, leak)
                 for X, f, K in zip(net, F, (K1, K2, K3)))


def euler_step(net: Network, phi_: np.ndarray, Z: np.ndarray, s: np.ndarray, s_norm: float, h: float,
               K1: float, K2: float, K3: float, lam: float,
               adapt_centres: bool = True, adapt_widths: bool = True,
               sigma_min: float = 1e-3, kernel=True) -> Network:
    """Advance the estimates over one sampling period h [s] by explicit Euler (sampled-data law).

    ``X(t + h) = X(t) + h X_d(t)`` with X_d of :func:`adaptation_rates` evaluated
    at the sample t (inputs held over the step). Widths are then projected onto
    ``sigma >= sigma_min`` so the Gaussians stay defined. Returns a new
    :class:`Network`; the arrays of ``net`` are not modified. Runs in the compiled
    kernel when it is loaded and ``kernel`` is true (see :func:`hidden_layer`; the one
    sum, W s, is not BLAS's there).
    """
    leak = lam * s_norm
    if kernel and _KERNEL is not None:
        coef = (s[0], s[1], leak, h, K1, K2, K3, sigma_min,
                1.0 if adapt_centres else 0.0, 1.0 if adapt_widths else 0.0)
        try:
            return Network(*_KERNEL.euler(*net, phi_, Z, coef))
        except ValueError:                   # not float64 / C-contiguous: numpy below
            pass
    F_W, F_c, F_s = adaptation_forcing(net, phi_, Z, s, adapt_centres, adapt_widths)
    W, c, sigma = net
    W = leaky_euler(W, F_W, K1, leak, h)
    if F_c is not None:
        c = leaky_euler(c, F_c, K2, leak, h)
    if F_s is not None:
        sigma = leaky_euler(sigma, F_s, K3, leak, h)
        np.maximum(sigma, sigma_min, out=sigma)
    return Network(W, c, sigma)


def is_finite(net: Network) -> bool:
    """True if W, c and sigma hold finite numbers only and ||W|| is finite.

    One reduction per pair: ``||W||^2 + sum(c * sigma)`` is finite exactly when
    every element is finite (sigma > 0 after the projection, so an infinite or
    NaN entry cannot cancel), except for magnitudes whose products overflow
    (|W| > ~1e154, |c sigma| > ~1e308), which are reported as not finite too.
    The compiled kernel, when loaded, forms the same sum in index order.
    """
    if _KERNEL is not None:
        try:
            return math.isfinite(_KERNEL.finite_sum(*net))
        except ValueError:                   # not float64 / C-contiguous: numpy below
            pass
    return math.isfinite(float(np.vdot(net.W, net.W)) + float(np.vdot(net.c, net.sigma)))
