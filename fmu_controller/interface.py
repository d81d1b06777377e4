"""FMI interface table of the ``FlexJointController`` FMU (docs/design.md, section 4).

Pure data, no FMI import, in the format of ``fmu_plant/interface.py``: the
pythonfmu slave class registers its variables from this table (in this order)
and the build step reads the same table to write units, ``UnitDefinitions`` and
``ModelStructure`` into modelDescription.xml.

Each entry is a dict with keys ``name``, ``causality`` ("input" | "output" |
"parameter"), ``unit`` (a unit string known to the build step, "1" for
dimensionless; None for Integer and Boolean variables, which FMI 2.0 gives no
unit), ``description``, ``start`` (inputs and parameters), ``variability``
("continuous" for inputs and outputs, "fixed" for parameters), ``type``
("Real" | "Integer" | "Boolean"), and for outputs ``depends_on``: the inputs
the output depends on directly at the same communication point. Parameters may
carry bounds ``gt``, ``ge``, ``le`` (value must be >, >=, <= it); inputs have
``min`` and ``max``: the physical range of the measurement (see below).

Input ranges: a measurement outside [min, max] (or not finite) is refused with
fmi2Error naming the input; the previous value is kept and doStep refuses to
adapt the network until every input is back in range. The ranges are far wider
than any motion the robot can make (the diverging paper case without tau_f
reaches |dtheta| ~ 1.2e4 rad/s before the master stops it) and far below the
values where the laws overflow (|x| ~ 1e150): ANGLE_RANGE bounds multi-turn
angles (the paper trajectory reaches it after ~6e6 s), RATE_RANGE the rates.
Independently of the ranges, outputs that come out non-finite are reported
with fmi2Error on every read, and a network update (W, c, sigma) that would
not be finite is not committed (doStep fails, the network keeps its values).

Communication points: doStep(t, h) is refused unless t is finite and
``|t - t_expected| <= TIME_RTOL * max(|t_expected|, h)``, t_expected being the
previous point plus the previous step (first step: the start time of
setupExperiment; after setFMUstate: the saved time).

:data:`PARAMETERS` is the one table of the controller's parameters: name,
default (``start``), unit, bounds and description are written here and nowhere
else; :class:`fmu_controller.laws.ControllerParams`, the FMU's variables and
modelDescription, the in-process runner, the stability analysis, the CLI and
the SSP parameter set are derived from it.

The controller has direct feedthrough (docs/design.md, section 5): its torques at t_k are
functions of the measurements at t_k. The dependencies below are structural
(they hold for every parameter value; a switch such as enable_nn = False can
only remove dependencies): the network input x = [q, dq, qr_d, qr_dd] couples
both joints, so tau_nn, tau_r and tau_s depend on q1, q2, dq1, dq2; tau_f_i on
dq_i and dtheta_i (eq 6); e_i on q_i (eq 10); s_i on q_i, dq_i (eq 11). qd and
w_norm (a state: W is advanced in doStep) depend on no input.

Network input (8 inputs, unscaled): x = [q1, q2, dq1, dq2, qr_d1, qr_d2,
qr_dd1, qr_dd2]; centres are drawn uniformly in q1 in [0, pi], q2 in
[-pi/2, pi/2], dq in +-0.4, qr_d in +-1, qr_dd in +-2, widths uniformly in
[width_min, width_max] x the range of their input (docs/design.md, section 3).
"""

MODEL_NAME = "FlexJointController"
MODEL_DESCRIPTION = (
    "Model-free adaptive RBF-NN sliding-mode controller with robust term and velocity "
    "differential feedback for a flexible-joint space robot (Zhou eqs 3, 6, 10-28); "
    "sampled-data: outputs from the current measurements (direct feedthrough), "
    "network adapted by explicit Euler over each communication step."
)

_Q = ("q1", "q2", "dq1", "dq2")

#: Physical range of the measured angles [rad] and rates [rad/s] (symmetric), see above.
ANGLE_RANGE = 1e6
RATE_RANGE = 1e5

#: Relative tolerance of the communication-point check, see above.
TIME_RTOL = 1e-9


