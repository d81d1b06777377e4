"""Desired joint trajectories q_d(t) with analytic first and second derivatives.

Pure functions of time; no FMI import. Every trajectory returns a triple
``(qd, dqd, ddqd)`` of tuples of two floats: position [rad], velocity [rad/s] and
acceleration [rad/s^2] of joints 1 and 2 (plain floats: they are 2-vectors and
the controller's hot path is cheaper on scalars than on tiny numpy arrays).

Trajectories (selected by the integer FMU parameter ``trajectory``):

* ``PAPER`` (0) -- the paper's section V (Zhou), 20 s long::

      q1d = 0.5 pi (0.1 t - 0.5 sin(0.2 pi t) / pi)
      q2d = 0.5 pi (1 - 0.1 t + 0.5 sin(0.2 pi t) / pi)

  so ``dq1d = 0.05 pi (1 - cos(0.2 pi t))``, ``ddq1d = 0.01 pi^2 sin(0.2 pi t)``
  and ``q2d = pi/2 - q1d``. It starts at rest at q_d(0) = (0, pi/2).
* ``CONSTANT`` (1) -- a constant set-point ``q_d = target`` (zero derivatives).
* ``POINT_TO_POINT`` (2) -- a smooth rest-to-rest move from ``start`` to
  ``target`` during ``0 <= t <= move_time``, with the minimum-jerk quintic
  ``p(u) = 10 u^3 - 15 u^4 + 6 u^5``, ``u = t / move_time``: position,
  velocity and acceleration are continuous, velocity and acceleration are zero
  at both ends; q_d holds ``start`` before t = 0 and ``target`` after move_time.
"""
from __future__ import annotations

import math

PAPER = 0
CONSTANT = 1
POINT_TO_POINT = 2
TRAJECTORIES = {PAPER: "paper", CONSTANT: "constant set-point", POINT_TO_POINT: "point-to-point"}

_W = 0.2 * math.pi          # angular frequency of the paper trajectory [rad/s]
_A = 0.5 * math.pi          # amplitude factor [rad]


def paper(t: float):
    """The paper's desired trajectory (section V) at time t [s].

    Returns ``((q1d, q2d), (dq1d, dq2d), (ddq1d, ddq2d))`` [rad, rad/s, rad/s^2].
    """
    sn = math.sin(_W * t)
    cs = math.cos(_W * t)
    q1 = _A * (0.1 * t - 0.5 * sn / math.pi)
    dq1 = _A * 0.1 * (1.0 - cs)                 # d/dt: _A (0.1 - 0.5 * 0.2 pi cos / pi)
    ddq1 = _A * 0.1 * _W * sn
    return (q1, _A - q1), (dq1, -dq1), (ddq1, -ddq1)


def constant(target):
    """Constant set-point ``target`` = (q1, q2) [rad]; zero velocity and acceleration."""
    return (float(target[0]), float(target[1])), (0.0, 0.0), (0.0, 0.0)


def point_to_point(t: float, start, target, move_time: float):
    """Minimum-jerk rest-to-rest move from ``start`` to ``target`` [rad] in ``move_time`` [s].

    Returns ``(qd, dqd, ddqd)`` as tuples of 2 floats [rad, rad/s, rad/s^2].
    """
    if t <= 0.0:
        u = 0.0
    elif t >= move_time:
        u = 1.0
    else:
        u = t / move_time
    u2 = u * u
    p = u2 * u * (10.0 - 15.0 * u + 6.0 * u2)              # 10u^3 - 15u^4 + 6u^5
    dp = 30.0 * u2 * (1.0 - 2.0 * u + u2) / move_time       # 30u^2 (1-u)^2 / T
    ddp = 60.0 * u * (1.0 - 3.0 * u + 2.0 * u2) / (move_time * move_time)  # 60u(1-u)(1-2u)/T^2
    d1 = target[0] - start[0]
    d2 = target[1] - start[1]
    return ((start[0] + d1 * p, start[1] + d2 * p), (d1 * dp, d2 * dp), (d1 * ddp, d2 * ddp))


def desired(t: float, kind: int = PAPER, start=(0.2, 1.4), target=(1.0, 0.8), move_time: float = 5.0):
    """Desired trajectory of the given ``kind`` (PAPER, CONSTANT, POINT_TO_POINT) at time t [s].

    Returns ``(qd, dqd, ddqd)``, each a tuple of 2 floats [rad, rad/s, rad/s^2].
    ``start``/``target`` [rad] and ``move_time`` [s] are used by the kinds that need them.
    """
    if kind == PAPER:
        return paper(t)
    if kind == CONSTANT:
        return constant(target)
    if kind == POINT_TO_POINT:
        return point_to_point(t, start, target, move_time)
    raise ValueError(f"parameter trajectory must be one of {sorted(TRAJECTORIES)}, got {kind!r}")
