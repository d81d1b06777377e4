"""FMI interface table of the ``SpaceRobotPlant`` FMU (docs/design.md, section 4).

Pure data, no FMI import: the pythonfmu slave class registers its variables from
this table and the build step (``build/build_fmus.py``) reads the same table to
write units, ``UnitDefinitions`` and ``ModelStructure`` into modelDescription.xml.

Each entry is a dict with keys
``name``, ``causality`` ("input" | "output" | "parameter"), ``unit`` (a unit
string known to the build step; "1" for dimensionless), ``description``,
``start`` (inputs and parameters), ``variability`` ("continuous" for inputs and
outputs, "fixed" or "tunable" for parameters), ``type`` ("Real" | "Integer" |
"Boolean"), and for outputs ``depends_on``: the inputs the output depends on
directly at the same communication point (empty: none; the plant has no direct
feedthrough, its outputs are functions of its state only). Parameters may carry
bounds ``gt`` (value must be > it) or ``ge`` (>= it).

:data:`PARAMETERS` is the one table of the plant's parameters: name, default
(``start``), unit, bounds and description are written here and nowhere else.
:class:`fmu_plant.dynamics.PlantParams` (its fields, defaults and checks), the
FMU's variables and modelDescription, the in-process runner, the stability
analysis, the CLI and the SSP parameter set are all derived from it.
"""

MODEL_NAME = "SpaceRobotPlant"

#: Smallest accepted value of the parameter ``max_substep`` [s]. Below it the fixed-step
#: RK4 gains nothing (its error at the default 1 ms is already far below the model's
#: accuracy) and the work per step grows without bound; exitInitializationMode refuses it.
MIN_SUBSTEP = 1e-6

#: Largest number of RK4 sub-steps one doStep may take (``ceil(h / max_substep)``, see
#: ``dynamics.substeps``). A longer step is refused with fmi2Error before any work is done,
#: so one call is bounded (about 10 000 RK4 steps, well under a second); it covers a 10 s
#: step at the default 1 ms sub-step, a 10 ms step at the smallest sub-step.
MAX_SUBSTEPS = 10_000

#: Communication points must follow each other: doStep(t, h) is refused unless t is finite
#: and ``|t - t_expected| <= TIME_RTOL * max(|t_expected|, h)``, where t_expected is the
#: previous point plus the previous step (before the first step: the start time given to
#: setupExperiment, 0 without it; after setFMUstate: the time saved in the state). The
#: tolerance absorbs the rounding of masters that compute t = t0 + n h; a skipped or
#: repeated step is far outside it.
TIME_RTOL = 1e-9
MODEL_DESCRIPTION = (
    "Planar free-floating space robot (base + 2 links) with two flexible joints "
    "(Spong model, Zhou eqs 1-2); fixed-step RK4 with inputs held over each step."
)


def _in(name, unit, description, start=0.0):
    return dict(name=name, causality="input", unit=unit, description=description,
                start=start, variability="continuous", type="Real")


def _out(name, unit, description):
    return dict(name=name, causality="output", unit=unit, description=description,
                variability="continuous", type="Real", depends_on=())


def _par(name, unit, description, start, variability="fixed", *, gt=None, ge=None):
    var = dict(name=name, causality="parameter", unit=unit, description=description,
               start=start, variability=variability, type="Real")
    var.update({k: b for k, b in (("gt", gt), ("ge", ge)) if b is not None})
    return var


INPUTS = [
    _in("tau1", "N.m", "Motor torque of joint 1 (rotor side, eq 1)"),
    _in("tau2", "N.m", "Motor torque of joint 2 (rotor side, eq 1)"),
    _in("d1", "N.m", "Disturbance torque at joint 1, added to the joint torque on the links"),
    _in("d2", "N.m", "Disturbance torque at joint 2, added to the joint torque on the links"),
]

OUTPUTS = [
    _out("q1", "rad", "Joint 1 angle (link 1 relative to base)"),
    _out("q2", "rad", "Joint 2 angle (link 2 relative to link 1)"),
    _out("dq1", "rad/s", "Joint 1 angular velocity"),
    _out("dq2", "rad/s", "Joint 2 angular velocity"),
    _out("theta1", "rad", "Rotor 1 angle (motor side of joint 1)"),
    _out("theta2", "rad", "Rotor 2 angle (motor side of joint 2)"),
    _out("dtheta1", "rad/s", "Rotor 1 angular velocity"),
    _out("dtheta2", "rad/s", "Rotor 2 angular velocity"),
    _out("z1", "N.m", "Joint 1 elastic torque K1 (theta1 - q1) + B1 (dtheta1 - dq1)"),
    _out("z2", "N.m", "Joint 2 elastic torque K2 (theta2 - q2) + B2 (dtheta2 - dq2)"),
    _out("x0", "m", "Base centre-of-mass x position (inertial frame)"),
    _out("y0", "m", "Base centre-of-mass y position (inertial frame)"),
    _out("q0", "rad", "Base attitude angle"),
    _out("dx0", "m/s", "Base centre-of-mass x velocity"),
    _out("dy0", "m/s", "Base centre-of-mass y velocity"),
    _out("dq0", "rad/s", "Base angular velocity"),
    _out("xe", "m", "End-effector (tip of link 2) x position"),
    _out("ye", "m", "End-effector (tip of link 2) y position"),
    _out("px", "kg.m/s", "Total linear momentum of base + links + payload, x"),
    _out("py", "kg.m/s", "Total linear momentum of base + links + payload, y"),
    _out("Lz", "kg.m2/s", "Total angular momentum of base + links + payload about the origin"),
    _out("energy", "J", "Kinetic (links, base, payload, rotors) + elastic energy"),
]