def _in(name, unit, description, start=0.0):
    bound = ANGLE_RANGE if unit == "rad" else RATE_RANGE
    return dict(name=name, causality="input", unit=unit,
                description=f"{description}; range +-{bound:g} {unit}",
                start=start, variability="continuous", type="Real", min=-bound, max=bound)


def _out(name, unit, description, depends_on=()):
    return dict(name=name, causality="output", unit=unit, description=description,
                variability="continuous", type="Real", depends_on=tuple(depends_on))


def _par(name, unit, description, start, variability="fixed", type="Real", **bounds):
    var = dict(name=name, causality="parameter", unit=unit, description=description,
               start=start, variability=variability, type=type)
    var.update(bounds)                      # gt / ge / le: value must be > / >= / <= it
    return var


def _int(name, description, start, **bounds):
    return _par(name, None, description, start, type="Integer", **bounds)


def _bool(name, description, start):
    return _par(name, None, description, start, type="Boolean")


INPUTS = [
    _in("q1", "rad", "Measured joint 1 angle (link side)", 0.2),
    _in("q2", "rad", "Measured joint 2 angle (link side)", 1.4),
    _in("dq1", "rad/s", "Measured joint 1 angular velocity"),
    _in("dq2", "rad/s", "Measured joint 2 angular velocity"),
    _in("dtheta1", "rad/s", "Measured rotor 1 angular velocity (motor side, for the VDFC eq 6)"),
    _in("dtheta2", "rad/s", "Measured rotor 2 angular velocity (motor side, for the VDFC eq 6)"),
]

OUTPUTS = [
    _out("tau1", "N.m", "Motor torque command of joint 1, tau_s1 + tau_f1 (eq 3), limited to +-tau_max",
         _Q + ("dtheta1",)),
    _out("tau2", "N.m", "Motor torque command of joint 2, tau_s2 + tau_f2 (eq 3), limited to +-tau_max",
         _Q + ("dtheta2",)),
    _out("tau_s1", "N.m", "Slow-subsystem torque tau_NN + Kv s + tau_R, joint 1 (eq 19)", _Q),
    _out("tau_s2", "N.m", "Slow-subsystem torque tau_NN + Kv s + tau_R, joint 2 (eq 19)", _Q),
    _out("tau_f1", "N.m", "Fast-subsystem VDFC torque Kf1 (dq1 - dtheta1), joint 1 (eq 6)",
         ("dq1", "dtheta1")),
    _out("tau_f2", "N.m", "Fast-subsystem VDFC torque Kf2 (dq2 - dtheta2), joint 2 (eq 6)",
         ("dq2", "dtheta2")),
    _out("tau_nn1", "N.m", "RBF network output W' phi, joint 1 (eq 20)", _Q),
    _out("tau_nn2", "N.m", "RBF network output W' phi, joint 2 (eq 20)", _Q),
    _out("tau_r1", "N.m", "Robust torque gamma ||W|| s1 / (||s|| + delta), joint 1 (eq 25)", _Q),
    _out("tau_r2", "N.m", "Robust torque gamma ||W|| s2 / (||s|| + delta), joint 2 (eq 25)", _Q),
    _out("qd1", "rad", "Desired joint 1 angle q1d(t)"),
    _out("qd2", "rad", "Desired joint 2 angle q2d(t)"),
    _out("e1", "rad", "Tracking error q1d - q1 (eq 10)", ("q1",)),
    _out("e2", "rad", "Tracking error q2d - q2 (eq 10)", ("q2",)),
    _out("s1", "rad/s", "Sliding variable de1 + Lambda1 e1 (eq 11)", ("q1", "dq1")),
    _out("s2", "rad/s", "Sliding variable de2 + Lambda2 e2 (eq 11)", ("q2", "dq2")),
    _out("w_norm", "N.m", "Frobenius norm of the network weights W (state, advanced in doStep)"),
]

PARAMETERS = [
    _par("Kv1", "N.m.s/rad", "Sliding-surface feedback gain Kv, joint 1 (eq 19)", 25.0, ge=0.0),
    _par("Kv2", "N.m.s/rad", "Sliding-surface feedback gain Kv, joint 2 (eq 19)", 25.0, ge=0.0),
    _par("Lambda1", "1/s", "Sliding-surface slope Lambda, joint 1 (eq 11)", 5.0, gt=0.0),
    _par("Lambda2", "1/s", "Sliding-surface slope Lambda, joint 2 (eq 11)", 5.0, gt=0.0),
    _par("lam", "1", "Leakage (sigma-modification) factor lambda of the adaptation laws (eqs 26-28)",
         0.3, ge=0.0),
    _par("gamma", "1", "Robust-term gain gamma (eq 25)", 45.0, ge=0.0),
    _int("n_hidden", "Number of hidden RBF nodes", 35, ge=1, le=100000),
    _par("K1", "1", "Weight adaptation gain K1 (eq 26); 3, not the reference set's 6 "
         "(docs/design.md, section 8)", 3.0, ge=0.0),
    _par("K2", "1", "Centre adaptation gain K2 (eq 27)", 0.1, ge=0.0),
    _par("K3", "1", "Width adaptation gain K3 (eq 28)", 0.1, ge=0.0),
    _par("delta", "rad/s", "Boundary-layer width delta of the robust term s / (||s|| + delta) (eq 25)",
         1.0, gt=0.0),
    _par("Kf1", "N.m.s/rad", "VDFC gain Kf, joint 1 (eq 6)", 10.0, ge=0.0),
    _par("Kf2", "N.m.s/rad", "VDFC gain Kf, joint 2 (eq 6)", 10.0, ge=0.0),
    _int("seed", "Seed of the random initial centres and widths (numpy default_rng)", 1, ge=0),
    _bool("enable_fast", "Fast-subsystem VDFC tau_f on (true) or off (false)", True),
    _bool("enable_nn", "RBF network and robust term on; false leaves the baseline tau_s = Kv s", True),
    _bool("adapt_centres", "Adapt the centres c online (eq 27)", True),
    _bool("adapt_widths", "Adapt the widths sigma online (eq 28)", True),
    _par("tau_max", "N.m", "Motor torque limit |tau_i| <= tau_max; 0 = no limit", 0.0, ge=0.0),
    _int("trajectory", "Desired trajectory: 0 paper (section V), 1 constant set-point q_target, "
         "2 minimum-jerk point-to-point q_start -> q_target in move_time", 0),
    _par("q1_start", "rad", "Start angle of joint 1 for the point-to-point trajectory (2)", 0.2),
    _par("q2_start", "rad", "Start angle of joint 2 for the point-to-point trajectory (2)", 1.4),
    _par("q1_target", "rad", "Target angle of joint 1 for trajectories 1 and 2", 1.0),
    _par("q2_target", "rad", "Target angle of joint 2 for trajectories 1 and 2", 0.8),
    _par("move_time", "s", "Duration of the point-to-point move (trajectory 2)", 5.0, gt=0.0),
    _par("width_min", "1", "Smallest initial width as a fraction of its input's domain range", 0.5, gt=0.0),
    _par("width_max", "1", "Largest initial width as a fraction of its input's domain range, >= width_min",
         1.5, gt=0.0),
    _par("sigma_min", "1", "Lower bound (projection) of the adapted widths, in the units of their input",
         1e-3, gt=0.0),
]

VARIABLES = INPUTS + OUTPUTS + PARAMETERS

#: The paper's equations this controller implements, ``(number, formula)``, in the
#: notation of the descriptions above (26-28: the stable forms, the paper prints
#: them with typos); documentation/index.html lists them.
EQUATIONS = [
    (3, "tau = tau_s + tau_f   (limited to +-tau_max if tau_max > 0)"),
    (6, "tau_f = Kf (dq - dtheta)"),
    (10, "e = q_d - q"),
    (11, "s = e_d + Lambda e"),
    (12, "qr_d = q_d_d + Lambda e"),
    (19, "tau_s = tau_NN + Kv s + tau_R"),
    (20, "tau_NN = W' phi(x, c, sigma),  phi_j = exp(-sum_k (x_k - c_jk)^2 / (2 sigma_jk^2)),  "
         "x = [q, dq, qr_d, qr_dd]"),
    (25, "tau_R = gamma ||W|| s / (||s|| + delta)   (boundary layer delta)"),
    (26, "W_d = K1 (phi s' - lam ||s|| W)"),
    (27, "c_d = K2 (H W s - lam ||s|| c)"),
    (28, "sigma_d = K3 (Q W s - lam ||s|| sigma)"),
]