PARAMETERS = [
    _par("m0", "kg", "Base mass", 100.0, gt=0.0),
    _par("J0", "kg.m2", "Base moment of inertia about its centre of mass", 20.0, gt=0.0),
    _par("m1", "kg", "Link 1 mass", 1.5, gt=0.0),
    _par("m2", "kg", "Link 2 mass", 1.5, gt=0.0),
    _par("J1", "kg.m2", "Link 1 moment of inertia about its centre of mass", 2.5, gt=0.0),
    _par("J2", "kg.m2", "Link 2 moment of inertia about its centre of mass", 2.5, gt=0.0),
    _par("b0", "m", "Distance from base centre of mass to joint 1 (along the base x axis)", 0.5, gt=0.0),
    _par("L1", "m", "Link 1 length (joint 1 to joint 2)", 4.5, gt=0.0),
    _par("L2", "m", "Link 2 length (joint 2 to tip)", 4.5, gt=0.0),
    _par("a1", "m", "Distance from joint 1 to the centre of mass of link 1", 2.0, gt=0.0),
    _par("a2", "m", "Distance from joint 2 to the centre of mass of link 2", 2.5, gt=0.0),
    _par("m_payload", "kg", "Point-mass payload at the tip of link 2", 0.0, ge=0.0),
    _par("K1", "N.m/rad", "Joint 1 stiffness", 200.0, gt=0.0),
    _par("K2", "N.m/rad", "Joint 2 stiffness", 200.0, gt=0.0),
    _par("B1", "N.m.s/rad", "Joint 1 damping (spring-damper in parallel with K1)", 0.0, ge=0.0),
    _par("B2", "N.m.s/rad", "Joint 2 damping (spring-damper in parallel with K2)", 0.0, ge=0.0),
    _par("Jm1", "kg.m2", "Rotor 1 inertia (Jtheta)", 0.5, gt=0.0),
    _par("Jm2", "kg.m2", "Rotor 2 inertia (Jtheta)", 0.5, gt=0.0),
    _par("q1_0", "rad", "Initial joint 1 angle", 0.2),
    _par("q2_0", "rad", "Initial joint 2 angle", 1.4),
    _par("theta1_0", "rad", "Initial rotor 1 angle", 0.2),
    _par("theta2_0", "rad", "Initial rotor 2 angle", 1.4),
    _par("q0_0", "rad", "Initial base attitude", 0.0),
    _par("x0_0", "m", "Initial base centre-of-mass x position", 0.0),
    _par("y0_0", "m", "Initial base centre-of-mass y position", 0.0),
    _par("max_substep", "s", f"Largest internal RK4 sub-step; a doStep that needs more than "
         f"{MAX_SUBSTEPS} sub-steps is refused", 1e-3, ge=MIN_SUBSTEP),
]

VARIABLES = INPUTS + OUTPUTS + PARAMETERS

#: Model Exchange (the FMI 3.0 build, docs/design.md, section 11): the continuous states are
#: ``dynamics.STATE_NAMES``, in that order. Those that are outputs above are their own
#: variables; the others are these local variables (same keys as the table, causality
#: "local"). Their derivatives ``der(<state>)`` are generated by the FMI 3.0 slave.
STATE_LOCALS = [
    dict(name="p0", causality="local", unit="kg.m2/s", variability="continuous", type="Real",
         description="Angular momentum conjugate to the base attitude q0 (about the system "
                     "centre of mass); a first integral, its derivative is 0"),
]

#: The paper's equations this model implements, ``(number, formula)``, in the
#: notation of the descriptions above; documentation/index.html lists them.
EQUATIONS = [
    (1, "Jm theta_dd + z = tau,  z = K (theta - q) + B (theta_d - q_d)   "
        "(rotor side; joint damping B = 0 in the paper)"),
    (2, "D(q0, q) q_dd + N(q0, q, q_d) - (z + d) = 0   (free-floating base and two "
        "links; no external force or torque, so momentum is conserved)"),
]
